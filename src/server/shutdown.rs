//! One shutdown tree with a deadline. On SIGINT/SIGTERM (or [`super::Running::stop`]):
//! health goes NOT_SERVING; the listener closes and every connection is told GOAWAY (no new
//! streams); running fits are cancelled (their jobs go back to QUEUED and resume at the next
//! start, see `Jobs::shutdown`); in-flight calls may finish until `shutdown_grace_seconds`
//! after the signal; then every stream still open (ActStream, WatchJob, uploads) ends with
//! UNAVAILABLE "server shutting down"; the store is flushed and the server returns, at most
//! [`CLOSE_WAIT`] after the deadline whatever a connection or a fit thread still does.

use crate::service::Library;
use crate::service::jobs::Jobs;
use anyhow::Result;
use std::future::Future;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::watch;
use tokio::time::Instant;
use tokio_stream::{Stream, StreamExt};
use tonic::Status;

/// After the grace period, how long closed streams and their connections get to wind down
/// before the server stops waiting for them.
pub const CLOSE_WAIT: Duration = Duration::from_millis(500);

#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Phase {
    Serving,
    /// Not accepting; in-flight work may finish.
    Draining,
    /// The deadline passed: open streams end now.
    Closing,
}

/// The status an interrupted stream or call ends with.
pub fn shutting_down() -> Status {
    Status::unavailable("server shutting down")
}

/// The server side of the tree: moves it from phase to phase.
pub struct Shutdown {
    phase: watch::Sender<Phase>,
}

/// What handlers hold: ends their streams at the deadline.
#[derive(Clone, Debug)]
pub struct Closing {
    phase: watch::Receiver<Phase>,
}

impl Shutdown {
    pub fn new() -> (Shutdown, Closing) {
        let (phase, rx) = watch::channel(Phase::Serving);
        (Shutdown { phase }, Closing { phase: rx })
    }

    /// Resolves when the server stops accepting (tonic's shutdown signal).
    pub fn draining(&self) -> impl Future<Output = ()> + Send + 'static {
        wait_for(self.phase.subscribe(), Phase::Draining)
    }

    fn enter(&self, phase: Phase) {
        self.phase.send_replace(phase);
    }
}

async fn wait_for(mut rx: watch::Receiver<Phase>, phase: Phase) {
    // An error means the tree was dropped: the server is gone, so stop too.
    let _ = rx.wait_for(|p| *p >= phase).await;
}

impl Closing {
    /// Resolves at the deadline.
    pub async fn closed(&self) {
        wait_for(self.phase.clone(), Phase::Closing).await
    }

    /// The next message of a request stream, or UNAVAILABLE once the deadline has passed.
    pub async fn next<S, T>(&self, stream: &mut S) -> Option<Result<T, Status>>
    where
        S: Stream<Item = Result<T, Status>> + Unpin,
    {
        tokio::select! {
            biased;
            _ = self.closed() => Some(Err(shutting_down())),
            msg = stream.next() => msg,
        }
    }
}

/// What the shutdown sequence works on.
pub struct Parts {
    pub tree: Shutdown,
    pub grace: Duration,
    pub jobs: Arc<Jobs>,
    pub lib: Arc<Library>,
    pub health: tonic_health::server::HealthReporter,
}

/// Serves until `signal`, then shuts down in order (see the module comment).
pub async fn serve_then_shut_down<E: std::error::Error + Send + Sync + 'static>(
    serve: impl Future<Output = Result<(), E>>,
    signal: impl Future<Output = ()>,
    parts: Parts,
) -> Result<()> {
    let mut serve = std::pin::pin!(serve);
    tokio::select! {
        served = &mut serve => {
            // Serving ended without a signal: only an error does that.
            served?;
        }
        _ = signal => {}
    }
    let started = Instant::now();
    let deadline = started + parts.grace;
    tracing::info!(
        grace = ?parts.grace,
        "shutting down: NOT_SERVING, no new connections, cancelling fits, finishing in-flight work"
    );
    super::set_health(&parts.health, tonic_health::ServingStatus::NotServing).await;
    parts.tree.enter(Phase::Draining);
    let fits = async {
        if tokio::time::timeout_at(deadline, parts.jobs.shutdown())
            .await
            .is_err()
        {
            tracing::warn!(
                "a fit did not stop within the grace period; its job resumes at the next start"
            );
        }
    };
    let drain = async {
        let served = match tokio::time::timeout_at(deadline, &mut serve).await {
            Ok(served) => served,
            Err(_) => {
                tracing::info!("grace period over: ending open streams with UNAVAILABLE");
                parts.tree.enter(Phase::Closing);
                match tokio::time::timeout(CLOSE_WAIT, &mut serve).await {
                    Ok(served) => served,
                    Err(_) => {
                        tracing::warn!(
                            "connections still open after the grace period; not waiting for them"
                        );
                        Ok(())
                    }
                }
            }
        };
        if let Err(e) = served {
            tracing::warn!(error = %e, "serving ended with an error during shutdown");
        }
    };
    tokio::join!(fits, drain);
    // Whatever ended early, nothing may wait past the deadline for more.
    parts.tree.enter(Phase::Closing);
    // Shadow agreement counted in memory since the last report is stored with the rest.
    if let Err(e) = parts.lib.flush_shadow().await {
        tracing::warn!(error = %e, "storing the pending shadow agreement failed");
    }
    parts.lib.store.durable().await?;
    // On a shared library: what this replica held (the rollout leadership, fit claims, the
    // task lock) is released now, not when its lease would lapse.
    parts.lib.store.leave();
    tracing::info!(took = ?started.elapsed(), "stopped");
    Ok(())
}
