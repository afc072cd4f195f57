//! The skill library: versioned skills, tasks with skill pools, demonstrations, background
//! fits and controller versions, over [`crate::store::Store`]. gRPC adapters call these
//! methods; nothing here knows about protobuf.

use super::error::{ServiceError, ServiceResult, invalid, not_found, precondition};
use super::records::*;
use crate::demo::DemoStep;
use crate::learn::firl::{self, ControllerConfig, ControllerInput, FirlModel};
use crate::policy::skill::{weights_from_safetensors, weights_to_safetensors};
use crate::policy::{
    ActionSpec, InputLayout, LayerWeights, MlpConfig, Observation, ObservationSpec, Skill,
    SkillAction, SkillMeta, SkillPackage,
};
use crate::store::{INLINE_LIMIT, Store, key2, prefix};
use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex, RwLock};

/// Limits on what clients may send (configurable in `firl serve`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Limits {
    pub max_weights_bytes: u64,
    pub max_demo_steps: usize,
    pub max_pool_size: usize,
    pub max_batch: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_weights_bytes: 64 * 1024 * 1024,
            max_demo_steps: 100_000,
            max_pool_size: 64,
            max_batch: 4096,
        }
    }
}

/// A new skill version as uploaded (weights already decoded).
pub struct NewSkill {
    pub name: String,
    pub description: String,
    pub labels: BTreeMap<String, String>,
    pub observation: ObservationSpec,
    pub action: ActionSpec,
    pub network: MlpConfig,
    pub weights: Vec<LayerWeights>,
}

/// A fitted controller ready to act, with its pool loaded.
pub struct LiveController {
    pub record: ControllerRecord,
    pub model: FirlModel,
    pub pool: Vec<Arc<Skill>>,
    /// What clients send for this pool.
    pub layout: InputLayout,
}

/// A pool's skill versions and what they share: the values clients send and the actions.
pub struct PoolSpec {
    pub records: Vec<SkillVersionRecord>,
    pub layout: InputLayout,
    pub action: ActionSpec,
}

/// One demonstration step as a client sends it, before it is checked against the task's pool.
#[derive(Clone, Debug, PartialEq)]
pub struct RawStep {
    pub observation: Vec<f32>,
    pub minimal: Vec<f32>,
    pub features: Vec<f32>,
    pub action: u32,
    pub continuous_action: Vec<f32>,
    pub reward: f32,
}

impl From<&DemoStep> for RawStep {
    fn from(s: &DemoStep) -> RawStep {
        let (action, continuous_action) = match &s.action {
            SkillAction::Discrete(a) => (*a as u32, Vec::new()),
            SkillAction::Continuous(a) => (0, a.clone()),
        };
        RawStep {
            observation: s.observation.to_values(),
            minimal: s.minimal_obs.clone(),
            features: s.features.clone(),
            action,
            continuous_action,
            reward: s.reward,
        }
    }
}

impl PoolSpec {
    /// Decodes and checks one demonstration step (`field` names it in errors).
    pub fn demo_step(&self, field: &str, s: RawStep) -> ServiceResult<DemoStep> {
        let observation = self
            .layout
            .decode(&format!("{field}.observation"), &s.observation)
            .map_err(invalid)?;
        for (name, values) in [("minimal", &s.minimal), ("features", &s.features)] {
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(invalid(format!(
                    "{field}.{name}[{i}]: {} is not finite",
                    values[i]
                )));
            }
        }
        if !s.reward.is_finite() {
            return Err(invalid(format!(
                "{field}.reward: {} is not finite",
                s.reward
            )));
        }
        let action = if s.continuous_action.is_empty() {
            SkillAction::Discrete(s.action as usize)
        } else if s.action != 0 {
            return Err(invalid(format!(
                "{field}.action: {} sent beside continuous_action; send one of them",
                s.action
            )));
        } else {
            SkillAction::Continuous(s.continuous_action)
        };
        self.action.check(field, &action).map_err(invalid)?;
        Ok(DemoStep {
            observation,
            minimal_obs: s.minimal,
            features: s.features,
            action,
            reward: s.reward,
        })
    }
}

