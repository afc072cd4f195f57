//! Which controller version acts: each task's routing (its live version and, during a
//! canary or shadow rollout, its candidate), resolved from memory per request, and the
//! shadow candidate's agreement with the live version on live steps.

use super::acting::{ActInput, Decision, LiveController, TaskRouting};
use super::error::ServiceResult;
use super::library::Library;
use super::rollout::{RolloutMode, routes_to_candidate};
use crate::policy::{ActionSpec, SkillAction};
use std::sync::Arc;

/// Continuous actions agree when every dimension is within this share of its range.
const AGREEMENT_TOLERANCE: f32 = 0.01;

impl Library {
    /// Brings the cached routing up to a change of the shared library (another replica's, or
    /// this one's coming back through the watch): a task record (its live version, its
    /// rollout) or a controller changed. Skills and controllers are cached by exact version,
    /// which never changes, so only routing is dropped (and loaded again: see
    /// `forget_current`). Blocks on the store (call it off the async threads).
    pub fn follow(&self, change: &crate::store::Change) {
        use crate::store::Change;
        use crate::store::backend::Tree;
        let task = match change {
            Change::Key {
                tree: Tree::Tasks,
                key,
            } => String::from_utf8_lossy(key).into_owned(),
            Change::Key {
                tree: Tree::Controllers,
                key,
            } => {
                let task = key.split(|b| *b == 0).next().unwrap_or_default();
                String::from_utf8_lossy(task).into_owned()
            }
            Change::Key { .. } => return,
            Change::Resync => {
                self.forget_current(None);
                return;
            }
        };
        self.forget_current(Some(&task));
    }

    /// Loads the routing of every task that has a controller and none cached (a replica at
    /// start, and again now and then in case a load failed); returns how many are cached.
    pub fn load_every_routing(&self) -> usize {
        let Ok(tasks) = self.store.tasks() else {
            return 0;
        };
        tasks
            .iter()
            .filter(|t| t.controller_version > 0)
            .filter(|t| match self.routing(&t.name) {
                Ok(_) => true,
                Err(e) => {
                    tracing::warn!(task = %t.name, error = %e, "loading a task's routing; its next request tries again");
                    false
                }
            })
            .count()
    }

    /// A task's routing, from memory when cached (no record is read per request).
    pub fn routing(&self, task: &str) -> ServiceResult<Arc<TaskRouting>> {
        let generation = {
            let current = self.current.read().expect("lock");
            if let Some(r) = current.by_task.get(task) {
                return Ok(r.clone());
            }
            current.generation
        };
        let t = self.task(task)?;
        let live = self.load_controller(task, t.controller_version)?;
        let candidate = match (t.rollout_state.candidate, t.rollout.mode) {
            (0, _) | (_, RolloutMode::Immediate) => None,
            (v, mode) => Some((self.load_controller(task, v)?, mode, t.rollout.canary_share)),
        };
        let routing = Arc::new(TaskRouting { live, candidate });
        let mut current = self.current.write().expect("lock");
        if current.generation == generation {
            current.by_task.insert(task.to_string(), routing.clone());
        }
        Ok(routing)
    }

    /// The controller a new episode keyed `key` acts with: the canary candidate for its
    /// share of keys, else the live version.
    pub fn episode_controller(&self, task: &str, key: &[u8]) -> ServiceResult<Arc<LiveController>> {
        let routing = self.routing(task)?;
        Ok(match &routing.candidate {
            Some((c, RolloutMode::Canary, share)) if routes_to_candidate(*share, key) => c.clone(),
            _ => routing.live.clone(),
        })
    }

    /// Decides for a batch of steps with `live`; when `live` is its task's live version and
    /// a shadow candidate exists, the candidate decides too and its agreement is counted.
    pub fn decide(
        &self,
        live: &LiveController,
        inputs: &[ActInput],
    ) -> ServiceResult<Vec<Decision>> {
        let decisions = live.decide(inputs)?;
        let shadow = self
            .current
            .read()
            .expect("lock")
            .by_task
            .get(&live.record.task)
            .and_then(|r| match &r.candidate {
                Some((c, RolloutMode::Shadow, _))
                    if r.live.record.version == live.record.version =>
                {
                    Some(c.clone())
                }
                _ => None,
            });
        if let Some(candidate) = shadow {
            // A candidate that reads other values than the live version is not compared.
            if candidate.layout == live.layout
                && let Ok(theirs) = candidate.decide(inputs)
            {
                let range = live.pool[0].package.meta.action.clone();
                let agreed = decisions
                    .iter()
                    .zip(&theirs)
                    .filter(|(a, b)| agree(&range, &a.action, &b.action))
                    .count();
                let mut pending = self.shadow.lock().expect("lock");
                let entry = pending
                    .entry((live.record.task.clone(), candidate.record.version))
                    .or_default();
                entry.0 += inputs.len() as u64;
                entry.1 += agreed as u64;
            }
        }
        Ok(decisions)
    }

    /// Takes the shadow agreement not yet stored for a version (steps, agreed).
    pub(super) fn take_shadow(&self, task: &str, version: u32) -> (u64, u64) {
        self.shadow
            .lock()
            .expect("lock")
            .remove(&(task.to_string(), version))
            .unwrap_or_default()
    }

    /// Puts back what [`Library::take_shadow`] took when storing it failed.
    pub(super) fn return_shadow(&self, task: &str, version: u32, (steps, agreed): (u64, u64)) {
        let mut pending = self.shadow.lock().expect("lock");
        let entry = pending.entry((task.to_string(), version)).or_default();
        entry.0 += steps;
        entry.1 += agreed;
    }

    pub(super) fn pending_shadow(&self, task: &str, version: u32) -> (u64, u64) {
        self.shadow
            .lock()
            .expect("lock")
            .get(&(task.to_string(), version))
            .copied()
            .unwrap_or_default()
    }

    /// Stores a task's pending shadow agreement (written; durable at the next flush).
    pub(super) fn flush_shadow_of(&self, task: &str) -> ServiceResult<()> {
        let versions: Vec<u32> = self
            .shadow
            .lock()
            .expect("lock")
            .keys()
            .filter(|(t, _)| t == task)
            .map(|(_, v)| *v)
            .collect();
        for v in versions {
            let taken = self.take_shadow(task, v);
            self.store
                .add_shadow(task, v, taken.0, taken.1)
                .inspect_err(|_| self.return_shadow(task, v, taken))?;
        }
        Ok(())
    }

    /// Stores every task's pending shadow agreement and waits until it is on disk (shutdown).
    pub async fn flush_shadow(&self) -> ServiceResult<()> {
        let tasks: Vec<String> = self
            .shadow
            .lock()
            .expect("lock")
            .keys()
            .map(|(t, _)| t.clone())
            .collect();
        for t in tasks {
            self.flush_shadow_of(&t)?;
        }
        self.store.durable().await?;
        Ok(())
    }
}

fn agree(spec: &ActionSpec, a: &SkillAction, b: &SkillAction) -> bool {
    match (a, b, spec) {
        (SkillAction::Discrete(x), SkillAction::Discrete(y), _) => x == y,
        (
            SkillAction::Continuous(x),
            SkillAction::Continuous(y),
            ActionSpec::Continuous { low, high, .. },
        ) => {
            x.len() == y.len()
                && x.iter().zip(y).enumerate().all(|(i, (p, q))| {
                    let range = (high[i % high.len()] - low[i % low.len()])
                        .abs()
                        .max(f32::MIN_POSITIVE);
                    (p - q).abs() <= AGREEMENT_TOLERANCE * range
                })
        }
        _ => false,
    }
}
