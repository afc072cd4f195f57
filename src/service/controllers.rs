//! Controllers: fitting one from the task's demonstrations (run by the fit jobs), stored
//! immutable versions, and the cache that resolves a task's current controller from memory.

use super::acting::LiveController;
use super::error::{ServiceError, ServiceResult, not_found, precondition, shown};
use super::library::Library;
use crate::demo::DemoStep;
use crate::learn::firl::{self, ControllerConfig, FirlModel, FitError, FitQuality};
use crate::policy::{InputLayout, Skill};
use crate::records::*;
use std::sync::Arc;

/// What a fit that ran produced.
#[derive(Debug)]
pub enum FitOutcome {
    /// A new controller version, stored (its report passed the quality gate, or was forced).
    Stored(Box<ControllerRecord>),
    /// The quality gate refused the controller; nothing was stored. `reason` names the worst
    /// stage or run, the nearest skill and what to do.
    Refused {
        report: Box<FitQuality>,
        reason: String,
    },
}

impl Library {
    /// Refuses a fit whose memory estimate is above `max_fit_memory_bytes`: 16 bytes per
    /// weight (the weight, its gradient, Adam's two moments) and 12 per activation of every
    /// demonstration step (forward value, gradient, the layer's output buffer), over the
    /// widest input the controller may read.
    fn check_fit_memory(
        &self,
        task: &TaskRecord,
        demos: &[&[DemoStep]],
        pool: usize,
    ) -> ServiceResult<()> {
        let steps: u64 = demos.iter().map(|d| d.len() as u64).sum();
        let input = demos
            .iter()
            .flat_map(|d| d.first())
            .map(|s| s.observation.to_values().len() + s.minimal_obs.len() + s.features.len())
            .max()
            .unwrap_or(0) as u64;
        let mut widths = vec![input];
        widths.extend(task.options.fit.hidden.iter().map(|&h| h as u64));
        widths.push(pool as u64);
        let weights: u64 = widths.windows(2).map(|w| (w[0] + 1) * w[1]).sum();
        let activations: u64 = steps * widths.iter().sum::<u64>();
        let estimate = 16 * weights + 12 * activations;
        let limit = self.limits.max_fit_memory_bytes;
        if estimate > limit {
            return Err(precondition(format!(
                "fit needs about {} MB ({weights} weights, {steps} steps), above max_fit_memory_bytes ({} MB): use narrower spec.fit.hidden layers or fewer demonstration steps",
                estimate >> 20,
                limit >> 20
            )));
        }
        Ok(())
    }

    /// Fits a controller for `task` from its stored demonstrations (blocking; run it off the
    /// async threads) and judges its report by the task's quality gate. A controller that
    /// passes, or fails with `force`, is stored as a new version and returned; otherwise
    /// nothing is stored.
    pub fn fit_blocking(
        &self,
        task_name: &str,
        job_id: u64,
        force: bool,
        on_epoch: &mut dyn FnMut(u32, f64) -> bool,
    ) -> ServiceResult<FitOutcome> {
        let task = self.task(task_name)?;
        let pool_records = self.check_pool(&task.pool)?.records;
        let demos = self.fit_demos(&task)?;
        if demos.is_empty() {
            return Err(precondition(format!(
                "task {} has no demonstrations to fit on",
                shown(task_name)
            )));
        }
        let demo_ids: Vec<u64> = demos.iter().map(|d| d.id).collect();
        let demos: Vec<Vec<DemoStep>> = demos
            .iter()
            .map(|d| self.demo_steps(d))
            .collect::<ServiceResult<_>>()?;
        let demos: Vec<&[DemoStep]> = demos.iter().map(Vec::as_slice).collect();
        self.check_fit_memory(&task, &demos, pool_records.len())?;
        let pool: Vec<Arc<Skill>> = pool_records
            .iter()
            .map(|r| self.load_skill(r))
            .collect::<ServiceResult<_>>()?;
        let refs: Vec<&Skill> = pool.iter().map(|s| s.as_ref()).collect();
        let mut opts = task.options.clone();
        opts.input = task.input.clone();
        let mut model = firl::agent::fit_model_for(&refs, &demos, &demo_ids, &opts, &mut |p| {
            on_epoch(p.epoch as u32, p.loss)
        })
        .map_err(|e| match e.downcast_ref::<FitError>() {
            Some(FitError::Cancelled) => ServiceError::Cancelled,
            _ => precondition(format!("fit failed: {e:#}")),
        })?;
        model.quality.judge(&opts.fit.gate, force);
        if let Some(reason) = model.quality.refusal()
            && !force
        {
            let live = match self.task(task_name)?.controller_version {
                0 => "The task still has no controller".to_string(),
                v => format!("Controller {v} stays live"),
            };
            return Ok(FitOutcome::Refused {
                report: Box::new(model.quality),
                reason: format!("{reason}. {live}"),
            });
        }
        // Version allocation and insert under one lock: concurrent fits get distinct versions.
        let _guard = self.store.lock_tasks()?;
        let version = self.store.latest_controller_version(task_name)? + 1;
        let record = ControllerRecord {
            task: task_name.into(),
            version,
            skills: pool_records
                .iter()
                .map(|r| SkillRefRecord {
                    name: r.name.clone(),
                    version: r.version,
                })
                .collect(),
            input: model.input.clone(),
            hidden: model.config.hidden.clone(),
            layers: model.controller.export(),
            selected_features: model
                .selection
                .as_ref()
                .map(|s| s.names.clone())
                .unwrap_or_default(),
            final_loss: model.report.final_loss,
            matched_fraction: model.report.matched_fraction,
            epochs: model.report.epochs as u32,
            job_id,
            created_ms: now_ms(),
            report: Some(model.quality),
        };
        self.store.put_controller(&record)?;
        Ok(FitOutcome::Stored(Box::new(record)))
    }

