//! How a typed operation waits for etcd: each request runs on the backend's own runtime,
//! the caller's thread waits (leaving the tokio workers when it is one), a request that
//! never reached a member is sent again for a moment, and etcd's errors become the store's.

use super::EtcdBackend;
use crate::store::kv::StoreError;
use anyhow::{Result, anyhow};
use etcd_client::Client;
use std::future::Future;
use std::time::Duration;

/// How long one request may take before the store counts etcd as unreachable.
const REQUEST_TIMEOUT: Duration = Duration::from_secs(10);

/// Maps an etcd client error to the store's kinds: a full quota or an oversized request is
/// [`StoreError::Exhausted`], an unreachable cluster [`StoreError::Unavailable`].
pub(super) fn store_error(e: etcd_client::Error) -> anyhow::Error {
    use tonic::Code;
    match &e {
        etcd_client::Error::GRpcStatus(s) => {
            let m = s.message();
            match s.code() {
                Code::ResourceExhausted if m.contains("space exceeded") => StoreError::Exhausted(
                    format!("etcd's database is full ({m}): nothing was stored; the operator must compact and defragment etcd and disarm its NOSPACE alarm, or raise --quota-backend-bytes"),
                )
                .into(),
                Code::ResourceExhausted | Code::InvalidArgument
                    if m.contains("too large") || m.contains("larger than max") =>
                {
                    StoreError::Exhausted(format!(
                        "etcd refused a request as too large ({m}): nothing was stored; raise etcd's --max-request-bytes and firl's etcd max_request_bytes together"
                    ))
                    .into()
                }
                Code::InvalidArgument if m.contains("too many operations") => {
                    StoreError::Exhausted(format!(
                        "etcd refused a transaction with too many operations ({m}): nothing was stored; raise etcd's --max-txn-ops and firl's etcd max_txn_ops together"
                    ))
                    .into()
                }
                Code::Unavailable | Code::DeadlineExceeded | Code::Cancelled | Code::Unknown => {
                    StoreError::Unavailable(format!("etcd is unreachable: {m}")).into()
                }
                // Load shedding, a lease that expired under a claim or lock, a scan's revision
                // compacted away: each passes, so the caller may try again.
                Code::ResourceExhausted if m.contains("too many requests") => {
                    StoreError::Unavailable(format!("etcd is overloaded: {m}")).into()
                }
                Code::NotFound if m.contains("lease not found") => StoreError::Unavailable(
                    format!("etcd lost this replica's session lease ({m}); it is granted again"),
                )
                .into(),
                Code::OutOfRange if m.contains("compacted") => StoreError::Unavailable(format!(
                    "etcd compacted the revision a long read was at ({m}); try again"
                ))
                .into(),
                Code::InvalidArgument if m.contains("user name is empty") => anyhow!(
                    "etcd asks for a user ({m}: its auth is enabled) and none is set: set the [etcd] user and its password (FIRL_ETCD_PASSWORD)"
                ),
                Code::InvalidArgument if m.contains("authentication failed") => anyhow!(
                    "etcd refused firl's user or password ({m}): check the [etcd] user and password (FIRL_ETCD_PASSWORD)"
                ),
                Code::Unauthenticated | Code::PermissionDenied => anyhow!(
                    "etcd refused firl's credentials ({m}): check the [etcd] user and password (FIRL_ETCD_PASSWORD) and that the user's role may read and write the library's prefix"
                ),
                _ => anyhow!(e),
            }
        }
        etcd_client::Error::TransportError(t) => {
            StoreError::Unavailable(format!("etcd is unreachable: {t}")).into()
        }
        _ => anyhow!(e),
    }
}

