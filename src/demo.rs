//! Demonstrations: trajectories of (observation, minimal observation, features, action,
//! reward), their versioned JSON file format, and recording them with a world's instructor.
//! One format for every world ([`crate::world::World`]): the file names its world's
//! `format`, task and starting states; the steps are the service's.

use crate::env::{OBS_LEN, TaskSpec};
use crate::policy::{Observation, SkillAction};
use crate::world::{Episode as _, Grid, World};
use serde::{Deserialize, Serialize};

/// Current `version`; readers reject newer files.
pub const DEMO_VERSION: u32 = 1;
/// `format` of the grid world's demonstrations file.
pub const DEMO_FORMAT: &str = Grid::DEMO_FORMAT;

/// A world's demonstrations file (the grid world's unless named).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(bound = "")]
pub struct DemoFile<W: World = Grid> {
    /// `W::DEMO_FORMAT`.
    pub format: String,
    pub version: u32,
    /// The task the demonstrations solve.
    pub task: W::Task,
    /// Names of the observation's values where it is a flat vector (absent for the grid
    /// world's MiniGrid image).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub observation_names: Vec<String>,
    /// Names of `features` entries.
    pub feature_names: Vec<String>,
    /// Names of `minimal_obs` entries (the task's stage flags in order).
    pub minimal_obs_names: Vec<String>,
    /// Names of the actions (indices, or a continuous action's dimensions).
    pub action_names: Vec<String>,
    /// Who produced them, e.g. "instructor-bfs".
    pub recorder: String,
    /// Base seed; episode `i` uses `seed + i`.
    pub seed: u64,
    /// Episodes tried; `skipped` of them the instructor did not solve (not recorded).
    pub attempted: usize,
    pub skipped: usize,
    pub demonstrations: Vec<Demonstration<W>>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(bound = "")]
pub struct Demonstration<W: World = Grid> {
    pub seed: u64,
    /// The state at the first step, so the episode can be replayed exactly (`layout` in the
    /// grid and valves worlds, `world` in the buttons world).
    #[serde(flatten)]
    pub start: W::Start,
    pub steps: Vec<DemoStep>,
    pub total_reward: f32,
    pub success: bool,
}

/// One step: what was observed before acting, the action taken and the reward it earned.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "StoredStep", into = "StoredStep")]
pub struct DemoStep {
    /// The full observation: a MiniGrid image with the agent's record when it was tracked
    /// (`env::memory`), or a float vector.
    pub observation: Observation,
    pub minimal_obs: Vec<f32>,
    pub features: Vec<f32>,
    pub action: SkillAction,
    pub reward: f32,
}

impl DemoStep {
    /// The MiniGrid image of a grid step.
    pub fn image(&self) -> Option<&[u8; OBS_LEN]> {
        self.observation.grid_image()
    }

    /// The float observation of a box step (e.g. the buttons world's).
    pub fn values(&self) -> Option<&[f32]> {
        match &self.observation {
            Observation::Vector(v) => Some(v),
            Observation::Grid { .. } => None,
        }
    }
}

/// A step's JSON in demonstration files and stored records. Grid steps keep the shape of
/// version 1 (`obs`, `action`, `door_memory`, `unseen_cells`); float observations and
/// continuous actions are optional fields beside them, so old files and records still read.
#[derive(Serialize, Deserialize)]
struct StoredStep {
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    obs: Vec<u8>,
    /// A float observation (instead of `obs`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    values: Vec<f32>,
    minimal_obs: Vec<f32>,
    features: Vec<f32>,
    #[serde(default)]
    action: u32,
    /// A continuous action (instead of `action`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    continuous_action: Vec<f32>,
    reward: f32,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    door_memory: Vec<i32>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    unseen_cells: Vec<i32>,
}

impl TryFrom<StoredStep> for DemoStep {
    type Error = String;

    fn try_from(s: StoredStep) -> Result<DemoStep, String> {
        let observation = match (s.obs.is_empty(), s.values.is_empty()) {
            (false, true) => Observation::Grid {
                image: s.obs.as_slice().try_into().map_err(|_| {
                    format!(
                        "obs: {} values, a MiniGrid image has {OBS_LEN}",
                        s.obs.len()
                    )
                })?,
                door_memory: optional_array("door_memory", &s.door_memory)?,
                unseen_cells: optional_array("unseen_cells", &s.unseen_cells)?,
            },
            (true, false) if s.door_memory.is_empty() && s.unseen_cells.is_empty() => {
                Observation::Vector(s.values)
            }
            _ => return Err("a step holds either obs (with its memory) or values".into()),
        };
        let action = if s.continuous_action.is_empty() {
            SkillAction::Discrete(s.action as usize)
        } else {
            SkillAction::Continuous(s.continuous_action)
        };
        Ok(DemoStep {
            observation,
            minimal_obs: s.minimal_obs,
            features: s.features,
            action,
            reward: s.reward,
        })
    }
}

