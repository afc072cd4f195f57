//! Tasks: a pool of skill references (checked to serve one task together), the fit options
//! and the current controller.

use super::error::{ServiceError, ServiceResult, invalid, not_found, precondition, shown};
use super::library::Library;
use super::paging::Page;
use crate::learn::firl::FirlOptions;
use crate::policy::{ActionSpec, InputLayout};
use crate::records::*;

/// A pool's skill versions and what they share: the values clients send and the actions.
pub struct PoolSpec {
    pub records: Vec<SkillVersionRecord>,
    pub layout: InputLayout,
    pub action: ActionSpec,
}

impl Library {
    /// Resolves a pool's skill versions and checks that they can serve one task: clients
    /// send one kind of observation (MiniGrid values with as much of the agent's record as
    /// the widest skill reads, or one float vector length) and the skills act alike (the same
    /// number of discrete actions, or the same box). Each skill normalises the observation
    /// by its own spec.
    pub fn check_pool(&self, pool: &[SkillRefRecord]) -> ServiceResult<PoolSpec> {
        if pool.is_empty() {
            return Err(invalid("pool: a task needs at least one skill"));
        }
        if pool.len() > self.limits.max_pool_size {
            return Err(ServiceError::ResourceExhausted(format!(
                "pool: {} skills exceed the limit of {}",
                pool.len(),
                self.limits.max_pool_size
            )));
        }
        let records = pool
            .iter()
            .enumerate()
            .map(|(i, r)| {
                super::names::check_name(&format!("pool[{i}].name"), &r.name)?;
                self.skill_version(&r.name, r.version).map_err(|e| match e {
                    ServiceError::NotFound(m) => not_found(format!("pool[{i}]: {m}")),
                    other => other,
                })
            })
            .collect::<ServiceResult<Vec<_>>>()?;
        let first = &records[0];
        let mut layout = first.observation.layout();
        for (i, r) in records.iter().enumerate().skip(1) {
            layout = layout.join(r.observation.layout()).ok_or_else(|| {
                precondition(format!(
                    "pool[{i}]: skill {} reads {} ({} {:?}), but pool[0] ({}) reads {} ({} {:?}); a pool's skills must read the same observation",
                    shown(&r.name),
                    r.observation.layout().describe(),
                    r.observation.kind,
                    r.observation.shape,
                    shown(&first.name),
                    first.observation.layout().describe(),
                    first.observation.kind,
                    first.observation.shape
                ))
            })?;
            if !r.action.compatible(&first.action) {
                let kind = |a: &ActionSpec| match a {
                    ActionSpec::Discrete { n } => format!("{n} discrete actions"),
                    ActionSpec::Continuous { low, high, .. } => {
                        format!("continuous actions in {low:?}..{high:?}")
                    }
                };
                return Err(precondition(format!(
                    "pool[{i}]: skill {} has {}, but pool[0] ({}) has {}; a pool's skills must act alike (discrete and continuous skills never share a pool)",
                    shown(&r.name),
                    kind(&r.action),
                    shown(&first.name),
                    kind(&first.action)
                )));
            }
        }
        Ok(PoolSpec {
            action: first.action.clone(),
            layout,
            records,
        })
    }

    pub async fn create_task(&self, task: TaskRecord) -> ServiceResult<TaskRecord> {
        super::names::check_name("spec.name", &task.name)?;
        super::text::check_description("spec.description", &task.description)?;
        self.check_pool(&task.pool).map_err(|e| e.under("spec"))?;
        task.rollout.check("spec.rollout.")?;
        {
            let _g = self.store.lock_tasks()?;
            if !self.store.insert_task(&task)? {
                return Err(ServiceError::AlreadyExists(format!(
                    "spec.name: task {} exists",
                    shown(&task.name)
                )));
            }
        }
        self.store.durable().await?;
        Ok(task)
    }

