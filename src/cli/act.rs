//! `firl act`: one observation through a task's controller (`Act`); prints the action and the
//! skill that chose it.

use super::output::{call, fields_table};
use super::remote::{RemoteArgs, block_on, read_input, usage};
use super::task::{SkillRefView, skill_ref_view};
use crate::api::v1 as pb;
use anyhow::Result;
use clap::Args;
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Args, Debug)]
pub struct ActArgs {
    pub task: String,
    /// The observation, inline or as a file (`-`: stdin): a JSON array of the raw values the
    /// task's skills read, or an object {"observation": [...], "minimal": [...], "features":
    /// [...]}; a line of `firl env replay` or a step of a firl-demos file works too.
    pub observation: String,
    /// The minimal observation s^m (e.g. 0,0,0: no target door open yet), for controllers
    /// that read it; overrides the object's "minimal".
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    pub minimal: Option<Vec<f32>>,
    /// Named feature values, for controllers that read features; overrides "features".
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    pub features: Option<Vec<f32>>,
    /// 0: the task's current controller.
    #[arg(long, default_value_t = 0)]
    pub controller_version: u32,
    /// For pools that read the door memory or unseen cells from a 147-value image: the
    /// previous step's `session_state` (hex, as `--json` prints it); none: this step starts
    /// an episode.
    #[arg(long, value_parser = parse_hex)]
    pub session_state: Option<SessionState>,
    /// The MiniGrid grid side, walls included, when this step starts an episode [server
    /// default: 9].
    #[arg(long, default_value_t = 0)]
    pub grid_size: u32,
    /// The action executed after the previous step, when it was not the one returned.
    #[arg(long, requires = "session_state")]
    pub executed_action: Option<u32>,
    /// The episode this step belongs to: during a canary rollout it picks the version (the
    /// same id always gets the same one). Report how it ended with `firl task report-episode`.
    #[arg(long)]
    pub episode_id: Option<String>,
    #[command(flatten)]
    pub remote: RemoteArgs,
}

/// The object form of an observation. `obs`, `door_memory` and `unseen_cells` (as `firl env
/// replay` prints them and firl-demos steps hold them) are concatenated in that order; a
/// step's `minimal_obs` is its `minimal`.
#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct ObservationJson {
    #[serde(default)]
    observation: Vec<f32>,
    #[serde(default)]
    obs: Vec<f32>,
    #[serde(default)]
    door_memory: Vec<f32>,
    #[serde(default)]
    unseen_cells: Vec<f32>,
    #[serde(default, alias = "minimal_obs")]
    minimal: Vec<f32>,
    #[serde(default)]
    features: Vec<f32>,
    // Replay lines and demonstration steps also carry these; they are not observed values.
    #[serde(default, rename = "step")]
    _step: serde::de::IgnoredAny,
    #[serde(default, rename = "action")]
    _action: serde::de::IgnoredAny,
    #[serde(default, rename = "reward")]
    _reward: serde::de::IgnoredAny,
    #[serde(default, rename = "done")]
    _done: serde::de::IgnoredAny,
}

#[derive(Deserialize)]
#[serde(untagged)]
enum ObservationInput {
    Values(Vec<f32>),
    Object(Box<ObservationJson>),
}

fn read_observation(args: &ActArgs) -> Result<pb::Observation> {
    let text = args.observation.trim_start();
    let (bytes, origin) = if text.starts_with('[') || text.starts_with('{') {
        (text.as_bytes().to_vec(), "the observation".to_string())
    } else {
        let path = Path::new(&args.observation);
        (read_input(path, "observation")?, path.display().to_string())
    };
    let input: ObservationInput = serde_json::from_slice(&bytes).map_err(|e| {
        usage(format!(
            "{origin}: expected a JSON array of numbers or an object with \"observation\": {e}"
        ))
    })?;
    let mut o = match input {
        ObservationInput::Values(observation) => pb::Observation {
            observation,
            ..Default::default()
        },
        ObservationInput::Object(o) => {
            if !o.observation.is_empty() && !o.obs.is_empty() {
                return Err(usage(format!(
                    "{origin}: give \"observation\" or \"obs\", not both"
                )));
            }
            let mut observation = o.observation;
            observation.extend(o.obs);
            observation.extend(o.door_memory);
            observation.extend(o.unseen_cells);
            pb::Observation {
                observation,
                minimal: o.minimal,
                features: o.features,
            }
        }
    };
    if let Some(m) = &args.minimal {
        o.minimal = m.clone();
    }
    if let Some(f) = &args.features {
        o.features = f.clone();
    }
    Ok(o)
}

