//! Issue 13 defect 7: limits and deadlines get the codes docs/service.md promises, every name
//! passes one rule wherever it arrives, and errors echo client strings bounded.

use super::service::{config, connect, put_skill};
use super::trust::tiny_skill;
use firl::api::v1 as pb;
use firl::client::Client;
use firl::server::{Running, start};
use tonic::Code;

async fn server(dir: &std::path::Path, max_message_bytes: usize) -> (Running, Client) {
    let mut cfg = config(dir);
    cfg.seed_builtin_skills = false;
    cfg.max_message_bytes = max_message_bytes;
    let server = start(&cfg).await.unwrap();
    let client = connect(server.addr).await;
    (server, client)
}

/// What the library holds: (skill, latest version, deprecated) and task names.
async fn stored(client: &mut Client) -> (Vec<(String, u32, bool)>, Vec<String>) {
    let skills = client
        .skills
        .list_skills(pb::ListSkillsRequest::default())
        .await
        .unwrap()
        .into_inner()
        .skills
        .into_iter()
        .map(|s| (s.name, s.version, s.deprecated))
        .collect();
    let tasks = client
        .tasks
        .list_tasks(pb::ListTasksRequest::default())
        .await
        .unwrap()
        .into_inner()
        .tasks
        .into_iter()
        .map(|t| t.spec.unwrap().name)
        .collect();
    (skills, tasks)
}

fn task_spec(name: &str, skill: &str) -> pb::TaskSpec {
    super::refusals::minimal_task(name, skill, None)
}

fn expect<T: std::fmt::Debug>(r: Result<T, tonic::Status>, code: Code, field: &str) -> String {
    let s = r.expect_err("must fail");
    assert_eq!(s.code(), code, "{field}: {s:?}");
    assert!(
        s.message().contains(field),
        "message {:?} should name {field:?}",
        s.message()
    );
    s.message().to_string()
}

/// (a) A request over `max_message_bytes` gets RESOURCE_EXHAUSTED naming that limit (it was
/// OUT_OF_RANGE naming nothing), unary and streaming; nothing is stored.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn oversize_requests_are_resource_exhausted_naming_the_limit() {
    let dir = tempfile::tempdir().unwrap();
    let (server, mut client) = server(dir.path(), 64 * 1024).await;
    let (m, bytes) = tiny_skill("small", 1);
    put_skill(&mut client, m, &bytes).await.unwrap();
    let before = stored(&mut client).await;

    let mut big = task_spec("big", "small");
    big.description = "x".repeat(100_000);
    let r = client
        .tasks
        .create_task(pb::CreateTaskRequest { spec: Some(big) })
        .await;
    let msg = expect(r, Code::ResourceExhausted, "max_message_bytes");
    assert!(msg.contains("65536"), "{msg}");

    let (m, _) = tiny_skill("huge", 2);
    let msgs = vec![
        pb::PutSkillRequest {
            manifest: Some(m),
            weights_chunk: Vec::new(),
        },
        pb::PutSkillRequest {
            manifest: None,
            weights_chunk: vec![0; 100_000],
        },
    ];
    let r = client.skills.put_skill(tokio_stream::iter(msgs)).await;
    expect(r, Code::ResourceExhausted, "max_message_bytes");

    assert_eq!(stored(&mut client).await, before);
    server.stop().await.unwrap();
}

/// PutSkill over a bare HTTP/2 stream whose request never ends, with a `grpc-timeout`
/// header: tonic's own client would enforce that deadline itself and report its CANCELLED
/// first, so this one leaves the deadline to the server. Returns the trailers-only status.
async fn put_skill_left_open(addr: std::net::SocketAddr, timeout: &str) -> tonic::Status {
    use prost::Message;
    use tonic::codegen::http;
    let tcp = tokio::net::TcpStream::connect(addr).await.unwrap();
    let (h2, conn) = h2::client::handshake(tcp).await.unwrap();
    tokio::spawn(conn);
    let mut h2 = h2.ready().await.unwrap();
    let req = http::Request::builder()
        .method("POST")
        .uri(format!("http://{addr}/firl.v1.Skills/PutSkill"))
        .header("content-type", "application/grpc")
        .header("te", "trailers")
        .header("grpc-timeout", timeout)
        .body(())
        .unwrap();
    let (response, mut body) = h2.send_request(req, false).unwrap();
    let msg = pb::PutSkillRequest {
        manifest: Some(tiny_skill("never-finished", 3).0),
        weights_chunk: Vec::new(),
    }
    .encode_to_vec();
    let mut frame = vec![0u8];
    frame.extend((msg.len() as u32).to_be_bytes());
    frame.extend(msg);
    body.send_data(frame.into(), false).unwrap();
    let response = response.await.unwrap();
    tonic::Status::from_header_map(response.headers()).expect("a status in the headers")
}

/// (b) A client deadline (grpc-timeout) that expires while the server waits gets
/// DEADLINE_EXCEEDED (tonic said CANCELLED). The upload never finishes, so the deadline, not
/// timing luck, decides; nothing is stored.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_expired_deadline_is_deadline_exceeded() {
    let dir = tempfile::tempdir().unwrap();
    let (server, mut client) = server(dir.path(), 16 * 1024 * 1024).await;
    let status = put_skill_left_open(server.addr, "200m").await;
    expect(Err::<(), _>(status), Code::DeadlineExceeded, "grpc-timeout");
    assert_eq!(stored(&mut client).await, (vec![], vec![]));
    server.stop().await.unwrap();
}