fn optional_array<const N: usize>(field: &str, values: &[i32]) -> Result<Option<[i32; N]>, String> {
    if values.is_empty() {
        return Ok(None);
    }
    values
        .try_into()
        .map(Some)
        .map_err(|_| format!("{field}: {} values, expected {N} or none", values.len()))
}

impl From<DemoStep> for StoredStep {
    fn from(s: DemoStep) -> StoredStep {
        let (obs, values, door_memory, unseen_cells) = match s.observation {
            Observation::Grid {
                image,
                door_memory,
                unseen_cells,
            } => (
                image.to_vec(),
                Vec::new(),
                door_memory.map_or(Vec::new(), |m| m.to_vec()),
                unseen_cells.map_or(Vec::new(), |m| m.to_vec()),
            ),
            Observation::Vector(v) => (Vec::new(), v, Vec::new(), Vec::new()),
        };
        let (action, continuous_action) = s.action.into_wire();
        StoredStep {
            obs,
            values,
            minimal_obs: s.minimal_obs,
            features: s.features,
            action,
            continuous_action,
            reward: s.reward,
            door_memory,
            unseen_cells,
        }
    }
}

impl<W: World> DemoFile<W> {
    /// A file of `demonstrations` of `task` by `recorder`, `skipped` being `attempted` minus
    /// the demonstrations; the names are the world's.
    pub fn new(
        task: &W::Task,
        recorder: &str,
        seed: u64,
        attempted: usize,
        demonstrations: Vec<Demonstration<W>>,
    ) -> DemoFile<W> {
        DemoFile {
            format: W::DEMO_FORMAT.into(),
            version: DEMO_VERSION,
            task: task.clone(),
            observation_names: W::observation_names(),
            feature_names: W::feature_names(),
            minimal_obs_names: W::minimal_obs_names(task),
            action_names: W::action_names(),
            recorder: recorder.into(),
            seed,
            attempted,
            skipped: attempted - demonstrations.len(),
            demonstrations,
        }
    }

    pub fn load(path: &std::path::Path) -> anyhow::Result<DemoFile<W>> {
        let bytes = std::fs::read(path)
            .map_err(|e| anyhow::anyhow!("reading demonstrations {}: {e}", path.display()))?;
        Self::parse(&bytes, &path.display().to_string())
    }

    /// A demonstrations file from its bytes (`origin` names it in errors).
    pub fn parse(bytes: &[u8], origin: &str) -> anyhow::Result<DemoFile<W>> {
        let file: DemoFile<W> = parse_versioned(bytes, origin, W::DEMO_FORMAT, DEMO_VERSION)?;
        W::validate_task(&file.task).map_err(|e| anyhow::anyhow!("{origin}: task: {e}"))?;
        Ok(file)
    }

    pub fn save(&self, path: &std::path::Path) -> anyhow::Result<()> {
        save_json(path, self)
    }
}

/// A demonstrations file's JSON, whose `format` must be `format` and whose `version` at most
/// `version`; `origin` names it in errors. The header is checked
/// first, so another world's file is named by its format rather than by its first field
/// this world does not know.
fn parse_versioned<T: serde::de::DeserializeOwned>(
    bytes: &[u8],
    origin: &str,
    format: &str,
    version: u32,
) -> anyhow::Result<T> {
    #[derive(Deserialize)]
    struct Header {
        format: String,
        version: u32,
    }
    let header: Header = serde_json::from_slice(bytes)
        .map_err(|e| anyhow::anyhow!("parsing demonstrations {origin}: {e}"))?;
    anyhow::ensure!(
        header.format == format,
        "{origin}: format is {:?}, expected {format:?}",
        header.format
    );
    anyhow::ensure!(
        header.version <= version,
        "{origin}: version {} is newer than this firl understands ({version})",
        header.version
    );
    serde_json::from_slice(bytes)
        .map_err(|e| anyhow::anyhow!("parsing demonstrations {origin}: {e}"))
}

/// Writes `value` as JSON, creating the folder.
pub fn save_json<T: Serialize>(path: &std::path::Path, value: &T) -> anyhow::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(path, serde_json::to_string(value)?)?;
    Ok(())
}

