//! The fit report and the quality gate through the real server: a fit whose pool lacks a
//! stage's skill is refused with a reason naming the gap, and the live controller stays (also
//! for an automatic refit); forcing it makes it live and the report says so; thresholds out of
//! range are refused by field; the report survives a restart.

use super::service::{config, connect, paper_task_spec};
use firl::api::v1 as pb;
use firl::env::{Color, TaskSpec};
use firl::server::start;
use tonic::Code;

async fn controller(client: &mut firl::client::Client, task: &str) -> pb::Controller {
    client
        .tasks
        .get_controller(pb::GetControllerRequest {
            task: task.into(),
            version: 0,
        })
        .await
        .unwrap()
        .into_inner()
}

async fn live_version(client: &mut firl::client::Client, task: &str) -> u32 {
    client
        .tasks
        .get_task(pb::GetTaskRequest { name: task.into() })
        .await
        .unwrap()
        .into_inner()
        .controller_version
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_pool_without_a_stage_skill_is_refused_and_the_live_controller_stays() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&config(dir.path())).await.unwrap();
    let mut client = connect(server.addr).await;
    let spec = TaskSpec::open_doors(vec![Color::Red, Color::Blue, Color::Yellow]);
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
    client.upload_demo("doors", &demo, 5).await.unwrap();

    // The complete pool: the fit passes, and its report is stored with the controller.
    let job = client.fit("doors").await.unwrap();
    assert_eq!(job.state, pb::JobState::Succeeded as i32, "{}", job.error);
    let c1 = controller(&mut client, "doors").await;
    let report = c1.report.clone().expect("a fit keeps its report");
    let gate = report.gate.clone().unwrap();
    assert!(
        gate.passed && !gate.forced && gate.reasons.is_empty(),
        "{gate:?}"
    );
    assert_eq!(report.indicator, "discrete");
    let overall = report.overall.unwrap();
    assert_eq!(overall.steps as usize, demo.steps.len());
    assert_eq!(overall.decisive_agreement, 1.0);
    assert_eq!(report.demos.len(), 1);
    assert_eq!(
        report.stages.len(),
        3,
        "one stage per door: {:?}",
        report.stages
    );
    assert_eq!(
        report
            .stages
            .iter()
            .map(|s| s.best_skill.as_str())
            .collect::<Vec<_>>(),
        ["open-red", "open-blue", "open-yellow"]
    );
    assert_eq!(job.report.as_ref(), Some(&report));
    let (ok, _) = client
        .play("doors", &spec, 40, 3_000_000_000)
        .await
        .unwrap();
    assert!(ok >= 34, "{ok}/40 with the complete pool");

    // Removing blue's skill refits automatically; the gate refuses that fit, naming the
    // stage and what to do, and controller 1 keeps serving.
    let pool: Vec<pb::SkillRef> = paper_task_spec("x")
        .pool
        .into_iter()
        .filter(|r| r.name != "open-blue")
        .collect();
    client
        .tasks
        .update_pool(pb::UpdatePoolRequest {
            task: "doors".into(),
            pool,
        })
        .await
        .unwrap();
    let jobs = client
        .fits
        .list_jobs(pb::ListJobsRequest {
            task: "doors".into(),
        })
        .await
        .unwrap()
        .into_inner()
        .jobs;
    let refit = jobs.last().unwrap();
    assert_eq!(refit.trigger, "auto-refit");
    let refused = client.wait(&refit.id).await.unwrap();
    assert_eq!(refused.state, pb::JobState::Failed as i32, "{refused:?}");
    for needle in [
        "quality gate",
        "demonstration",
        "add or fix a skill",
        "Controller 1 stays live",
    ] {
        assert!(
            refused.error.contains(needle),
            "{needle:?} in {}",
            refused.error
        );
    }
    let refused_report = refused.report.clone().unwrap();
    let gate = refused_report.gate.unwrap();
    assert!(!gate.passed && !gate.forced, "{gate:?}");
    assert!(
        refused_report
            .stages
            .iter()
            .all(|s| s.best_skill != "open-blue"),
        "{:?}",
        refused_report.stages
    );
    assert_eq!(live_version(&mut client, "doors").await, 1);
    let (ok, versions) = client
        .play("doors", &spec, 20, 3_000_000_000)
        .await
        .unwrap();
    assert!(versions.iter().all(|&v| v == 1), "{versions:?}");
    assert!(ok >= 16, "{ok}/20 with controller 1 still live");

    // Forced, the same fit goes live, and its report says it was forced.
    let forced = client
        .fits
        .start_fit(pb::StartFitRequest {
            task: "doors".into(),
            force: true,
        })
        .await
        .unwrap()
        .into_inner();
    assert!(forced.force);
    let forced = client.wait(&forced.id).await.unwrap();
    assert_eq!(
        forced.state,
        pb::JobState::Succeeded as i32,
        "{}",
        forced.error
    );
    assert_eq!(forced.controller_version, 2);
    let c2 = controller(&mut client, "doors").await;
    let gate = c2.report.unwrap().gate.unwrap();
    assert!(
        !gate.passed && gate.forced && !gate.reasons.is_empty(),
        "{gate:?}"
    );

    // Thresholds outside their ranges are refused naming the field; nothing is stored.
    for (field, gate) in [
        (
            "spec.fit.gate.min_coverage",
            pb::QualityGate {
                min_coverage: Some(1.5),
                ..Default::default()
            },
        ),
        (
            "spec.fit.gate.min_stage_evidence",
            pb::QualityGate {
                min_stage_evidence: Some(f64::NAN),
                ..Default::default()
            },
        ),
        (
            "spec.fit.gate.min_decisive_agreement",
            pb::QualityGate {
                min_decisive_agreement: Some(-0.1),
                ..Default::default()
            },
        ),
    ] {
        let mut bad = paper_task_spec("bad");
        bad.fit = Some(pb::FitConfig {
            gate: Some(gate),
            ..Default::default()
        });
        let err = client
            .tasks
            .create_task(pb::CreateTaskRequest { spec: Some(bad) })
            .await
            .unwrap_err();
        assert_eq!(err.code(), Code::InvalidArgument, "{err:?}");
        assert!(err.message().starts_with(field), "{field}: {err:?}");
    }
    let tasks = client
        .tasks
        .list_tasks(pb::ListTasksRequest::default())
        .await
        .unwrap()
        .into_inner()
        .tasks;
    assert_eq!(tasks.len(), 1);

    // Thresholds a task sets are kept, and a fit is judged by them: with every check
    // switched off, the pool with the gap passes.
    let mut lax = paper_task_spec("lax");
    lax.pool.retain(|r| r.name != "open-blue");
    lax.auto_refit = false;
    lax.fit = Some(pb::FitConfig {
        gate: Some(pb::QualityGate {
            min_stage_evidence: Some(-10.0),
            min_coverage: Some(0.0),
            min_decisive_agreement: Some(0.0),
            min_agreement: Some(0.0),
        }),
        ..Default::default()
    });
    let created = client
        .tasks
        .create_task(pb::CreateTaskRequest { spec: Some(lax) })
        .await
        .unwrap()
        .into_inner();
    let g = created.spec.unwrap().fit.unwrap().gate.unwrap();
    assert_eq!(
        (
            g.min_stage_evidence,
            g.min_coverage,
            g.min_decisive_agreement,
            g.min_agreement
        ),
        (Some(-10.0), Some(0.0), Some(0.0), Some(0.0))
    );
    client.upload_demo("lax", &demo, 5).await.unwrap();
    let lax_job = client.fit("lax").await.unwrap();
    assert_eq!(
        lax_job.state,
        pb::JobState::Succeeded as i32,
        "{}",
        lax_job.error
    );
    server.stop().await.unwrap();

    // After a restart the reports are read back as they were stored.
    let server = start(&config(dir.path())).await.unwrap();
    let mut client = connect(server.addr).await;
    let again = client
        .tasks
        .get_controller(pb::GetControllerRequest {
            task: "doors".into(),
            version: 1,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(again.report, c1.report);
    let job = client
        .fits
        .get_job(pb::GetJobRequest {
            id: refit.id.clone(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(job.report, refused.report);
    server.stop().await.unwrap();
}

/// The committed unseen-cell pool, loaded.
fn unseen_cell_skills() -> Vec<firl::policy::Skill> {
    firl::server::builtin::BuiltinPool::UnseenCells
        .packages()
        .unwrap()
        .into_iter()
        .map(|p| firl::policy::Skill::new(p).unwrap())
        .collect()
}

/// Two demonstrations, the second without a reward: the paper's `L'` fits on both, but not
/// on the second alone, so only the first gets a leave-one-out figure (the second's fit
/// without the first has nothing to learn from), and the fit itself succeeds.
#[test]
fn leave_one_out_skips_a_demonstration_whose_others_cannot_be_fitted() {
    use firl::learn::firl::{FirlOptions, agent::fit_model};
    use firl::policy::Skill;
    let pool = unseen_cell_skills();
    let refs: Vec<&Skill> = pool.iter().collect();
    let spec = TaskSpec::open_doors(vec![Color::Red, Color::Blue, Color::Yellow]);
    let demos = firl::demo::record_with_instructor(&spec, 2, 2_000_000_000).demonstrations;
    let first = demos[0].steps.clone();
    let mut second = demos[1].steps.clone();
    second.iter_mut().for_each(|s| s.reward = 0.0);
    let model = fit_model(&refs, &[&first, &second], &FirlOptions::default()).unwrap();
    let q = &model.quality;
    assert_eq!(q.demos.len(), 2);
    assert!(
        q.demos[0].leave_one_out_agreement.is_none(),
        "{:?}",
        q.demos
    );
    let second_loo = q.demos[1]
        .leave_one_out_agreement
        .expect("fitted on the first");
    assert!((0.0..=1.0).contains(&second_loo));
    assert_eq!(q.leave_one_out_agreement, Some(second_loo));
}

/// Fits run per `fit_model` call (each starts at epoch 0) and the report it gives, for
/// `count` instructor demonstrations of the 3-door task.
fn fits_and_report(count: usize) -> (usize, firl::learn::firl::quality::FitQuality) {
    use firl::learn::firl::{FirlOptions, agent::fit_model_with};
    use firl::policy::Skill;
    let pool = unseen_cell_skills();
    let refs: Vec<&Skill> = pool.iter().collect();
    let spec = TaskSpec::open_doors(vec![Color::Red, Color::Blue, Color::Yellow]);
    let demos = firl::demo::record_with_instructor(&spec, count, 7).demonstrations;
    let steps: Vec<&[firl::demo::DemoStep]> = demos.iter().map(|d| d.steps.as_slice()).collect();
    let mut fits = 0;
    let model = fit_model_with(&refs, &steps, &FirlOptions::default(), &mut |p| {
        fits += usize::from(p.epoch == 0);
        true
    })
    .unwrap();
    (fits, model.quality)
}

/// Up to five demonstrations each is held out alone (n + 1 fits); beyond five, in five folds
/// (6 fits), so a task's fit costs a bounded number of passes over its steps. Every
/// demonstration still gets its held-out figure, and the overall one is their step-weighted
/// mean.
#[test]
fn held_out_fits_are_leave_one_out_up_to_five_demonstrations_then_five_folds() {
    let (fits, q) = fits_and_report(3);
    assert_eq!(fits, 4);
    assert!(q.demos.iter().all(|d| d.leave_one_out_agreement.is_some()));
    let (fits, q) = fits_and_report(12);
    assert_eq!(
        fits,
        6,
        "1 fit and {} held-out folds",
        firl::learn::firl::agent::MAX_HELD_OUT_FOLDS
    );
    assert_eq!(q.demos.len(), 12);
    let (mut agree, mut steps) = (0.0, 0.0);
    for d in &q.demos {
        let a = d
            .leave_one_out_agreement
            .expect("every demonstration is held out once");
        assert!((0.0..=1.0).contains(&a), "{a}");
        agree += a * f64::from(d.steps);
        steps += f64::from(d.steps);
    }
    let overall = q.leave_one_out_agreement.unwrap();
    assert!(
        (overall - agree / steps).abs() < 1e-9,
        "{overall} vs {}",
        agree / steps
    );
}
