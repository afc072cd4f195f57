//! Sessions: a client sends only MiniGrid's 147 image values to the seeded pool, whose skills
//! also read the door memory and unseen-cell counts, and the server computes them (ActStream
//! sessions, unary Act's session_state, demonstrations completed at upload).

use super::service::{config, connect, paper_task_spec};
use firl::api::v1 as pb;
use firl::client::{Client, observation, observation_with};
use firl::env::memory::MemoryInputs;
use firl::env::{Action, Color, Episode, TaskSpec};
use firl::server::start;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Code;

/// One ActStream, stepped request by request.
struct Stream {
    tx: mpsc::Sender<pb::ActStreamRequest>,
    replies: tonic::Streaming<pb::ActResponse>,
}

impl Stream {
    async fn open(client: &mut Client) -> Stream {
        let (tx, rx) = mpsc::channel(1);
        let replies = client
            .acting
            .act_stream(ReceiverStream::new(rx))
            .await
            .unwrap()
            .into_inner();
        Stream { tx, replies }
    }

    async fn step(
        &mut self,
        request: pb::ActStreamRequest,
    ) -> Result<pb::ActResponse, tonic::Status> {
        self.tx.send(request).await.unwrap();
        self.replies
            .message()
            .await
            .map(|r| r.expect("a reply per request"))
    }
}

fn stream_step(ep: &Episode, memory: MemoryInputs, start: bool) -> pb::ActStreamRequest {
    pb::ActStreamRequest {
        task: "doors".into(),
        observation: Some(with_minimal(observation_with(ep, memory), ep)),
        episode_start: start,
        ..Default::default()
    }
}

/// The task's minimal observation s^m: the target doors' open flags.
fn with_minimal(mut o: pb::Observation, ep: &Episode) -> pb::Observation {
    o.minimal = ep.minimal_obs();
    o
}

async fn teach(client: &mut Client, spec: &TaskSpec) {
    client
        .tasks
        .create_task(pb::CreateTaskRequest {
            spec: Some(paper_task_spec("doors")),
        })
        .await
        .unwrap();
    // The demonstration sends the images alone: the server computes the rest at upload.
    let mut demo = firl::demo::record_with_instructor(spec, 1, 2_000_000_000)
        .demonstrations
        .remove(0);
    for s in &mut demo.steps {
        let firl::policy::Observation::Grid {
            door_memory,
            unseen_cells,
            ..
        } = &mut s.observation
        else {
            unreachable!("grid demonstrations")
        };
        (*door_memory, *unseen_cells) = (None, None);
    }
    let d = client.upload_demo("doors", &demo, 5).await.unwrap();
    assert_eq!(d.steps as usize, demo.steps.len());
    let job = client.fit("doors").await.unwrap();
    assert_eq!(job.state, pb::JobState::Succeeded as i32, "{job:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sessions_compute_what_the_skills_read_from_images_alone() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&config(dir.path())).await.unwrap();
    let mut client = connect(server.addr).await;
    let spec = TaskSpec::open_doors(vec![Color::Red, Color::Blue, Color::Yellow]);
    teach(&mut client, &spec).await;

    // The same episodes through three paths: ActStream with the 147 image values (the agent
    // follows it), ActStream with the client-computed record (175 values), and unary Act with
    // the images and session_state chained. Every fifth episode the client overrides the
    // returned action once and says so in executed_action.
    let mut images = Stream::open(&mut client).await;
    let mut full = Stream::open(&mut client).await;
    let (mut steps, mut agree, mut successes) = (0usize, 0usize, 0usize);
    for k in 0..40u64 {
        let mut ep = spec.generate(3_100_000_000 + k);
        let mut state = Vec::new();
        let mut executed = None;
        while !ep.is_done() {
            let start = ep.steps() == 0;
            let mut request = stream_step(&ep, MemoryInputs::None, start);
            request.executed_action = executed;
            let a = images.step(request).await.unwrap();
            let b = full
                .step(stream_step(&ep, MemoryInputs::DoorsAndUnseen, start))
                .await
                .unwrap();
            let unary = client
                .acting
                .act(pb::ActRequest {
                    task: "doors".into(),
                    observation: Some(with_minimal(observation(&ep), &ep)),
                    session_state: std::mem::take(&mut state),
                    executed_action: executed,
                    ..Default::default()
                })
                .await
                .unwrap()
                .into_inner();
            assert_eq!(
                (unary.action, &unary.skill),
                (a.action, &a.skill),
                "episode {k}"
            );
            assert!(!unary.session_state.is_empty());
            state = unary.session_state;
            steps += 1;
            agree += (a.action == b.action) as usize;
            let overridden = k % 5 == 0 && ep.steps() == 2;
            let action = if overridden {
                Action::Left
            } else {
                Action::ALL[a.action as usize]
            };
            executed = overridden.then_some(action as u32);
            ep.step(action);
        }
        successes += ep.is_success() as usize;
    }
    println!(
        "sessions: {agree} of {steps} actions as with the client's own record; {successes}/40 episodes succeeded"
    );
    assert!(agree * 100 >= steps * 98, "{agree} of {steps}");
    assert!(successes >= 34, "{successes}/40");
    server.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_session_inputs_are_refused_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&config(dir.path())).await.unwrap();
    let mut client = connect(server.addr).await;
    let spec = TaskSpec::open_doors(vec![Color::Red, Color::Blue]);
    teach(&mut client, &spec).await;
    let ep = spec.generate(5);
    let act = |state: Vec<u8>, grid_size: u32, executed: Option<u32>| pb::ActRequest {
        task: "doors".into(),
        observation: Some(with_minimal(observation(&ep), &ep)),
        session_state: state,
        grid_size,
        executed_action: executed,
        ..Default::default()
    };
    let first = client
        .acting
        .act(act(vec![], 0, None))
        .await
        .unwrap()
        .into_inner();
    let mut tampered = first.session_state.clone();
    tampered.truncate(tampered.len() / 2);
    for (request, field) in [
        (act(vec![9, 9, 9], 0, None), "session_state: "),
        (act(tampered, 0, None), "session_state: "),
        (act(vec![], 40, None), "grid_size: "),
        (
            act(first.session_state.clone(), 0, Some(9)),
            "executed_action: ",
        ),
    ] {
        let status = client.acting.act(request).await.unwrap_err();
        assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
        assert!(status.message().starts_with(field), "{status:?}");
    }
    let mut stream = Stream::open(&mut client).await;
    let mut request = stream_step(&ep, MemoryInputs::None, true);
    request.grid_size = 2;
    let status = stream.step(request).await.unwrap_err();
    assert!(status.message().starts_with("grid_size: "), "{status:?}");

    // ActBatch keeps no state: images alone are refused, saying where sessions are.
    let status = client
        .acting
        .act_batch(pb::ActBatchRequest {
            task: "doors".into(),
            controller_version: 0,
            observations: vec![with_minimal(observation(&ep), &ep)],
        })
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::InvalidArgument);
    assert!(status.message().contains("ActStream session"), "{status:?}");
    server.stop().await.unwrap();
}