/// Runs `actions` from the episode's current state, recording every step (stops when the
/// episode ends).
pub fn record_episode<W: World>(
    mut episode: W::Episode,
    seed: u64,
    actions: &[<W::Episode as crate::world::Episode>::Action],
) -> Demonstration<W> {
    let start = W::start(&episode);
    let mut steps = Vec::with_capacity(actions.len());
    let mut total = 0.0;
    for action in actions {
        if episode.is_done() {
            break;
        }
        let observation = episode.observation();
        let (minimal_obs, features) = (episode.minimal_obs(), episode.features());
        let reward = episode.act(action);
        total += reward;
        steps.push(DemoStep {
            observation,
            minimal_obs,
            features,
            action: W::Episode::executed(action),
            reward,
        });
    }
    Demonstration {
        seed,
        start,
        steps,
        total_reward: total,
        success: episode.is_success(),
    }
}

/// Records `count` demonstrations of `task` with the world's instructor, from episode `seed`
/// on, skipping (and counting) the episodes it does not solve, like a person would.
pub fn record<W: World>(task: &W::Task, count: usize, seed: u64) -> anyhow::Result<DemoFile<W>> {
    let mut demonstrations = Vec::with_capacity(count);
    let mut attempted = 0;
    while demonstrations.len() < count {
        // A task the instructor almost never solves is refused rather than looped on.
        anyhow::ensure!(
            attempted < 1000 * count.max(1),
            "the instructor solved {} of {attempted} episodes of {task}",
            demonstrations.len()
        );
        let episode_seed = seed.wrapping_add(attempted as u64);
        attempted += 1;
        let episode = W::generate(task, episode_seed);
        if let Some(actions) = W::demonstrate(&episode, episode_seed) {
            let demo = record_episode::<W>(episode, episode_seed, &actions);
            debug_assert!(demo.success);
            demonstrations.push(demo);
        }
    }
    Ok(DemoFile::new(
        task,
        W::RECORDER,
        seed,
        attempted,
        demonstrations,
    ))
}

/// The grid world's [`record`] (the instructor solves every generated door task).
pub fn record_with_instructor(spec: &TaskSpec, count: usize, seed: u64) -> DemoFile {
    record::<Grid>(spec, count, seed).expect("the grid instructor solves door tasks")
}

/// Optimal episode lengths over seeded episodes: the instructor's optimum success rate.
#[derive(Clone, Debug, Serialize)]
pub struct OptimumStats {
    pub episodes: usize,
    /// Solvable within `max_steps`.
    pub solvable: usize,
    /// Solvable only with more than `max_steps` steps.
    pub too_long: usize,
    /// No solution at all (e.g. a door walled in by other doors).
    pub unsolvable: usize,
    pub max_steps: usize,
    /// `histogram[L]` = episodes whose optimal length is L (any length, even over the limit).
    pub histogram: Vec<usize>,
}

impl OptimumStats {
    pub fn success_rate(&self) -> f64 {
        self.solvable as f64 / self.episodes.max(1) as f64
    }

    /// Length at quantile `q` of the solvable-at-all episodes.
    pub fn quantile(&self, q: f64) -> usize {
        let total: usize = self.histogram.iter().sum();
        let goal = ((total as f64) * q).ceil().max(1.0) as usize;
        let mut seen = 0;
        for (len, &n) in self.histogram.iter().enumerate() {
            seen += n;
            if seen >= goal {
                return len;
            }
        }
        0
    }

    pub fn mean_length(&self) -> f64 {
        let total: usize = self.histogram.iter().sum();
        let sum: usize = self.histogram.iter().enumerate().map(|(l, n)| l * n).sum();
        sum as f64 / total.max(1) as f64
    }
}

