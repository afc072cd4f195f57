//! The real server in-process on 127.0.0.1:0 with a real sled database in a temp dir, driven
//! by a real tonic client.

use firl::api::v1 as pb;
use firl::client::{Client, builtin_pool, observation, observation_with};
use firl::env::memory::{MEMORY_LEN, MemoryInputs};
use firl::env::{Color, OBS_LEN, TaskSpec};
use firl::policy::skill::ObservationSpec;
use firl::server::{ServeConfig, start};
use std::collections::HashMap;
use tonic::Code;

pub(super) fn config(dir: &std::path::Path) -> ServeConfig {
    ServeConfig {
        listen: "127.0.0.1:0".parse().unwrap(),
        data_dir: dir.to_path_buf(),
        ..ServeConfig::default()
    }
}

pub(super) async fn connect(addr: std::net::SocketAddr) -> Client {
    Client::connect(&format!("http://{addr}")).await.unwrap()
}

pub(super) fn paper_task_spec(name: &str) -> pb::TaskSpec {
    pb::TaskSpec {
        name: name.into(),
        description: String::new(),
        pool: builtin_pool(),
        observation: Some(pb::ObservationSelection {
            kind: Some(pb::observation_selection::Kind::Minimal(true)),
        }),
        fit: None,
        auto_refit: true,
        rollout: None,
        learn_from_corrections: false,
    }
}

/// safetensors bytes of named f32 tensors `(name, shape, values)`.
pub(super) fn safetensors_of(tensors: Vec<(String, Vec<usize>, &[f32])>) -> Vec<u8> {
    use safetensors::{Dtype, tensor::TensorView};
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
        .into_iter()
        .map(|(n, s, v)| (n, s, v.iter().flat_map(|x| x.to_le_bytes()).collect()))
        .collect();
    let views: Vec<(String, TensorView<'_>)> = bytes
        .iter()
        .map(|(n, s, d)| {
            (
                n.clone(),
                TensorView::new(Dtype::F32, s.clone(), d).unwrap(),
            )
        })
        .collect();
    safetensors::serialize(views, None).unwrap()
}

/// One PyTorch Linear layer: weight [out, in] row-major, bias, in, out.
type TorchLayer = (Vec<f32>, Vec<f32>, usize, usize);

/// safetensors of a PyTorch `nn.Sequential(Linear(147, 16), Tanh(), Linear(16, 7))` with
/// seeded weights, named as PyTorch names them ("0.weight", "2.weight", ...).
fn torch_sequential() -> (Vec<u8>, Vec<TorchLayer>) {
    let mut state = 12345u64;
    let mut next = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 33) as f32 / (1u64 << 31) as f32 - 0.5) * 0.6
    };
    let layers: Vec<TorchLayer> = [(147usize, 16usize), (16, 7)]
        .iter()
        .map(|&(i, o)| {
            (
                (0..i * o).map(|_| next()).collect(),
                (0..o).map(|_| next()).collect(),
                i,
                o,
            )
        })
        .collect();
    let tensors = layers
        .iter()
        .zip([0, 2])
        .flat_map(|((w, b, i, o), idx)| {
            [
                (format!("{idx}.weight"), vec![*o, *i], w.as_slice()),
                (format!("{idx}.bias"), vec![*o], b.as_slice()),
            ]
        })
        .collect();
    (safetensors_of(tensors), layers)
}

/// The reference forward pass of that network (PyTorch semantics: y = W x + b).
fn torch_reference(layers: &[TorchLayer], raw: &[u8; OBS_LEN]) -> usize {
    let mut x: Vec<f32> = raw
        .iter()
        .enumerate()
        .map(|(k, &v)| v as f32 / firl::env::OBS_MAX[k % 3])
        .collect();
    for (li, (w, b, i, o)) in layers.iter().enumerate() {
        let mut y: Vec<f32> = (0..*o)
            .map(|r| b[r] + (0..*i).map(|c| w[r * i + c] * x[c]).sum::<f32>())
            .collect();
        if li + 1 < layers.len() {
            y.iter_mut().for_each(|v| *v = v.tanh());
        }
        x = y;
    }
    firl::policy::argmax(&x)
}

