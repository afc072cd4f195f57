//! A new version of a skill that reads or acts otherwise than the one tasks follow is refused
//! unless the client says it means a breaking change; then the tasks that follow the skill are
//! pinned to the version they use, and say why.

use super::service::{config, connect, memory_skill, paper_task_spec, put_skill};
use firl::api::v1 as pb;
use firl::env::memory::MemoryInputs;
use firl::server::start;
use tonic::Code;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_breaking_version_is_refused_unless_declared_and_then_pins_followers() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(dir.path());
    cfg.builtin_pool = firl::server::builtin::BuiltinPool::Memoryless;
    let server = start(&cfg).await.unwrap();
    let mut client = connect(server.addr).await;
    // The memoryless built-in pool (147 values) is seeded; this task follows it.
    let task = client
        .tasks
        .create_task(pb::CreateTaskRequest {
            spec: Some(paper_task_spec("follows")),
        })
        .await
        .unwrap()
        .into_inner();
    assert!(task.spec.unwrap().pool.iter().all(|r| r.version == 0));
    let versions = |client: &mut firl::client::Client| {
        let mut c = client.skills.clone();
        async move {
            c.list_skill_versions(pb::ListSkillVersionsRequest {
                name: "open-red".into(),
            })
            .await
            .unwrap()
            .into_inner()
            .versions
            .len()
        }
    };
    assert_eq!(versions(&mut client).await, 1);

    // skills/unseen/red uploaded as open-red: it reads the door memory and unseen cells too.
    let (mut manifest, bytes) = memory_skill(MemoryInputs::DoorsAndUnseen, "red");
    manifest.name = "open-red".into();
    let err = put_skill(&mut client, manifest.clone(), &bytes)
        .await
        .unwrap_err();
    assert_eq!(err.code(), Code::FailedPrecondition, "{err:?}");
    let msg = err.message();
    assert!(
        msg.contains("manifest: skill \"open-red\" v1 reads")
            && msg.contains("minigrid-egocentric")
            && msg.contains("minigrid-egocentric+door-memory+unseen-cells")
            && msg.contains("manifest.breaking_change")
            && msg.contains("firl skill put --breaking-change"),
        "{msg}"
    );
    assert_eq!(versions(&mut client).await, 1, "nothing stored");

    // Declared as a breaking change: stored as v2, and the following task is pinned to v1.
    manifest.breaking_change = true;
    let v2 = put_skill(&mut client, manifest, &bytes).await.unwrap();
    assert_eq!(v2.version, 2);
    let task = client
        .tasks
        .get_task(pb::GetTaskRequest {
            name: "follows".into(),
        })
        .await
        .unwrap()
        .into_inner();
    let pool = task.spec.as_ref().unwrap().pool.clone();
    let red = pool.iter().position(|r| r.name == "open-red").unwrap();
    assert_eq!(pool[red].version, 1);
    assert!(
        pool.iter()
            .filter(|r| r.name != "open-red")
            .all(|r| r.version == 0),
        "{pool:?}"
    );
    assert_eq!(task.notices.len(), 1, "{:?}", task.notices);
    assert!(
        task.notices[0].contains(&format!("pool[{red}]: pinned open-red to v1"))
            && task.notices[0].contains("v2 is a breaking change"),
        "{:?}",
        task.notices
    );
    // No refit was started for the pinned task.
    let jobs = client
        .fits
        .list_jobs(pb::ListJobsRequest {
            task: "follows".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert!(jobs.jobs.is_empty(), "{jobs:?}");
    // A compatible v3 (the v2 spec again) needs no flag, and the pinned task stays on v1.
    let (mut same, bytes) = memory_skill(MemoryInputs::DoorsAndUnseen, "red");
    same.name = "open-red".into();
    same.description = "the same skill again".into();
    assert_eq!(
        put_skill(&mut client, same, &bytes).await.unwrap().version,
        3
    );
    let task = client
        .tasks
        .get_task(pb::GetTaskRequest {
            name: "follows".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(task.spec.unwrap().pool[red].version, 1);
    assert_eq!(task.notices.len(), 1);
    server.stop().await.unwrap();
}

/// A new version carries its labels when it names none (a label-filtered pool lost it),
/// ListSkills shows the current version, not a deprecated latest one, and an identical
/// re-upload answers the stored version instead of making a new one.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn versions_keep_labels_list_the_current_one_and_identical_uploads_are_one_version() {
    use super::trust::tiny_skill;
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(dir.path());
    cfg.seed_builtin_skills = false;
    let server = start(&cfg).await.unwrap();
    let mut client = connect(server.addr).await;
    let (mut first, bytes) = tiny_skill("s", 1);
    first.labels = [("team".to_string(), "arm".to_string())].into();
    let v1 = put_skill(&mut client, first.clone(), &bytes).await.unwrap();
    assert_eq!(v1.version, 1);
    let again = put_skill(&mut client, first.clone(), &bytes).await.unwrap();
    assert_eq!(
        again.version, 1,
        "an identical upload is the stored version"
    );
    let (second, bytes2) = tiny_skill("s", 2);
    assert!(second.labels.is_empty());
    let v2 = put_skill(&mut client, second, &bytes2).await.unwrap();
    assert_eq!(v2.version, 2);
    assert_eq!(v2.labels, first.labels, "labels carry over");
    let listed = |client: &mut firl::client::Client| {
        let mut c = client.skills.clone();
        async move {
            c.list_skills(pb::ListSkillsRequest {
                label_filter: [("team".to_string(), "arm".to_string())].into(),
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner()
            .skills
            .iter()
            .map(|s| (s.name.clone(), s.version))
            .collect::<Vec<_>>()
        }
    };
    assert_eq!(listed(&mut client).await, [("s".to_string(), 2)]);
    client
        .skills
        .deprecate_skill_version(pb::DeprecateSkillVersionRequest {
            name: "s".into(),
            version: 2,
        })
        .await
        .unwrap();
    assert_eq!(
        listed(&mut client).await,
        [("s".to_string(), 1)],
        "the current version"
    );
    server.stop().await.unwrap();
}
