//! Thin tonic adapters: decode and validate requests, call the library, encode replies.
//! Request spans carry task and skill names, never payloads. One file per service.

mod acting;
mod demos;
mod fits;
mod skill_acting;
mod skills;
mod tasks;

use super::convert;
use super::metrics::ActRpc;
use crate::api::v1 as pb;
use crate::api::v1::{
    acting_server, demonstrations_server, fits_server, skills_server, tasks_server,
};
use crate::policy::Activation;
use crate::policy::sb3::{Sb3Policy, weights_from_sb3};
use crate::policy::skill::{weights_from_safetensors, weights_from_torch_sequential};
use crate::records::SkillRefRecord;
use crate::service::Library;
use crate::service::error::{ServiceError, invalid, shown};
use crate::service::jobs::Jobs;
use crate::service::names::{check_name, check_optional_name};
use crate::service::paging::Page;
use crate::service::{ActInput, Decision, LiveController, NewSkill};
use std::pin::Pin;
use std::sync::Arc;
use std::time::Instant;
use tokio_stream::Stream;
use tonic::{Request, Response, Status, Streaming};

type Rpc<T> = Result<Response<T>, Status>;
type BoxStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send>>;

#[derive(Clone)]
pub struct Api {
    pub lib: Arc<Library>,
    /// Seals and opens unary Act's `session_state` (`service::session_keys`).
    pub session_keys: Arc<crate::service::session_keys::SessionKeys>,
    /// Bounds the weights being sent at once (`max_sending_weights_bytes`).
    pub sending_weights: Arc<SendBudget>,
    pub jobs: Arc<Jobs>,
    /// Bounds concurrent acting CPU work and its queue (`server::load`).
    pub act_slots: Arc<super::load::ActSlots>,
    /// Ends open streams at the shutdown deadline (`server::shutdown`).
    pub closing: super::shutdown::Closing,
    pub metrics: Arc<super::metrics::Metrics>,
}

fn err(e: ServiceError) -> Status {
    e.into()
}

/// Every name a request carries passes the one name rule before it is used or logged.
fn name(field: &str, value: &str) -> Result<(), Status> {
    check_name(field, value).map_err(err)
}

/// Records the task and skill a request concerns on its span (created per request in
/// `server::start`; payloads are never logged).
fn note_ids(task: &str, skill: &str) {
    let span = tracing::Span::current();
    if !task.is_empty() {
        span.record("task", task);
    }
    if !skill.is_empty() {
        span.record("skill", skill);
    }
}
/// A response stream fed by a task through a bounded channel.
fn async_stream<T, F, Fut>(body: F) -> BoxStream<T>
where
    T: Send + 'static,
    F: FnOnce(tokio::sync::mpsc::Sender<Result<T, Status>>) -> Fut,
    Fut: std::future::Future<Output = ()> + Send + 'static,
{
    let (tx, rx) = tokio::sync::mpsc::channel(16);
    tokio::spawn(body(tx));
    Box::pin(tokio_stream::wrappers::ReceiverStream::new(rx))
}

/// Bytes of replies being sent at once, counted in KiB permits; a reply holds its permits
/// (through [`super::connections::HeldBytes`] in its response extensions) until its body has
/// been sent or dropped, so stalled readers cannot pin more than the budget.
pub struct SendBudget {
    permits: Arc<tokio::sync::Semaphore>,
    total: u32,
}

impl SendBudget {
    pub fn new(bytes: u64) -> SendBudget {
        let total = (bytes / 1024).clamp(1, u64::from(u32::MAX >> 4)) as u32;
        SendBudget {
            permits: Arc::new(tokio::sync::Semaphore::new(total as usize)),
            total,
        }
    }

    /// Permits for a reply of `bytes`, or RESOURCE_EXHAUSTED naming the limit.
    pub fn reserve(&self, bytes: u64) -> Result<super::connections::HeldBytes, Status> {
        let want = (bytes.div_ceil(1024) as u32).clamp(1, self.total);
        match self.permits.clone().try_acquire_many_owned(want) {
            Ok(p) => Ok(super::connections::HeldBytes::new(p)),
            Err(_) => Err(Status::resource_exhausted(format!(
                "max_sending_weights_bytes: {} MiB of weights are being sent to other readers (at most {} MiB at once); retry shortly",
                (self.total as usize - self.permits.available_permits()) >> 10,
                self.total >> 10
            ))),
        }
    }
}
