//! Issue 13 ("Trust"), the store against a model: random sequences of domain calls (put a
//! skill version, get one, list versions, deprecate, create and get a task, add, list and
//! delete demonstrations) with restarts (the Library and its sled Store dropped and reopened
//! on the same directory) run against a plain in-memory model; every observation, including
//! which calls fail and how, must agree. Seeded: the same cases run every time
//! (`FIRL_MODEL_CASES` sets how many, 48 by default).

use super::etcd::{Backend, Place};
use firl::learn::firl::{FirlOptions, InputChoice};
use firl::policy::skill::{sha256_hex, weights_to_safetensors};
use firl::policy::{
    ActionSpec, Activation, LayerWeights, MlpConfig, ObservationKind, ObservationSpec,
};
use firl::records::{SkillRefRecord, TaskRecord, now_ms};
use firl::service::{Library, Limits, ServiceError};
use firl::service::{NewSkill, RawStep};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, RngSeed, TestCaseError, TestRunner};
use std::cell::Cell;
use std::collections::BTreeMap;

const SKILLS: usize = 3;
const TASKS: usize = 3;

#[derive(Clone, Debug)]
enum Op {
    PutSkill { skill: usize, content: u8 },
    GetSkill { skill: usize, version: u32 },
    ListVersions { skill: usize },
    Deprecate { skill: usize, version: u32 },
    CreateTask { task: usize, skill: usize, pin: u32 },
    GetTask { task: usize },
    AddDemo { task: usize, steps: usize, seed: u8 },
    ListDemos { task: usize },
    DeleteDemo { task: usize, id: u64 },
    Restart,
}

fn op() -> impl Strategy<Value = Op> {
    let skill = 0..SKILLS;
    let task = 0..TASKS;
    prop_oneof![
        4 => (skill.clone(), 0..4u8).prop_map(|(skill, content)| Op::PutSkill { skill, content }),
        2 => (skill.clone(), 0..5u32).prop_map(|(skill, version)| Op::GetSkill { skill, version }),
        1 => skill.clone().prop_map(|skill| Op::ListVersions { skill }),
        2 => (skill.clone(), 0..5u32).prop_map(|(skill, version)| Op::Deprecate { skill, version }),
        2 => (task.clone(), skill, 0..3u32)
            .prop_map(|(task, skill, pin)| Op::CreateTask { task, skill, pin }),
        1 => task.clone().prop_map(|task| Op::GetTask { task }),
        3 => (task.clone(), 0..4usize, any::<u8>())
            .prop_map(|(task, steps, seed)| Op::AddDemo { task, steps, seed }),
        1 => task.clone().prop_map(|task| Op::ListDemos { task }),
        2 => (task, 0..5u64).prop_map(|(task, id)| Op::DeleteDemo { task, id }),
        1 => Just(Op::Restart),
    ]
}

fn skill_name(i: usize) -> String {
    format!("skill-{i}")
}

fn task_name(i: usize) -> String {
    format!("task-{i}")
}

/// Weights of a 4 → 3 → 2 box skill, one set per `content` value.
fn weights(content: u8) -> Vec<LayerWeights> {
    let v = |n: usize, k: usize| {
        (0..n)
            .map(|i| ((i * 7 + k * 13 + content as usize * 29) % 17) as f32 / 17.0 - 0.5)
            .collect()
    };
    vec![
        LayerWeights {
            inputs: 4,
            outputs: 3,
            weight: v(12, 0),
            bias: v(3, 1),
        },
        LayerWeights {
            inputs: 3,
            outputs: 2,
            weight: v(6, 2),
            bias: v(2, 3),
        },
    ]
}

fn new_skill(skill: usize, content: u8) -> NewSkill {
    NewSkill {
        name: skill_name(skill),
        description: format!("content {content}"),
        labels: BTreeMap::new(),
        observation: ObservationSpec {
            kind: ObservationKind::Box,
            shape: vec![4],
            scale: vec![1.0],
            offset: Vec::new(),
            clip: None,
        },
        action: ActionSpec::Discrete { n: 2 },
        network: MlpConfig {
            sizes: vec![4, 3, 2],
            activation: Activation::Tanh,
        },
        weights: weights(content),
        breaking_change: false,
    }
}

