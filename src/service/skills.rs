//! Skills: immutable versions stored with their weights in the blob store, loaded networks
//! cached by version.

use super::error::{ServiceError, ServiceResult, invalid, not_found, precondition, shown};
use super::library::Library;
use super::records::*;
use crate::policy::skill::{weights_from_safetensors, weights_to_safetensors};
use crate::policy::{
    ActionSpec, LayerWeights, MlpConfig, ObservationSpec, Skill, SkillMeta, SkillPackage,
};
use crate::store::{Store, key2, prefix};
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
}

impl Library {
    /// Stores a new immutable version; returns it (durable when this returns).
    pub async fn put_skill(&self, new: NewSkill) -> ServiceResult<SkillVersionRecord> {
        super::names::check_name("manifest.name", &new.name)?;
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
        Store::get(&self.store.versions, &key2(name, version.into(), 4))?.ok_or_else(|| {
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
}
