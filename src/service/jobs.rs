//! Background fits, beside the domain. A job is persisted before it is acknowledged, runs on
//! the blocking pool (never on the async threads), reports progress on a watch channel, and
//! its final state is written durably. Jobs found queued or running at start-up (a crash or
//! restart) run again. The runner installs itself in its [`Library`], whose mutations
//! (a new skill version, a pool or fit settings edited) queue lifelong learning's refits;
//! whoever counts fits (the server's metrics) watches through a [`FitObserver`].

use super::error::{ServiceResult, not_found, precondition};
use super::library::{Queued, Refits};
use super::{FitOutcome, Library, ServiceError};
use crate::records::{JobRecord, JobStateRecord, TaskRecord, now_ms};
use crate::store::JobClaim;
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, Weak};
use tokio::sync::{Semaphore, watch};

pub struct Jobs {
    lib: Arc<Library>,
    watchers: Mutex<HashMap<u64, watch::Sender<JobRecord>>>,
    cancels: Mutex<HashMap<u64, Arc<AtomicBool>>>,
    slots: Arc<Semaphore>,
    /// Fits in flight (for graceful shutdown).
    running: Arc<tokio::sync::RwLock<()>>,
    /// Set by [`Jobs::shutdown`]: interrupted fits go back to queued and resume at next start.
    stopping: AtomicBool,
    observer: Arc<dyn FitObserver>,
}

/// What the runner tells an observer (the server's metrics) about fits.
pub trait FitObserver: Send + Sync {
    /// A job reached the final `state` (told before anyone can read the state stored).
    fn fit_ended(&self, state: JobStateRecord);
    /// A fit that ran for `seconds` ended in the final `state`.
    fn fit_ran(&self, state: JobStateRecord, seconds: f64);
}

/// How long CancelJob waits for a running fit to stop (it checks between epochs, which take
/// milliseconds).
pub const CANCEL_WAIT: std::time::Duration = std::time::Duration::from_secs(5);

