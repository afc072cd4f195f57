//! One fit's run: claimed (on a shared library, under the replica's lease), run on the
//! blocking pool with its progress, cancel and time limit checked between epochs, and its end
//! settled and stored durably; a panic ends it FAILED with the panic's message.

use super::{AUTO_REFIT, Jobs};
use crate::records::{JobRecord, JobStateRecord, now_ms};
use crate::service::{FitOutcome, ServiceError, ServiceResult};
use crate::store::JobClaim;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use tokio::sync::watch;

/// How often a fit on a shared library stores its progress for other replicas' watchers.
const SHARED_PROGRESS_EVERY: std::time::Duration = std::time::Duration::from_millis(500);

/// How long a run's end is tried again while the shared store is unreachable: past its
/// session lease (10 s) the claim is gone and another replica takes the job over anyway.
const END_RETRY_FOR: std::time::Duration = std::time::Duration::from_secs(12);

/// Whether `e` is the shared store being unreachable (it may answer a moment later).
fn store_unavailable(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        matches!(
            c.downcast_ref::<crate::store::StoreError>(),
            Some(crate::store::StoreError::Unavailable(_))
        )
    })
}

impl Jobs {
    pub(super) fn spawn(self: &Arc<Self>, job: JobRecord) {
        let this = self.clone();
        let cancel = Arc::new(AtomicBool::new(false));
        self.cancels
            .lock()
            .expect("lock")
            .insert(job.id, cancel.clone());
        // A job queued while shutting down (an auto-refit) is stored queued: it runs at the
        // next start. (`shutdown` sets `stopping` before it reads the flags.)
        if self.stopping.load(Ordering::SeqCst) {
            cancel.store(true, Ordering::SeqCst);
        }
        self.watchers
            .lock()
            .expect("lock")
            .entry(job.id)
            .or_insert_with(|| watch::channel(job.clone()).0);
        tokio::spawn(async move {
            let Ok(_slot) = this.slots.clone().acquire_owned().await else {
                return;
            };
            let _running = this.running.clone().read_owned().await;
            let id = job.id;
            let lib = this.lib.clone();
            let ran = match tokio::task::spawn_blocking(move || lib.store.claim_job(id)).await {
                Ok(Ok(Some(claim))) => {
                    if let Err(e) = this.run(job, cancel, Arc::new(claim)).await {
                        tracing::error!(job = id, error = %e, "fit job could not record its result");
                    }
                    true
                }
                Ok(Ok(None)) => {
                    tracing::debug!(job = id, "another replica runs this fit");
                    false
                }
                Ok(Err(e)) => {
                    tracing::warn!(job = id, error = %format!("{e:#}"), "could not claim the fit; it stays queued for a later try");
                    false
                }
                Err(e) => {
                    tracing::error!(job = id, error = %e, "claiming the fit panicked");
                    false
                }
            };
            this.cancels.lock().expect("lock").remove(&id);
            if !ran {
                // Watchers here follow the replica that runs it (`stored_job_changed`).
                return;
            }
            // Dropping the sender ends every watcher; they report the stored final state.
            this.watchers.lock().expect("lock").remove(&id);
        });
    }

