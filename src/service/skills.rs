//! Skills: immutable versions stored with their weights in the blob store, loaded networks
//! cached by version.

use super::error::{ServiceError, ServiceResult, invalid, not_found, precondition, shown};
use super::library::Library;
use super::paging::Page;
use crate::policy::skill::{weights_from_safetensors, weights_to_safetensors};
use crate::policy::{
    ActionSpec, LayerWeights, MlpConfig, ObservationSpec, Skill, SkillMeta, SkillPackage,
};
use crate::records::*;
use std::collections::BTreeMap;
use std::sync::Arc;

/// A new skill version as uploaded (weights already decoded).
pub struct NewSkill {
    pub name: String,
    pub description: String,
    pub labels: BTreeMap<String, String>,
    pub observation: ObservationSpec,
    pub action: ActionSpec,
    pub network: MlpConfig,
    pub weights: Vec<LayerWeights>,
    /// The client means a breaking change: store it even if it reads or acts otherwise than
    /// the version tasks follow now (they are pinned to that version).
    pub breaking_change: bool,
}

/// How a new version reads or acts otherwise than `old` (None: clients and tasks using `old`
/// can use it as they are; normalisation alone may differ).
fn breaking_difference(
    old: &SkillVersionRecord,
    observation: &ObservationSpec,
    action: &ActionSpec,
) -> Option<String> {
    let mut diffs = Vec::new();
    if old.observation.layout() != observation.layout() {
        diffs.push(format!(
            "v{} reads {} ({} {:?}), this version {} ({} {:?})",
            old.version,
            old.observation.layout().describe(),
            old.observation.kind,
            old.observation.shape,
            observation.layout().describe(),
            observation.kind,
            observation.shape
        ));
    }
    if !old.action.compatible(action) {
        diffs.push(format!(
            "v{} acts with {:?}, this version with {action:?}",
            old.version, old.action
        ));
    }
    (!diffs.is_empty()).then(|| diffs.join("; "))
}

/// An upper bound of the GetSkill reply (with weights) for a new version: the weights as
/// stored, its text and its float lists at protobuf's widest encodings, and 1 KiB for the
/// rest (name, digest, tags, timestamps).
fn reply_bytes(new: &NewSkill, weights: usize) -> u64 {
    let labels: usize = new.labels.iter().map(|(k, v)| k.len() + v.len() + 12).sum();
    let floats = new.observation.scale.len()
        + new.observation.offset.len()
        + match &new.action {
            crate::policy::ActionSpec::Continuous { low, high, .. } => low.len() + high.len(),
            crate::policy::ActionSpec::Discrete { .. } => 0,
        };
    let ints = new.observation.shape.len() + new.network.sizes.len();
    (weights + new.description.len() + labels + 4 * floats + 10 * ints + 1024) as u64 + 16
}

impl Library {
    /// Stores a new immutable version (or answers the identical one already stored); returns
    /// it (durable when this returns). With a job runner installed, the tasks lifelong
    /// learning names for the skill are queued for a refit.
    pub async fn put_skill(&self, new: NewSkill) -> ServiceResult<SkillVersionRecord> {
        let record = self.store_skill(new).await?;
        if let Some(jobs) = self.job_runner() {
            jobs.skill_changed(&record.name).await?;
        }
        Ok(record)
    }

    // About 100 lines: the checks of a new version in the order they are answered
    // (metadata, weights, reply size, the identical-upload rule, breaking changes), under
    // one read of the skill's head.
    async fn store_skill(&self, new: NewSkill) -> ServiceResult<SkillVersionRecord> {
        super::names::check_name("manifest.name", &new.name)?;
        super::text::check_description("manifest.description", &new.description)?;
        super::text::check_labels("manifest.labels", &new.labels)?;
        let reply_beside_weights = reply_bytes(&new, 0);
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
        self.limits.check_weights_stored(bytes.len())?;
        let reply = reply_beside_weights + bytes.len() as u64;
        if reply > self.limits.max_reply_bytes {
            return Err(ServiceError::ResourceExhausted(format!(
                "weights: the skill's GetSkill reply would be about {reply} bytes ({} of weights as stored), above the server's max_message_bytes of {}; upload a smaller network, or raise max_message_bytes",
                bytes.len(),
                self.limits.max_reply_bytes
            )));
        }
        let digest = self.store.blobs.put(&bytes)?;
        let record = {
            let _g = self.store.lock_tasks()?;
            let head = self.store.skill_head(&new.name)?;
            let version = head.as_ref().map_or(1, |h| h.latest + 1);
            // What tasks following the skill use now: the latest non-deprecated version
            // (else the latest).
            let followed = match &head {
                None => None,
                Some(h) => Some(
                    self.skill_version(&new.name, 0)
                        .or_else(|_| self.skill_version(&new.name, h.latest))?,
                ),
            };
            // A version that says nothing of labels keeps the previous version's, so a pool
            // chosen by label does not silently lose the skill's next version.
            let labels = match (&head, new.labels.is_empty()) {
                (Some(h), true) => self.skill_version(&new.name, h.latest)?.labels,
                _ => new.labels.clone(),
            };
            // The same upload again (a retried PutSkill, a re-run deploy script) is the
            // version already there, not a new one that refits every follower.
            if let Some(old) = followed.as_ref().filter(|old| {
                !old.deprecated
                    && old.weights_sha256 == digest
                    && old.network == new.network
                    && old.observation == new.observation
                    && old.action == new.action
                    && old.description == new.description
                    && old.labels == labels
            }) {
                tracing::info!(skill = %old.name, version = old.version, "identical upload: the stored version answers");
                return Ok(old.clone());
            }
            let breaking = followed.as_ref().and_then(|old| {
                breaking_difference(old, &new.observation, &new.action).map(|d| (old, d))
            });
            if let Some((_, difference)) = &breaking
                && !new.breaking_change
            {
                return Err(precondition(format!(
                    "manifest: skill {} {difference}; tasks that follow the skill would stop working. Set manifest.breaking_change (`firl skill put --breaking-change`, Python `put_skill(..., breaking_change=True)`) to store it anyway: tasks following {} are then pinned to the version they use",
                    shown(&new.name),
                    shown(&new.name)
                )));
            }
            let pinned = match &breaking {
                Some((old, difference)) => {
                    self.pin_followers(&new.name, old.version, version, difference)?
                }
                None => Vec::new(),
            };
            let record = SkillVersionRecord {
                name: new.name.clone(),
                version,
                description: new.description,
                labels,
                observation: new.observation,
                action: new.action,
                network: new.network,
                weights_sha256: digest,
                weights_bytes: bytes.len() as u64,
                deprecated: false,
                created_ms: now_ms(),
                breaking: breaking.is_some(),
            };
            self.store.put_skill_version(&record, &pinned)?;
            record
        };
        self.store.durable().await?;
        tracing::info!(skill = %record.name, version = record.version, "skill version stored");
        Ok(record)
    }