fn steps(n: usize, seed: u8) -> Vec<RawStep> {
    (0..n)
        .map(|i| RawStep {
            observation: (0..4)
                .map(|k| ((i + k) as f32 - seed as f32) / 9.0)
                .collect(),
            minimal: vec![(seed % 2) as f32],
            features: Vec::new(),
            action: ((i + seed as usize) % 2) as u32,
            continuous_action: Vec::new(),
            reward: (i % 3) as f32,
        })
        .collect()
}

/// How a call ended, in terms both sides can state.
#[derive(Debug, PartialEq)]
enum Outcome<T> {
    Ok(T),
    NotFound,
    AlreadyExists,
    Invalid,
    Precondition,
}

fn outcome<T, U>(r: Result<T, ServiceError>, f: impl FnOnce(T) -> U) -> Outcome<U> {
    match r {
        Ok(v) => Outcome::Ok(f(v)),
        Err(ServiceError::NotFound(_)) => Outcome::NotFound,
        Err(ServiceError::AlreadyExists(_)) => Outcome::AlreadyExists,
        Err(ServiceError::InvalidArgument(_)) => Outcome::Invalid,
        Err(ServiceError::FailedPrecondition(_)) => Outcome::Precondition,
        Err(e) => panic!("unexpected error: {e:#}"),
    }
}

/// A skill version as observed: number, weights digest, deprecated.
type SeenVersion = (u32, String, bool);

#[derive(Default)]
struct Model {
    /// Per skill: (weights digest, deprecated) of versions 1, 2, ...
    skills: BTreeMap<usize, Vec<(String, bool)>>,
    /// Per task: its pool.
    tasks: BTreeMap<usize, Vec<SkillRefRecord>>,
    /// Per task: demonstration id → steps; ids count up per task and are never reused.
    demos: BTreeMap<usize, BTreeMap<u64, u32>>,
    last_id: BTreeMap<usize, u64>,
}

impl Model {
    fn version(&self, skill: usize, version: u32) -> Outcome<SeenVersion> {
        let Some(vs) = self.skills.get(&skill) else {
            return Outcome::NotFound;
        };
        let seen = |v: u32| {
            let (sha, dep) = &vs[v as usize - 1];
            Outcome::Ok((v, sha.clone(), *dep))
        };
        if version == 0 {
            return match vs.iter().rposition(|(_, dep)| !dep) {
                Some(i) => seen(i as u32 + 1),
                None => Outcome::Precondition,
            };
        }
        if version as usize > vs.len() {
            Outcome::NotFound
        } else {
            seen(version)
        }
    }

    fn pool_resolves(&self, pool: &[SkillRefRecord]) -> Outcome<()> {
        for r in pool {
            let skill = r.name.strip_prefix("skill-").unwrap().parse().unwrap();
            match self.version(skill, r.version) {
                Outcome::Ok(_) => {}
                Outcome::NotFound => return Outcome::NotFound,
                _ => return Outcome::Precondition,
            }
        }
        Outcome::Ok(())
    }
}

fn block<F: std::future::Future>(f: F) -> F::Output {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
        .block_on(f)
}

fn open(place: &Place) -> Library {
    Library::new(place.open().unwrap(), Limits::default())
}

fn seen(r: &firl::records::SkillVersionRecord) -> SeenVersion {
    (r.version, r.weights_sha256.clone(), r.deprecated)
}

