//! Demonstrations in the buttons world: trajectories of (observation, minimal observation,
//! features, continuous action, reward), their versioned JSON file, and recording them with
//! the instructor. Mirrors `crate::demo` with float observations and continuous actions.

use super::instructor::demonstrate;
use super::task::{Episode, TaskSpec};
use super::world::World;
use super::{ACTION_NAMES, FEATURE_NAMES, OBS_NAMES};
use serde::{Deserialize, Serialize};

/// `format` field of a buttons-world demonstrations file.
pub const DEMO_FORMAT: &str = "firl-robot-demos";
/// Current `version`; readers reject newer files.
pub const DEMO_VERSION: u32 = 1;
/// Who records them.
pub const RECORDER: &str = "instructor-astar-pursuit";

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DemoFile {
    pub format: String,
    pub version: u32,
    pub task: TaskSpec,
    /// Names of `obs` entries (`robot::OBS_NAMES`).
    pub observation_names: Vec<String>,
    pub feature_names: Vec<String>,
    /// Names of `minimal_obs` entries (the task's pressed flags, in order).
    pub minimal_obs_names: Vec<String>,
    pub action_names: Vec<String>,
    pub recorder: String,
    /// Base seed; episode `i` uses `seed + i` (layout and the instructor's noise).
    pub seed: u64,
    /// Episodes tried; `skipped` of them the instructor did not solve (not recorded).
    pub attempted: usize,
    pub skipped: usize,
    pub demonstrations: Vec<Demonstration>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Demonstration {
    pub seed: u64,
    /// The world at the first step, so the episode can be replayed exactly.
    pub world: World,
    pub steps: Vec<DemoStep>,
    pub total_reward: f32,
    pub success: bool,
}

/// Steps are the service's demonstration steps, with float observations and continuous
/// actions.
pub use crate::demo::DemoStep;
use crate::policy::{Observation, SkillAction};

impl DemoFile {
    pub fn load(path: &std::path::Path) -> anyhow::Result<DemoFile> {
        crate::demo::load_versioned(path, DEMO_FORMAT, DEMO_VERSION, |f: &DemoFile| {
            (f.format.as_str(), f.version)
        })
    }

    /// A demonstrations file from its bytes (`origin` names it in errors).
    pub fn parse(bytes: &[u8], origin: &str) -> anyhow::Result<DemoFile> {
        crate::demo::parse_versioned(bytes, origin, DEMO_FORMAT, DEMO_VERSION, |f: &DemoFile| {
            (f.format.as_str(), f.version)
        })
    }

    pub fn save(&self, path: &std::path::Path) -> anyhow::Result<()> {
        crate::demo::save_json(path, self)
    }
}

/// Runs `actions` from the episode's current state, recording every step (stops early if the
/// episode ends).
pub fn record_episode(mut episode: Episode, seed: u64, actions: &[[f32; 3]]) -> Demonstration {
    let world = episode.world.clone();
    let mut steps = Vec::with_capacity(actions.len());
    let mut total = 0.0;
    for action in actions {
        if episode.is_done() {
            break;
        }
        let (obs, minimal_obs, features) =
            (episode.observe(), episode.minimal_obs(), episode.features());
        let t = episode.step(action);
        total += t.reward;
        steps.push(DemoStep {
            observation: Observation::Vector(obs),
            minimal_obs,
            features,
            // What the arena executes: each component within the skills' box [-1, 1].
            action: SkillAction::Continuous(action.iter().map(|a| a.clamp(-1.0, 1.0)).collect()),
            reward: t.reward,
        });
    }
    Demonstration {
        seed,
        world,
        steps,
        total_reward: total,
        success: episode.is_success(),
    }
}

/// Records `episodes` instructor demonstrations of `spec` (episode `i` from seed `seed + i`);
/// the ones it fails are counted in `skipped` and left out.
pub fn record(spec: &TaskSpec, episodes: usize, seed: u64) -> DemoFile {
    let mut demonstrations = Vec::new();
    for i in 0..episodes {
        let s = seed.wrapping_add(i as u64);
        let start = spec.generate(s);
        let (end, actions) = demonstrate(start.clone(), s);
        if end.is_success() {
            demonstrations.push(record_episode(start, s, &actions));
        }
    }
    let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect();
    DemoFile {
        format: DEMO_FORMAT.into(),
        version: DEMO_VERSION,
        task: spec.clone(),
        observation_names: names(&OBS_NAMES),
        feature_names: names(&FEATURE_NAMES),
        minimal_obs_names: spec
            .order()
            .iter()
            .map(|c| format!("pressed.{c}"))
            .collect(),
        action_names: names(&ACTION_NAMES),
        recorder: RECORDER.into(),
        seed,
        attempted: episodes,
        skipped: episodes - demonstrations.len(),
        demonstrations,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Color;

    #[test]
    fn recordings_replay_and_round_trip() {
        let spec = TaskSpec::press_buttons(vec![Color::Red, Color::Green, Color::Blue]);
        let file = record(&spec, 3, 40);
        assert_eq!((file.attempted, file.skipped), (3, 0));
        let demo = &file.demonstrations[1];
        assert_eq!(demo.seed, 41);
        assert!(demo.success && demo.total_reward == 3.0);
        let rewards: Vec<f32> = demo
            .steps
            .iter()
            .map(|s| s.reward)
            .filter(|r| *r != 0.0)
            .collect();
        assert_eq!(rewards, vec![1.0, 1.0, 1.0]);
        // The minimal observation steps through 000, 100, 110 and the features agree.
        let first = &demo.steps[0];
        assert_eq!(first.minimal_obs, vec![0.0; 3]);
        assert_eq!(first.values().unwrap().len(), crate::robot::OBS_LEN);
        assert_eq!(first.features.len(), FEATURE_NAMES.len());
        let last = demo.steps.last().unwrap();
        assert_eq!(last.minimal_obs, vec![1.0, 1.0, 0.0]);
        assert_eq!(&last.features[..3], &[1.0, 1.0, 0.0]);
        // Replaying the actions from the stored world gives the same steps.
        let start = Episode::new(demo.world.clone(), spec.order(), spec.max_steps());
        let actions: Vec<[f32; 3]> = demo
            .steps
            .iter()
            .map(|s| {
                let a = s.action.continuous().unwrap();
                [a[0], a[1], a[2]]
            })
            .collect();
        assert_eq!(&record_episode(start, 41, &actions), demo);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.json");
        file.save(&path).unwrap();
        assert_eq!(DemoFile::load(&path).unwrap(), file);
    }
}
