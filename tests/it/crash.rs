//! Issue 13 ("Trust"), crash durability: the real `firl serve` binary is killed with SIGKILL
//! at seeded random moments while concurrent clients make mutating calls (PutSkill,
//! CreateTask, UploadDemonstration, DeprecateSkillVersion, DeleteDemonstration). Each client
//! records every write the server acknowledged; after each kill `firl admin verify` must find
//! no problem, and once the server is restarted on the same directory every acknowledged
//! write must read back as it was acknowledged (weights hashing to their digest).
//!
//! The suite runs a few cycles; `scripts/crash_loop.sh` runs the ignored long version
//! (`FIRL_CRASH_CYCLES`, default 100).

use super::bin::ServerProcess;
use super::service::put_skill;
use super::trust::tiny_skill;
use firl::api::v1 as pb;
use firl::client::Client;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

const CLIENTS: usize = 4;
const SKILLS_PER_CLIENT: usize = 3;

#[derive(Clone, Debug)]
struct AckedVersion {
    sha: String,
    description: String,
    /// The server acknowledged DeprecateSkillVersion for it.
    deprecated: bool,
    /// A DeprecateSkillVersion was sent and not acknowledged: either state is right.
    deprecation_unknown: bool,
}

#[derive(Clone, Debug, PartialEq)]
struct AckedDemo {
    steps: u32,
    total_reward: f32,
}

/// Everything the server acknowledged, and what was in flight when it died.
#[derive(Default)]
struct Acked {
    versions: BTreeMap<(String, u32), AckedVersion>,
    tasks: BTreeMap<String, Vec<pb::SkillRef>>,
    demos: BTreeMap<(String, u64), AckedDemo>,
    /// Acknowledged deletions: these must stay gone.
    deleted: BTreeSet<(String, u64)>,
    /// Deletions sent and not acknowledged: present or not, both are right.
    deletion_unknown: BTreeSet<(String, u64)>,
    writes: usize,
    /// Calls that failed while the server was alive (there should be none).
    errors: Vec<String>,
    next_task: usize,
    next_content: u64,
}

impl Acked {
    fn latest(&self, skill: &str) -> Option<u32> {
        self.versions
            .range((skill.to_string(), 0)..=(skill.to_string(), u32::MAX))
            .map(|((_, v), _)| *v)
            .next_back()
    }
}

fn skill_name(client: usize, k: usize) -> String {
    format!("c{client}-s{k}")
}

fn demo_steps(rng: &mut ChaCha8Rng) -> Vec<pb::DemoStep> {
    (0..rng.random_range(1..20))
        .map(|_| pb::DemoStep {
            observation: (0..4).map(|_| rng.random_range(-1.0f32..1.0)).collect(),
            minimal: vec![rng.random_range(0..2) as f32, 1.0],
            features: Vec::new(),
            action: rng.random_range(0..2),
            continuous_action: Vec::new(),
            reward: rng.random_range(0..3) as f32,
        })
        .collect()
}

enum Op {
    Put,
    Task,
    Demo,
    Deprecate,
    Delete,
}