/// `--json` form of an action: `action` for discrete skills, `continuous_action` for
/// continuous ones; `weights` are the controller's, one per pool skill in pool order;
/// `session_state` (hex, empty when the server reckoned nothing) goes with the next step.
#[derive(Serialize, Debug)]
pub struct ActView {
    pub task: String,
    pub action: u32,
    pub continuous_action: Vec<f32>,
    pub skill: Option<SkillRefView>,
    pub weights: Vec<f32>,
    pub controller_version: u32,
    pub session_state: String,
}

/// An opaque episode record from a previous `ActResponse`.
#[derive(Clone, Debug)]
pub struct SessionState(pub Vec<u8>);

fn parse_hex(s: &str) -> Result<SessionState, String> {
    hex::decode(s.trim())
        .map(SessionState)
        .map_err(|e| format!("not hex: {e}"))
}

/// The table for people; `minigrid` says whether the acting skill reads MiniGrid
/// observations, whose action indices have names (`2 (forward)`); other skills' indices are
/// only numbers (a CartPole skill's 1 is not MiniGrid's `right`).
fn act_table(a: &ActView, minigrid: bool) -> comfy_table::Table {
    let action = if a.continuous_action.is_empty() {
        match crate::env::Action::from_index(a.action as usize).filter(|_| minigrid) {
            Some(name) => format!("{} ({})", a.action, name.name()),
            None => a.action.to_string(),
        }
    } else {
        format!("{:?}", a.continuous_action)
    };
    let weights: Vec<String> = a.weights.iter().map(|w| format!("{w:.3}")).collect();
    let mut fields = vec![
        ("action", action),
        (
            "skill",
            a.skill
                .as_ref()
                .map_or("-".into(), |s| format!("{} version {}", s.name, s.version)),
        ),
        (
            "controller",
            format!("{} version {}", a.task, a.controller_version),
        ),
        ("weights", weights.join(" ")),
    ];
    if !a.session_state.is_empty() {
        let bytes = a.session_state.len() / 2;
        fields.push((
            "session state",
            format!("{bytes} bytes (--json prints it for --session-state)"),
        ));
    }
    fields_table(fields)
}

pub fn run(args: ActArgs) -> Result<()> {
    let observation = read_observation(&args)?;
    block_on(async move {
        let mut client = args.remote.client().await?;
        let reply = call(
            format!("acting in task {:?}", args.task),
            client.acting.act(pb::ActRequest {
                task: args.task.clone(),
                controller_version: args.controller_version,
                observation: Some(observation),
                session_state: args.session_state.clone().map_or_else(Vec::new, |s| s.0),
                grid_size: args.grid_size,
                executed_action: args.executed_action,
                episode_id: args.episode_id.clone().unwrap_or_default(),
            }),
        )
        .await?;
        let view = ActView {
            task: args.task.clone(),
            action: reply.action,
            continuous_action: reply.continuous_action,
            skill: reply.skill.map(skill_ref_view),
            weights: reply.weights,
            controller_version: reply.controller_version,
            session_state: hex::encode(&reply.session_state),
        };
        let printer = args.remote.printer();
        let mut minigrid = false;
        if let (false, Some(skill)) = (printer.json, &view.skill) {
            let kind = client
                .skills
                .get_skill(pb::GetSkillRequest {
                    name: skill.name.clone(),
                    version: skill.version,
                    include_weights: false,
                })
                .await
                .ok()
                .and_then(|r| r.into_inner().skill?.observation)
                .map(|o| o.kind);
            minigrid = kind.is_some_and(|k| k.starts_with("minigrid"));
        }
        printer.show(&view, |v| act_table(v, minigrid))
    })
}
