//! The records of tests/fixtures/store/, built again with the current types: the same values
//! scripts/store_fixtures/generate.rs wrote with f07b41b's, line for line.

use firl::demo::DemoStep;
use firl::learn::firl::{
    ControllerInput, FirlOptions, FitConfig, GateThresholds, InputChoice, MatchKernel,
    StepWeighting,
};
use firl::policy::{
    ActionSpec, Activation, LayerWeights, MlpConfig, Observation, ObservationKind, ObservationSpec,
    SkillAction,
};
use firl::records::*;
use std::collections::BTreeMap;

/// The grid specs as f07b41b wrote them, spelled out (not from today's constructors): the
/// image divided by (10, 5, 2), the door memory by (1, 1, 6, 6) per colour, the unseen-cell
/// counts by 8.
fn grid_spec(kind: ObservationKind, memory: usize, unseen: usize) -> ObservationSpec {
    let image = [10.0, 5.0, 2.0].into_iter().cycle().take(147);
    let doors = [1.0, 1.0, 6.0, 6.0].into_iter().cycle().take(memory);
    let counts = std::iter::repeat_n(8.0, unseen);
    ObservationSpec {
        kind,
        shape: if memory == 0 {
            vec![7, 7, 3]
        } else {
            vec![147 + memory + unseen]
        },
        scale: if memory == 0 {
            vec![10.0, 5.0, 2.0]
        } else {
            image.chain(doors).chain(counts).collect()
        },
        offset: Vec::new(),
        clip: None,
    }
}

fn net(sizes: Vec<usize>, activation: Activation) -> MlpConfig {
    MlpConfig { sizes, activation }
}

/// f07b41b's default fit options, spelled out.
fn fit_defaults() -> FitConfig {
    FitConfig {
        hidden: vec![32],
        learning_rate: 0.02,
        max_epochs: 2000,
        patience: 50,
        min_delta: 1e-3,
        target_loss: 1e-4,
        seed: 0,
        action_epsilon: Some(0.1),
        action_match: Some(MatchKernel::Threshold),
        gate: GateThresholds::default(),
    }
}

pub fn heads() -> Vec<SkillHead> {
    vec![
        SkillHead {
            name: "open-red".into(),
            latest: 1,
        },
        SkillHead {
            name: "ünïcode \"quoted\"\n".into(),
            latest: 4_000_000_000,
        },
    ]
}

fn version(
    name: &str,
    version: u32,
    observation: ObservationSpec,
    action: ActionSpec,
    network: MlpConfig,
) -> SkillVersionRecord {
    SkillVersionRecord {
        name: name.into(),
        version,
        description: format!("{name} v{version}"),
        labels: BTreeMap::new(),
        observation,
        action,
        network,
        weights_sha256: "5d41402abc4b2a76b9719d911017c592ae4b8a3c0a1f7e5e1c0b2b0f1f2e3d4c".into(),
        weights_bytes: 23_456,
        deprecated: false,
        created_ms: 1_765_000_000_123,
        breaking: false,
    }
}

pub fn versions() -> Vec<SkillVersionRecord> {
    let mut minigrid = version(
        "open-red",
        1,
        grid_spec(ObservationKind::Minigrid, 0, 0),
        ActionSpec::Discrete { n: 7 },
        net(vec![147, 64, 64, 7], Activation::Tanh),
    );
    minigrid.labels = [
        ("world".to_string(), "minigrid-opendoors".to_string()),
        ("source".to_string(), "builtin".to_string()),
    ]
    .into();
    let mut doors = version(
        "open-blue",
        2,
        grid_spec(ObservationKind::MinigridDoorMemory, 24, 0),
        ActionSpec::Discrete { n: 7 },
        net(vec![171, 20, 7], Activation::Relu),
    );
    doors.deprecated = true;
    let mut unseen = version(
        "explore",
        3,
        grid_spec(ObservationKind::MinigridUnseenCells, 24, 4),
        ActionSpec::Discrete { n: 3 },
        net(vec![175, 32, 3], Activation::Tanh),
    );
    unseen.breaking = true;
    let boxed = version(
        "press-red",
        1,
        ObservationSpec {
            kind: ObservationKind::Box,
            shape: vec![2, 3],
            scale: vec![0.1, 2.5, 1e-7],
            offset: vec![-0.5, 0.0, 3.25],
            clip: None,
        },
        ActionSpec::Continuous {
            low: vec![-1.0, -0.25],
            high: vec![1.0, 0.75],
            tanh_squash: true,
        },
        net(vec![6, 16, 2], Activation::Tanh),
    );
    let clipped = version(
        "reach",
        1,
        ObservationSpec {
            kind: ObservationKind::Box,
            shape: vec![4],
            scale: vec![1.0],
            offset: Vec::new(),
            clip: None,
        },
        ActionSpec::Continuous {
            low: vec![-2.0],
            high: vec![2.0],
            tanh_squash: false,
        },
        net(vec![4, 2], Activation::Relu),
    );
    vec![minigrid, doors, unseen, boxed, clipped]
}

