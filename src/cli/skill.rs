//! `firl skill put|list|show|versions|deprecate`: the skill library over gRPC.
//!
//! One file (~530 lines): the `firl skill` subcommands' flags and their handlers, one table.

use super::output::{Printer, call, fields_table, or_dash, progress_bar, rows_table, time};
use super::remote::{RemoteArgs, block_on, usage};
use crate::api::v1 as pb;
use crate::client::upload::package_manifest;
use crate::policy::SkillPackage;
use anyhow::Result;
use clap::Subcommand;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;

#[derive(Subcommand, Debug)]
pub enum SkillCommand {
    /// Upload a skill package folder (skill.json, network.json, weights.safetensors, as `firl
    /// train-skill` writes it) as the next version of its skill; tasks that follow the skill
    /// and have auto_refit are refitted by the server.
    Put {
        /// The skill package folder.
        dir: PathBuf,
        /// Store it under this name instead of the package's own.
        #[arg(long)]
        name: Option<String>,
        /// Replace the package's description.
        #[arg(long)]
        description: Option<String>,
        /// A label KEY=VALUE (repeatable).
        #[arg(long = "label", value_parser = parse_label)]
        labels: Vec<(String, String)>,
        /// Accept a version that reads or acts otherwise than the latest (tasks following the
        /// skill are then pinned to the version they used).
        #[arg(long)]
        breaking_change: bool,
        #[command(flatten)]
        remote: RemoteArgs,
    },
    /// The latest version of every skill (all pages), optionally only those with labels.
    List {
        /// Only skills whose latest version has this label KEY=VALUE (repeatable).
        #[arg(long = "label", value_parser = parse_label)]
        labels: Vec<(String, String)>,
        #[command(flatten)]
        remote: RemoteArgs,
    },
    /// One skill version's manifest.
    Show {
        name: String,
        /// 0: the latest version that is not deprecated.
        #[arg(long, default_value_t = 0)]
        version: u32,
        #[command(flatten)]
        remote: RemoteArgs,
    },
    /// Every version of a skill, oldest first.
    Versions {
        name: String,
        #[command(flatten)]
        remote: RemoteArgs,
    },
    /// Deprecate a version: tasks following the skill move to the latest version left.
    Deprecate {
        name: String,
        version: u32,
        #[command(flatten)]
        remote: RemoteArgs,
    },
    /// One skill's action for an observation, or for each of a batch, with no task (one
    /// ActSkill): OBS is a JSON array of the values the skill reads, or an array of such
    /// arrays; inline, a file, or `-` for stdin.
    Act {
        name: String,
        #[arg(value_name = "OBS")]
        observation: String,
        /// The version [default: the current one].
        #[arg(long, default_value_t = 0)]
        version: u32,
        #[command(flatten)]
        remote: RemoteArgs,
    },
}

/// `skill act`'s OBS: inline JSON (starts with `[`), else a file or `-`; one observation or
/// a batch.
fn read_skill_observations(text: &str) -> Result<Vec<Vec<f32>>> {
    let bytes = if text.trim_start().starts_with('[') {
        text.as_bytes().to_vec()
    } else {
        super::remote::read_input(std::path::Path::new(text), "OBS")?
    };
    #[derive(serde::Deserialize)]
    #[serde(untagged)]
    enum Obs {
        One(Vec<f32>),
        Batch(Vec<Vec<f32>>),
    }
    match serde_json::from_slice::<Obs>(&bytes) {
        Ok(Obs::One(v)) => Ok(vec![v]),
        Ok(Obs::Batch(b)) => Ok(b),
        Err(e) => Err(super::remote::usage(format!(
            "OBS: {e}; expected a JSON array of numbers or an array of such arrays"
        ))),
    }
}

/// `--json` form of `skill act`: the version that acted and one action per observation
/// (`action` for discrete skills, `continuous_action` for continuous ones).
#[derive(Serialize, Debug)]
pub struct SkillActView {
    pub skill: super::task_spec::SkillRefView,
    pub actions: Vec<SkillActionView>,
}