/// Issue 20 item 7: `session_state` is sealed with a keyed MAC bound to its task and
/// controller version. Every single-bit flip of a real state is refused (622 of 872 were
/// accepted before), as is a state sent to another task or to another controller version, or
/// after two key rotations; one rotation keeps it valid across a restart. A state keeps the
/// version that sealed it after a refit, as an ActStream episode does.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn session_state_is_authenticated_and_bound_to_its_task_and_version() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&config(dir.path())).await.unwrap();
    let mut client = connect(server.addr).await;
    let spec = TaskSpec::open_doors(vec![Color::Red, Color::Blue]);
    teach(&mut client, &spec).await;
    let mut other = paper_task_spec("other");
    other.auto_refit = false;
    client
        .tasks
        .create_task(pb::CreateTaskRequest { spec: Some(other) })
        .await
        .unwrap();
    let ep = spec.generate(5);
    let act = |task: &str, state: Vec<u8>, version: u32| pb::ActRequest {
        task: task.into(),
        observation: Some(with_minimal(observation(&ep), &ep)),
        session_state: state,
        controller_version: version,
        ..Default::default()
    };
    let first = client
        .acting
        .act(act("doors", vec![], 0))
        .await
        .unwrap()
        .into_inner();
    let state = first.session_state.clone();
    let refused = |status: tonic::Status| {
        assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
        assert!(
            status.message().starts_with("session_state: "),
            "{status:?}"
        );
    };
    let mut accepted = 0;
    for bit in 0..state.len() * 8 {
        let mut flipped = state.clone();
        flipped[bit / 8] ^= 1 << (bit % 8);
        match client.acting.act(act("doors", flipped, 0)).await {
            Ok(_) => accepted += 1,
            Err(status) => refused(status),
        }
    }
    println!(
        "{} single-bit flips of a {}-byte state: {accepted} accepted",
        state.len() * 8,
        state.len()
    );
    assert_eq!(accepted, 0);
    refused(
        client
            .acting
            .act(act("other", state.clone(), 0))
            .await
            .unwrap_err(),
    );
    refused(
        client
            .acting
            .act(act("doors", state.clone(), 7))
            .await
            .unwrap_err(),
    );

    // A refit makes version 2 live; the episode sealed by version 1 keeps version 1.
    let demo = firl::demo::record_with_instructor(&spec, 1, 2_000_000_001)
        .demonstrations
        .remove(0);
    client.upload_demo("doors", &demo, 5).await.unwrap();
    client.fit("doors").await.unwrap();
    let next = client
        .acting
        .act(act("doors", state.clone(), 0))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(next.controller_version, first.controller_version);
    let fresh = client
        .acting
        .act(act("doors", vec![], 0))
        .await
        .unwrap()
        .into_inner();
    assert!(
        fresh.controller_version > first.controller_version,
        "{fresh:?}"
    );
    server.stop().await.unwrap();

    let rotate = || {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_firl"))
            .args(["admin", "rotate-session-key", "--data-dir"])
            .arg(dir.path())
            .output()
            .unwrap();
        assert!(out.status.success(), "{out:?}");
    };
    rotate();
    let server = start(&config(dir.path())).await.unwrap();
    let mut client = connect(server.addr).await;
    client
        .acting
        .act(act("doors", state.clone(), 0))
        .await
        .unwrap();
    server.stop().await.unwrap();
    rotate();
    let server = start(&config(dir.path())).await.unwrap();
    let mut client = connect(server.addr).await;
    let status = client
        .acting
        .act(act("doors", state.clone(), 0))
        .await
        .unwrap_err();
    refused(status.clone());
    assert!(status.message().contains("does not hold"), "{status:?}");
    server.stop().await.unwrap();
}
