//! Background fits, beside the domain. A job is persisted before it is acknowledged, runs on
//! the blocking pool (never on the async threads), reports progress on a watch channel, and
//! its final state is written durably. Jobs found queued or running at start-up (a crash or
//! restart) run again. The runner installs itself in its [`Library`], whose mutations
//! (a new skill version, a pool or fit settings edited) queue lifelong learning's refits;
//! whoever counts fits (the server's metrics) watches through a [`FitObserver`].

mod run;

use super::error::{ServiceResult, not_found, precondition};
use super::library::{Queued, Refits};
use super::{Library, ServiceError};
use crate::records::{JobRecord, JobStateRecord, TaskRecord, now_ms};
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

impl Refits for Jobs {
    fn skill_changed<'a>(self: Arc<Self>, skill: &'a str) -> Queued<'a> {
        Box::pin(async move { Jobs::skill_changed(&self, skill).await.map(drop) })
    }

    fn settings_changed<'a>(self: Arc<Self>, task: &'a TaskRecord) -> Queued<'a> {
        Box::pin(async move { Jobs::settings_changed(&self, task).await.map(drop) })
    }
}