pub fn optimum_stats(spec: &TaskSpec, episodes: usize, seed: u64) -> OptimumStats {
    let max_steps = spec.max_steps();
    let mut stats = OptimumStats {
        episodes,
        solvable: 0,
        too_long: 0,
        unsolvable: 0,
        max_steps,
        histogram: Vec::new(),
    };
    for i in 0..episodes {
        match crate::env::instructor::plan(&spec.generate(seed.wrapping_add(i as u64))) {
            None => stats.unsolvable += 1,
            Some(p) => {
                if p.len() <= max_steps {
                    stats.solvable += 1;
                } else {
                    stats.too_long += 1;
                }
                if stats.histogram.len() <= p.len() {
                    stats.histogram.resize(p.len() + 1, 0);
                }
                stats.histogram[p.len()] += 1;
            }
        }
    }
    stats
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{Action, Color, Episode};

    #[test]
    fn recorded_demos_replay_to_the_same_rewards() {
        let spec = TaskSpec::open_doors(vec![Color::Red, Color::Blue, Color::Yellow]);
        let file = record_with_instructor(&spec, 3, 11);
        assert_eq!(file.demonstrations.len(), 3);
        assert_eq!(file.attempted, 3 + file.skipped);
        for demo in &file.demonstrations {
            assert!(demo.success);
            assert_eq!(demo.total_reward, 3.0);
            let mut ep = Episode::from_layout(&demo.start.layout).unwrap();
            for step in &demo.steps {
                assert_eq!(Some(&ep.observe()), step.image());
                assert_eq!(ep.minimal_obs(), step.minimal_obs);
                let action = step.action.discrete().unwrap();
                assert_eq!(
                    ep.step(Action::from_index(action).unwrap()).reward,
                    step.reward
                );
            }
            assert!(ep.is_success());
        }
        let text = serde_json::to_string(&file).unwrap();
        assert_eq!(serde_json::from_str::<DemoFile>(&text).unwrap(), file);
    }

    #[test]
    fn steps_read_the_version_1_shape_and_float_steps_round_trip() {
        let v1 = format!(
            r#"{{"obs":{:?},"minimal_obs":[0.0],"features":[],"action":3,"reward":0.5,"door_memory":{:?}}}"#,
            vec![1u8; OBS_LEN],
            vec![0i32; 24]
        );
        let step: DemoStep = serde_json::from_str(&v1).unwrap();
        assert_eq!(step.action, SkillAction::Discrete(3));
        let Observation::Grid {
            door_memory,
            unseen_cells,
            ..
        } = &step.observation
        else {
            panic!("a grid step")
        };
        assert!(door_memory.is_some() && unseen_cells.is_none());
        // Written back in the same shape.
        let back: serde_json::Value = serde_json::to_value(&step).unwrap();
        assert_eq!(
            back,
            serde_json::from_str::<serde_json::Value>(&v1).unwrap()
        );
        let float = DemoStep {
            observation: Observation::Vector(vec![0.25, -1.5]),
            minimal_obs: vec![1.0],
            features: vec![],
            action: SkillAction::Continuous(vec![0.5, -0.5, 1.0]),
            reward: 1.0,
        };
        let text = serde_json::to_string(&float).unwrap();
        assert_eq!(serde_json::from_str::<DemoStep>(&text).unwrap(), float);
        let short = r#"{"obs":[1,2],"minimal_obs":[],"features":[],"action":0,"reward":0}"#;
        let err = serde_json::from_str::<DemoStep>(short)
            .unwrap_err()
            .to_string();
        assert!(err.contains("obs: 2 values"), "{err}");
    }

    #[test]
    fn buttons_and_valves_recordings_replay_and_round_trip() {
        use crate::robot::{self, TaskSpec as ButtonsTask};
        use crate::world::{Buttons, Valves};
        let spec = ButtonsTask::press_buttons(vec![Color::Red, Color::Green, Color::Blue]);
        let file = record::<Buttons>(&spec, 3, 40).unwrap();
        assert_eq!((file.attempted, file.skipped), (3, 0));
        assert_eq!(file.format, "firl-robot-demos");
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
        assert_eq!(first.values().unwrap().len(), robot::OBS_LEN);
        assert_eq!(first.features.len(), robot::FEATURE_NAMES.len());
        let last = demo.steps.last().unwrap();
        assert_eq!(last.minimal_obs, vec![1.0, 1.0, 0.0]);
        assert_eq!(&last.features[..3], &[1.0, 1.0, 0.0]);
        // Replaying the actions from the stored world gives the same steps.
        let start = robot::Episode::new(demo.start.world.clone(), spec.order(), spec.max_steps());
        let actions: Vec<Vec<f32>> = demo
            .steps
            .iter()
            .map(|s| s.action.continuous().unwrap().to_vec())
            .collect();
        assert_eq!(&record_episode::<Buttons>(start, 41, &actions), demo);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.json");
        file.save(&path).unwrap();
        assert_eq!(DemoFile::<Buttons>::load(&path).unwrap(), file);
        // The starting world is written as `world`, the names of the 34 values beside it.
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        assert!(json["demonstrations"][0]["world"].is_object());
        assert_eq!(
            json["observation_names"].as_array().unwrap().len(),
            robot::OBS_LEN
        );
        // A grid reader refuses it by its format.
        let err = DemoFile::<Grid>::load(&path).unwrap_err().to_string();
        assert!(err.contains("format is \"firl-robot-demos\""), "{err}");

        let valves = crate::valves::TaskSpec::turn_valves(vec![Color::Blue, Color::Red]);
        let file = record::<Valves>(&valves, 2, 5).unwrap();
        assert_eq!(file.minimal_obs_names, ["turned.blue", "turned.red"]);
        for demo in &file.demonstrations {
            let mut ep = crate::valves::Episode::new(&valves, demo.start.layout.clone());
            for step in &demo.steps {
                assert_eq!(step.values(), Some(ep.observe().as_slice()));
                assert_eq!(ep.step(step.action.continuous().unwrap()), step.reward);
            }
            assert!(ep.is_success());
        }
        file.save(&path).unwrap();
        assert_eq!(DemoFile::<Valves>::load(&path).unwrap(), file);
    }
}