impl EtcdBackend {
    /// Runs `request` on the backend's runtime and waits for its answer.
    ///
    /// The client balances over every endpoint and may pick a member that is down; a request
    /// that could not even connect never reached etcd, so it is sent again (the balancer
    /// picks anew), a few times, before etcd counts as unreachable.
    pub(super) fn call<T, F>(&self, request: impl Fn(Client) -> F) -> Result<T>
    where
        T: Send + 'static,
        F: Future<Output = Result<T, etcd_client::Error>> + Send + 'static,
    {
        off_the_workers(|| {
            let started = std::time::Instant::now();
            let mut pause = Duration::from_millis(10);
            loop {
                match wait_raw(self.runtime(), request(self.client())) {
                    Ok(Err(e)) if never_sent(&e) && started.elapsed() < CONNECT_RETRY_FOR => {
                        std::thread::sleep(pause);
                        pause = (pause * 2).min(Duration::from_millis(200));
                    }
                    answer => return settle(answer),
                }
            }
        })
    }
}

/// How long a request that could not connect is sent again (the balancer reconnecting,
/// a member restarting) before etcd counts as unreachable.
const CONNECT_RETRY_FOR: Duration = Duration::from_secs(2);

/// Whether an error says the request never reached a member (its connection failed).
fn never_sent(e: &etcd_client::Error) -> bool {
    match e {
        etcd_client::Error::TransportError(_) => true,
        etcd_client::Error::GRpcStatus(s) => {
            s.code() == tonic::Code::Unavailable
                && (s.message().contains("connect error")
                    || s.message().contains("Connection refused"))
        }
        _ => false,
    }
}

/// Waits on `runtime` for `fut`, from any thread (a caller's runtime is only blocked, never
/// re-entered), mapping etcd's errors and a request that takes too long.
pub(super) fn wait_on<T: Send + 'static>(
    runtime: &tokio::runtime::Runtime,
    fut: impl Future<Output = Result<T, etcd_client::Error>> + Send + 'static,
) -> Result<T> {
    off_the_workers(|| settle(wait_raw(runtime, fut)))
}

/// Runs `wait` (which blocks the thread until etcd answers, up to [`REQUEST_TIMEOUT`]). On a
/// worker of a multi-threaded tokio runtime (a gRPC handler calling the store), the worker
/// first hands its other tasks to a fresh thread (`block_in_place`), so a slow or partitioned
/// etcd stalls only the requests that wait for it, never acting from memory beside them.
pub(crate) fn off_the_workers<R>(wait: impl FnOnce() -> R) -> R {
    use tokio::runtime::{Handle, RuntimeFlavor};
    match Handle::try_current() {
        Ok(h) if h.runtime_flavor() == RuntimeFlavor::MultiThread => {
            tokio::task::block_in_place(wait)
        }
        _ => wait(),
    }
}

/// Why [`wait_raw`] has no answer.
enum NoAnswer {
    TimedOut,
    Stopped,
}

fn wait_raw<T: Send + 'static>(
    runtime: &tokio::runtime::Runtime,
    fut: impl Future<Output = Result<T, etcd_client::Error>> + Send + 'static,
) -> Result<Result<T, etcd_client::Error>, NoAnswer> {
    let (tx, rx) = std::sync::mpsc::sync_channel(1);
    runtime.spawn(async move {
        let answer = tokio::time::timeout(REQUEST_TIMEOUT, fut).await;
        let _ = tx.send(answer);
    });
    match rx.recv() {
        Ok(Ok(answer)) => Ok(answer),
        Ok(Err(_elapsed)) => Err(NoAnswer::TimedOut),
        Err(_) => Err(NoAnswer::Stopped),
    }
}

fn settle<T>(answer: Result<Result<T, etcd_client::Error>, NoAnswer>) -> Result<T> {
    match answer {
        Ok(answer) => answer.map_err(store_error),
        Err(NoAnswer::TimedOut) => Err(StoreError::Unavailable(format!(
            "etcd did not answer within {} s",
            REQUEST_TIMEOUT.as_secs()
        ))
        .into()),
        Err(NoAnswer::Stopped) => {
            Err(StoreError::Unavailable("the etcd client stopped".into()).into())
        }
    }
}