fn manifest(name: &str, bytes: &[u8], sizes: Vec<u32>) -> pb::SkillManifest {
    pb::SkillManifest {
        name: name.into(),
        description: "a PyTorch MLP".into(),
        labels: HashMap::from([("source".to_string(), "torch".to_string())]),
        observation: Some(pb::ObservationSpec {
            kind: "minigrid-egocentric".into(),
            shape: vec![7, 7, 3],
            scale: vec![10.0, 5.0, 2.0],
            offset: Vec::new(),
            clip: 0.0,
        }),
        action: Some(pb::ActionSpec {
            kind: Some(pb::action_spec::Kind::Discrete(pb::DiscreteActions {
                n: 7,
            })),
        }),
        network: Some(pb::NetworkConfig {
            sizes,
            activation: "tanh".into(),
        }),
        weights_format: pb::WeightsFormat::TorchSequentialSafetensors as i32,
        weights_sha256: firl::policy::skill::sha256_hex(bytes),
        breaking_change: false,
    }
}

/// PutSkill as a client streams it: the manifest, then the weights in 16 KiB chunks.
pub(super) async fn put_skill(
    client: &mut Client,
    m: pb::SkillManifest,
    bytes: &[u8],
) -> Result<pb::SkillVersion, tonic::Status> {
    let mut msgs = vec![pb::PutSkillRequest {
        manifest: Some(m),
        weights_chunk: Vec::new(),
    }];
    for c in bytes.chunks(16 * 1024) {
        msgs.push(pb::PutSkillRequest {
            manifest: None,
            weights_chunk: c.to_vec(),
        });
    }
    client
        .skills
        .put_skill(tokio_stream::iter(msgs))
        .await
        .map(|r| r.into_inner())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_demo_fit_act_stream_live_skill_restart() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&config(dir.path())).await.unwrap();
    let mut client = connect(server.addr).await;

    // Health and the seeded pool.
    let channel = tonic::transport::Endpoint::from_shared(format!("http://{}", server.addr))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
    let status = health
        .check(tonic_health::pb::HealthCheckRequest {
            service: "firl.v1.Acting".into(),
        })
        .await
        .unwrap();
    assert_eq!(
        status.into_inner().status,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );
    let skills = client
        .skills
        .list_skills(pb::ListSkillsRequest::default())
        .await
        .unwrap()
        .into_inner()
        .skills;
    assert_eq!(skills.len(), 6);

    // One instructor demo, a fit watched to its end, then 60 episodes through ActStream, the
    // client sending only the 147 image values (the session computes the door memory and
    // unseen cells the seeded skills read). The task is the 2-door OpenDoors(red, blue).
    let spec = TaskSpec::open_doors(vec![Color::Red, Color::Blue]);
    client
        .tasks
        .create_task(pb::CreateTaskRequest {
            spec: Some(paper_task_spec("doors")),
        })
        .await
        .unwrap();
    let demo = firl::demo::record_with_instructor(&spec, 1, 2_000_000_000)
        .demonstrations
        .remove(0);
    let d = client.upload_demo("doors", &demo, 5).await.unwrap();
    assert_eq!(d.steps as usize, demo.steps.len());
    let job = client
        .fits
        .start_fit(pb::StartFitRequest {
            task: "doors".into(),
            force: false,
        })
        .await
        .unwrap()
        .into_inner();
    let mut watch = client
        .fits
        .watch_job(pb::GetJobRequest { id: job.id.clone() })
        .await
        .unwrap()
        .into_inner();
    let mut updates = Vec::new();
    while let Some(j) = watch.message().await.unwrap() {
        updates.push(j);
    }
    let last = updates.last().unwrap();
    assert_eq!(last.state, pb::JobState::Succeeded as i32, "{last:?}");
    assert_eq!(last.controller_version, 1);
    let (ok, versions) = client
        .play("doors", &spec, 60, 3_000_000_000)
        .await
        .unwrap();
    assert!(ok >= 54, "ActStream success {ok}/60");
    assert!(versions.iter().all(|&v| v == 1));

    // A skill added live (a new version of open-blue, uploaded in PyTorch layout) triggers an
    // automatic refit of the task that follows it; the new controller serves new episodes.
    let blue = firl::server::builtin::BuiltinPool::UnseenCells
        .packages()
        .unwrap()
        .remove(2);
    let torch_bytes = torch_layout(&blue.weights);
    let sizes = blue.network.sizes.iter().map(|&s| s as u32).collect();
    let mut blue_manifest = manifest("open-blue", &torch_bytes, sizes);
    blue_manifest.observation = Some(pb::ObservationSpec {
        kind: "minigrid-egocentric+door-memory+unseen-cells".into(),
        shape: vec![175],
        ..Default::default()
    });
    let v2 = put_skill(&mut client, blue_manifest, &torch_bytes)
        .await
        .unwrap();
    assert_eq!(v2.version, 2);
    let jobs = client
        .fits
        .list_jobs(pb::ListJobsRequest {
            task: "doors".into(),
        })
        .await
        .unwrap()
        .into_inner()
        .jobs;
    let refit = jobs
        .iter()
        .find(|j| j.trigger == "auto-refit")
        .expect("auto refit queued");
    let refit = client.wait(&refit.id).await.unwrap();
    assert_eq!(refit.state, pb::JobState::Succeeded as i32, "{refit:?}");
    let controller = client
        .tasks
        .get_controller(pb::GetControllerRequest {
            task: "doors".into(),
            version: 0,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(controller.version, 2);
    assert!(
        controller
            .skills
            .iter()
            .any(|s| s.name == "open-blue" && s.version == 2)
    );
    let (ok2, versions) = client
        .play("doors", &spec, 20, 3_000_100_000)
        .await
        .unwrap();
    assert!(
        versions.iter().all(|&v| v == 2) && ok2 >= 15,
        "{ok2}/20 {versions:?}"
    );

    // A PyTorch nn.Sequential skill acts through the server exactly like a reference forward pass.
    let (bytes, layers) = torch_sequential();
    put_skill(
        &mut client,
        manifest("torch-probe", &bytes, vec![147, 16, 7]),
        &bytes,
    )
    .await
    .unwrap();
    let mut probe = paper_task_spec("probe");
    probe.pool = vec![pb::SkillRef {
        name: "torch-probe".into(),
        version: 0,
    }];
    client
        .tasks
        .create_task(pb::CreateTaskRequest { spec: Some(probe) })
        .await
        .unwrap();
    client.upload_demo("probe", &demo, 64).await.unwrap();
    // A random network explains nothing of the door demonstration: the quality gate refuses
    // the fit. The point here is the forward pass, so the fit is forced.
    let refused = client.fit("probe").await.unwrap();
    assert_eq!(refused.state, pb::JobState::Failed as i32, "{refused:?}");
    assert!(refused.error.contains("quality gate"), "{}", refused.error);
    let forced = client
        .fits
        .start_fit(pb::StartFitRequest {
            task: "probe".into(),
            force: true,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        client.wait(&forced.id).await.unwrap().state,
        pb::JobState::Succeeded as i32
    );
    let episodes: Vec<_> = (0..32).map(|s| spec.generate(77 + s)).collect();
    let batch = client
        .acting
        .act_batch(pb::ActBatchRequest {
            task: "probe".into(),
            controller_version: 0,
            observations: episodes.iter().map(observation).collect(),
        })
        .await
        .unwrap()
        .into_inner();
    for (ep, a) in episodes.iter().zip(&batch.actions) {
        assert_eq!(a.action as usize, torch_reference(&layers, &ep.observe()));
        assert_eq!(a.skill.as_ref().unwrap().name, "torch-probe");
    }

    // Restart on the same directory: everything acknowledged is still there.
    server.stop().await.unwrap();
    let server = start(&config(dir.path())).await.unwrap();
    let mut client = connect(server.addr).await;
    let versions = client
        .skills
        .list_skill_versions(pb::ListSkillVersionsRequest {
            name: "open-blue".into(),
        })
        .await
        .unwrap()
        .into_inner()
        .versions;
    assert_eq!(versions.len(), 2);
    let task = client
        .tasks
        .get_task(pb::GetTaskRequest {
            name: "doors".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(task.controller_version, 2);
    let demos = client
        .demos
        .list_demonstrations(pb::ListDemonstrationsRequest {
            task: "doors".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(demos.demonstrations.len(), 1);
    let jobs = client
        .fits
        .list_jobs(pb::ListJobsRequest::default())
        .await
        .unwrap()
        .into_inner()
        .jobs;
    // The three fits, and the probe's fit the quality gate refused before it was forced.
    assert_eq!(jobs.len(), 4);
    let states: Vec<i32> = jobs.iter().map(|j| j.state).collect();
    let (ok, failed) = (pb::JobState::Succeeded as i32, pb::JobState::Failed as i32);
    assert_eq!(states, [ok, ok, failed, ok], "{jobs:?}");
    let (ok, _) = client
        .play("doors", &spec, 10, 3_000_200_000)
        .await
        .unwrap();
    assert!(ok >= 7, "{ok}/10 after restart");
    server.stop().await.unwrap();
}

/// The firl weights re-encoded the way PyTorch names an nn.Sequential's Linear layers
/// (indices 0, 2, 4, … with activations in between).
fn torch_layout(weights: &[firl::policy::LayerWeights]) -> Vec<u8> {
    let tensors = weights
        .iter()
        .enumerate()
        .flat_map(|(k, l)| {
            [
                (
                    format!("policy_net.{}.weight", 2 * k),
                    vec![l.outputs, l.inputs],
                    l.weight.as_slice(),
                ),
                (
                    format!("policy_net.{}.bias", 2 * k),
                    vec![l.outputs],
                    l.bias.as_slice(),
                ),
            ]
        })
        .collect();
    safetensors_of(tensors)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_input_gets_the_right_status_and_loses_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(dir.path());
    cfg.limits.max_demo_steps = 40;
    let server = start(&cfg).await.unwrap();
    let mut client = connect(server.addr).await;
    let spec = TaskSpec::open_doors(vec![Color::Red]);
    client
        .tasks
        .create_task(pb::CreateTaskRequest {
            spec: Some(paper_task_spec("t")),
        })
        .await
        .unwrap();
    let demo = firl::demo::record_with_instructor(&spec, 1, 5)
        .demonstrations
        .remove(0);
    client.upload_demo("t", &demo, 4).await.unwrap();
    client.fit("t").await.unwrap();
    let ep = spec.generate(1);

    let expect = |r: Result<(), tonic::Status>, code: Code, field: &str| {
        let s = r.expect_err("must fail");
        assert_eq!(s.code(), code, "{s:?}");
        assert!(
            s.message().contains(field),
            "message {:?} should name {field:?}",
            s.message()
        );
    };
    let act = |mut c: Client, obs: pb::Observation, task: &str| {
        let task = task.to_string();
        async move {
            c.acting
                .act(pb::ActRequest {
                    task,
                    controller_version: 0,
                    observation: Some(obs),
                    ..Default::default()
                })
                .await
                .map(|_| ())
        }
    };
    let mut short = observation(&ep);
    short.observation.pop();
    expect(
        act(client.clone(), short, "t").await,
        Code::InvalidArgument,
        "observation.observation",
    );
    let mut nan = observation(&ep);
    nan.minimal[0] = f32::NAN;
    expect(
        act(client.clone(), nan, "t").await,
        Code::InvalidArgument,
        "observation.minimal[0]",
    );
    let mut not_int = observation(&ep);
    not_int.observation[3] = 2.5;
    expect(
        act(client.clone(), not_int, "t").await,
        Code::InvalidArgument,
        "observation.observation[3]",
    );
    expect(
        act(client.clone(), observation(&ep), "nope").await,
        Code::NotFound,
        "task",
    );
    let r = client
        .tasks
        .get_controller(pb::GetControllerRequest {
            task: "t".into(),
            version: 9,
        })
        .await
        .map(|_| ());
    expect(r, Code::NotFound, "controller_version");

    let mut unknown = paper_task_spec("u");
    unknown.pool.push(pb::SkillRef {
        name: "no-such-skill".into(),
        version: 0,
    });
    let r = client
        .tasks
        .create_task(pb::CreateTaskRequest {
            spec: Some(unknown),
        })
        .await
        .map(|_| ());
    expect(r, Code::NotFound, "pool[6]");
    let r = client
        .tasks
        .create_task(pb::CreateTaskRequest {
            spec: Some(paper_task_spec("t")),
        })
        .await
        .map(|_| ());
    expect(r, Code::AlreadyExists, "spec.name");
    let mut bad_name = paper_task_spec("bad name!");
    bad_name.pool.truncate(1);
    let r = client
        .tasks
        .create_task(pb::CreateTaskRequest {
            spec: Some(bad_name),
        })
        .await
        .map(|_| ());
    expect(r, Code::InvalidArgument, "spec.name");

    let mut wrong_action = demo.clone();
    wrong_action.steps[0].action = firl::policy::SkillAction::Discrete(9);
    expect(
        client
            .upload_demo("t", &wrong_action, 4)
            .await
            .map(|_| ())
            .map_err(status),
        Code::InvalidArgument,
        "steps[0].action",
    );
    let mut empty = demo.clone();
    empty.steps.clear();
    expect(
        client
            .upload_demo("t", &empty, 4)
            .await
            .map(|_| ())
            .map_err(status),
        Code::InvalidArgument,
        "steps",
    );
    let mut long = demo.clone();
    while long.steps.len() <= 40 {
        long.steps.extend(demo.steps.clone());
    }
    expect(
        client
            .upload_demo("t", &long, 8)
            .await
            .map(|_| ())
            .map_err(status),
        Code::ResourceExhausted,
        "steps",
    );

    let (bytes, _) = torch_sequential();
    let mut wrong_sum = manifest("w", &bytes, vec![147, 16, 7]);
    wrong_sum.weights_sha256 = "0".repeat(64);
    expect(
        put_skill(&mut client, wrong_sum, &bytes).await.map(|_| ()),
        Code::InvalidArgument,
        "weights_sha256",
    );
    let garbage = b"not safetensors".to_vec();
    expect(
        put_skill(
            &mut client,
            manifest("w", &garbage, vec![147, 16, 7]),
            &garbage,
        )
        .await
        .map(|_| ()),
        Code::InvalidArgument,
        "weights_chunk",
    );
    expect(
        put_skill(&mut client, manifest("w", &bytes, vec![147, 32, 7]), &bytes)
            .await
            .map(|_| ()),
        Code::InvalidArgument,
        "manifest",
    );
    // A skill with another action space cannot join a discrete-7 pool.
    let mut three = manifest("three", &bytes, vec![147, 16, 7]);
    three.action = Some(pb::ActionSpec {
        kind: Some(pb::action_spec::Kind::Discrete(pb::DiscreteActions {
            n: 3,
        })),
    });
    expect(
        put_skill(&mut client, three, &bytes).await.map(|_| ()),
        Code::InvalidArgument,
        "manifest",
    );
    let (b8, _) = torch_sequential();
    put_skill(&mut client, manifest("probe", &b8, vec![147, 16, 7]), &b8)
        .await
        .unwrap();
    let mut cont = manifest("cont", &b8, vec![147, 16, 7]);
    cont.action = Some(pb::ActionSpec {
        kind: Some(pb::action_spec::Kind::Continuous(pb::ContinuousActions {
            low: vec![-1.0; 7],
            high: vec![1.0; 7],
            tanh_squash: false,
        })),
    });
    put_skill(&mut client, cont, &b8).await.unwrap();
    let r = client
        .tasks
        .update_pool(pb::UpdatePoolRequest {
            task: "t".into(),
            pool: vec![
                pb::SkillRef {
                    name: "probe".into(),
                    version: 0,
                },
                pb::SkillRef {
                    name: "cont".into(),
                    version: 0,
                },
            ],
        })
        .await
        .map(|_| ());
    expect(r, Code::FailedPrecondition, "pool[1]");

    // Still serving, and nothing stored was lost.
    client.acting.ping(pb::PingRequest {}).await.unwrap();
    act(client.clone(), observation(&ep), "t").await.unwrap();
    let demos = client
        .demos
        .list_demonstrations(pb::ListDemonstrationsRequest { task: "t".into() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(demos.demonstrations.len(), 1);
    let task = client
        .tasks
        .get_task(pb::GetTaskRequest { name: "t".into() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(task.spec.unwrap().pool.len(), 6);
    server.stop().await.unwrap();
}

fn status(e: anyhow::Error) -> tonic::Status {
    e.downcast::<tonic::Status>().expect("a gRPC status")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reflection_lists_every_service_in_v1_and_v1alpha() {
    use tonic_reflection::pb::{v1, v1alpha};
    let dir = tempfile::tempdir().unwrap();
    let server = start(&config(dir.path())).await.unwrap();
    let channel = tonic::transport::Endpoint::from_shared(format!("http://{}", server.addr))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut client = v1::server_reflection_client::ServerReflectionClient::new(channel.clone());
    let request = v1::ServerReflectionRequest {
        host: String::new(),
        message_request: Some(v1::server_reflection_request::MessageRequest::ListServices(
            String::new(),
        )),
    };
    let mut replies = client
        .server_reflection_info(tokio_stream::iter([request]))
        .await
        .unwrap()
        .into_inner();
    let reply = replies.message().await.unwrap().unwrap();
    let Some(v1::server_reflection_response::MessageResponse::ListServicesResponse(list)) =
        reply.message_response
    else {
        panic!("unexpected reply {reply:?}");
    };
    let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
    for name in firl::server::SERVICE_NAMES
        .iter()
        .chain(&["grpc.health.v1.Health"])
    {
        assert!(
            names.iter().any(|n| n == name),
            "{name} missing from {names:?}"
        );
    }
    let mut alpha = v1alpha::server_reflection_client::ServerReflectionClient::new(channel);
    let request = v1alpha::ServerReflectionRequest {
        host: String::new(),
        message_request: Some(
            v1alpha::server_reflection_request::MessageRequest::FileContainingSymbol(
                "firl.v1.Acting".into(),
            ),
        ),
    };
    let mut replies = alpha
        .server_reflection_info(tokio_stream::iter([request]))
        .await
        .unwrap()
        .into_inner();
    let reply = replies.message().await.unwrap().unwrap();
    assert!(
        matches!(
            reply.message_response,
            Some(v1alpha::server_reflection_response::MessageResponse::FileDescriptorResponse(_))
        ),
        "{reply:?}"
    );
    server.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_left_running_by_a_crash_runs_again_at_start() {
    use firl::records::{JobRecord, JobStateRecord, now_ms};
    let dir = tempfile::tempdir().unwrap();
    let spec = TaskSpec::open_doors(vec![Color::Red]);
    {
        let server = start(&config(dir.path())).await.unwrap();
        let mut client = connect(server.addr).await;
        client
            .tasks
            .create_task(pb::CreateTaskRequest {
                spec: Some(paper_task_spec("crash")),
            })
            .await
            .unwrap();
        let demo = firl::demo::record_with_instructor(&spec, 1, 3)
            .demonstrations
            .remove(0);
        client.upload_demo("crash", &demo, 8).await.unwrap();
        server.stop().await.unwrap();
    }
    // What a crash mid-fit leaves behind: a job recorded as running, no controller.
    let id = {
        let store = firl::store::Store::open(dir.path()).unwrap();
        let id = store.next_job_id().unwrap();
        let job = JobRecord {
            id,
            task: "crash".into(),
            state: JobStateRecord::Running,
            epoch: 17,
            loss: 0.5,
            controller_version: 0,
            error: String::new(),
            trigger: "user".into(),
            created_ms: now_ms(),
            finished_ms: 0,
            force: false,
            report: None,
        };
        store.put_job(&job).unwrap();
        store.flush_blocking().unwrap();
        id
    };
    let server = start(&config(dir.path())).await.unwrap();
    let mut client = connect(server.addr).await;
    let job = client.wait(&id.to_string()).await.unwrap();
    assert_eq!(job.state, pb::JobState::Succeeded as i32, "{job:?}");
    let task = client
        .tasks
        .get_task(pb::GetTaskRequest {
            name: "crash".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(task.controller_version, 1);
    server.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn quickstart_runs_against_a_fresh_server() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&config(dir.path())).await.unwrap();
    let url = format!("http://{}", server.addr);
    let rate = firl::client::quickstart(
        &firl::client::Connect::new(&url),
        "qs",
        vec![Color::Red, Color::Blue],
        30,
        0,
    )
    .await
    .unwrap();
    assert!(rate >= 0.8, "quickstart success {rate}");
    // Running it again reuses the task, adds a demonstration and refits.
    firl::client::quickstart(
        &firl::client::Connect::new(&url),
        "qs",
        vec![Color::Red, Color::Blue],
        5,
        1,
    )
    .await
    .unwrap();
    let mut client = connect(server.addr).await;
    let demos = client
        .demos
        .list_demonstrations(pb::ListDemonstrationsRequest { task: "qs".into() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(demos.demonstrations.len(), 2);
    // Another order under the same name is refused before anything is added.
    let err = firl::client::quickstart(
        &firl::client::Connect::new(&url),
        "qs",
        vec![Color::Blue, Color::Green],
        5,
        2,
    )
    .await
    .unwrap_err();
    assert!(
        format!("{err:#}").contains("exists on the server as"),
        "{err:#}"
    );
    // The CLI names the task after its order: a second order is a second task.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_firl"))
        .args(["quickstart", "--server", &url, "--order", "blue,green"])
        .args(["--episodes", "3"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains(r#"created task "opendoors-blue-green""#),
        "{stdout}"
    );
    server.stop().await.unwrap();
}

/// A committed skill package of `kind` as a PutSkill manifest: `skills/memory/<colour>`
/// for the door memory, `skills/unseen/<colour>` for the unseen-cell counts too.
pub(super) fn memory_skill(kind: MemoryInputs, color: &str) -> (pb::SkillManifest, Vec<u8>) {
    let (folder, spec) = match kind {
        MemoryInputs::DoorsAndUnseen => (
            "skills/unseen",
            ObservationSpec::minigrid_with_unseen_cells(),
        ),
        _ => (
            "skills/memory",
            ObservationSpec::minigrid_with_door_memory(),
        ),
    };
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(folder);
    let package = firl::policy::SkillPackage::load(&dir.join(color)).unwrap();
    assert_eq!(package.meta.observation, spec);
    let bytes = firl::policy::skill::weights_to_safetensors(&package.weights);
    let manifest = pb::SkillManifest {
        name: format!("open-{color}-{}", folder.trim_start_matches("skills/")),
        description: package.meta.description.clone(),
        labels: HashMap::new(),
        // The kind fixes the scale, so the client leaves it out.
        observation: Some(pb::ObservationSpec {
            kind: spec.kind.name().into(),
            shape: vec![spec.len() as u32],
            scale: Vec::new(),
            offset: Vec::new(),
            clip: 0.0,
        }),
        action: Some(pb::ActionSpec {
            kind: Some(pb::action_spec::Kind::Discrete(pb::DiscreteActions {
                n: 7,
            })),
        }),
        network: Some(pb::NetworkConfig {
            sizes: package.network.sizes.iter().map(|&s| s as u32).collect(),
            activation: "tanh".into(),
        }),
        weights_format: pb::WeightsFormat::FirlSafetensors as i32,
        weights_sha256: firl::policy::skill::sha256_hex(&bytes),
        breaking_change: false,
    };
    (manifest, bytes)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn door_memory_skills_fit_and_act_from_image_plus_memory() {
    memory_skills_fit_and_act(MemoryInputs::Doors).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unseen_cell_skills_fit_and_act_from_image_memory_and_counts() {
    memory_skills_fit_and_act(MemoryInputs::DoorsAndUnseen).await;
}

/// A task over two committed skills reading `kind` after the image: PutSkill with the kind's
/// fixed scale, a demonstration without what they read refused naming the field, a fit, and
/// ActStream with the values; acting with too few values or a malformed one refused.
async fn memory_skills_fit_and_act(kind: MemoryInputs) {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&config(dir.path())).await.unwrap();
    let mut client = connect(server.addr).await;
    let mut pool = Vec::new();
    for color in ["red", "blue"] {
        let (m, bytes) = memory_skill(kind, color);
        let v = put_skill(&mut client, m, &bytes).await.unwrap();
        assert_eq!(
            v.observation.as_ref().unwrap().scale.len(),
            OBS_LEN + kind.len()
        );
        pool.push(pb::SkillRef {
            name: v.name,
            version: 0,
        });
    }
    let mut spec = paper_task_spec("memory");
    spec.pool = pool;
    client
        .tasks
        .create_task(pb::CreateTaskRequest { spec: Some(spec) })
        .await
        .unwrap();
    let task = TaskSpec::open_doors(vec![Color::Red, Color::Blue]);
    let demo = firl::demo::record_with_instructor(&task, 1, 2_000_000_000)
        .demonstrations
        .remove(0);

    // A demonstration with part of what the skills read is refused, naming what is missing:
    // the counts without the door memory, or the door memory on some steps only (a
    // demonstration of images alone gets the record computed: tests/it/sessions.rs).
    let mut bare = demo.clone();
    bare.steps.iter_mut().skip(1).for_each(|s| {
        let firl::policy::Observation::Grid {
            door_memory,
            unseen_cells,
            ..
        } = &mut s.observation
        else {
            unreachable!("grid demonstrations")
        };
        match kind {
            MemoryInputs::DoorsAndUnseen => *unseen_cells = None,
            _ => (*door_memory, *unseen_cells) = (None, None),
        }
    });
    let err = client.upload_demo("memory", &bare, 8).await.unwrap_err();
    let status = err.downcast_ref::<tonic::Status>().expect("a gRPC status");
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    let expected = match kind {
        MemoryInputs::DoorsAndUnseen => {
            format!("steps[1].observation: {} values", OBS_LEN + MEMORY_LEN)
        }
        _ => "steps[0].observation: sends the agent's record while other steps send only the image"
            .into(),
    };
    assert!(status.message().contains(&expected), "{status:?}");
    if kind == MemoryInputs::DoorsAndUnseen {
        assert!(
            status.message().contains("unseen-cell counts"),
            "{status:?}"
        );
    }

    client.upload_demo("memory", &demo, 8).await.unwrap();
    client.memory = kind;
    let job = client.fit("memory").await.unwrap();
    assert_eq!(job.state, pb::JobState::Succeeded as i32, "{job:?}");
    let (ok, _) = client
        .play("memory", &task, 60, 3_000_000_000)
        .await
        .unwrap();
    assert!(ok >= 54, "ActStream success {ok}/60 with {kind:?} skills");

    // Acting with part of the record is refused (the image alone starts a session: the
    // reply carries its state); so is a malformed value.
    let ep = task.generate(1);
    let act = |mut c: Client, obs: pb::Observation| async move {
        c.acting
            .act(pb::ActRequest {
                task: "memory".into(),
                controller_version: 0,
                observation: Some(obs),
                ..Default::default()
            })
            .await
    };
    if kind == MemoryInputs::DoorsAndUnseen {
        let short = observation_with(&ep, MemoryInputs::Doors);
        let s = act(client.clone(), short).await.unwrap_err();
        assert_eq!(s.code(), Code::InvalidArgument);
        assert!(
            s.message()
                .contains(&format!("send {}", OBS_LEN + kind.len())),
            "{s:?}"
        );
    }
    let started = act(client.clone(), observation(&ep)).await.unwrap();
    assert!(!started.into_inner().session_state.is_empty());
    let mut bad = observation_with(&ep, kind);
    let last = OBS_LEN + kind.len() - 1;
    bad.observation[last] = 0.5;
    let s = act(client.clone(), bad).await.unwrap_err();
    assert!(
        s.message()
            .contains(&format!("observation.observation[{last}]")),
        "{s:?}"
    );
    act(client.clone(), observation_with(&ep, kind))
        .await
        .unwrap();
    // Values beyond what the skills read are accepted and ignored.
    act(
        client.clone(),
        observation_with(&ep, MemoryInputs::DoorsAndUnseen),
    )
    .await
    .unwrap();
    server.stop().await.unwrap();
}
