//! Load shedding for acting: `act_workers` slots, and a bounded queue in front of them. A
//! request that cannot get a slot at once waits only while fewer than `max_pending_acts`
//! wait; beyond that it is answered RESOURCE_EXHAUSTED at once, so an overloaded server says
//! so instead of letting every client's latency grow without bound.

use crate::service::ServiceError;
use std::sync::atomic::{AtomicUsize, Ordering};
use tokio::sync::{Semaphore, SemaphorePermit};
use tonic::Status;

pub struct ActSlots {
    slots: Semaphore,
    waiting: AtomicUsize,
    max_pending: usize,
}

/// Leaves the queue when the wait ends, also when the request is dropped while it waits.
struct Waiting<'a>(&'a AtomicUsize);

impl Drop for Waiting<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

impl ActSlots {
    pub fn new(workers: usize, max_pending: usize) -> ActSlots {
        ActSlots {
            slots: Semaphore::new(workers.max(1)),
            waiting: AtomicUsize::new(0),
            max_pending,
        }
    }

    /// A slot, at once or after a bounded wait; RESOURCE_EXHAUSTED when the queue is full.
    pub async fn acquire(&self) -> Result<SemaphorePermit<'_>, Status> {
        if let Ok(permit) = self.slots.try_acquire() {
            return Ok(permit);
        }
        let joined = self
            .waiting
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| {
                (n < self.max_pending).then_some(n + 1)
            });
        if joined.is_err() {
            return Err(ServiceError::ResourceExhausted(format!(
                "server busy: {} pending acts (max_pending_acts); retry with backoff",
                self.max_pending
            ))
            .into());
        }
        let _waiting = Waiting(&self.waiting);
        self.slots
            .acquire()
            .await
            .map_err(|_| super::shutdown::shutting_down())
    }

    /// Requests waiting for a slot now.
    pub fn pending(&self) -> usize {
        self.waiting.load(Ordering::SeqCst)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[tokio::test]
    async fn beyond_the_queue_limit_requests_are_refused_at_once() {
        let slots = std::sync::Arc::new(ActSlots::new(1, 2));
        let held = slots.acquire().await.unwrap();
        // Two may wait for the busy slot...
        let waiters: Vec<_> = (0..2)
            .map(|_| {
                let s = slots.clone();
                tokio::spawn(async move { s.acquire().await.map(drop).is_ok() })
            })
            .collect();
        while slots.pending() < 2 {
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        // ...a third is refused without waiting, naming the limit.
        let err = slots.acquire().await.unwrap_err();
        assert_eq!(err.code(), tonic::Code::ResourceExhausted);
        assert!(err.message().contains("max_pending_acts"), "{err:?}");
        drop(held);
        for w in waiters {
            assert!(w.await.unwrap(), "a queued request gets its slot");
        }
        assert_eq!(slots.pending(), 0);
        // A waiter that gives up leaves the queue.
        let held = slots.acquire().await.unwrap();
        let s = slots.clone();
        let gave_up = tokio::spawn(async move {
            tokio::time::timeout(Duration::from_millis(10), s.acquire())
                .await
                .is_err()
        });
        assert!(gave_up.await.unwrap());
        assert_eq!(slots.pending(), 0);
        drop(held);
        // No queue at all: busy means refused.
        let none = ActSlots::new(1, 0);
        let _held = none.acquire().await.unwrap();
        assert!(none.acquire().await.is_err());
    }
}