#[derive(Serialize, Debug)]
pub struct SkillActionView {
    pub action: u32,
    pub continuous_action: Vec<f32>,
}

pub fn parse_label(s: &str) -> Result<(String, String), String> {
    match s.split_once('=') {
        Some((k, v)) if !k.is_empty() => Ok((k.to_string(), v.to_string())),
        _ => Err(format!("{s:?}: expected KEY=VALUE")),
    }
}

/// `--json` form of a skill version (field names as in the proto's `SkillVersion`).
#[derive(Serialize, Debug)]
pub struct SkillView {
    pub name: String,
    pub version: u32,
    pub description: String,
    pub labels: BTreeMap<String, String>,
    pub observation: ObservationView,
    /// `{"discrete": {"n": N}}` or `{"continuous": {"low", "high", "tanh_squash"}}`.
    pub action: Option<ActionView>,
    pub network: NetworkView,
    pub weights_sha256: String,
    pub weights_bytes: u64,
    pub deprecated: bool,
    /// RFC 3339.
    pub created: Option<String>,
}

#[derive(Serialize, Debug, Default)]
pub struct ObservationView {
    pub kind: String,
    pub shape: Vec<u32>,
    pub scale: Vec<f32>,
    pub offset: Vec<f32>,
    /// The clamp bound after normalising (0: none).
    pub clip: f32,
}

#[derive(Serialize, Debug)]
#[serde(rename_all = "snake_case")]
pub enum ActionView {
    Discrete {
        n: u32,
    },
    Continuous {
        low: Vec<f32>,
        high: Vec<f32>,
        tanh_squash: bool,
    },
}

#[derive(Serialize, Debug, Default)]
pub struct NetworkView {
    pub sizes: Vec<u32>,
    pub activation: String,
}

impl From<pb::SkillVersion> for SkillView {
    fn from(s: pb::SkillVersion) -> SkillView {
        use pb::action_spec::Kind;
        let pb::SkillVersion {
            name,
            version,
            description,
            labels,
            observation,
            action,
            network,
            weights_sha256,
            weights_bytes,
            deprecated,
            created,
        } = s;
        SkillView {
            name,
            version,
            description,
            labels: labels.into_iter().collect(),
            observation: observation.map_or_else(ObservationView::default, |o| ObservationView {
                kind: o.kind,
                shape: o.shape,
                scale: o.scale,
                offset: o.offset,
                clip: o.clip,
            }),
            action: action.and_then(|a| a.kind).map(|k| match k {
                Kind::Discrete(d) => ActionView::Discrete { n: d.n },
                Kind::Continuous(c) => ActionView::Continuous {
                    low: c.low,
                    high: c.high,
                    tanh_squash: c.tanh_squash,
                },
            }),
            network: network.map_or_else(NetworkView::default, |n| NetworkView {
                sizes: n.sizes,
                activation: n.activation,
            }),
            weights_sha256,
            weights_bytes,
            deprecated,
            created: time(created.as_ref()),
        }
    }
}

impl SkillView {
    fn observation_text(&self) -> String {
        format!("{} {:?}", self.observation.kind, self.observation.shape)
    }

    fn action_text(&self) -> String {
        match &self.action {
            Some(ActionView::Discrete { n }) => format!("discrete {n}"),
            Some(ActionView::Continuous { low, .. }) => format!("box {}", low.len()),
            None => "-".into(),
        }
    }

    /// What `firl skill show` prints of the normalisation: `(x - offset) / scale`, each
    /// list cycled over the values as the proto says, and its clamp bound.
    fn normalisation_text(&self) -> String {
        let text = self.unclamped_normalisation_text();
        let c = self.observation.clip;
        if c == 0.0 {
            text
        } else if text == "none" {
            format!("x clamped to ±{c}")
        } else {
            format!("{text} clamped to ±{c}")
        }
    }