fn task(name: &str, input: InputChoice, weighting: StepWeighting) -> TaskRecord {
    TaskRecord {
        name: name.into(),
        description: format!("task {name}"),
        pool: vec![
            SkillRefRecord {
                name: "open-red".into(),
                version: 0,
            },
            SkillRefRecord {
                name: "open-blue".into(),
                version: 2,
            },
        ],
        input: input.clone(),
        options: FirlOptions {
            input,
            weighting,
            fit: fit_defaults(),
        },
        auto_refit: false,
        controller_version: 0,
        created_ms: 1_765_000_000_000,
        updated_ms: 1_765_000_000_000,
        notices: Vec::new(),
        rollout: Default::default(),
        rollout_state: Default::default(),
        learn_from_corrections: false,
    }
}

pub fn tasks() -> Vec<TaskRecord> {
    let minimal = task("minimal", InputChoice::Minimal, StepWeighting::Reward);
    let mut full = task("full", InputChoice::Full, StepWeighting::Uniform);
    full.auto_refit = true;
    full.controller_version = 3;
    full.updated_ms = 1_765_000_999_999;
    full.notices = vec![
        "pool[0]: pinned open-red to v1: v2 is a breaking change (v1 reads …)".into(),
        "second notice".into(),
    ];
    let named = task(
        "named",
        InputChoice::Named {
            names: vec!["red_door_open".into(), "holding_key".into()],
        },
        StepWeighting::PositiveReward,
    );
    let mut automatic = task(
        "automatic",
        InputChoice::Automatic { max_features: 3 },
        StepWeighting::Affine { lambda: 0.5 },
    );
    automatic.options.fit = FitConfig {
        hidden: vec![16, 8],
        learning_rate: 0.005,
        max_epochs: 300,
        patience: 20,
        min_delta: 0.0001,
        target_loss: 1e-6,
        seed: 18_446_744_073_709_551_615,
        action_epsilon: Some(0.05),
        action_match: Some(MatchKernel::Graded),
        gate: GateThresholds::default(),
    };
    let mut to_go = task(
        "return-to-go",
        InputChoice::Minimal,
        StepWeighting::ReturnToGo { gamma: 0.9 },
    );
    to_go.options.input = InputChoice::Full;
    vec![minimal, full, named, automatic, to_go]
}

fn image(seed: u8) -> [u8; 147] {
    std::array::from_fn(|i| (i as u8).wrapping_mul(seed) % 11)
}

pub fn steps() -> Vec<DemoStep> {
    vec![
        DemoStep {
            observation: Observation::image(image(3)),
            minimal_obs: vec![0.0, 1.0, 0.0],
            features: vec![1.5, -2.0, 0.333_333_34],
            action: SkillAction::Discrete(5),
            reward: 0.0,
        },
        DemoStep {
            observation: Observation::Grid {
                image: image(7),
                door_memory: Some(std::array::from_fn(|i| i as i32 - 12)),
                unseen_cells: None,
            },
            minimal_obs: vec![1.0, 1.0, 0.0],
            features: vec![],
            action: SkillAction::Discrete(0),
            reward: 0.97,
        },
        DemoStep {
            observation: Observation::Grid {
                image: image(9),
                door_memory: Some([0; 24]),
                unseen_cells: Some([4096, 0, 17, 3]),
            },
            minimal_obs: vec![],
            features: vec![0.0],
            action: SkillAction::Discrete(6),
            reward: -0.25,
        },
        DemoStep {
            observation: Observation::Vector(vec![0.25, -1.0e-3, 12.5, 0.1]),
            minimal_obs: vec![0.5],
            features: vec![],
            action: SkillAction::Continuous(vec![0.1, -0.9]),
            reward: 1.0,
        },
    ]
}