    /// Before a breaking version `new` of `skill` is stored: every task whose pool follows
    /// the skill is pinned to `old`, the version it uses, with a notice saying why. Returns
    /// the changed tasks, which the caller (holding the task lock) stores with the version.
    fn pin_followers(
        &self,
        skill: &str,
        old: u32,
        new: u32,
        why: &str,
    ) -> ServiceResult<Vec<TaskRecord>> {
        let mut pinned = Vec::new();
        for mut task in self.list_tasks()? {
            let mut changed = false;
            for (i, entry) in task.pool.iter_mut().enumerate() {
                if entry.name == skill && entry.version == 0 {
                    entry.version = old;
                    changed = true;
                    task.notices.push(format!(
                        "pool[{i}]: pinned {skill} to v{old}: v{new} is a breaking change ({why})"
                    ));
                }
            }
            if changed {
                task.updated_ms = now_ms();
                tracing::info!(task = %task.name, skill, version = old, "pool entry pinned before a breaking skill version");
                pinned.push(task);
            }
        }
        Ok(pinned)
    }

    pub fn skill_versions(&self, name: &str) -> ServiceResult<Vec<SkillVersionRecord>> {
        let versions = self.store.skill_versions(name)?;
        if versions.is_empty() {
            return Err(not_found(format!("name: no skill named {}", shown(name))));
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
                        "name: every version of skill {} is deprecated",
                        shown(name)
                    ))
                });
        }
        self.store.skill_version(name, version)?.ok_or_else(|| {
            not_found(format!(
                "version: skill {} has no version {version}",
                shown(name)
            ))
        })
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

    /// One skill as a policy: its action for each observation (`observations[i]` named in
    /// errors), decoded and normalised as in a task. Version 0 is the current version.
    pub fn act_skill(
        &self,
        name: &str,
        version: u32,
        observations: &[&[f32]],
    ) -> ServiceResult<(SkillVersionRecord, Vec<crate::policy::SkillAction>)> {
        let record = self.skill_version(name, version)?;
        let layout = record.observation.layout();
        let decoded = observations
            .iter()
            .enumerate()
            .map(|(i, values)| {
                layout
                    .decode(&format!("observations[{i}].observation"), values)
                    .map_err(invalid)
            })
            .collect::<ServiceResult<Vec<_>>>()?;
        let skill = self.load_skill(&record)?;
        let actions = skill.act(&decoded.iter().collect::<Vec<_>>());
        Ok((record, actions))
    }

    /// The current version of every skill (the latest not deprecated, else the latest), by
    /// name, optionally filtered by labels; paged by name.
    pub fn list_skills(
        &self,
        labels: &BTreeMap<String, String>,
        page: Page,
    ) -> ServiceResult<(Vec<SkillVersionRecord>, Option<String>)> {
        let current = self.store.skill_heads_after(page.after).filter_map(|head| {
            // The head names the latest version: when it is not deprecated it is the current
            // one, read alone (not every version, which made a page cost its versions).
            let latest = head.map_err(ServiceError::from).and_then(|head| {
                let last = self.skill_version(&head.name, head.latest)?;
                match last.deprecated {
                    false => Ok(last),
                    true => self.skill_version(&head.name, 0).or(Ok(last)),
                }
            });
            match latest {
                Ok(l) if !labels.iter().all(|(k, v)| l.labels.get(k) == Some(v)) => None,
                other => Some(other),
            }
        });
        page.take(current, |r| &r.name)
    }

    pub async fn deprecate(&self, name: &str, version: u32) -> ServiceResult<SkillVersionRecord> {
        if version == 0 {
            return Err(invalid(
                "version: name the version to deprecate (0 is not a version)",
            ));
        }
        let record = self
            .store
            .deprecate_skill_version(name, version)?
            .ok_or_else(|| {
                not_found(format!(
                    "version: skill {} has no version {version}",
                    shown(name)
                ))
            })?;
        self.store.durable().await?;
        // Controllers pin their versions, but which one is current may follow from it.
        self.forget_current(None);
        Ok(record)
    }
}