    pub fn task(&self, name: &str) -> ServiceResult<TaskRecord> {
        self.store
            .task(name)?
            .ok_or_else(|| not_found(format!("task: no task named {}", shown(name))))
    }

    pub fn list_tasks(&self) -> ServiceResult<Vec<TaskRecord>> {
        Ok(self.store.tasks()?)
    }

    /// One page of the tasks, by name.
    pub fn list_tasks_page(&self, page: Page) -> ServiceResult<(Vec<TaskRecord>, Option<String>)> {
        let after = self
            .list_tasks()?
            .into_iter()
            .filter(|t| page.after.is_empty() || t.name.as_str() > page.after)
            .map(Ok);
        page.take(after, |t| &t.name)
    }

    pub async fn update_pool(
        &self,
        name: &str,
        pool: Vec<SkillRefRecord>,
    ) -> ServiceResult<TaskRecord> {
        self.check_pool(&pool)?;
        let task = self.edit_task(name, |t| t.pool = pool).await?;
        self.settings_changed(&task).await?;
        Ok(task)
    }

    /// Replaces a task's fit settings (checked by the caller against their ranges). The live
    /// controller stays; the next fit uses them.
    pub async fn set_fit(&self, name: &str, options: FirlOptions) -> ServiceResult<TaskRecord> {
        let task = self.edit_task(name, |t| t.options = options).await?;
        self.settings_changed(&task).await?;
        Ok(task)
    }

    /// With a job runner installed, a task whose pool or fit settings were just edited is
    /// refitted when lifelong learning's rule says so.
    async fn settings_changed(&self, task: &TaskRecord) -> ServiceResult<()> {
        if let Some(jobs) = self.job_runner() {
            jobs.settings_changed(task).await?;
        }
        Ok(())
    }

    /// One change to a stored task under the task lock, durable when this returns.
    async fn edit_task(
        &self,
        name: &str,
        change: impl FnOnce(&mut TaskRecord),
    ) -> ServiceResult<TaskRecord> {
        let task = {
            let _g = self.store.lock_tasks()?;
            let mut task = self.task(name)?;
            change(&mut task);
            task.updated_ms = now_ms();
            self.store.put_task(&task)?;
            task
        };
        self.store.durable().await?;
        Ok(task)
    }

    /// Drops cached current controllers (one task's, or all), after the change is stored.
    /// A replica of a shared library loads them again at once, so that it keeps acting from
    /// memory while the store is unreachable.
    pub(super) fn forget_current(&self, task: Option<&str>) {
        {
            let mut current = self.current.write().expect("lock");
            current.generation += 1;
            match task {
                Some(t) => {
                    current.by_task.remove(t);
                }
                None => current.by_task.clear(),
            }
        }
        if self.store.is_shared() {
            match task {
                // A task removed, or not yet fitted: nothing to load; its next request says so.
                Some(t) => drop(self.routing(t)),
                None => drop(self.load_every_routing()),
            }
        }
    }

    /// Lifelong learning's rule, for a task whose pool was just edited: refit it when it asks
    /// for automatic refits and has demonstrations to fit on.
    pub fn refits_after_pool_edit(&self, task: &TaskRecord) -> ServiceResult<bool> {
        Ok(task.auto_refit && !self.fit_demos(task)?.is_empty())
    }

    /// Lifelong learning's rule, for a skill that just got a new version: the tasks to refit
    /// are those with automatic refits and demonstrations whose pool follows the skill's
    /// latest version (version 0); pinned references are not moved.
    pub fn tasks_to_refit_for_skill(&self, skill: &str) -> ServiceResult<Vec<String>> {
        let mut names = Vec::new();
        for task in self.list_tasks()? {
            let follows = task.pool.iter().any(|r| r.name == skill && r.version == 0);
            if follows && self.refits_after_pool_edit(&task)? {
                names.push(task.name);
            }
        }
        Ok(names)
    }
}