    async fn run(
        self: &Arc<Self>,
        mut job: JobRecord,
        cancel: Arc<AtomicBool>,
        claim: Arc<JobClaim>,
    ) -> ServiceResult<()> {
        // Cancelled, or ended by another replica, before it could start here.
        if cancel.load(Ordering::SeqCst) || self.get(job.id)?.state.is_final() {
            return Ok(());
        }
        job.state = JobStateRecord::Running;
        if !self.save_claimed(&job, &claim).await? {
            return Ok(());
        }
        if job.trigger == AUTO_REFIT && self.lib.store.is_shared() {
            self.lib.store.refit_started(&job.task, job.id)?;
        }
        let span = tracing::info_span!("fit", job = job.id, task = %job.task);
        let (lib, task, id, force) = (self.lib.clone(), job.task.clone(), job.id, job.force);
        let progress = self.watchers.lock().expect("lock").get(&id).cloned();
        let base = job.clone();
        let flag = cancel.clone();
        let started = std::time::Instant::now();
        let budget = match self.lib.limits.max_fit_seconds {
            0 => None,
            s => Some(std::time::Duration::from_secs(s)),
        };
        let over_budget = Arc::new(AtomicBool::new(false));
        let over = over_budget.clone();
        let held = claim.clone();
        let lost_claim = Arc::new(AtomicBool::new(false));
        let lost = lost_claim.clone();
        // A run that stopped after storing its controller but before its end was (the store
        // unreachable, the replica killed): the job's controller is there, so it is not fitted
        // again; the run ends as that fit did.
        let stored = self.lib.stored_controller_of(&job.task, job.id)?;
        let result = tokio::task::spawn_blocking(move || {
            if let Some(controller) = stored {
                tracing::info!(
                    controller = controller.version,
                    "this job's controller was stored by an earlier run; ending it as that run did"
                );
                return Ok(FitOutcome::Stored(Box::new(controller)));
            }
            let _e = span.enter();
            let mut last = std::time::Instant::now();
            let mut last_shared = std::time::Instant::now();
            lib.fit_blocking(&task, id, force, &mut |epoch, loss| {
                if let Some(tx) = &progress
                    && last.elapsed().as_millis() >= 20
                {
                    last = std::time::Instant::now();
                    let mut p = base.clone();
                    (p.epoch, p.loss) = (epoch, loss);
                    tx.send_replace(p);
                }
                // Other replicas' watchers read progress from the shared library.
                if lib.store.is_shared() && last_shared.elapsed() >= SHARED_PROGRESS_EVERY {
                    last_shared = std::time::Instant::now();
                    let mut p = base.clone();
                    (p.epoch, p.loss) = (epoch, loss);
                    match lib.store.put_claimed_job(&p, &held) {
                        Ok(true) => {}
                        // Cancelled or ended elsewhere, or the claim lapsed (another replica
                        // may run the job now): this run stops and stores nothing.
                        Ok(false) => {
                            lost.store(true, Ordering::SeqCst);
                            return false;
                        }
                        Err(e) => {
                            tracing::debug!(error = %format!("{e:#}"), "sharing fit progress")
                        }
                    }
                }
                // A user's cancel wins over the time limit when both came during one epoch.
                if flag.load(Ordering::SeqCst) {
                    return false;
                }
                if budget.is_some_and(|b| started.elapsed() > b) {
                    over.store(true, Ordering::SeqCst);
                    return false;
                }
                true
            })
        })
        .await
        .unwrap_or_else(|e| Err(panicked(e)));
        if lost_claim.load(Ordering::SeqCst) {
            tracing::warn!(
                job = job.id,
                "the job was ended elsewhere or its claim lapsed; this run stopped and stores nothing"
            );
            return Ok(());
        }
        job.finished_ms = now_ms();
        self.settle(&mut job, result, over_budget.load(Ordering::SeqCst))
            .await?;
        if job.state.is_final() {
            self.observer
                .fit_ran(job.state, started.elapsed().as_secs_f64());
        }
        if !self.save_end(&job, &claim).await? {
            tracing::warn!(
                job = job.id,
                "the job had ended elsewhere (cancelled, or taken over); this run's end is not stored"
            );
        }
        Ok(())
    }

    /// Stores a run's end, trying again while the shared store is unreachable (for as long
    /// as the claim could outlive it): a job left RUNNING is taken over and run again.
    async fn save_end(&self, job: &JobRecord, claim: &JobClaim) -> ServiceResult<bool> {
        let started = std::time::Instant::now();
        loop {
            match self.save_claimed(job, claim).await {
                Err(ServiceError::Internal(e))
                    if store_unavailable(&e) && started.elapsed() < END_RETRY_FOR =>
                {
                    tracing::warn!(job = job.id, error = %format!("{e:#}"), "storing the fit's end; trying again");
                    tokio::time::sleep(std::time::Duration::from_millis(500)).await;
                }
                answer => return answer,
            }
        }
    }

    /// [`Jobs::save`] for the process that runs the job: stored only while its claim holds
    /// and the stored job has not ended (see `Store::put_claimed_job`); `false` otherwise.
    async fn save_claimed(&self, job: &JobRecord, claim: &JobClaim) -> ServiceResult<bool> {
        if job.state.is_final() {
            self.observer.fit_ended(job.state);
        }
        if !self.lib.store.put_claimed_job(job, claim)? {
            return Ok(false);
        }
        self.lib.store.durable().await?;
        if let Some(tx) = self.watchers.lock().expect("lock").get(&job.id) {
            tx.send_replace(job.clone());
        }
        Ok(true)
    }