/// Runs `ops` on a fresh store and on the model; the first disagreement fails the case.
fn run(backend: Backend, ops: &[Op]) -> Result<(), TestCaseError> {
    let place = Place::new(backend);
    let mut lib = open(&place);
    let mut model = Model::default();
    for (i, op) in ops.iter().enumerate() {
        let at = |what: &str| format!("op {i} {op:?}: {what}");
        match *op {
            Op::PutSkill { skill, content } => {
                let got = outcome(block(lib.put_skill(new_skill(skill, content))), |r| {
                    seen(&r)
                });
                let sha = sha256_hex(&weights_to_safetensors(&weights(content)));
                let vs = model.skills.entry(skill).or_default();
                // The same upload as the current version (the latest not deprecated) is
                // that version; anything else is a new one.
                let current = vs.iter().rposition(|(_, dep)| !dep);
                let version = match current {
                    Some(i) if vs[i].0 == sha => i as u32 + 1,
                    _ => {
                        vs.push((sha.clone(), false));
                        vs.len() as u32
                    }
                };
                prop_assert_eq!(got, Outcome::Ok((version, sha, false)), "{}", at(""));
            }
            Op::GetSkill { skill, version } => {
                let got = outcome(lib.skill_version(&skill_name(skill), version), |r| {
                    let bytes = lib.skill_weights(&r).unwrap();
                    assert_eq!(sha256_hex(&bytes), r.weights_sha256, "weights read back");
                    seen(&r)
                });
                prop_assert_eq!(got, model.version(skill, version), "{}", at(""));
            }
            Op::ListVersions { skill } => {
                let got = outcome(lib.skill_versions(&skill_name(skill)), |vs| {
                    vs.iter().map(seen).collect::<Vec<_>>()
                });
                let want = match model.skills.get(&skill) {
                    None => Outcome::NotFound,
                    Some(vs) => Outcome::Ok(
                        vs.iter()
                            .enumerate()
                            .map(|(i, (sha, dep))| (i as u32 + 1, sha.clone(), *dep))
                            .collect(),
                    ),
                };
                prop_assert_eq!(got, want, "{}", at(""));
            }
            Op::Deprecate { skill, version } => {
                let got = outcome(block(lib.deprecate(&skill_name(skill), version)), |r| {
                    seen(&r)
                });
                let want = if version == 0 {
                    Outcome::Invalid
                } else {
                    match model.version(skill, version) {
                        Outcome::Ok((v, sha, _)) => {
                            model.skills.get_mut(&skill).unwrap()[v as usize - 1].1 = true;
                            Outcome::Ok((v, sha, true))
                        }
                        other => other,
                    }
                };
                prop_assert_eq!(got, want, "{}", at(""));
            }
            Op::CreateTask { task, skill, pin } => {
                let mut pool = vec![SkillRefRecord {
                    name: skill_name(skill),
                    version: 0,
                }];
                if pin > 0 {
                    pool.push(SkillRefRecord {
                        name: skill_name(skill),
                        version: pin,
                    });
                }
                let record = TaskRecord {
                    name: task_name(task),
                    description: String::new(),
                    pool: pool.clone(),
                    input: InputChoice::Minimal,
                    options: FirlOptions::default(),
                    auto_refit: false,
                    controller_version: 0,
                    created_ms: now_ms(),
                    updated_ms: now_ms(),
                    notices: Vec::new(),
                    rollout: Default::default(),
                    rollout_state: Default::default(),
                    learn_from_corrections: false,
                };
                let got = outcome(block(lib.create_task(record)), |t| t.pool);
                let want = match model.pool_resolves(&pool) {
                    Outcome::Ok(()) if model.tasks.contains_key(&task) => Outcome::AlreadyExists,
                    Outcome::Ok(()) => {
                        model.tasks.insert(task, pool.clone());
                        Outcome::Ok(pool)
                    }
                    Outcome::NotFound => Outcome::NotFound,
                    _ => Outcome::Precondition,
                };
                prop_assert_eq!(got, want, "{}", at(""));
            }
            Op::GetTask { task } => {
                let got = outcome(lib.task(&task_name(task)), |t| t.pool);
                let want = match model.tasks.get(&task) {
                    Some(pool) => Outcome::Ok(pool.clone()),
                    None => Outcome::NotFound,
                };
                prop_assert_eq!(got, want, "{}", at(""));
            }
            Op::AddDemo {
                task,
                steps: n,
                seed,
            } => {
                // Every step of a task's demonstrations sends one minimal value.
                let got = outcome(
                    block(lib.add_demo(&task_name(task), String::new(), vec![], 0, steps(n, seed))),
                    |d| (d.id, d.steps_count),
                );
                let want = match model.tasks.get(&task) {
                    None => Outcome::NotFound,
                    Some(_) if n == 0 => Outcome::Invalid,
                    Some(pool) => match model.pool_resolves(pool) {
                        Outcome::Ok(()) => {
                            let id = model.last_id.entry(task).or_default();
                            *id += 1;
                            model.demos.entry(task).or_default().insert(*id, n as u32);
                            Outcome::Ok((*id, n as u32))
                        }
                        Outcome::NotFound => Outcome::NotFound,
                        _ => Outcome::Precondition,
                    },
                };
                prop_assert_eq!(got, want, "{}", at(""));
            }
            Op::ListDemos { task } => {
                let got = outcome(lib.demos(&task_name(task)), |ds| {
                    ds.iter()
                        .map(|d| {
                            let steps = lib.demo_steps(d).unwrap();
                            assert_eq!(steps.len(), d.steps_count as usize);
                            (d.id, d.steps_count)
                        })
                        .collect::<Vec<_>>()
                });
                let want = match model.tasks.get(&task) {
                    None => Outcome::NotFound,
                    Some(_) => Outcome::Ok(
                        model
                            .demos
                            .get(&task)
                            .map(|d| d.iter().map(|(id, n)| (*id, *n)).collect())
                            .unwrap_or_default(),
                    ),
                };
                prop_assert_eq!(got, want, "{}", at(""));
            }
            Op::DeleteDemo { task, id } => {
                let got = outcome(block(lib.delete_demo(&task_name(task), id)), |_| ());
                let want = match model.tasks.get(&task) {
                    None => Outcome::NotFound,
                    Some(_) => match model.demos.get_mut(&task).and_then(|d| d.remove(&id)) {
                        Some(_) => Outcome::Ok(()),
                        None => Outcome::NotFound,
                    },
                };
                prop_assert_eq!(got, want, "{}", at(""));
            }
            Op::Restart => {
                drop(lib);
                lib = open(&place);
            }
        }
    }
    Ok(())
}