pub fn demos() -> Vec<DemoRecord> {
    let steps = steps();
    let inline = DemoRecord {
        task: "minimal".into(),
        id: 1,
        description: "one of each step".into(),
        feature_names: vec!["a".into(), "b".into(), "c".into()],
        total_reward: steps.iter().map(|s| s.reward).sum(),
        steps_count: steps.len() as u32,
        steps: Some(steps),
        steps_blob: None,
        created_ms: 1_765_000_000_500,
        correction: false,
    };
    let blob = DemoRecord {
        task: "full".into(),
        id: 18_000_000_000,
        description: String::new(),
        feature_names: vec![],
        total_reward: 12.75,
        steps_count: 20_000,
        steps: None,
        steps_blob: Some("9f86d081884c7d659a2feaa0c55ad015a3bf4f1b2b0b822cd15d6c15b0f00a08".into()),
        created_ms: 1_765_000_000_501,
        correction: false,
    };
    vec![inline, blob]
}

fn controller(task: &str, version: u32, input: ControllerInput) -> ControllerRecord {
    ControllerRecord {
        task: task.into(),
        version,
        skills: vec![
            SkillRefRecord {
                name: "open-red".into(),
                version: 1,
            },
            SkillRefRecord {
                name: "open-blue".into(),
                version: 2,
            },
        ],
        input,
        hidden: vec![2],
        layers: vec![
            LayerWeights {
                inputs: 3,
                outputs: 2,
                weight: vec![0.1, -0.2, 0.3, 1e-8, -4.5, 6.0],
                bias: vec![0.0, -0.0],
            },
            LayerWeights {
                inputs: 2,
                outputs: 2,
                weight: vec![1.0, 2.0, 3.0, 4.0],
                bias: vec![0.5, -0.5],
            },
        ],
        selected_features: vec![],
        final_loss: 0.000_123_456_789,
        matched_fraction: 0.987_654_321,
        epochs: 250,
        job_id: 7,
        created_ms: 1_765_000_001_000,
        report: None,
    }
}

pub fn controllers() -> Vec<ControllerRecord> {
    let mut features = controller(
        "automatic",
        2,
        ControllerInput::Features {
            indices: vec![0, 4, 2],
            names: vec!["red_door_open".into(), "holding_key".into(), "c".into()],
            scale: vec![1.0, 0.5, 9.0],
        },
    );
    features.selected_features = vec!["red_door_open".into(), "holding_key".into(), "c".into()];
    vec![
        controller("minimal", 1, ControllerInput::Minimal { len: 3 }),
        controller("full", 1, ControllerInput::Full { len: 147 }),
        features,
    ]
}

fn job(id: u64, state: JobStateRecord) -> JobRecord {
    JobRecord {
        id,
        task: "minimal".into(),
        state,
        epoch: 0,
        loss: 0.0,
        controller_version: 0,
        error: String::new(),
        trigger: "user".into(),
        created_ms: 1_765_000_002_000,
        finished_ms: 0,
        force: false,
        report: None,
    }
}

pub fn jobs() -> Vec<JobRecord> {
    let mut running = job(2, JobStateRecord::Running);
    (running.epoch, running.loss) = (17, 0.5);
    let mut succeeded = job(3, JobStateRecord::Succeeded);
    (
        succeeded.epoch,
        succeeded.loss,
        succeeded.controller_version,
    ) = (250, 1.25e-4, 1);
    succeeded.finished_ms = 1_765_000_003_000;
    let mut failed = job(4, JobStateRecord::Failed);
    failed.error = "fit failed: reward-augmented loss needs rewards >= 0".into();
    failed.finished_ms = 1_765_000_003_001;
    let mut cancelled = job(5, JobStateRecord::Cancelled);
    cancelled.trigger = "auto-refit".into();
    cancelled.finished_ms = 1_765_000_003_002;
    vec![
        job(1, JobStateRecord::Queued),
        running,
        succeeded,
        failed,
        cancelled,
    ]
}