/// (c) and (d): `.`, `..`, a NUL-suffixed alias and a 20 KB name are INVALID_ARGUMENT naming
/// the field in every RPC that takes a name, with the name cut short in the message; nothing
/// stored changes (`bcopy\0` no longer reads `bcopy`).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_name_passes_one_rule_and_errors_echo_it_bounded() {
    let dir = tempfile::tempdir().unwrap();
    let (server, mut client) = server(dir.path(), 16 * 1024 * 1024).await;
    let (m, bytes) = tiny_skill("bcopy", 4);
    put_skill(&mut client, m, &bytes).await.unwrap();
    client
        .tasks
        .create_task(pb::CreateTaskRequest {
            spec: Some(task_spec("t", "bcopy")),
        })
        .await
        .unwrap();
    let before = stored(&mut client).await;
    let long = "n".repeat(20_000);

    for bad in [".", "..", "bcopy\0", "t\0", long.as_str()] {
        let n = || bad.to_string();
        let mut c = client.clone();
        let mut messages = Vec::new();
        let mut check = |r: Result<(), tonic::Status>, field: &str| {
            messages.push(expect(r, Code::InvalidArgument, field));
        };
        let s = &mut c.skills;
        let get = pb::GetSkillRequest {
            name: n(),
            version: 0,
            include_weights: true,
        };
        check(s.get_skill(get).await.map(drop), "name");
        let versions = pb::ListSkillVersionsRequest { name: n() };
        check(s.list_skill_versions(versions).await.map(drop), "name");
        let deprecate = pb::DeprecateSkillVersionRequest {
            name: n(),
            version: 1,
        };
        check(s.deprecate_skill_version(deprecate).await.map(drop), "name");
        let page = pb::ListSkillsRequest {
            page_token: n(),
            ..Default::default()
        };
        check(s.list_skills(page).await.map(drop), "page_token");
        let (m, bytes) = tiny_skill(bad, 5);
        check(
            put_skill(&mut c, m, &bytes).await.map(drop),
            "manifest.name",
        );

        let t = &mut c.tasks;
        let create = pb::CreateTaskRequest {
            spec: Some(task_spec(bad, "bcopy")),
        };
        check(t.create_task(create).await.map(drop), "spec.name");
        let create = pb::CreateTaskRequest {
            spec: Some(task_spec("fresh", bad)),
        };
        check(t.create_task(create).await.map(drop), "pool[0].name");
        let get = pb::GetTaskRequest { name: n() };
        check(t.get_task(get).await.map(drop), "name");
        let page = pb::ListTasksRequest {
            page_token: n(),
            ..Default::default()
        };
        check(t.list_tasks(page).await.map(drop), "page_token");
        let update = pb::UpdatePoolRequest {
            task: n(),
            pool: task_spec("t", "bcopy").pool,
        };
        check(t.update_pool(update).await.map(drop), "task");
        let update = pb::UpdatePoolRequest {
            task: "t".into(),
            pool: task_spec("t", bad).pool,
        };
        check(t.update_pool(update).await.map(drop), "pool[0].name");
        let controller = pb::GetControllerRequest {
            task: n(),
            version: 0,
        };
        check(t.get_controller(controller).await.map(drop), "task");

        let d = &mut c.demos;
        let upload = vec![pb::UploadDemonstrationRequest {
            header: Some(pb::DemoHeader {
                task: n(),
                ..Default::default()
            }),
            steps: Vec::new(),
        }];
        let r = d.upload_demonstration(tokio_stream::iter(upload)).await;
        check(r.map(drop), "header.task");
        let list = pb::ListDemonstrationsRequest { task: n() };
        check(d.list_demonstrations(list).await.map(drop), "task");
        let delete = pb::DeleteDemonstrationRequest { task: n(), id: 1 };
        check(d.delete_demonstration(delete).await.map(drop), "task");

        let f = &mut c.fits;
        let start = pb::StartFitRequest {
            task: n(),
            force: false,
        };
        check(f.start_fit(start).await.map(drop), "task");
        let jobs = pb::ListJobsRequest { task: n() };
        check(f.list_jobs(jobs).await.map(drop), "task");

        let a = &mut c.acting;
        let act = pb::ActRequest {
            task: n(),
            controller_version: 0,
            observation: None,
            ..Default::default()
        };
        check(a.act(act).await.map(drop), "task");
        let batch = pb::ActBatchRequest {
            task: n(),
            controller_version: 0,
            observations: vec![pb::Observation::default()],
        };
        check(a.act_batch(batch).await.map(drop), "task");
        let first = pb::ActStreamRequest {
            task: n(),
            observation: None,
            episode_start: true,
            ..Default::default()
        };
        let mut replies = a
            .act_stream(tokio_stream::iter(vec![first]))
            .await
            .unwrap()
            .into_inner();
        check(replies.message().await.map(drop), "task");

        for m in &messages {
            assert!(m.len() < 400, "{} bytes: {m:?}", m.len());
            if bad.len() > 64 {
                assert!(m.contains('…'), "{m:?}");
            }
        }
    }

    // A long digest is echoed cut short too.
    let (mut m, bytes) = tiny_skill("digest", 6);
    m.weights_sha256 = "f".repeat(20_000);
    let msg = expect(
        put_skill(&mut client, m, &bytes).await,
        Code::InvalidArgument,
        "manifest.weights_sha256",
    );
    assert!(msg.len() < 400, "{msg:?}");

    assert_eq!(stored(&mut client).await, before);
    server.stop().await.unwrap();
}