pub fn validate_name(field: &str, name: &str) -> ServiceResult<()> {
    let ok = !name.is_empty()
        && name.len() <= 128
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"-_.".contains(&b));
    if ok {
        Ok(())
    } else {
        Err(invalid(format!(
            "{field}: {name:?} must be 1-128 characters of letters, digits, '-', '_' or '.'"
        )))
    }
}

/// The current-controller cache. `generation` counts invalidations: a reader that resolved
/// a controller from the database inserts it only if no invalidation happened since it began
/// (checked under the write lock), so a controller replaced meanwhile is never cached.
#[derive(Default)]
struct CurrentControllers {
    by_task: HashMap<String, Arc<LiveController>>,
    generation: u64,
}

pub struct Library {
    pub store: Store,
    pub limits: Limits,
    skills: RwLock<HashMap<(String, u32), Arc<Skill>>>,
    controllers: RwLock<HashMap<(String, u32), Arc<LiveController>>>,
    /// Each task's current controller, so acting reads no record per request.
    current: RwLock<CurrentControllers>,
    /// Serialises read-modify-write of task records.
    task_lock: Mutex<()>,
}

impl Library {
    pub fn new(store: Store, limits: Limits) -> Library {
        Library {
            store,
            limits,
            skills: RwLock::default(),
            controllers: RwLock::default(),
            current: RwLock::default(),
            task_lock: Mutex::new(()),
        }
    }

    // ------------------------------------------------------------ skills

    /// Stores a new immutable version; returns it (durable when this returns).
    pub async fn put_skill(&self, new: NewSkill) -> ServiceResult<SkillVersionRecord> {
        validate_name("manifest.name", &new.name)?;
        let meta = SkillMeta {
            format: crate::policy::skill::SKILL_FORMAT.into(),
            version: crate::policy::skill::SKILL_VERSION,
            name: new.name.clone(),
            description: new.description.clone(),
            observation: new.observation.clone(),
            action: new.action.clone(),
            weights_sha256: String::new(),
            training: None,
            eval: None,
        };
        let package = SkillPackage {
            meta,
            network: new.network.clone(),
            weights: new.weights,
        };
        package
            .validate()
            .map_err(|e| invalid(format!("manifest/weights: {e:#}")))?;
        let bytes = weights_to_safetensors(&package.weights);
        if bytes.len() as u64 > self.limits.max_weights_bytes {
            return Err(ServiceError::ResourceExhausted(format!(
                "weights: {} bytes exceed the limit of {}",
                bytes.len(),
                self.limits.max_weights_bytes
            )));
        }
        let digest = self.store.blobs.put(&bytes)?;
        let record = {
            let _g = self.task_lock.lock().expect("lock");
            let head: Option<SkillHead> = Store::get(&self.store.skills, new.name.as_bytes())?;
            let version = head.map_or(1, |h| h.latest + 1);
            let record = SkillVersionRecord {
                v: 1,
                name: new.name.clone(),
                version,
                description: new.description,
                labels: new.labels,
                observation: new.observation,
                action: new.action,
                network: new.network,
                weights_sha256: digest,
                weights_bytes: bytes.len() as u64,
                deprecated: false,
                created_ms: now_ms(),
            };
            Store::put(
                &self.store.versions,
                &key2(&new.name, version.into(), 4),
                &record,
            )?;
            Store::put(
                &self.store.skills,
                new.name.as_bytes(),
                &SkillHead {
                    v: 1,
                    name: new.name.clone(),
                    latest: version,
                },
            )?;
            record
        };
        self.store.durable().await?;
        tracing::info!(skill = %record.name, version = record.version, "skill version stored");
        Ok(record)
    }

    pub fn skill_versions(&self, name: &str) -> ServiceResult<Vec<SkillVersionRecord>> {
        let versions: Vec<SkillVersionRecord> = Store::scan(&self.store.versions, &prefix(name))?;
        if versions.is_empty() {
            return Err(not_found(format!("name: no skill named {name:?}")));
        }
        Ok(versions)
    }

