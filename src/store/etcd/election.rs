//! The one replica that makes the library's rollout decisions (promoting or rolling back a
//! canary): elected through etcd's election service under this process's session lease, so
//! when the leader dies its leadership ends with its lease and another replica's campaign
//! wins. Every replica counts outcomes; only the leader judges them.

use super::EtcdBackend;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// How often the leader checks that the election still names it (its lease may have lapsed
/// while etcd was unreachable, and another replica won meanwhile).
const CHECK_EVERY: Duration = Duration::from_secs(1);

/// Whether this process leads; changes as campaigns are won and leadership lost.
#[derive(Clone, Default)]
pub struct Leadership {
    leads: Arc<AtomicBool>,
    /// Told each time this process becomes the leader (it then judges what it may have
    /// missed while another replica led).
    won: Arc<tokio::sync::Notify>,
}

impl Leadership {
    pub fn leads(&self) -> bool {
        self.leads.load(Ordering::SeqCst)
    }

    /// Resolves the next time this process becomes the leader.
    pub async fn won(&self) {
        self.won.notified().await
    }
}

impl EtcdBackend {
    /// The election's name in etcd.
    fn election_name(&self) -> Vec<u8> {
        self.under("election/rollout")
    }

    /// Campaigns for the rollout leadership until this backend is dropped; the first call
    /// starts the campaign, later ones share it.
    pub fn leadership(&self) -> Leadership {
        let mut started = self.inner.leadership.lock().expect("leadership");
        if let Some(l) = started.as_ref() {
            return l.clone();
        }
        let leadership = Leadership::default();
        *started = Some(leadership.clone());
        if self.session_lease().is_err() {
            // An inspecting backend never leads.
            return leadership;
        }
        let (client, lease, name) = (
            self.client(),
            self.inner.lease.clone(),
            self.election_name(),
        );
        let held = leadership.clone();
        let left = self.inner.left.clone();
        let value = format!("pid {}", std::process::id());
        self.runtime().spawn(async move {
            loop {
                if left.load(Ordering::SeqCst) {
                    held.leads.store(false, Ordering::SeqCst);
                    return;
                }
                let mut c = client.election_client();
                let id = lease.load(Ordering::SeqCst);
                // Waits until this lease's key is the oldest in the election.
                let key = match c.campaign(name.clone(), value.clone(), id).await {
                    Ok(r) => r.leader().map(|l| l.key().to_vec()),
                    Err(_) => None,
                };
                let Some(key) = key else {
                    tokio::time::sleep(CHECK_EVERY).await;
                    continue;
                };
                held.leads.store(true, Ordering::SeqCst);
                held.won.notify_waiters();
                tracing::info!("this replica now makes the library's rollout decisions");
                // Leads while the election's leader is still its key under its lease.
                loop {
                    tokio::time::sleep(CHECK_EVERY).await;
                    let still = match c.leader(name.clone()).await {
                        Ok(r) => r.kv().is_some_and(|kv| kv.key() == key.as_slice()),
                        // Unreachable: keep leading until the lease could have lapsed.
                        Err(_) => true,
                    };
                    if !still || lease.load(Ordering::SeqCst) != id || left.load(Ordering::SeqCst) {
                        break;
                    }
                }
                held.leads.store(false, Ordering::SeqCst);
                tracing::warn!("this replica no longer leads rollout decisions; campaigning again");
            }
        });
        leadership
    }

    /// Waits (at most `limit`) until the election has a leader, this process or another: a
    /// library opened to serve decides its first canary report without a gap.
    pub fn wait_for_a_leader(&self, limit: Duration) {
        let leadership = self.leadership();
        let name = self.election_name();
        let started = std::time::Instant::now();
        while !leadership.leads() && started.elapsed() < limit {
            let led = self.call(|c| {
                let name = name.clone();
                async move { Ok(c.election_client().leader(name).await.is_ok()) }
            });
            if led.unwrap_or(false) {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}