#[test]
fn the_sled_store_agrees_with_a_model_across_restarts() {
    agrees_with_the_model(Backend::Sled);
}

#[test]
fn the_etcd_store_agrees_with_a_model_across_restarts() {
    agrees_with_the_model(Backend::Etcd);
}

fn agrees_with_the_model(backend: Backend) {
    let cases = std::env::var("FIRL_MODEL_CASES")
        .ok()
        .map_or(48, |v| v.parse().expect("FIRL_MODEL_CASES"));
    let config = Config {
        cases,
        failure_persistence: None,
        rng_algorithm: RngAlgorithm::ChaCha,
        rng_seed: RngSeed::Fixed(13),
        ..Config::default()
    };
    let mut runner = TestRunner::new(config);
    let (ops_run, restarts) = (Cell::new(0usize), Cell::new(0usize));
    let result = runner.run(&proptest::collection::vec(op(), 1..60), |ops| {
        ops_run.set(ops_run.get() + ops.len());
        restarts.set(restarts.get() + ops.iter().filter(|o| matches!(o, Op::Restart)).count());
        run(backend, &ops)
    });
    let (ops_run, restarts) = (ops_run.get(), restarts.get());
    println!(
        "{backend:?} store vs model: {cases} cases, {ops_run} operations ({restarts} restarts), every observation agreed: {}",
        result.is_ok()
    );
    if let Err(e) = result {
        panic!("{e}");
    }
}
