//! Access control end to end: a real server requiring bearer tokens, real clients with no
//! token, an unknown token and a token of each role, every RPC of the access table.

use firl::api::v1 as pb;
use firl::client::{Client, Connect};
use firl::server::auth::{METHOD_ROLES, Role};
use firl::server::{Running, ServeConfig, start, tokens};
use tonic::Code;

/// A server on 127.0.0.1:0 whose tokens file grants one token per role.
pub struct AuthServer {
    pub server: Running,
    pub url: String,
    pub tokens: Vec<(Role, String)>,
    _dir: tempfile::TempDir,
}

impl AuthServer {
    pub async fn start(seed: bool) -> AuthServer {
        let dir = tempfile::tempdir().unwrap();
        let mut lines = String::from("# test tokens\n");
        let mut tokens_of = Vec::new();
        for role in Role::ALL {
            let (token, entry) = tokens::create(role, Some(role.name())).unwrap();
            lines += &(entry.line() + "\n");
            tokens_of.push((role, token));
        }
        let file = dir.path().join("tokens");
        std::fs::write(&file, lines).unwrap();
        let mut cfg = ServeConfig {
            listen: "127.0.0.1:0".parse().unwrap(),
            data_dir: dir.path().join("data"),
            seed_builtin_skills: seed,
            ..ServeConfig::default()
        };
        cfg.auth.tokens_file = Some(file);
        let server = start(&cfg).await.unwrap();
        AuthServer {
            url: format!("http://{}", server.addr),
            server,
            tokens: tokens_of,
            _dir: dir,
        }
    }

    pub fn token(&self, role: Role) -> &str {
        &self.tokens.iter().find(|(r, _)| *r == role).unwrap().1
    }

    pub async fn client(&self, token: Option<&str>) -> Client {
        let mut how = Connect::new(&self.url);
        how.token = token.map(str::to_string);
        Client::connect_with(&how).await.unwrap()
    }
}

/// Calls `method` (a full path from the access table) with an empty request; the code it
/// ends with (OK when the server accepted the call and replied or opened its stream).
async fn call(c: &mut Client, method: &str) -> Code {
    use tokio_stream::iter;
    let r: Result<(), tonic::Status> = match method {
        "/firl.v1.Skills/PutSkill" => c
            .skills
            .put_skill(iter([pb::PutSkillRequest::default()]))
            .await
            .map(drop),
        "/firl.v1.Skills/GetSkill" => c
            .skills
            .get_skill(pb::GetSkillRequest::default())
            .await
            .map(drop),
        "/firl.v1.Skills/ListSkills" => c
            .skills
            .list_skills(pb::ListSkillsRequest::default())
            .await
            .map(drop),
        "/firl.v1.Skills/ListSkillVersions" => c
            .skills
            .list_skill_versions(pb::ListSkillVersionsRequest::default())
            .await
            .map(drop),
        "/firl.v1.Skills/DeprecateSkillVersion" => c
            .skills
            .deprecate_skill_version(pb::DeprecateSkillVersionRequest::default())
            .await
            .map(drop),
        "/firl.v1.Tasks/CreateTask" => c
            .tasks
            .create_task(pb::CreateTaskRequest::default())
            .await
            .map(drop),
        "/firl.v1.Tasks/GetTask" => c
            .tasks
            .get_task(pb::GetTaskRequest::default())
            .await
            .map(drop),
        "/firl.v1.Tasks/ListTasks" => c
            .tasks
            .list_tasks(pb::ListTasksRequest::default())
            .await
            .map(drop),
        "/firl.v1.Tasks/UpdatePool" => c
            .tasks
            .update_pool(pb::UpdatePoolRequest::default())
            .await
            .map(drop),
        "/firl.v1.Tasks/GetController" => c
            .tasks
            .get_controller(pb::GetControllerRequest::default())
            .await
            .map(drop),
        "/firl.v1.Tasks/PromoteController" => c
            .tasks
            .promote_controller(pb::PromoteControllerRequest::default())
            .await
            .map(drop),
        "/firl.v1.Tasks/RollbackController" => c
            .tasks
            .rollback_controller(pb::RollbackControllerRequest::default())
            .await
            .map(drop),
        "/firl.v1.Tasks/SetRollout" => c
            .tasks
            .set_rollout(pb::SetRolloutRequest::default())
            .await
            .map(drop),
        "/firl.v1.Acting/ActSkill" => c
            .acting
            .act_skill(pb::ActSkillRequest::default())
            .await
            .map(drop),
        "/firl.v1.Tasks/SetFit" => c
            .tasks
            .set_fit(pb::SetFitRequest::default())
            .await
            .map(drop),
        "/firl.v1.Tasks/GetTaskStats" => c
            .tasks
            .get_task_stats(pb::GetTaskStatsRequest::default())
            .await
            .map(drop),
        "/firl.v1.Demonstrations/UploadDemonstration" => c
            .demos
            .upload_demonstration(iter([pb::UploadDemonstrationRequest::default()]))
            .await
            .map(drop),
        "/firl.v1.Demonstrations/ListDemonstrations" => c
            .demos
            .list_demonstrations(pb::ListDemonstrationsRequest::default())
            .await
            .map(drop),
        "/firl.v1.Demonstrations/DeleteDemonstration" => c
            .demos
            .delete_demonstration(pb::DeleteDemonstrationRequest::default())
            .await
            .map(drop),
        "/firl.v1.Fits/StartFit" => c
            .fits
            .start_fit(pb::StartFitRequest::default())
            .await
            .map(drop),
        "/firl.v1.Fits/GetJob" => c.fits.get_job(pb::GetJobRequest::default()).await.map(drop),
        "/firl.v1.Fits/ListJobs" => c
            .fits
            .list_jobs(pb::ListJobsRequest::default())
            .await
            .map(drop),
        "/firl.v1.Fits/WatchJob" => c
            .fits
            .watch_job(pb::GetJobRequest::default())
            .await
            .map(drop),
        "/firl.v1.Fits/CancelJob" => c
            .fits
            .cancel_job(pb::CancelJobRequest::default())
            .await
            .map(drop),
        "/firl.v1.Acting/Act" => c.acting.act(pb::ActRequest::default()).await.map(drop),
        "/firl.v1.Acting/ActBatch" => c
            .acting
            .act_batch(pb::ActBatchRequest::default())
            .await
            .map(drop),
        "/firl.v1.Acting/ActStream" => c
            .acting
            .act_stream(iter([pb::ActStreamRequest::default()]))
            .await
            .map(drop),
        "/firl.v1.Acting/ReportEpisode" => c
            .acting
            .report_episode(pb::ReportEpisodeRequest::default())
            .await
            .map(drop),
        "/firl.v1.Acting/Ping" => c.acting.ping(pb::PingRequest {}).await.map(drop),
        other => {
            panic!("no call for {other}: every method of the access table must be exercised here")
        }
    };
    r.map_or_else(|s| s.code(), |()| Code::Ok)
}