/// One client's mutating calls until the server dies (or a call fails).
async fn client_loop(
    mut client: Client,
    id: usize,
    seed: u64,
    acked: Arc<Mutex<Acked>>,
    killed: Arc<AtomicBool>,
) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    loop {
        let op = match rng.random_range(0..100) {
            0..40 => Op::Put,
            40..55 => Op::Task,
            55..80 => Op::Demo,
            80..90 => Op::Deprecate,
            _ => Op::Delete,
        };
        let result: Result<(), tonic::Status> = match op {
            Op::Put => {
                let name = skill_name(id, rng.random_range(0..SKILLS_PER_CLIENT));
                // Mostly new content, sometimes weights stored before (an existing blob).
                let content = {
                    let mut a = acked.lock().unwrap();
                    if a.next_content > 0 && rng.random_bool(0.2) {
                        rng.random_range(0..a.next_content)
                    } else {
                        a.next_content += 1;
                        a.next_content - 1
                    }
                };
                let (mut m, bytes) = tiny_skill(&name, content);
                m.description = format!("content {content}");
                put_skill(&mut client, m, &bytes).await.map(|v| {
                    let mut a = acked.lock().unwrap();
                    a.writes += 1;
                    a.versions.insert(
                        (v.name, v.version),
                        AckedVersion {
                            sha: v.weights_sha256,
                            description: v.description,
                            deprecated: false,
                            deprecation_unknown: false,
                        },
                    );
                })
            }
            Op::Task => {
                let (name, pool) = {
                    let mut a = acked.lock().unwrap();
                    let known: Vec<(String, u32)> = (0..SKILLS_PER_CLIENT)
                        .filter_map(|k| {
                            let s = skill_name(id, k);
                            a.latest(&s).map(|v| (s, v))
                        })
                        .collect();
                    if known.is_empty() {
                        continue;
                    }
                    a.next_task += 1;
                    let (s, v) = &known[rng.random_range(0..known.len())];
                    let mut pool = vec![pb::SkillRef {
                        name: s.clone(),
                        version: 0,
                    }];
                    if rng.random_bool(0.5) {
                        pool.push(pb::SkillRef {
                            name: s.clone(),
                            version: *v,
                        });
                    }
                    (format!("c{id}-t{}", a.next_task), pool)
                };
                let spec = pb::TaskSpec {
                    name: name.clone(),
                    description: String::new(),
                    pool: pool.clone(),
                    observation: Some(pb::ObservationSelection {
                        kind: Some(pb::observation_selection::Kind::Minimal(true)),
                    }),
                    fit: None,
                    auto_refit: false,
                    rollout: None,
                    learn_from_corrections: false,
                };
                client
                    .tasks
                    .create_task(pb::CreateTaskRequest { spec: Some(spec) })
                    .await
                    .map(|_| {
                        let mut a = acked.lock().unwrap();
                        a.writes += 1;
                        a.tasks.insert(name, pool);
                    })
            }
            Op::Demo => {
                let task = {
                    let a = acked.lock().unwrap();
                    let mine: Vec<&String> = a
                        .tasks
                        .keys()
                        .filter(|t| t.starts_with(&format!("c{id}-")))
                        .collect();
                    if mine.is_empty() {
                        continue;
                    }
                    mine[rng.random_range(0..mine.len())].clone()
                };
                let steps = demo_steps(&mut rng);
                let mut messages = vec![pb::UploadDemonstrationRequest {
                    header: Some(pb::DemoHeader {
                        task: task.clone(),
                        feature_names: Vec::new(),
                        description: String::new(),
                        ..Default::default()
                    }),
                    steps: Vec::new(),
                }];
                for c in steps.chunks(7) {
                    messages.push(pb::UploadDemonstrationRequest {
                        header: None,
                        steps: c.to_vec(),
                    });
                }
                client
                    .demos
                    .upload_demonstration(tokio_stream::iter(messages))
                    .await
                    .map(|d| {
                        let d = d.into_inner();
                        let mut a = acked.lock().unwrap();
                        a.writes += 1;
                        a.demos.insert(
                            (d.task, d.id),
                            AckedDemo {
                                steps: d.steps,
                                total_reward: d.total_reward,
                            },
                        );
                    })
            }
            Op::Deprecate => {
                // Never the latest acknowledged version, so a task's pool always resolves.
                let target = {
                    let mut a = acked.lock().unwrap();
                    let name = skill_name(id, rng.random_range(0..SKILLS_PER_CLIENT));
                    let latest = a.latest(&name);
                    let candidates: Vec<u32> = a
                        .versions
                        .iter()
                        .filter(|((n, v), r)| *n == name && Some(*v) != latest && !r.deprecated)
                        .map(|((_, v), _)| *v)
                        .collect();
                    if candidates.is_empty() {
                        continue;
                    }
                    let v = candidates[rng.random_range(0..candidates.len())];
                    a.versions
                        .get_mut(&(name.clone(), v))
                        .unwrap()
                        .deprecation_unknown = true;
                    (name, v)
                };
                client
                    .skills
                    .deprecate_skill_version(pb::DeprecateSkillVersionRequest {
                        name: target.0.clone(),
                        version: target.1,
                    })
                    .await
                    .map(|_| {
                        let mut a = acked.lock().unwrap();
                        a.writes += 1;
                        let r = a.versions.get_mut(&target).unwrap();
                        r.deprecated = true;
                        r.deprecation_unknown = false;
                    })
            }
            Op::Delete => {
                let target = {
                    let mut a = acked.lock().unwrap();
                    let mine: Vec<(String, u64)> = a
                        .demos
                        .keys()
                        .filter(|(t, _)| t.starts_with(&format!("c{id}-")))
                        .cloned()
                        .collect();
                    if mine.is_empty() {
                        continue;
                    }
                    let key = mine[rng.random_range(0..mine.len())].clone();
                    a.demos.remove(&key);
                    a.deletion_unknown.insert(key.clone());
                    key
                };
                client
                    .demos
                    .delete_demonstration(pb::DeleteDemonstrationRequest {
                        task: target.0.clone(),
                        id: target.1,
                    })
                    .await
                    .map(|_| {
                        let mut a = acked.lock().unwrap();
                        a.writes += 1;
                        a.deletion_unknown.remove(&target);
                        a.deleted.insert(target);
                    })
            }
        };
        if let Err(status) = result {
            if !killed.load(Ordering::SeqCst) {
                acked
                    .lock()
                    .unwrap()
                    .errors
                    .push(format!("client {id}: {status:?}"));
            }
            return;
        }
    }
}

