//! Issue 19 part 5 (safe promotion): real grid episodes through ActStream, their outcomes
//! reported by the client. In a canary rollout a better candidate is promoted by the rule
//! and a deliberately worse one (fitted on the wrong door order, forced past the gate) is
//! rolled back within the rule's budget while the live version keeps serving; in a shadow
//! rollout the candidate's agreement is counted and the operator promotes and rolls back.

use super::service::{config, connect, paper_task_spec};
use firl::api::v1 as pb;
use firl::client::Client;
use firl::env::{Color, TaskSpec};
use firl::server::start;

const TASK: &str = "doors";

fn order() -> TaskSpec {
    TaskSpec::open_doors(vec![Color::Red, Color::Blue])
}

/// Replaces the task's demonstrations with one instructor demonstration of `spec` and
/// fits (forced: the gate's verdict does not matter here); returns the new version.
async fn fit_on(client: &mut Client, spec: &TaskSpec, seed: u64) -> u32 {
    let old = client
        .demos
        .list_demonstrations(pb::ListDemonstrationsRequest { task: TASK.into() })
        .await
        .unwrap()
        .into_inner()
        .demonstrations;
    for d in old {
        client
            .demos
            .delete_demonstration(pb::DeleteDemonstrationRequest {
                task: TASK.into(),
                id: d.id,
            })
            .await
            .unwrap();
    }
    let demo = firl::demo::record_with_instructor(spec, 1, seed)
        .demonstrations
        .remove(0);
    client.upload_demo(TASK, &demo, 16).await.unwrap();
    let job = client
        .fits
        .start_fit(pb::StartFitRequest {
            task: TASK.into(),
            force: true,
        })
        .await
        .unwrap()
        .into_inner();
    let job = client.wait(&job.id).await.unwrap();
    assert_eq!(job.state, pb::JobState::Succeeded as i32, "{job:?}");
    job.controller_version
}

async fn task(client: &mut Client) -> pb::Task {
    client
        .tasks
        .get_task(pb::GetTaskRequest { name: TASK.into() })
        .await
        .unwrap()
        .into_inner()
}

async fn version_stats(client: &mut Client) -> Vec<pb::VersionStats> {
    client
        .tasks
        .get_task_stats(pb::GetTaskStatsRequest { task: TASK.into() })
        .await
        .unwrap()
        .into_inner()
        .versions
}