fn refused(code: Code) -> bool {
    matches!(code, Code::Unauthenticated | Code::PermissionDenied)
}

#[tokio::test]
async fn every_method_against_every_kind_of_caller() {
    let s = AuthServer::start(false).await;
    let unknown = format!("{}{}", tokens::TOKEN_PREFIX, "0".repeat(64));
    let mut callers: Vec<(String, Option<Role>, Client)> = vec![
        ("no token".into(), None, s.client(None).await),
        ("unknown token".into(), None, s.client(Some(&unknown)).await),
    ];
    for role in Role::ALL {
        callers.push((
            role.name().into(),
            Some(role),
            s.client(Some(s.token(role))).await,
        ));
    }
    let (mut calls, mut unexpected_accepts, mut wrong) = (0, 0, Vec::new());
    for (method, need) in METHOD_ROLES {
        for (who, role, client) in &mut callers {
            let code = call(client, method).await;
            calls += 1;
            let expected = match role {
                None => Some(Code::Unauthenticated),
                Some(r) if *r < need => Some(Code::PermissionDenied),
                Some(_) => None,
            };
            match expected {
                Some(e) if code != e => {
                    unexpected_accepts += usize::from(!refused(code));
                    wrong.push(format!("{method} as {who}: {code:?}, expected {e:?}"));
                }
                None if refused(code) => {
                    wrong.push(format!("{method} as {who}: refused with {code:?}"))
                }
                _ => {}
            }
        }
    }
    println!(
        "auth matrix: {} methods x {} callers = {calls} calls, {unexpected_accepts} unexpected accepts, {} wrong codes",
        METHOD_ROLES.len(),
        callers.len(),
        wrong.len()
    );
    assert_eq!(calls, METHOD_ROLES.len() * 5);
    assert_eq!(unexpected_accepts, 0, "{wrong:#?}");
    assert!(wrong.is_empty(), "{wrong:#?}");
    s.server.stop().await.unwrap();
}