    /// The job's state from how its fit ended: a stored controller goes live (its
    /// succeeded job names it), a refusal by the quality gate keeps its report, a cancel
    /// is the user's, the time limit's (`over_budget`) or a shutdown's (queued again).
    async fn settle(
        &self,
        job: &mut JobRecord,
        result: ServiceResult<FitOutcome>,
        over_budget: bool,
    ) -> ServiceResult<()> {
        match result {
            Ok(FitOutcome::Stored(controller))
                if self
                    .lib
                    .store
                    .job(job.id)?
                    .is_some_and(|stored| stored.state == JobStateRecord::Cancelled) =>
            {
                // Cancelled (on another replica) after the controller was stored: the cancel
                // wins, and the version stays stored but does not go live.
                tracing::info!(
                    controller = controller.version,
                    "the job was cancelled as its fit ended; its controller does not go live"
                );
                job.state = JobStateRecord::Cancelled;
            }
            Ok(FitOutcome::Stored(controller)) => {
                self.lib
                    .controller_fitted(&job.task, controller.version)
                    .await?;
                job.state = JobStateRecord::Succeeded;
                job.controller_version = controller.version;
                job.epoch = controller.epochs;
                job.loss = controller.final_loss;
                let forced = controller.report.as_ref().is_some_and(|r| r.gate.forced);
                tracing::info!(
                    controller = controller.version,
                    loss = controller.final_loss,
                    forced,
                    "fit succeeded"
                );
                job.report = controller.report;
            }
            Ok(FitOutcome::Refused { report, reason }) => {
                job.state = JobStateRecord::Failed;
                tracing::warn!(error = %reason, "fit refused by the quality gate; the live controller stays");
                job.error = reason;
                job.report = Some(*report);
            }
            Err(ServiceError::Cancelled) if over_budget => {
                job.state = JobStateRecord::Failed;
                job.error = format!(
                    "fit ran past max_fit_seconds ({} s); use narrower spec.fit.hidden layers, fewer max_epochs or fewer demonstration steps, or raise the limit",
                    self.lib.limits.max_fit_seconds
                );
                tracing::warn!(error = %job.error, "fit stopped");
            }
            Err(ServiceError::Cancelled) if self.stopping.load(Ordering::SeqCst) => {
                // Interrupted by shutdown, not by a user: run it again at the next start.
                job.state = JobStateRecord::Queued;
                job.finished_ms = 0;
                tracing::info!("fit interrupted by shutdown; it will resume at the next start");
            }
            Err(ServiceError::Cancelled) => {
                job.state = JobStateRecord::Cancelled;
            }
            Err(e) => {
                job.state = JobStateRecord::Failed;
                job.error = e.to_string();
                tracing::warn!(error = %job.error, "fit failed");
            }
        }
        Ok(())
    }
}

/// A fit whose thread panicked ends FAILED with the panic's message (its job must never stay
/// running, and must not run again at the next start).
fn panicked(e: tokio::task::JoinError) -> ServiceError {
    let reason = match e.try_into_panic() {
        Ok(payload) => payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "a panic without a message".into()),
        Err(e) => e.to_string(),
    };
    ServiceError::Internal(anyhow::anyhow!("the fit panicked: {reason}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_panicking_fit_thread_becomes_a_failure_with_its_message() {
        let joined = tokio::task::spawn_blocking(|| -> ServiceResult<()> {
            let v: Vec<u32> = Vec::new();
            let i = v.len() + 3;
            let _ = v[i];
            Ok(())
        })
        .await;
        let err = joined.map_or_else(panicked, |_| unreachable!("the closure panics"));
        let text = err.to_string();
        assert!(
            text.contains("the fit panicked: index out of bounds"),
            "{text}"
        );
        let formatted = tokio::task::spawn_blocking(|| -> ServiceResult<()> {
            panic!("demonstration {} is bad", 7)
        })
        .await
        .map_or_else(panicked, |_| unreachable!("the closure panics"));
        assert!(formatted.to_string().contains("demonstration 7 is bad"));
    }
}
