//! Training and evaluating colour skills (`OpenOneDoor(colour)`) as skill packages.

use super::eval::{EvalResult, evaluate};
use super::ppo::{Curriculum, CurvePoint, PpoConfig, train_from};
use crate::env::{Color, TaskSpec};
use crate::policy::skill::{
    ActionSpec, EvalInfo, InitFrom, SKILL_FORMAT, SKILL_VERSION, TrainingInfo,
};
use crate::policy::{CellMlpConfig, CellMlpWeights, Skill, SkillMeta, SkillPackage};
use rand::SeedableRng;

/// Seed of the first final-evaluation episode; training draws its seeds from its own stream.
pub const EVAL_SEED: u64 = 1_000_000_000;

pub struct TrainedSkill {
    pub package: SkillPackage,
    pub curve: Vec<CurvePoint>,
    pub steps_to_target: Option<(u64, f64)>,
}

/// Mixed into the training seed for the fresh layers or units of a widened skill.
const WIDEN_SEED: u64 = 0x5749_4445_4e00_0000;

pub fn skill_name(color: Color) -> String {
    format!("open-{color}")
}

/// Trains `OpenOneDoor(color)` with PPO, evaluates it greedily on `eval_episodes` fresh seeds
/// and returns the package with training and evaluation metadata.
///
/// `curriculum` is the training distribution over time (easier episodes first);
/// `eval_spec` is the task the skill is judged on, for model selection and the final numbers;
/// `init`, when given, is a package whose actor training continues from (same network shape).
pub fn train_color_skill(
    curriculum: &Curriculum,
    eval_spec: &TaskSpec,
    cfg: &PpoConfig,
    init: Option<&SkillPackage>,
    eval_episodes: usize,
    on_point: &mut dyn FnMut(&CurvePoint),
) -> anyhow::Result<TrainedSkill> {
    let target = eval_spec.order()[0];
    let net = super::ppo::net_config(cfg, crate::env::Action::COUNT);
    let init_actor = init
        .map(|p| {
            init_weights(&net, cfg, p).map_err(|e| anyhow::anyhow!("--init {}: {e}", p.meta.name))
        })
        .transpose()?;
    let outcome = train_from(curriculum, eval_spec, cfg, init_actor.as_ref(), on_point);
    let meta = SkillMeta {
        format: SKILL_FORMAT.into(),
        version: SKILL_VERSION,
        name: skill_name(target),
        description: format!(
            "Open the {target} door among doors of other colours (MiniGrid OpenOneDoor, PPO)"
        ),
        observation: super::ppo::observation_spec(cfg),
        action: ActionSpec::Discrete {
            n: crate::env::Action::COUNT,
        },
        weights_sha256: String::new(),
        training: Some(TrainingInfo {
            algorithm: "ppo".into(),
            task: eval_spec.clone(),
            curriculum: curriculum.to_vec(),
            env_steps: outcome.env_steps,
            selected_at_env_steps: outcome.selected_at,
            seed: cfg.seed,
            wall_seconds: outcome.wall_seconds,
            hyperparameters: serde_json::to_value(cfg).expect("config serialises"),
            init: init.map(|p| {
                let (env_steps, wall_seconds) = p
                    .meta
                    .training
                    .as_ref()
                    .map_or((0, 0.0), TrainingInfo::total_env_steps);
                InitFrom {
                    name: p.meta.name.clone(),
                    weights_sha256: p.meta.weights_sha256.clone(),
                    env_steps,
                    wall_seconds,
                }
            }),
        }),
        eval: None,
    };
    let mut skill = Skill::from_net(meta, outcome.actor_config, outcome.actor);
    let result = evaluate(&mut skill, eval_spec, eval_episodes, EVAL_SEED);
    skill.package.meta.eval = Some(eval_info(eval_spec, &result));
    Ok(TrainedSkill {
        package: skill.package,
        curve: outcome.curve,
        steps_to_target: outcome.steps_to_target,
    })
}

/// The actor weights a training run continues from: `init`'s, widened to `net` where it has
/// more memory inputs (`CellMlpConfig::widen`) or wider hidden layers
/// (`CellMlpConfig::widen_body`), in either case computing exactly what `init` did.
fn init_weights(
    net: &CellMlpConfig,
    cfg: &PpoConfig,
    init: &SkillPackage,
) -> Result<CellMlpWeights, String> {
    let had = init.meta.observation.memory().len();
    if had > net.extra {
        return Err(format!(
            "it reads {had} values after the image and this run's skill {} \
             (--door-memory adds 24, --unseen-cells 4 more)",
            net.extra
        ));
    }
    // The exported layers are the block-diagonal first layer (if any), then the body.
    let first_body = usize::from(net.embed > 0);
    let body_widths: Vec<usize> = init
        .weights
        .iter()
        .skip(first_body)
        .map(|l| l.outputs)
        .collect();
    let narrow = CellMlpConfig {
        extra: had,
        extra_embed: if had == 0 { 0 } else { net.extra_embed },
        body: body_widths.clone(),
        ..net.clone()
    };
    let mut weights = narrow.split_exported(&init.weights)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(cfg.seed ^ WIDEN_SEED);
    if net.extra > had {
        weights = CellMlpConfig {
            body: body_widths.clone(),
            ..net.clone()
        }
        .widen(&weights, &mut rng);
    }
    if body_widths != net.body {
        weights = net.widen_body(&weights, &mut rng)?;
    }
    Ok(weights)
}

pub fn eval_info(task: &TaskSpec, r: &EvalResult) -> EvalInfo {
    EvalInfo {
        task: task.clone(),
        episodes: r.episodes,
        seed: r.seed,
        success_rate: r.success_rate,
        mean_return: r.mean_return,
        mean_length: r.mean_length,
    }
}

/// The skills' default curriculum: first doors of the target colour only (any toggle of a
/// door pays, so approaching and opening doors is learned before the −1 of a wrong colour
/// can teach the policy never to toggle), then up to 2, then up to `max_others` other doors.
pub fn default_curriculum(eval_spec: &TaskSpec, max_others: usize) -> Vec<(u64, TaskSpec)> {
    let target = eval_spec.order()[0];
    [(0, 0), (150_000, 2), (400_000, max_others)]
        .into_iter()
        .map(|(start, others)| {
            let mut spec = eval_spec.clone();
            spec.kind = crate::env::TaskKind::OpenOneDoor {
                target,
                min_others: 0,
                max_others: others,
            };
            (start, spec)
        })
        .collect()
}

/// Loads the six colour skills `dir/<colour>/` (red, green, blue, purple, yellow, grey: the
/// pool's order, MiniGrid's colour order).
pub fn load_color_pool(dir: &std::path::Path) -> anyhow::Result<Vec<Skill>> {
    Color::ALL
        .iter()
        .map(|c| {
            let path = dir.join(c.name());
            let package = SkillPackage::load(&path)
                .map_err(|e| anyhow::anyhow!("loading skill {}: {e:#}", path.display()))?;
            Skill::new(package)
        })
        .collect()
}