/// The trigger of lifelong learning's refits.
const AUTO_REFIT: &str = "auto-refit";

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
    /// The runner of `lib`'s fits, with `workers` fit slots, installed in `lib` (so its
    /// mutations queue refits from now on); a library has at most one.
    pub fn new(
        lib: Arc<Library>,
        workers: usize,
        observer: Arc<dyn FitObserver>,
    ) -> ServiceResult<Arc<Jobs>> {
        let jobs = Arc::new(Jobs {
            lib: lib.clone(),
            watchers: Mutex::default(),
            cancels: Mutex::default(),
            slots: Arc::new(Semaphore::new(workers.max(1))),
            running: Arc::default(),
            stopping: AtomicBool::new(false),
            observer,
        });
        let refits: Weak<dyn Refits> = Arc::downgrade(&jobs) as Weak<Jobs>;
        lib.jobs.set(refits).map_err(|_| {
            ServiceError::Internal(anyhow::anyhow!("the library has a job runner already"))
        })?;
        Ok(jobs)
    }

    /// A job as stored, with a running fit's latest epoch and loss (progress is streamed to
    /// watchers, not written to the store each epoch).
    pub fn get(&self, id: u64) -> ServiceResult<JobRecord> {
        let job = self
            .lib
            .store
            .job(id)?
            .ok_or_else(|| not_found(format!("id: no job {id}")))?;
        Ok(self.with_progress(job))
    }

    pub fn list(&self, task: &str) -> ServiceResult<Vec<JobRecord>> {
        let all = self.lib.store.jobs()?;
        Ok(all
            .into_iter()
            .filter(|j| task.is_empty() || j.task == task)
            .map(|j| self.with_progress(j))
            .collect())
    }

    fn with_progress(&self, mut job: JobRecord) -> JobRecord {
        if job.state == JobStateRecord::Running
            && let Some(tx) = self.watchers.lock().expect("lock").get(&job.id)
        {
            let live = tx.borrow();
            (job.epoch, job.loss) = (live.epoch, live.loss);
        }
        job
    }

    async fn save(&self, job: &JobRecord) -> ServiceResult<()> {
        // Counted before anyone can read the final state.
        if job.state.is_final() {
            self.observer.fit_ended(job.state);
        }
        self.lib.store.put_job(job)?;
        self.lib.store.durable().await?;
        if let Some(tx) = self.watchers.lock().expect("lock").get(&job.id) {
            tx.send_replace(job.clone());
        }
        Ok(())
    }

    /// Queues a fit of `task`; returns the job at once (durably recorded).
    pub async fn start(
        self: &Arc<Self>,
        task: &str,
        trigger: &str,
        force: bool,
    ) -> ServiceResult<JobRecord> {
        let t: TaskRecord = self.lib.task(task)?;
        if let Some(why) = self.lib.nothing_to_fit(&t)? {
            return Err(precondition(why));
        }
        let id = self.lib.store.next_job_id()?;
        let job = JobRecord {
            id,
            task: t.name,
            state: JobStateRecord::Queued,
            epoch: 0,
            loss: 0.0,
            controller_version: 0,
            error: String::new(),
            trigger: trigger.into(),
            created_ms: now_ms(),
            finished_ms: 0,
            force,
            report: None,
        };
        // Replicas of a shared library may queue the same task's refit at once: the first
        // queued one stands for both (it fits what the library holds when it starts).
        if trigger == AUTO_REFIT && self.lib.store.is_shared() {
            if let Some(queued) = self.lib.store.queue_refit(&job)? {
                tracing::info!(job = %queued.id, task = %queued.task, "a refit of this task is queued already");
                return Ok(queued);
            }
            self.lib.store.durable().await?;
        } else {
            self.save(&job).await?;
        }
        self.spawn(job.clone());
        Ok(job)
    }

    /// Runs again every job a previous process left queued or running. On a shared library
    /// only those no live replica holds (each is claimed before it runs).
    pub async fn resume(self: &Arc<Self>) -> ServiceResult<usize> {
        let pending: Vec<JobRecord> = self
            .list("")?
            .into_iter()
            .filter(|j| !j.state.is_final())
            .collect();
        if self.lib.store.is_shared() {
            return Ok(self.adopt(pending));
        }
        for mut job in pending.iter().cloned() {
            tracing::info!(job = job.id, task = %job.task, "resuming an unfinished fit");
            job.state = JobStateRecord::Queued;
            self.save(&job).await?;
            self.spawn(job);
        }
        Ok(pending.len())
    }

    /// Spawns each of `pending` that this process does not run already (its claim decides
    /// whether it runs here); returns how many were spawned.
    fn adopt(self: &Arc<Self>, pending: Vec<JobRecord>) -> usize {
        let mut spawned = 0;
        for job in pending {
            if self.cancels.lock().expect("lock").contains_key(&job.id) {
                continue;
            }
            self.spawn(job);
            spawned += 1;
        }
        spawned
    }

    /// On a shared library: every `period`, takes over the unfinished jobs no live replica
    /// holds (one whose replica died is free once its lease expires), until the runner is
    /// gone or stopping.
    pub fn adopt_orphans(self: &Arc<Self>, period: std::time::Duration) {
        if !self.lib.store.is_shared() {
            return;
        }
        let weak = Arc::downgrade(self);
        tokio::spawn(async move {
            loop {
                tokio::time::sleep(period).await;
                let Some(this) = weak.upgrade() else { return };
                if this.stopping.load(Ordering::SeqCst) {
                    return;
                }
                let lib = this.lib.clone();
                let pending = tokio::task::spawn_blocking(move || lib.store.jobs()).await;
                if let Ok(Ok(jobs)) = pending {
                    let pending = jobs.into_iter().filter(|j| !j.state.is_final()).collect();
                    this.adopt(pending);
                }
            }
        });
    }

    /// A job's record changed in the shared library (another replica's progress, end or
    /// cancel): this replica's watchers of a job it does not run see it, and a fit it runs
    /// stops when another replica cancelled it.
    pub fn stored_job_changed(&self, id: u64) {
        let Ok(Some(job)) = self.lib.store.job(id) else {
            return;
        };
        let runs_here = self.cancels.lock().expect("lock").get(&id).cloned();
        match runs_here {
            Some(flag) => {
                if job.state == JobStateRecord::Cancelled {
                    flag.store(true, Ordering::SeqCst);
                }
            }
            None => {
                let mut w = self.watchers.lock().expect("lock");
                if job.state.is_final() {
                    // Dropping the sender ends the watchers with this final state.
                    if let Some(tx) = w.remove(&id) {
                        tx.send_replace(job);
                    }
                } else if let Some(tx) = w.get(&id) {
                    tx.send_replace(job);
                }
            }
        }
    }

    pub fn watch(&self, id: u64) -> ServiceResult<watch::Receiver<JobRecord>> {
        let job = self.get(id)?;
        let rx = {
            let mut w = self.watchers.lock().expect("lock");
            let tx = w.entry(id).or_insert_with(|| watch::channel(job).0);
            tx.subscribe()
        };
        // A worker that finished between the read above and the insert has already dropped
        // its sender and will never update this one: read again, and settle it here.
        let now = self.get(id)?;
        if now.state.is_final() {
            let mut w = self.watchers.lock().expect("lock");
            if let Some(tx) = w.remove(&id) {
                tx.send_replace(now);
            }
        }
        Ok(rx)
    }

    /// Cancels a job: a queued one at once; a running one stops at its next epoch, and the
    /// reply waits (at most [`CANCEL_WAIT`]) for its final state.
    pub async fn cancel(&self, id: u64) -> ServiceResult<JobRecord> {
        let mut job = self.get(id)?;
        if job.state.is_final() {
            return Ok(job);
        }
        let flag = self.cancels.lock().expect("lock").get(&id).cloned();
        if let Some(flag) = &flag {
            flag.store(true, Ordering::SeqCst);
        }
        if job.state == JobStateRecord::Running && flag.is_some() {
            let mut rx = self.watch(id)?;
            let _ = tokio::time::timeout(CANCEL_WAIT, async {
                while !rx.borrow_and_update().state.is_final() {
                    if rx.changed().await.is_err() {
                        break;
                    }
                }
            })
            .await;
            return self.get(id);
        }
        // Queued (its worker checks the stored state before it starts), or left running with
        // no worker in this process.
        job.state = JobStateRecord::Cancelled;
        job.finished_ms = now_ms();
        self.save(&job).await?;
        Ok(job)
    }

    /// Cancels everything in flight and waits for running fits to stop.
    pub async fn shutdown(&self) {
        self.stopping.store(true, Ordering::SeqCst);
        for flag in self.cancels.lock().expect("lock").values() {
            flag.store(true, Ordering::SeqCst);
        }
        let _ = self.running.write().await;
    }

    fn spawn(self: &Arc<Self>, job: JobRecord) {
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

    /// Lifelong learning: refits the tasks the domain's rule names for a new version of
    /// `skill` (`Library::tasks_to_refit_for_skill`); [`Library::put_skill`] calls it.
    pub(super) async fn skill_changed(
        self: &Arc<Self>,
        skill: &str,
    ) -> ServiceResult<Vec<JobRecord>> {
        let mut jobs = Vec::new();
        for task in self.lib.tasks_to_refit_for_skill(skill)? {
            jobs.push(self.start(&task, AUTO_REFIT, false).await?);
        }
        Ok(jobs)
    }

    /// Lifelong learning: refits a task whose pool or fit settings were just edited, if the
    /// domain's rule says so (`Library::refits_after_pool_edit`); [`Library::update_pool`]
    /// and [`Library::set_fit`] call it.
    pub(super) async fn settings_changed(
        self: &Arc<Self>,
        task: &TaskRecord,
    ) -> ServiceResult<Option<JobRecord>> {
        if !self.lib.refits_after_pool_edit(task)? {
            return Ok(None);
        }
        Ok(Some(self.start(&task.name, AUTO_REFIT, false).await?))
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

impl Refits for Jobs {
    fn skill_changed<'a>(self: Arc<Self>, skill: &'a str) -> Queued<'a> {
        Box::pin(async move { Jobs::skill_changed(&self, skill).await.map(drop) })
    }

    fn settings_changed<'a>(self: Arc<Self>, task: &'a TaskRecord) -> Queued<'a> {
        Box::pin(async move { Jobs::settings_changed(&self, task).await.map(drop) })
    }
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
