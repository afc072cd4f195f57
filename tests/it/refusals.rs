//! Issue 20 ("Trust, second round"): inputs that used to be stored or to reach a fit are
//! refused naming their field, and nothing is stored (through the real server and client).

use super::service::{config, connect, put_skill};
use super::trust::tiny_skill;
use firl::api::v1 as pb;
use firl::client::Client;
use firl::server::{Running, start};
use tonic::Code;

async fn server(dir: &std::path::Path) -> (Running, Client) {
    let mut cfg = config(dir);
    cfg.seed_builtin_skills = false;
    let server = start(&cfg).await.unwrap();
    let client = connect(server.addr).await;
    (server, client)
}

fn refused<T: std::fmt::Debug>(r: Result<T, tonic::Status>, field: &str) -> String {
    let s = r.expect_err(field);
    assert_eq!(s.code(), Code::InvalidArgument, "{field}: {s:?}");
    assert!(
        s.message().contains(field),
        "{:?} should name {field}",
        s.message()
    );
    s.message().to_string()
}

pub(super) fn minimal_task(name: &str, skill: &str, fit: Option<pb::FitConfig>) -> pb::TaskSpec {
    pb::TaskSpec {
        name: name.into(),
        description: String::new(),
        pool: vec![pb::SkillRef {
            name: skill.into(),
            version: 0,
        }],
        observation: Some(pb::ObservationSelection {
            kind: Some(pb::observation_selection::Kind::Minimal(true)),
        }),
        fit,
        auto_refit: false,
        rollout: None,
        learn_from_corrections: false,
    }
}

async fn task_count(client: &mut Client) -> usize {
    client
        .tasks
        .list_tasks(pb::ListTasksRequest::default())
        .await
        .unwrap()
        .into_inner()
        .tasks
        .len()
}

/// Item 6 and 11: a controller's depth, width and weight count, the learning rate, the epoch
/// count and epsilon have documented ranges; `hidden = [64] * 10000` or a learning rate of
/// 1e38 used to be accepted and fitted.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fit_settings_outside_their_ranges_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (server, mut client) = server(dir.path()).await;
    let (manifest, bytes) = tiny_skill("s", 1);
    put_skill(&mut client, manifest, &bytes).await.unwrap();
    let fit = |f: &dyn Fn(&mut pb::FitConfig)| {
        let mut c = pb::FitConfig::default();
        f(&mut c);
        Some(c)
    };
    let cases: Vec<(&str, Option<pb::FitConfig>)> = vec![
        ("spec.fit.hidden", fit(&|c| c.hidden = vec![64; 10_000])),
        ("spec.fit.hidden", fit(&|c| c.hidden = vec![4096; 64])),
        ("spec.fit.hidden", fit(&|c| c.hidden = vec![4096, 4096])),
        ("spec.fit.hidden[1]", fit(&|c| c.hidden = vec![8, 0])),
        ("spec.fit.hidden[0]", fit(&|c| c.hidden = vec![5000])),
        ("spec.fit.learning_rate", fit(&|c| c.learning_rate = 1e38)),
        ("spec.fit.learning_rate", fit(&|c| c.learning_rate = -0.1)),
        (
            "spec.fit.learning_rate",
            fit(&|c| c.learning_rate = f64::NAN),
        ),
        ("spec.fit.max_epochs", fit(&|c| c.max_epochs = 1_000_000)),
        (
            "spec.fit.action_epsilon",
            fit(&|c| c.action_epsilon = f32::INFINITY),
        ),
        ("spec.fit.action_epsilon", fit(&|c| c.action_epsilon = 3e38)),
    ];
    for (i, (field, fit)) in cases.into_iter().enumerate() {
        let spec = minimal_task(&format!("t{i}"), "s", fit);
        let msg = refused(
            client
                .tasks
                .create_task(pb::CreateTaskRequest { spec: Some(spec) })
                .await,
            field,
        );
        println!("{field}: {msg}");
    }
    assert_eq!(task_count(&mut client).await, 0);
    // The edges are accepted.
    let edge = fit(&|c| {
        c.hidden = vec![2048, 2048];
        c.learning_rate = 1.0;
        c.max_epochs = 100_000;
    });
    client
        .tasks
        .create_task(pb::CreateTaskRequest {
            spec: Some(minimal_task("edge", "s", edge)),
        })
        .await
        .unwrap();
    server.stop().await.unwrap();
}