    /// A version (0: latest non-deprecated).
    pub fn skill_version(&self, name: &str, version: u32) -> ServiceResult<SkillVersionRecord> {
        if version == 0 {
            return self
                .skill_versions(name)?
                .into_iter()
                .rev()
                .find(|v| !v.deprecated)
                .ok_or_else(|| {
                    precondition(format!(
                        "name: every version of skill {name:?} is deprecated"
                    ))
                });
        }
        Store::get(&self.store.versions, &key2(name, version.into(), 4))?
            .ok_or_else(|| not_found(format!("version: skill {name:?} has no version {version}")))
    }

    pub fn skill_weights(&self, record: &SkillVersionRecord) -> ServiceResult<Vec<u8>> {
        Ok(self.store.blobs.get(&record.weights_sha256)?)
    }

    /// The loaded network of a version (cached; versions are immutable).
    pub fn load_skill(&self, record: &SkillVersionRecord) -> ServiceResult<Arc<Skill>> {
        let key = (record.name.clone(), record.version);
        if let Some(s) = self.skills.read().expect("lock").get(&key) {
            return Ok(s.clone());
        }
        let bytes = self.skill_weights(record)?;
        let weights = weights_from_safetensors(&bytes)?;
        let meta = SkillMeta {
            format: crate::policy::skill::SKILL_FORMAT.into(),
            version: crate::policy::skill::SKILL_VERSION,
            name: record.name.clone(),
            description: record.description.clone(),
            observation: record.observation.clone(),
            action: record.action.clone(),
            weights_sha256: record.weights_sha256.clone(),
            training: None,
            eval: None,
        };
        let skill = Arc::new(Skill::new(SkillPackage {
            meta,
            network: record.network.clone(),
            weights,
        })?);
        self.skills
            .write()
            .expect("lock")
            .insert(key, skill.clone());
        Ok(skill)
    }

    /// Latest version of every skill, by name, optionally filtered by labels; paged by name.
    pub fn list_skills(
        &self,
        labels: &BTreeMap<String, String>,
        after: &str,
        limit: usize,
    ) -> ServiceResult<(Vec<SkillVersionRecord>, Option<String>)> {
        let mut out = Vec::new();
        let start = if after.is_empty() {
            Vec::new()
        } else {
            [after.as_bytes(), &[0]].concat()
        };
        for kv in self.store.skills.range(start..) {
            let (_, v) = kv?;
            let head: SkillHead = serde_json::from_slice(&v).map_err(anyhow::Error::from)?;
            let latest = self.skill_version(&head.name, head.latest)?;
            if labels.iter().all(|(k, v)| latest.labels.get(k) == Some(v)) {
                if out.len() == limit {
                    let next = out.last().map(|r: &SkillVersionRecord| r.name.clone());
                    return Ok((out, next));
                }
                out.push(latest);
            }
        }
        Ok((out, None))
    }

    pub async fn deprecate(&self, name: &str, version: u32) -> ServiceResult<SkillVersionRecord> {
        if version == 0 {
            return Err(invalid(
                "version: name the version to deprecate (0 is not a version)",
            ));
        }
        let mut record = self.skill_version(name, version)?;
        record.deprecated = true;
        Store::put(
            &self.store.versions,
            &key2(name, version.into(), 4),
            &record,
        )?;
        self.store.durable().await?;
        // Controllers pin their versions, but which one is current may follow from it.
        self.forget_current(None);
        Ok(record)
    }