/// Plays real episodes in sessions of 5 until the candidate is decided; returns the
/// per-version (episodes, successes) the client saw.
async fn play_until_decided(
    client: &mut Client,
    seed: &mut u64,
    budget: usize,
) -> std::collections::BTreeMap<u32, (usize, usize)> {
    let mut seen = std::collections::BTreeMap::new();
    let mut played = 0;
    while task(client).await.candidate_version != 0 {
        assert!(
            played < budget,
            "undecided after {played} episodes: {seen:?}"
        );
        for _ in 0..5 {
            let (ok, versions) = client.play(TASK, &order(), 1, *seed).await.unwrap();
            *seed += 1;
            let e = seen.entry(versions[0]).or_insert((0, 0));
            e.0 += 1;
            e.1 += ok;
        }
        played += 5;
    }
    seen
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn canary_promotes_a_better_candidate_and_rolls_back_a_worse_one() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&config(dir.path())).await.unwrap();
    let mut client = connect(server.addr).await;
    client
        .tasks
        .create_task(pb::CreateTaskRequest {
            spec: Some(pb::TaskSpec {
                auto_refit: false,
                rollout: Some(pb::RolloutPolicy {
                    mode: pb::RolloutMode::Canary as i32,
                    canary_share: Some(0.5),
                    min_episodes: Some(10),
                    max_episodes: Some(60),
                    margin: Some(0.05),
                }),
                ..paper_task_spec(TASK)
            }),
        })
        .await
        .unwrap();
    // Version 1, the first, goes live at once: fitted on the wrong door order, it fails.
    let wrong = TaskSpec::open_doors(vec![Color::Blue, Color::Red]);
    assert_eq!(fit_on(&mut client, &wrong, 5).await, 1);
    assert_eq!(task(&mut client).await.controller_version, 1);
    // Version 2, fitted on the right order, is the candidate for half the new episodes.
    assert_eq!(fit_on(&mut client, &order(), 2_000_000_000).await, 2);
    let t = task(&mut client).await;
    assert_eq!((t.controller_version, t.candidate_version), (1, 2));
    let mut seed = 4_000_000_000;
    let seen = play_until_decided(&mut client, &mut seed, 200).await;
    let t = task(&mut client).await;
    let promoted = t.decisions.last().unwrap();
    println!("better candidate: episodes seen {seen:?}; {promoted:?}");
    assert_eq!(t.controller_version, 2, "{:?}", t.decisions);
    assert_eq!(
        (promoted.kind.as_str(), promoted.by.as_str()),
        ("promoted", "rule")
    );
    assert!(
        promoted.reason.starts_with("not worse"),
        "{}",
        promoted.reason
    );
    assert!(seen[&2].1 * 10 >= seen[&2].0 * 9, "{seen:?}");

    // Version 3 is forced past the gate on the wrong order again: rolled back by the rule
    // (clearly worse) within its budget; every episode meanwhile got version 2 or 3, and
    // version 2 kept succeeding.
    assert_eq!(fit_on(&mut client, &wrong, 6).await, 3);
    let t = task(&mut client).await;
    assert_eq!((t.controller_version, t.candidate_version), (2, 3));
    let seen = play_until_decided(&mut client, &mut seed, 60).await;
    let t = task(&mut client).await;
    let rolled = t.decisions.last().unwrap();
    println!("worse candidate: episodes seen {seen:?}; {rolled:?}");
    assert_eq!(t.controller_version, 2);
    assert_eq!(t.rejected_versions, vec![3]);
    assert_eq!(
        (rolled.kind.as_str(), rolled.by.as_str()),
        ("rolled_back", "rule")
    );
    assert!(
        rolled.reason.starts_with("clearly worse"),
        "{}",
        rolled.reason
    );
    assert!(seen.keys().all(|v| [2, 3].contains(v)), "{seen:?}");
    assert!(seen[&3].0 <= 60 && seen[&3].1 * 2 < seen[&3].0, "{seen:?}");
    assert!(seen[&2].1 * 10 >= seen[&2].0 * 9, "{seen:?}");
    // After the rollback every new episode acts with version 2.
    let (ok, versions) = client.play(TASK, &order(), 10, seed).await.unwrap();
    assert!(
        versions.iter().all(|&v| v == 2) && ok >= 9,
        "{ok} {versions:?}"
    );
    let roles: Vec<(u32, String)> = version_stats(&mut client)
        .await
        .into_iter()
        .map(|v| (v.version, v.role))
        .collect();
    assert_eq!(
        roles,
        vec![
            (1, "retired".into()),
            (2, "live".into()),
            (3, "rejected".into())
        ]
    );

    // Shadow: version 4 (the right order, same demonstration and seed as version 2) decides
    // beside version 2 on every live step and agrees on all of them; only version 2 acts.
    client
        .tasks
        .set_rollout(pb::SetRolloutRequest {
            task: TASK.into(),
            rollout: Some(pb::RolloutPolicy {
                mode: pb::RolloutMode::Shadow as i32,
                ..Default::default()
            }),
        })
        .await
        .unwrap();
    assert_eq!(fit_on(&mut client, &order(), 2_000_000_000).await, 4);
    let (ok, versions) = client.play(TASK, &order(), 5, seed).await.unwrap();
    assert!(
        versions.iter().all(|&v| v == 2) && ok >= 4,
        "{ok} {versions:?}"
    );
    let stats = version_stats(&mut client).await;
    let (live, shadow) = (stats[1].stats.unwrap(), stats[3].stats.unwrap());
    assert_eq!(stats[3].role, "candidate");
    assert_eq!(shadow.episodes, 0);
    assert!(shadow.shadow_steps >= 5, "{shadow:?}");
    assert_eq!(shadow.shadow_agreed, shadow.shadow_steps, "{shadow:?}");
    assert!(live.episodes >= 15);
    // The operator promotes it, then rolls back to version 2 (4 is rejected).
    let t = client
        .tasks
        .promote_controller(pb::PromoteControllerRequest {
            task: TASK.into(),
            version: 0,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!((t.controller_version, t.candidate_version), (4, 0));
    assert!(
        t.decisions
            .last()
            .unwrap()
            .reason
            .contains("shadow agreement 100.0%")
    );
    let t = client
        .tasks
        .rollback_controller(pb::RollbackControllerRequest {
            task: TASK.into(),
            to_version: 2,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(t.controller_version, 2);
    assert_eq!(t.rejected_versions, vec![3, 4]);
    let kinds: Vec<&str> = t.decisions.iter().map(|d| d.kind.as_str()).collect();
    assert_eq!(
        kinds,
        [
            "candidate",
            "promoted",
            "candidate",
            "rolled_back",
            "candidate",
            "promoted",
            "rolled_back",
            "promoted"
        ]
    );
    server.stop().await.unwrap();
}