/// What one run found.
#[derive(Debug, Default, PartialEq)]
pub(super) struct CrashFigures {
    pub cycles: usize,
    pub acknowledged: usize,
    pub lost: usize,
    pub corrupt: usize,
}

/// Reads every acknowledged write back; returns (lost, corrupt) with a line per problem.
async fn check_acked(client: &mut Client, a: &Acked, problems: &mut Vec<String>) -> (usize, usize) {
    let (mut lost, mut corrupt) = (0, 0);
    for ((name, version), want) in &a.versions {
        let got = client
            .skills
            .get_skill(pb::GetSkillRequest {
                name: name.clone(),
                version: *version,
                include_weights: true,
            })
            .await;
        match got {
            Err(s) if s.code() == tonic::Code::NotFound => {
                lost += 1;
                problems.push(format!("skill {name} v{version} lost: {s:?}"));
            }
            Err(s) => {
                corrupt += 1;
                problems.push(format!("skill {name} v{version} unreadable: {s:?}"));
            }
            Ok(r) => {
                let r = r.into_inner();
                let skill = r.skill.unwrap_or_default();
                let sha = firl::policy::skill::sha256_hex(&r.weights);
                if sha != want.sha || skill.weights_sha256 != want.sha {
                    corrupt += 1;
                    problems.push(format!(
                        "skill {name} v{version}: weights hash to {sha}, record says {}, acknowledged {}",
                        skill.weights_sha256, want.sha
                    ));
                } else if skill.description != want.description {
                    corrupt += 1;
                    problems.push(format!("skill {name} v{version}: description changed"));
                } else if !want.deprecation_unknown && skill.deprecated != want.deprecated {
                    lost += 1;
                    problems.push(format!(
                        "skill {name} v{version}: deprecated {} but acknowledged {}",
                        skill.deprecated, want.deprecated
                    ));
                }
            }
        }
    }
    let mut stored_demos: BTreeMap<String, BTreeMap<u64, AckedDemo>> = BTreeMap::new();
    for (name, pool) in &a.tasks {
        match client
            .tasks
            .get_task(pb::GetTaskRequest { name: name.clone() })
            .await
        {
            Ok(t) => {
                let got = t.into_inner().spec.unwrap_or_default().pool;
                if got != *pool {
                    corrupt += 1;
                    problems.push(format!("task {name}: pool {got:?}, acknowledged {pool:?}"));
                }
            }
            Err(s) => {
                lost += 1;
                problems.push(format!("task {name}: {s:?}"));
                continue;
            }
        }
        let demos = client
            .demos
            .list_demonstrations(pb::ListDemonstrationsRequest { task: name.clone() })
            .await
            .map(|r| r.into_inner().demonstrations)
            .unwrap_or_default();
        stored_demos.insert(
            name.clone(),
            demos
                .into_iter()
                .map(|d| {
                    (
                        d.id,
                        AckedDemo {
                            steps: d.steps,
                            total_reward: d.total_reward,
                        },
                    )
                })
                .collect(),
        );
    }
    for ((task, id), want) in &a.demos {
        match stored_demos.get(task).and_then(|d| d.get(id)) {
            None => {
                lost += 1;
                problems.push(format!("demonstration {task}/{id} lost"));
            }
            Some(got) if got != want => {
                corrupt += 1;
                problems.push(format!(
                    "demonstration {task}/{id}: {got:?}, acknowledged {want:?}"
                ));
            }
            Some(_) => {}
        }
    }
    for (task, id) in &a.deleted {
        if stored_demos.get(task).is_some_and(|d| d.contains_key(id)) {
            lost += 1;
            problems.push(format!("demonstration {task}/{id}: deleted, but back"));
        }
    }
    (lost, corrupt)
}