    // ------------------------------------------------------------ tasks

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
                validate_name(&format!("pool[{i}].name"), &r.name)?;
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
                    "pool[{i}]: skill {:?} reads {} ({} {:?}), but pool[0] ({:?}) reads {} ({} {:?}); a pool's skills must read the same observation",
                    r.name,
                    r.observation.layout().describe(),
                    r.observation.kind,
                    r.observation.shape,
                    first.name,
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
                    "pool[{i}]: skill {:?} has {}, but pool[0] ({:?}) has {}; a pool's skills must act alike (discrete and continuous skills never share a pool)",
                    r.name,
                    kind(&r.action),
                    first.name,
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
        validate_name("spec.name", &task.name)?;
        self.check_pool(&task.pool)?;
        {
            let _g = self.task_lock.lock().expect("lock");
            if self.store.tasks.contains_key(task.name.as_bytes())? {
                return Err(ServiceError::AlreadyExists(format!(
                    "spec.name: task {:?} exists",
                    task.name
                )));
            }
            Store::put(&self.store.tasks, task.name.as_bytes(), &task)?;
        }
        self.store.durable().await?;
        Ok(task)
    }

    pub fn task(&self, name: &str) -> ServiceResult<TaskRecord> {
        Store::get(&self.store.tasks, name.as_bytes())?
            .ok_or_else(|| not_found(format!("task: no task named {name:?}")))
    }

    pub fn list_tasks(&self) -> ServiceResult<Vec<TaskRecord>> {
        Ok(Store::scan(&self.store.tasks, &[])?)
    }

    pub async fn update_pool(
        &self,
        name: &str,
        pool: Vec<SkillRefRecord>,
    ) -> ServiceResult<TaskRecord> {
        self.check_pool(&pool)?;
        let task = {
            let _g = self.task_lock.lock().expect("lock");
            let mut task = self.task(name)?;
            task.pool = pool;
            task.updated_ms = now_ms();
            Store::put(&self.store.tasks, name.as_bytes(), &task)?;
            task
        };
        self.store.durable().await?;
        Ok(task)
    }

    /// Makes `version` the task's current controller.
    pub async fn set_current_controller(&self, name: &str, version: u32) -> ServiceResult<()> {
        {
            let _g = self.task_lock.lock().expect("lock");
            let mut task = self.task(name)?;
            if version > task.controller_version {
                task.controller_version = version;
                task.updated_ms = now_ms();
                Store::put(&self.store.tasks, name.as_bytes(), &task)?;
            }
        }
        self.store.durable().await?;
        self.forget_current(Some(name));
        Ok(())
    }

    /// Drops cached current controllers (one task's, or all), after the change is stored.
    fn forget_current(&self, task: Option<&str>) {
        let mut current = self.current.write().expect("lock");
        current.generation += 1;
        match task {
            Some(t) => {
                current.by_task.remove(t);
            }
            None => current.by_task.clear(),
        }
    }

    // ------------------------------------------------------------ demonstrations

    /// Stores a demonstration after checking every step against the task's pool: the
    /// observation against what its skills read, the action against how they act.
    pub async fn add_demo(
        &self,
        task: &str,
        description: String,
        feature_names: Vec<String>,
        steps: Vec<RawStep>,
    ) -> ServiceResult<DemoRecord> {
        let t = self.task(task)?;
        if steps.is_empty() {
            return Err(invalid("steps: a demonstration needs at least one step"));
        }
        if steps.len() > self.limits.max_demo_steps {
            return Err(ServiceError::ResourceExhausted(format!(
                "steps: {} steps exceed the limit of {}",
                steps.len(),
                self.limits.max_demo_steps
            )));
        }
        let pool = self.check_pool(&t.pool)?;
        let steps: Vec<DemoStep> = steps
            .into_iter()
            .enumerate()
            .map(|(i, s)| pool.demo_step(&format!("steps[{i}]"), s))
            .collect::<ServiceResult<_>>()?;
        let id = self.store.next_id(&format!("demo.{task}"))?;
        let total_reward = steps.iter().map(|s| s.reward).sum();
        let json = serde_json::to_vec(&steps).map_err(anyhow::Error::from)?;
        let (inline, blob) = if json.len() > INLINE_LIMIT {
            (None, Some(self.store.blobs.put(&json)?))
        } else {
            (Some(steps.clone()), None)
        };
        let record = DemoRecord {
            v: 1,
            task: task.into(),
            id,
            description,
            feature_names,
            total_reward,
            steps_count: steps.len() as u32,
            steps: inline,
            steps_blob: blob,
            created_ms: now_ms(),
        };
        Store::put(&self.store.demos, &key2(task, id, 8), &record)?;
        self.store.durable().await?;
        Ok(record)
    }

    pub fn demos(&self, task: &str) -> ServiceResult<Vec<DemoRecord>> {
        self.task(task)?;
        Ok(Store::scan(&self.store.demos, &prefix(task))?)
    }

    pub fn demo_steps(&self, d: &DemoRecord) -> ServiceResult<Vec<DemoStep>> {
        match (&d.steps, &d.steps_blob) {
            (Some(s), _) => Ok(s.clone()),
            (None, Some(blob)) => {
                let bytes = self.store.blobs.get(blob)?;
                Ok(serde_json::from_slice(&bytes).map_err(anyhow::Error::from)?)
            }
            (None, None) => Err(ServiceError::Internal(anyhow::anyhow!(
                "demonstration {} has no steps",
                d.id
            ))),
        }
    }

    pub async fn delete_demo(&self, task: &str, id: u64) -> ServiceResult<()> {
        self.task(task)?;
        if self.store.demos.remove(key2(task, id, 8))?.is_none() {
            return Err(not_found(format!(
                "id: task {task:?} has no demonstration {id}"
            )));
        }
        self.store.durable().await?;
        Ok(())
    }

    // ------------------------------------------------------------ fitting and acting

    /// Fits a controller for `task` from its stored demonstrations (blocking; run it off the
    /// async threads). Stores the new controller version and returns it.
    pub fn fit_blocking(
        &self,
        task_name: &str,
        job_id: u64,
        on_epoch: &mut dyn FnMut(u32, f64) -> bool,
    ) -> ServiceResult<ControllerRecord> {
        let task = self.task(task_name)?;
        let pool_records = self.check_pool(&task.pool)?.records;
        let demos = self.demos(task_name)?;
        if demos.is_empty() {
            return Err(precondition(format!(
                "task {task_name:?} has no demonstrations to fit on"
            )));
        }
        let demos: Vec<Vec<DemoStep>> = demos
            .iter()
            .map(|d| self.demo_steps(d))
            .collect::<ServiceResult<_>>()?;
        let demos: Vec<&[DemoStep]> = demos.iter().map(Vec::as_slice).collect();
        let pool: Vec<Arc<Skill>> = pool_records
            .iter()
            .map(|r| self.load_skill(r))
            .collect::<ServiceResult<_>>()?;
        let refs: Vec<&Skill> = pool.iter().map(|s| s.as_ref()).collect();
        let mut opts = task.options.clone();
        opts.input = task.input.clone();
        let model = firl::agent::fit_model_with(&refs, &demos, &opts, &mut |p| {
            on_epoch(p.epoch as u32, p.loss)
        })
        .map_err(|e| {
            let msg = format!("{e:#}");
            if msg == "cancelled" {
                precondition("cancelled")
            } else {
                precondition(format!("fit failed: {msg}"))
            }
        })?;
        // Version allocation and insert under one lock: concurrent fits get distinct versions.
        let _guard = self.task_lock.lock().expect("lock");
        let version = {
            let existing: Vec<ControllerRecord> =
                Store::scan(&self.store.controllers, &prefix(task_name))?;
            existing.last().map_or(1, |c| c.version + 1)
        };
        let record = ControllerRecord {
            v: 1,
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
            layers: model
                .controller
                .export()
                .iter()
                .map(StoredLayer::from)
                .collect(),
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
        };
        Store::put(
            &self.store.controllers,
            &key2(task_name, version.into(), 4),
            &record,
        )?;
        Ok(record)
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
                "task {task:?} has no fitted controller yet; StartFit first"
            )));
        }
        Store::get(&self.store.controllers, &key2(task, version.into(), 4))?.ok_or_else(|| {
            not_found(format!(
                "controller_version: task {task:?} has no controller {version}"
            ))
        })
    }

    /// A controller ready to act: version 0 is the task's current one. Resolved from memory
    /// when cached (no record is read or decoded per request); controller versions are
    /// immutable, and the current one is forgotten whenever it changes.
    pub fn live_controller(&self, task: &str, version: u32) -> ServiceResult<Arc<LiveController>> {
        if version == 0 {
            let generation = {
                let current = self.current.read().expect("lock");
                if let Some(live) = current.by_task.get(task) {
                    return Ok(live.clone());
                }
                current.generation
            };
            let live = self.load_controller(task, 0)?;
            let mut current = self.current.write().expect("lock");
            if current.generation == generation {
                current.by_task.insert(task.to_string(), live.clone());
            }
            return Ok(live);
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
    fn load_controller(&self, task: &str, version: u32) -> ServiceResult<Arc<LiveController>> {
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
        let layers: Vec<LayerWeights> = record.layers.iter().map(LayerWeights::from).collect();
        let model = FirlModel::from_parts(config, &layers, record.input.clone())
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
                    "controller {} of task {task:?}: its skills read different observations",
                    record.version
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

/// One action decision.
pub struct Decision {
    pub action: SkillAction,
    pub skill: usize,
    pub weights: Vec<f32>,
}

/// One step to act on: the observation (decoded by the controller's layout), the minimal
/// observation and the named features the controller may read.
pub struct ActInput {
    pub observation: Observation,
    pub minimal: Vec<f32>,
    pub features: Vec<f32>,
}

impl LiveController {
    /// Decodes a client's observation values by what this controller's skills read.
    pub fn decode(&self, field: &str, values: &[f32]) -> ServiceResult<Observation> {
        self.layout.decode(field, values).map_err(invalid)
    }

    /// Decides for a batch of steps: the controller weighs the skills on what it reads, and
    /// each chosen skill acts, once per batch, on the observations it was chosen for.
    pub fn decide(&self, inputs: &[ActInput]) -> ServiceResult<Vec<Decision>> {
        let n = inputs.len();
        let mut rows = Vec::with_capacity(n * self.model.input.len());
        for step in inputs {
            let before = rows.len();
            match &self.model.input {
                ControllerInput::Minimal { len } if step.minimal.len() != *len => {
                    return Err(invalid(format!(
                        "observation.minimal: {} values, the controller reads {len}",
                        step.minimal.len()
                    )));
                }
                ControllerInput::Features { indices, .. }
                    if indices.iter().any(|&i| i >= step.features.len()) =>
                {
                    return Err(invalid(format!(
                        "observation.features: {} values, the controller reads named features {:?}",
                        step.features.len(),
                        self.record.selected_features
                    )));
                }
                _ => {}
            }
            self.model
                .input
                .row(&step.observation, &step.minimal, &step.features, &mut rows);
            if rows.len() - before != self.model.input.len() {
                return Err(invalid(format!(
                    "observation.observation: the controller reads the full observation of {} values",
                    self.model.input.len()
                )));
            }
        }
        let w = self.model.weights(&rows, n);
        let k = self.pool.len();
        let choice: Vec<usize> = (0..n)
            .map(|b| crate::policy::argmax(&w[b * k..(b + 1) * k]))
            .collect();
        let mut actions: Vec<Option<SkillAction>> = vec![None; n];
        for (s, skill) in self.pool.iter().enumerate() {
            let members: Vec<usize> = (0..n).filter(|&b| choice[b] == s).collect();
            if members.is_empty() {
                continue;
            }
            let batch: Vec<&Observation> =
                members.iter().map(|&b| &inputs[b].observation).collect();
            for (&b, a) in members.iter().zip(skill.act(&batch)) {
                actions[b] = Some(a);
            }
        }
        Ok(actions
            .into_iter()
            .enumerate()
            .map(|(b, action)| Decision {
                action: action.expect("every step has a chosen skill"),
                skill: choice[b],
                weights: w[b * k..(b + 1) * k].to_vec(),
            })
            .collect())
    }
}