#[tokio::test]
async fn refusals_explain_without_echoing_the_token_and_open_services_need_none() {
    let s = AuthServer::start(true).await;
    let mut anon = s.client(None).await;
    // Malformed headers: not a bearer token, an empty one.
    for header in ["Basic dXNlcjpwYXNz", "Bearer ", "Bearer"] {
        let mut req = tonic::Request::new(pb::PingRequest {});
        req.metadata_mut()
            .insert("authorization", header.parse().unwrap());
        let st = anon.acting.ping(req).await.unwrap_err();
        assert_eq!(st.code(), Code::Unauthenticated, "{header:?}");
        assert!(st.message().contains("authorization: "), "{}", st.message());
    }
    let st = anon.acting.ping(pb::PingRequest {}).await.unwrap_err();
    assert!(st.message().contains("Bearer <token>"), "{}", st.message());
    let guess = format!("{}{}", tokens::TOKEN_PREFIX, "ab".repeat(32));
    let st = s
        .client(Some(&guess))
        .await
        .acting
        .ping(pb::PingRequest {})
        .await
        .unwrap_err();
    assert_eq!(st.code(), Code::Unauthenticated);
    assert!(st.message().contains("unknown token") && !st.message().contains(&guess[5..]));
    // A known token of too low a role: names the method, the role needed and the label.
    let reader = s.token(Role::Reader);
    let mut rc = s.client(Some(reader)).await;
    let st = rc
        .skills
        .deprecate_skill_version(pb::DeprecateSkillVersionRequest::default())
        .await
        .unwrap_err();
    assert_eq!(st.code(), Code::PermissionDenied);
    let m = st.message();
    assert!(
        m.contains("DeprecateSkillVersion") && m.contains("operator") && m.contains("\"reader\""),
        "{m}"
    );
    assert!(!m.contains(&reader[5..]), "{m}");
    // The scheme is case-insensitive; the reader really reads.
    let mut req = tonic::Request::new(pb::ListSkillsRequest::default());
    req.metadata_mut()
        .insert("authorization", format!("bearer {reader}").parse().unwrap());
    let listed = anon.skills.list_skills(req).await.unwrap().into_inner();
    assert_eq!(listed.skills.len(), 6, "the built-in skills");
    // Health and reflection (v1 and v1alpha) answer without a token.
    let channel = tonic::transport::Endpoint::from_shared(s.url.clone())
        .unwrap()
        .connect()
        .await
        .unwrap();
    use tonic_health::pb::{
        HealthCheckRequest, health_check_response::ServingStatus, health_client::HealthClient,
    };
    for service in ["", "firl.v1.Skills"] {
        let reply = HealthClient::new(channel.clone())
            .check(HealthCheckRequest {
                service: service.into(),
            })
            .await
            .unwrap();
        assert_eq!(reply.into_inner().status(), ServingStatus::Serving);
    }
    {
        use tonic_reflection::pb::v1::{
            ServerReflectionRequest, server_reflection_client::ServerReflectionClient,
            server_reflection_request::MessageRequest,
        };
        let req = ServerReflectionRequest {
            host: String::new(),
            message_request: Some(MessageRequest::ListServices(String::new())),
        };
        let mut replies = ServerReflectionClient::new(channel.clone())
            .server_reflection_info(tokio_stream::iter([req]))
            .await
            .unwrap()
            .into_inner();
        let reply = replies.message().await.unwrap().unwrap();
        assert!(format!("{reply:?}").contains("firl.v1.Skills"));
    }
    {
        use tonic_reflection::pb::v1alpha::{
            ServerReflectionRequest, server_reflection_client::ServerReflectionClient,
            server_reflection_request::MessageRequest,
        };
        let req = ServerReflectionRequest {
            host: String::new(),
            message_request: Some(MessageRequest::ListServices(String::new())),
        };
        let mut replies = ServerReflectionClient::new(channel)
            .server_reflection_info(tokio_stream::iter([req]))
            .await
            .unwrap()
            .into_inner();
        let reply = replies.message().await.unwrap().unwrap();
        assert!(format!("{reply:?}").contains("firl.v1.Acting"));
    }
    drop((anon, rc));
    s.server.stop().await.unwrap();
}

