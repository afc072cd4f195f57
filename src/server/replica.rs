//! What a replica of a shared (etcd) library does beside serving: it follows the changes
//! every replica makes (so a new controller or rollout step acts here at the next episode),
//! and it reports NOT_SERVING while the store cannot be reached, SERVING again when it can
//! (a load balancer then sends writes elsewhere; firl.v1.Acting stays SERVING, acting from
//! the controllers this replica holds).
//! On sled (one process owns the library) there is nothing to do.

use crate::service::Library;
use crate::service::jobs::Jobs;
use crate::service::session_keys::SessionKeys;
use crate::store::backend::Tree;
use crate::store::{Change, Store};
use std::sync::{Arc, Weak};
use std::time::Duration;

/// How often the store's reachability is checked.
const HEALTH_PERIOD: Duration = Duration::from_secs(1);

/// The service that answers from memory while the store is away.
const ACTING: &str = "firl.v1.Acting";

/// Every this many health checks, routing not cached is loaded.
const WARM_EVERY_TICKS: u64 = 2;

/// How often a replica looks for fits no live replica holds (a dead one's are free once its
/// lease expires, 10 s after it died).
pub const ADOPT_PERIOD: Duration = Duration::from_secs(3);

/// Starts following the shared library until `stopping` resolves (or the library is gone).
pub fn follow(
    lib: &Arc<Library>,
    jobs: &Arc<Jobs>,
    session_keys: &Arc<SessionKeys>,
    health: tonic_health::server::HealthReporter,
    stopping: impl std::future::Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    let Some(mut changes) = lib.store.watch()? else {
        return Ok(());
    };
    let weak: Weak<Library> = Arc::downgrade(lib);
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    tokio::spawn(async move {
        stopping.await;
        let _ = stop_tx.send(true);
    });
    jobs.adopt_orphans(ADOPT_PERIOD);
    // Every task's routing loaded now, not at its first Act: a replica that started while
    // the store answers acts from memory when it stops answering. What was cached before the
    // watch began (while jobs resumed) may be stale, so it is all read again.
    let (warm, warm_keys) = (lib.clone(), session_keys.clone());
    tokio::task::spawn_blocking(move || {
        // Keys rotated between their load at start and the watch's first revision.
        warm_keys.follow_shared(&warm.store);
        warm.follow(&Change::Resync)
    });
    let follower = weak.clone();
    let runner = Arc::downgrade(jobs);
    let keys = session_keys.clone();
    let mut stop = stop_rx.clone();
    tokio::spawn(async move {
        loop {
            let change = tokio::select! {
                c = changes.recv() => c,
                _ = stop.wait_for(|s| *s) => return,
            };
            let (Some(change), Some(lib)) = (change, follower.upgrade()) else {
                return;
            };
            let followed = change.clone();
            let keys = keys.clone();
            // One change at a time, in order; each reads the store.
            let _ = tokio::task::spawn_blocking(move || {
                // A rotation (`firl admin rotate-session-key --store`), or changes missed.
                if Store::is_session_keys_change(&followed) || followed == Change::Resync {
                    keys.follow_shared(&lib.store);
                }
                lib.follow(&followed)
            })
            .await;
            if let Change::Key {
                tree: Tree::Jobs,
                key,
            } = &change
                && let (Ok(id), Some(jobs)) =
                    (<[u8; 8]>::try_from(key.as_slice()), runner.upgrade())
            {
                jobs.stored_job_changed(u64::from_be_bytes(id));
            }
            // Every replica counts outcomes; the elected leader decides on them.
            if let Change::Key {
                tree: Tree::Outcomes,
                key,
            } = &change
                && let Some((task, version)) = counted(key)
                && let Some(lib) = follower.upgrade()
                && lib.store.leads_rollouts()
                && let Err(e) = lib.outcome_counted(&task, version).await
            {
                tracing::warn!(%task, version, error = %e, "judging a canary on another replica's report");
            }
        }
    });
    if let Some(leadership) = lib.store.leadership() {
        let (leader, mut stop) = (weak.clone(), stop_rx.clone());
        tokio::spawn(async move {
            loop {
                tokio::select! {
                    _ = leadership.won() => {}
                    _ = stop.wait_for(|s| *s) => return,
                }
                let Some(lib) = leader.upgrade() else { return };
                if let Err(e) = lib.judge_every_rollout().await {
                    tracing::warn!(error = %e, "judging the canaries in flight as the new leader");
                }
            }
        });
    }
    let mut stop = stop_rx;
    tokio::spawn(async move {
        let mut serving = true;
        let mut ticks = 0u64;
        loop {
            tokio::select! {
                _ = tokio::time::sleep(HEALTH_PERIOD) => {}
                _ = stop.wait_for(|s| *s) => return,
            }
            let Some(lib) = weak.upgrade() else { return };
            ticks += 1;
            let (was_serving, every) = (serving, ticks.is_multiple_of(WARM_EVERY_TICKS));
            let reachable = tokio::task::spawn_blocking(move || {
                let reachable = lib.store.reachable();
                // Back, or now and then: load what a failed load (or a restart) left cold.
                if reachable && (!was_serving || every) {
                    lib.load_every_routing();
                }
                reachable
            })
            .await
            .unwrap_or(false);
            if *stop.borrow() {
                return;
            }
            if reachable != serving {
                serving = reachable;
                let status = if reachable {
                    tracing::info!("the shared store answers again: SERVING");
                    tonic_health::ServingStatus::Serving
                } else {
                    tracing::warn!(
                        "the shared store is unreachable: NOT_SERVING until it answers (firl.v1.Acting stays SERVING: it acts from memory)"
                    );
                    tonic_health::ServingStatus::NotServing
                };
                // The server as a whole and every service that writes follow the store;
                // acting goes on from the controllers this replica holds, so a load balancer
                // or readiness probe that checks firl.v1.Acting keeps sending it episodes.
                for name in super::SERVICE_NAMES
                    .into_iter()
                    .filter(|n| *n != ACTING)
                    .chain([""])
                {
                    health.set_service_status(name, status).await;
                }
            }
        }
    });
    Ok(())
}

/// The task and version of an outcome record's key (`task 0x00 version`).
fn counted(key: &[u8]) -> Option<(String, u32)> {
    let zero = key.iter().position(|b| *b == 0)?;
    let version = <[u8; 4]>::try_from(&key[zero + 1..]).ok()?;
    let task = std::str::from_utf8(&key[..zero]).ok()?;
    Some((task.to_string(), u32::from_be_bytes(version)))
}