/// `firl admin verify` on the (stopped) data directory: the number of problems it reports.
fn verify_problems(dir: &Path, problems: &mut Vec<String>) -> usize {
    let out = Command::new(env!("CARGO_BIN_EXE_firl"))
        .args(["admin", "verify", "--data-dir"])
        .arg(dir)
        .output()
        .expect("runs firl admin verify");
    if out.status.success() {
        return 0;
    }
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    problems.push(format!("firl admin verify failed:\n{text}"));
    text.lines()
        .find_map(|l| l.strip_suffix(" problem(s) found")?.trim().parse().ok())
        .unwrap_or(1)
}

/// Runs `cycles` kill/restart cycles from `seed`; panics with the problems unless nothing
/// acknowledged was lost or corrupted.
pub(super) async fn crash_cycles(cycles: usize, seed: u64) -> CrashFigures {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let acked = Arc::new(Mutex::new(Acked::default()));
    let mut figures = CrashFigures::default();
    let mut problems = Vec::new();
    let mut server = ServerProcess::start(dir.path());
    for cycle in 0..cycles {
        let killed = Arc::new(AtomicBool::new(false));
        let mut workers = Vec::new();
        for id in 0..CLIENTS {
            let client = Client::connect(&format!("http://{}", server.addr))
                .await
                .unwrap();
            workers.push(tokio::spawn(client_loop(
                client,
                id,
                rng.random(),
                acked.clone(),
                killed.clone(),
            )));
        }
        // A random moment: anywhere from just after the clients start to well into their
        // writes (a few to a few hundred calls).
        tokio::time::sleep(Duration::from_millis(rng.random_range(5..400))).await;
        killed.store(true, Ordering::SeqCst);
        server.sigkill();
        for w in workers {
            tokio::time::timeout(Duration::from_secs(30), w)
                .await
                .expect("a client ends once the server is gone")
                .unwrap();
        }
        figures.corrupt += verify_problems(dir.path(), &mut problems);
        server = ServerProcess::start(dir.path());
        let mut client = Client::connect(&format!("http://{}", server.addr))
            .await
            .unwrap();
        // The clients of this cycle have all ended: check a copy of what they recorded.
        let snapshot = {
            let a = acked.lock().unwrap();
            Acked {
                versions: a.versions.clone(),
                tasks: a.tasks.clone(),
                demos: a.demos.clone(),
                deleted: a.deleted.clone(),
                ..Acked::default()
            }
        };
        let (lost, corrupt) = check_acked(&mut client, &snapshot, &mut problems).await;
        figures.lost += lost;
        figures.corrupt += corrupt;
        figures.cycles = cycle + 1;
        if !problems.is_empty() {
            break;
        }
    }
    server.sigkill();
    let a = acked.lock().unwrap();
    figures.acknowledged = a.writes;
    problems.extend(a.errors.iter().cloned());
    println!(
        "crash durability (seed {seed}): {} cycles, {} acknowledged writes ({} skill versions, {} tasks, {} demonstrations, {} deletions), {} lost, {} corrupt",
        figures.cycles,
        figures.acknowledged,
        a.versions.len(),
        a.tasks.len(),
        a.demos.len(),
        a.deleted.len(),
        figures.lost,
        figures.corrupt
    );
    assert!(
        problems.is_empty(),
        "{} problem(s):\n{}",
        problems.len(),
        problems.join("\n")
    );
    figures
}

/// The short version: a few seeded kill/restart cycles.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn acknowledged_writes_survive_sigkill() {
    let f = crash_cycles(5, 13).await;
    assert_eq!((f.cycles, f.lost, f.corrupt), (5, 0, 0));
    assert!(f.acknowledged >= 20, "{f:?}: the clients hardly wrote");
}

/// The long version, run by `scripts/crash_loop.sh` (FIRL_CRASH_CYCLES, FIRL_CRASH_SEED).
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
#[ignore = "long: run by scripts/crash_loop.sh"]
async fn acknowledged_writes_survive_sigkill_long() {
    let env = |k: &str, d: u64| std::env::var(k).ok().map_or(d, |v| v.parse().expect(k));
    let cycles = env("FIRL_CRASH_CYCLES", 100) as usize;
    let f = crash_cycles(cycles, env("FIRL_CRASH_SEED", 1)).await;
    assert_eq!((f.cycles, f.lost, f.corrupt), (cycles, 0, 0));
}