#[tokio::test]
async fn quickstart_runs_with_an_instructor_token_and_not_without() {
    let s = AuthServer::start(true).await;
    let order = || vec![firl::env::Color::Red, firl::env::Color::Blue];
    let err = firl::client::quickstart(&Connect::new(&s.url), "qs", order(), 1, 0)
        .await
        .unwrap_err();
    assert!(
        format!("{err:#}").contains("Unauthenticated")
            || format!("{err:#}").contains("authorization"),
        "{err:#}"
    );
    let how = Connect::new(&s.url).token(s.token(Role::Instructor));
    let rate = firl::client::quickstart(&how, "qs", order(), 5, 0)
        .await
        .unwrap();
    assert!(rate > 0.0, "quickstart success {rate}");
    s.server.stop().await.unwrap();
}

fn serve_args(flags: &[&str]) -> firl::cli::ServeArgs {
    let argv = ["firl", "serve"].iter().chain(flags).copied();
    match clap::Parser::try_parse_from(argv).map(|c: firl::cli::Cli| c.command) {
        Ok(firl::cli::Command::Serve(args)) => args,
        other => panic!("{other:?}"),
    }
}

/// The check runs on the merged configuration, before anything binds (so this test binds
/// nothing).
#[test]
fn serve_refuses_a_non_loopback_address_without_auth_or_insecure() {
    let none = |_: &str| None;
    let any = ["--listen", "0.0.0.0:50051"];
    let err = firl::cli::serve_config(&serve_args(&any), none)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("refusing to listen on 0.0.0.0:50051 without authentication"),
        "{err}"
    );
    assert!(
        err.contains("--insecure") && err.contains("FIRL_TOKENS_FILE"),
        "{err}"
    );
    let err = firl::cli::serve_config(&serve_args(&["--listen", "[::]:50051"]), none).unwrap_err();
    assert!(err.to_string().contains("refusing"));
    let insecure =
        firl::cli::serve_config(&serve_args(&[any[0], any[1], "--insecure"]), none).unwrap();
    assert!(insecure.auth.insecure);
    let with_tokens = firl::cli::serve_config(
        &serve_args(&[any[0], any[1], "--tokens-file", "/etc/firl/tokens"]),
        none,
    )
    .unwrap();
    assert_eq!(
        with_tokens.auth.tokens_file.as_deref(),
        Some(std::path::Path::new("/etc/firl/tokens"))
    );
    // The variables do the same; the loopback default needs neither.
    let env = |k: &str| match k {
        "FIRL_LISTEN" => Some("0.0.0.0:50051".to_string()),
        "FIRL_TOKENS_FILE" => Some("/t".to_string()),
        _ => None,
    };
    firl::cli::serve_config(&serve_args(&[]), env).unwrap();
    let env_listen = |k: &str| (k == "FIRL_LISTEN").then(|| "0.0.0.0:50051".to_string());
    assert!(firl::cli::serve_config(&serve_args(&[]), env_listen).is_err());
    firl::cli::serve_config(&serve_args(&[]), none).unwrap();
}

/// deploy/Dockerfile listens on 0.0.0.0 with tokens on (its config validates, and would be
/// refused without the tokens file) and has a health check; the systemd unit requires tokens.
#[test]
fn the_deploy_files_keep_auth_on() {
    let docker = include_str!("../../deploy/Dockerfile");
    let env_line = docker
        .lines()
        .find(|l| l.starts_with("ENV FIRL_LISTEN="))
        .expect("the Dockerfile's ENV line");
    let vars: Vec<(String, String)> = env_line["ENV ".len()..]
        .split_whitespace()
        .map(|kv| {
            let (k, v) = kv.split_once('=').unwrap();
            (k.to_string(), v.to_string())
        })
        .collect();
    let lookup = |skip: &str| {
        let vars = vars.clone();
        let skip = skip.to_string();
        move |k: &str| {
            (k != skip)
                .then(|| vars.iter().find(|(n, _)| n == k).map(|(_, v)| v.clone()))
                .flatten()
        }
    };
    let cfg = firl::cli::serve_config(&serve_args(&[]), lookup("")).unwrap();
    assert!(!cfg.listen.ip().is_loopback());
    assert_eq!(
        cfg.auth.tokens_file.as_deref(),
        Some(std::path::Path::new("/etc/firl/tokens"))
    );
    assert!(firl::cli::serve_config(&serve_args(&[]), lookup("FIRL_TOKENS_FILE")).is_err());
    assert!(docker.contains("HEALTHCHECK") && docker.contains("\"health\""));
    let unit = include_str!("../../deploy/firl.service");
    assert!(unit.contains("Environment=FIRL_TOKENS_FILE=/etc/firl/tokens"));
}