    fn unclamped_normalisation_text(&self) -> String {
        let list = |v: &[f32]| {
            let items: Vec<String> = v.iter().map(f32::to_string).collect();
            format!("[{}]", items.join(", "))
        };
        match (
            self.observation.scale.is_empty(),
            self.observation.offset.is_empty(),
        ) {
            (true, true) if self.observation.kind.starts_with("minigrid") => {
                "the kind's own".into()
            }
            (true, true) => "none".into(),
            (false, true) => format!("x / {}", list(&self.observation.scale)),
            (true, false) => format!("x - {}", list(&self.observation.offset)),
            (false, false) => format!(
                "(x - {}) / {}",
                list(&self.observation.offset),
                list(&self.observation.scale)
            ),
        }
    }

    /// The actions with their bounds, for the one-skill view.
    fn action_detail(&self) -> String {
        match &self.action {
            Some(ActionView::Continuous {
                low,
                high,
                tanh_squash,
            }) => {
                let bounds: Vec<String> = low
                    .iter()
                    .zip(high)
                    .map(|(l, h)| format!("[{l}, {h}]"))
                    .collect();
                let how = if *tanh_squash {
                    "tanh-squashed"
                } else {
                    "clipped"
                };
                format!("box {}: {} ({how})", low.len(), bounds.join(" "))
            }
            _ => self.action_text(),
        }
    }

    fn network_text(&self) -> String {
        let sizes: Vec<String> = self.network.sizes.iter().map(u32::to_string).collect();
        format!("{} {}", sizes.join("-"), self.network.activation)
    }

    fn row(&self) -> Vec<String> {
        vec![
            self.name.clone(),
            self.version.to_string(),
            self.observation_text(),
            self.action_text(),
            self.network_text(),
            if self.deprecated { "yes" } else { "no" }.into(),
            or_dash(self.created.clone()),
        ]
    }
}

const HEADERS: [&str; 7] = [
    "name",
    "version",
    "observation",
    "actions",
    "network",
    "deprecated",
    "created",
];

fn skills_table(skills: &[SkillView]) -> comfy_table::Table {
    rows_table(
        &HEADERS,
        &["version"],
        skills.iter().map(SkillView::row).collect(),
    )
}

fn skill_table(s: &SkillView) -> comfy_table::Table {
    let labels: Vec<String> = s.labels.iter().map(|(k, v)| format!("{k}={v}")).collect();
    fields_table(vec![
        ("name", s.name.clone()),
        ("version", s.version.to_string()),
        ("description", or_dash(Some(s.description.clone()))),
        ("labels", or_dash(Some(labels.join(", ")))),
        ("observation", s.observation_text()),
        ("normalisation", s.normalisation_text()),
        ("actions", s.action_detail()),
        ("network", s.network_text()),
        (
            "weights",
            format!("{} bytes, sha256 {}", s.weights_bytes, s.weights_sha256),
        ),
        ("deprecated", s.deprecated.to_string()),
        ("created", or_dash(s.created.clone())),
    ])
}