    /// The controller job `job_id` stored for `task`, if an earlier run of the job got as
    /// far as storing it (it is the task's newest: versions are allocated in order).
    pub fn stored_controller_of(
        &self,
        task: &str,
        job_id: u64,
    ) -> ServiceResult<Option<ControllerRecord>> {
        let latest = self.store.latest_controller_version(task)?;
        if latest == 0 {
            return Ok(None);
        }
        Ok(self
            .store
            .controller(task, latest)?
            .filter(|c| c.job_id == job_id))
    }

    pub fn controller_record(&self, task: &str, version: u32) -> ServiceResult<ControllerRecord> {
        let t = self.task(task)?;
        let version = if version == 0 {
            t.controller_version
        } else {
            version
        };
        if version == 0 {
            return Err(precondition(format!(
                "task {} has no fitted controller yet; StartFit first",
                shown(task)
            )));
        }
        self.store.controller(task, version)?.ok_or_else(|| {
            not_found(format!(
                "controller_version: task {} has no controller {version}",
                shown(task)
            ))
        })
    }

    /// A controller ready to act: version 0 is the task's live one. Resolved from memory
    /// when cached (no record is read or decoded per request); controller versions are
    /// immutable, and a task's routing is forgotten whenever it changes.
    pub fn live_controller(&self, task: &str, version: u32) -> ServiceResult<Arc<LiveController>> {
        if version == 0 {
            return Ok(self.routing(task)?.live.clone());
        }
        if let Some(c) = self
            .controllers
            .read()
            .expect("lock")
            .get(&(task.to_string(), version))
        {
            return Ok(c.clone());
        }
        self.load_controller(task, version)
    }

    /// Reads a controller's record (0: the current one) and loads it with its pool (cached
    /// by version).
    pub(super) fn load_controller(
        &self,
        task: &str,
        version: u32,
    ) -> ServiceResult<Arc<LiveController>> {
        let record = self.controller_record(task, version)?;
        let key = (task.to_string(), record.version);
        if let Some(c) = self.controllers.read().expect("lock").get(&key) {
            return Ok(c.clone());
        }
        let pool: Vec<Arc<Skill>> = record
            .skills
            .iter()
            .map(|r| {
                self.skill_version(&r.name, r.version)
                    .and_then(|v| self.load_skill(&v))
            })
            .collect::<ServiceResult<_>>()?;
        let config = ControllerConfig::new(record.input.len(), pool.len())
            .with_hidden(record.hidden.clone());
        let model = FirlModel::from_parts(config, &record.layers, record.input.clone())
            .map_err(|e| ServiceError::Internal(anyhow::anyhow!(e)))?;
        let layout = pool
            .iter()
            .map(|s| s.package.meta.observation.layout())
            .try_fold(None, |acc: Option<InputLayout>, l| match acc {
                None => Some(Some(l)),
                Some(a) => a.join(l).map(Some),
            })
            .flatten()
            .ok_or_else(|| {
                ServiceError::Internal(anyhow::anyhow!(
                    "controller {} of task {}: its skills read different observations",
                    record.version,
                    shown(task)
                ))
            })?;
        let live = Arc::new(LiveController {
            record,
            model,
            pool,
            layout,
        });
        self.controllers
            .write()
            .expect("lock")
            .insert(key, live.clone());
        Ok(live)
    }
}
