//! The skill library: versioned skills, tasks with skill pools, demonstrations, background
//! fits and controller versions, over [`crate::store::Store`]. gRPC adapters call its
//! methods; nothing here knows about protobuf. The methods live beside the concept they
//! serve: [`super::skills`], [`super::tasks`], [`super::demos`], [`super::controllers`] and
//! [`super::acting`].

use super::error::{ServiceError, ServiceResult};
use crate::policy::Skill;
use crate::records::TaskRecord;
use crate::store::Store;
use std::collections::HashMap;
use std::future::Future;
use std::pin::Pin;
use std::sync::{Arc, Mutex, OnceLock, RwLock, Weak};

/// A refit queued or refused, as the library waits for it.
pub type Queued<'a> = Pin<Box<dyn Future<Output = ServiceResult<()>> + Send + 'a>>;

/// What the library's own mutations tell the fit runner that installed itself: lifelong
/// learning's refits. (A trait, so the library does not import the runner that holds it.)
pub trait Refits: Send + Sync {
    /// A new version of `skill` is stored: queue the refits of the tasks that follow it.
    fn skill_changed<'a>(self: Arc<Self>, skill: &'a str) -> Queued<'a>;
    /// `task`'s pool or fit settings were edited: refit it when the rule says so.
    fn settings_changed<'a>(self: Arc<Self>, task: &'a TaskRecord) -> Queued<'a>;
}

pub use super::acting::{ActInput, Decision, LiveController};

/// Limits on what clients may send (configurable in `firl serve`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Limits {
    pub max_weights_bytes: u64,
    pub max_demo_steps: usize,
    pub max_pool_size: usize,
    pub max_batch: usize,
    /// A fit whose estimated memory (weights, gradients, Adam's moments and every step's
    /// activations) is above this is refused before it starts.
    pub max_fit_memory_bytes: u64,
    /// A fit still running after this many seconds ends FAILED, so one fit cannot hold a fit
    /// worker for ever (0: no limit).
    pub max_fit_seconds: u64,
    /// The largest reply the server sends (`max_message_bytes`, set by the server, not by
    /// `[limits]`): a skill whose GetSkill reply would not fit is refused at upload.
    #[serde(skip)]
    pub max_reply_bytes: u64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_weights_bytes: 64 * 1024 * 1024,
            max_demo_steps: 100_000,
            max_pool_size: 1024,
            max_batch: 4096,
            max_fit_memory_bytes: 1 << 30,
            max_reply_bytes: 16 * 1024 * 1024,
            max_fit_seconds: 600,
        }
    }
}

/// The limits on what a client sends, checked here and nowhere else: while an upload
/// streams in (so an oversized one is refused before it is all in memory) and on what the
/// library is asked to store.
impl Limits {
    /// PutSkill: `received` bytes of weights so far.
    pub fn check_weights_received(&self, received: usize) -> ServiceResult<()> {
        if received as u64 > self.max_weights_bytes {
            return Err(ServiceError::ResourceExhausted(format!(
                "weights_chunk: more than {} bytes of weights",
                self.max_weights_bytes
            )));
        }
        Ok(())
    }

    /// The weights as stored (safetensors of `stored` bytes).
    pub(super) fn check_weights_stored(&self, stored: usize) -> ServiceResult<()> {
        if stored as u64 > self.max_weights_bytes {
            return Err(ServiceError::ResourceExhausted(format!(
                "weights: {stored} bytes exceed the limit of {}",
                self.max_weights_bytes
            )));
        }
        Ok(())
    }

    /// UploadDemonstration: `received` steps so far.
    pub fn check_steps_received(&self, received: usize) -> ServiceResult<()> {
        if received > self.max_demo_steps {
            return Err(ServiceError::ResourceExhausted(format!(
                "steps: more than {} steps",
                self.max_demo_steps
            )));
        }
        Ok(())
    }

    /// A demonstration of `steps` steps to store.
    pub(super) fn check_demo_steps(&self, steps: usize) -> ServiceResult<()> {
        if steps > self.max_demo_steps {
            return Err(ServiceError::ResourceExhausted(format!(
                "steps: {steps} steps exceed the limit of {}",
                self.max_demo_steps
            )));
        }
        Ok(())
    }
}

/// The current-controller cache. `generation` counts invalidations: a reader that resolved
/// a controller from the database inserts it only if no invalidation happened since it began
/// (checked under the write lock), so a controller replaced meanwhile is never cached.
#[derive(Default)]
pub(super) struct CurrentControllers {
    pub(super) by_task: HashMap<String, Arc<super::acting::TaskRouting>>,
    pub(super) generation: u64,
}

pub struct Library {
    pub store: Store,
    pub limits: Limits,
    pub(super) skills: RwLock<HashMap<(String, u32), Arc<Skill>>>,
    pub(super) controllers: RwLock<HashMap<(String, u32), Arc<LiveController>>>,
    /// Each task's current controller, so acting reads no record per request.
    pub(super) current: RwLock<CurrentControllers>,
    /// Shadow candidates' agreement not yet stored, by (task, candidate version): (live
    /// steps compared, steps agreed). Stored with the task's next episode report, rollout
    /// decision or at shutdown.
    pub(super) shadow: Mutex<HashMap<(String, u32), (u64, u64)>>,
    /// The fit runner that installed itself (`jobs::Jobs::new`): with one, the library's
    /// mutations queue lifelong learning's refits; without (offline use), they only store.
    pub(super) jobs: OnceLock<Weak<dyn Refits>>,
}

impl Library {
    pub fn new(store: Store, limits: Limits) -> Library {
        Library {
            store,
            limits,
            skills: RwLock::default(),
            controllers: RwLock::default(),
            current: RwLock::default(),
            shadow: Mutex::default(),
            jobs: OnceLock::new(),
        }
    }

    /// The fit runner installed, if one is and still runs.
    pub(super) fn job_runner(&self) -> Option<Arc<dyn Refits>> {
        self.jobs.get().and_then(Weak::upgrade)
    }
}