// Long (~170 lines): one arm per `firl skill` subcommand, each a call and its printing; kept
// as one table of the subcommands.
pub fn run(cmd: SkillCommand) -> Result<()> {
    block_on(async move {
        match cmd {
            SkillCommand::Put {
                dir,
                name,
                description,
                labels,
                breaking_change,
                remote,
            } => {
                let package = SkillPackage::load(&dir).map_err(|e| usage(format!("{e:#}")))?;
                let weights_file = dir.join("weights.safetensors");
                let weights = std::fs::read(&weights_file)
                    .map_err(|e| usage(format!("reading {}: {e}", weights_file.display())))?;
                let mut manifest = package_manifest(&package, &weights);
                manifest.name = name.unwrap_or(manifest.name);
                manifest.description = description.unwrap_or(manifest.description);
                manifest.labels = labels.into_iter().collect();
                manifest.breaking_change = breaking_change;
                let printer = remote.printer();
                let mut client = remote.client().await?;
                let bar = progress_bar(
                    printer,
                    weights.len() as u64,
                    "uploading {bar:40} {bytes}/{total_bytes}",
                );
                let tick = bar.clone();
                let what = format!("putting skill {:?}", manifest.name);
                let stored = call(what, async {
                    client
                        .put_skill_with_progress(manifest, &weights, Box::new(move |n| tick.inc(n)))
                        .await
                        .map(tonic::Response::new)
                })
                .await;
                bar.finish_and_clear();
                let view = SkillView::from(stored?);
                show(printer, &view)
            }
            SkillCommand::List { labels, remote } => {
                let mut client = remote.client().await?;
                let mut skills = Vec::new();
                let mut page_token = String::new();
                loop {
                    let page = call(
                        "listing skills",
                        client.skills.list_skills(pb::ListSkillsRequest {
                            page_size: 100,
                            page_token,
                            label_filter: labels.iter().cloned().collect(),
                        }),
                    )
                    .await?;
                    skills.extend(page.skills.into_iter().map(SkillView::from));
                    if page.next_page_token.is_empty() {
                        break;
                    }
                    page_token = page.next_page_token;
                }
                remote.printer().show(skills.as_slice(), skills_table)
            }
            SkillCommand::Show {
                name,
                version,
                remote,
            } => {
                let mut client = remote.client().await?;
                let reply = call(
                    format!("getting skill {name:?}"),
                    client.skills.get_skill(pb::GetSkillRequest {
                        name: name.clone(),
                        version,
                        include_weights: false,
                    }),
                )
                .await?;
                let skill = reply
                    .skill
                    .ok_or_else(|| anyhow::anyhow!("the reply has no skill"))?;
                show(remote.printer(), &SkillView::from(skill))
            }
            SkillCommand::Versions { name, remote } => {
                let mut client = remote.client().await?;
                let reply = call(
                    format!("listing the versions of skill {name:?}"),
                    client
                        .skills
                        .list_skill_versions(pb::ListSkillVersionsRequest { name }),
                )
                .await?;
                let versions: Vec<SkillView> =
                    reply.versions.into_iter().map(SkillView::from).collect();
                remote.printer().show(versions.as_slice(), skills_table)
            }
            SkillCommand::Deprecate {
                name,
                version,
                remote,
            } => {
                let mut client = remote.client().await?;
                let skill = call(
                    format!("deprecating skill {name:?} version {version}"),
                    client
                        .skills
                        .deprecate_skill_version(pb::DeprecateSkillVersionRequest {
                            name,
                            version,
                        }),
                )
                .await?;
                show(remote.printer(), &SkillView::from(skill))
            }
            SkillCommand::Act {
                name,
                observation,
                version,
                remote,
            } => {
                let observations = read_skill_observations(&observation)?
                    .into_iter()
                    .map(|observation| pb::Observation {
                        observation,
                        ..Default::default()
                    })
                    .collect();
                let mut client = remote.client().await?;
                let reply = call(
                    format!("acting with skill {name:?}"),
                    client.acting.act_skill(pb::ActSkillRequest {
                        skill: name,
                        version,
                        observations,
                    }),
                )
                .await?;
                let skill = super::task::skill_ref_view(reply.skill.unwrap_or_default());
                let view = SkillActView {
                    skill,
                    actions: reply
                        .actions
                        .into_iter()
                        .map(|a| SkillActionView {
                            action: a.action,
                            continuous_action: a.continuous_action,
                        })
                        .collect(),
                };
                remote.printer().show(&view, |v| {
                    let rows = v
                        .actions
                        .iter()
                        .enumerate()
                        .map(|(i, a)| {
                            let action = if a.continuous_action.is_empty() {
                                a.action.to_string()
                            } else {
                                format!("{:?}", a.continuous_action)
                            };
                            vec![i.to_string(), action]
                        })
                        .collect();
                    let mut t = rows_table(&["observation", "action"], &["observation"], rows);
                    t.set_header(vec![
                        "observation".to_string(),
                        format!("action of {} v{}", v.skill.name, v.skill.version),
                    ]);
                    t
                })
            }
        }
    })
}

fn show(printer: Printer, view: &SkillView) -> Result<()> {
    printer.show(view, skill_table)
}
