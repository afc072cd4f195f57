//! Two replicas of one etcd library, each with its own session lease: a fit's claim fences
//! what its run stores, a cancel another replica stored is never overwritten, new versions
//! are never rewritten, and rollout decisions have one elected leader that another replica
//! replaces when it goes.

use super::etcd::{Backend, Place};
use super::store_format::samples;
use firl::records::{JobRecord, JobStateRecord, now_ms};
use std::time::{Duration, Instant};

fn running_job(id: u64) -> JobRecord {
    JobRecord {
        id,
        task: "automatic".into(),
        state: JobStateRecord::Running,
        epoch: 0,
        loss: 0.0,
        controller_version: 0,
        error: String::new(),
        trigger: "test".into(),
        created_ms: now_ms(),
        finished_ms: 0,
        force: false,
        report: None,
    }
}

/// Deletes a key of the library straight in etcd (what a lapsed lease does to a claim).
fn delete_in_etcd(place: &Place, rest: &str) {
    let options = place.etcd.clone().unwrap();
    let key = format!("{}/{rest}", options.prefix);
    tokio::runtime::Runtime::new().unwrap().block_on(async {
        let mut c = etcd_client::Client::connect(options.endpoints, None)
            .await
            .unwrap();
        assert_eq!(c.delete(key, None).await.unwrap().deleted(), 1);
    });
}

#[test]
fn a_run_whose_claim_lapsed_stores_neither_its_end_nor_its_controller() {
    let place = Place::new(Backend::Etcd);
    let (a, b) = (place.open().unwrap(), place.open().unwrap());
    let id = a.next_job_id().unwrap();
    a.put_job(&running_job(id)).unwrap();
    let claim = a.claim_job(id).unwrap().expect("a claims the job");
    assert!(
        b.claim_job(id).unwrap().is_none(),
        "b must not run a claimed job"
    );
    let mut progress = running_job(id);
    progress.epoch = 3;
    assert!(a.put_claimed_job(&progress, &claim).unwrap());

    delete_in_etcd(&place, &format!("claims/jobs/{id:020}"));
    assert!(!a.claim_holds(&claim).unwrap());
    let mut end = running_job(id);
    end.state = JobStateRecord::Succeeded;
    assert!(
        !a.put_claimed_job(&end, &claim).unwrap(),
        "a lapsed claim ends nothing"
    );
    let mut controller = samples::controllers().remove(0);
    controller.job_id = id;
    let refused = a.put_controller(&controller).unwrap_err();
    assert!(
        refused.to_string().contains("lost its claim"),
        "{refused:#}"
    );
    assert!(
        !a.has_controller(&controller.task, controller.version)
            .unwrap()
    );

    // Another replica takes the job over; its run stores what it fitted.
    let taken = b.claim_job(id).unwrap().expect("b takes the job over");
    b.put_controller(&controller).unwrap();
    assert!(b.put_claimed_job(&end, &taken).unwrap());
    assert_eq!(b.job(id).unwrap().unwrap().state, JobStateRecord::Succeeded);
    assert_eq!(
        a.job(id).unwrap().unwrap().epoch,
        0,
        "a's progress was not written last"
    );
}

#[test]
fn a_cancel_another_replica_stored_is_never_overwritten_by_the_runs_end() {
    let place = Place::new(Backend::Etcd);
    let (a, b) = (place.open().unwrap(), place.open().unwrap());
    let id = a.next_job_id().unwrap();
    a.put_job(&running_job(id)).unwrap();
    let claim = a.claim_job(id).unwrap().unwrap();
    let mut cancelled = running_job(id);
    cancelled.state = JobStateRecord::Cancelled;
    b.put_job(&cancelled).unwrap();
    let mut end = running_job(id);
    end.state = JobStateRecord::Succeeded;
    assert!(!a.put_claimed_job(&end, &claim).unwrap());
    assert_eq!(b.job(id).unwrap().unwrap().state, JobStateRecord::Cancelled);
}

#[test]
fn a_controller_version_is_stored_once_on_both_backends() {
    for backend in [Backend::Sled, Backend::Etcd] {
        let place = Place::new(backend);
        let store = place.open().unwrap();
        let mut c = samples::controllers().remove(0);
        c.job_id = 0;
        store.put_controller(&c).unwrap();
        let mut other = c.clone();
        other.final_loss += 1.0;
        let refused = store.put_controller(&other).unwrap_err();
        assert!(
            refused.to_string().contains("exists already"),
            "{backend:?}: {refused}"
        );
        assert_eq!(
            store.controller(&c.task, c.version).unwrap().unwrap(),
            c,
            "{backend:?}"
        );
    }
}

#[test]
fn one_replica_leads_rollout_decisions_and_another_takes_over_when_it_goes() {
    let place = Place::new(Backend::Etcd);
    let (a, b) = (place.open().unwrap(), place.open().unwrap());
    let leaders = [a.leads_rollouts(), b.leads_rollouts()];
    assert_eq!(leaders, [true, false], "the first to open leads, alone");
    // The leader's process goes: its lease lapses (10 s), and b's campaign wins.
    drop(a);
    let started = Instant::now();
    while !b.leads_rollouts() {
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "no replica took the leadership over"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let c = place.open().unwrap();
    assert!(!c.leads_rollouts());
    assert!(b.leads_rollouts());
}
