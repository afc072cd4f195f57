//! Streaming uploads that report their progress: a skill package's weights (`PutSkill`) and a
//! demonstration's steps (`UploadDemonstration`), each sent in chunks after its header.

use super::Client;
use crate::api::v1 as pb;
use crate::policy::{Activation, SkillPackage};
use tokio_stream::StreamExt;

/// Called with the units (weight bytes or steps) of each chunk as the transport takes it.
pub type UploadProgress = Box<dyn FnMut(u64) + Send>;

/// Weight bytes per `PutSkill` message after the manifest.
pub const WEIGHTS_CHUNK_BYTES: usize = 64 * 1024;

/// The `PutSkill` manifest of a skill package (the format `firl train-skill` writes) whose
/// `weights.safetensors` holds `weights`.
pub fn package_manifest(package: &SkillPackage, weights: &[u8]) -> pb::SkillManifest {
    let meta = &package.meta;
    pb::SkillManifest {
        name: meta.name.clone(),
        description: meta.description.clone(),
        labels: Default::default(),
        observation: Some(pb::ObservationSpec {
            kind: meta.observation.kind.name().into(),
            shape: meta.observation.shape.iter().map(|&s| s as u32).collect(),
            scale: meta.observation.scale.clone(),
            offset: meta.observation.offset.clone(),
            clip: meta.observation.clip.unwrap_or(0.0),
        }),
        action: Some(crate::api::wire::action_spec(&meta.action)),
        network: Some(pb::NetworkConfig {
            sizes: package.network.sizes.iter().map(|&s| s as u32).collect(),
            activation: match package.network.activation {
                Activation::Tanh => "tanh".into(),
                Activation::Relu => "relu".into(),
            },
        }),
        weights_format: pb::WeightsFormat::FirlSafetensors as i32,
        weights_sha256: crate::policy::skill::sha256_hex(weights),
        breaking_change: false,
    }
}

impl Client {
    /// `PutSkill`: the manifest, then `weights` in [`WEIGHTS_CHUNK_BYTES`] chunks.
    pub async fn put_skill_with_progress(
        &mut self,
        manifest: pb::SkillManifest,
        weights: &[u8],
        mut progress: UploadProgress,
    ) -> Result<pb::SkillVersion, tonic::Status> {
        let first = (
            0,
            pb::PutSkillRequest {
                manifest: Some(manifest),
                weights_chunk: Vec::new(),
            },
        );
        let chunks = weights.chunks(WEIGHTS_CHUNK_BYTES).map(|c| {
            (
                c.len() as u64,
                pb::PutSkillRequest {
                    manifest: None,
                    weights_chunk: c.to_vec(),
                },
            )
        });
        let messages: Vec<_> = std::iter::once(first).chain(chunks).collect();
        let stream = tokio_stream::iter(messages).map(move |(units, m)| {
            progress(units);
            m
        });
        Ok(self.skills.put_skill(stream).await?.into_inner())
    }

    /// `UploadDemonstration`: the header, then `steps` in chunks of `chunk` steps.
    pub async fn upload_steps_with_progress(
        &mut self,
        header: pb::DemoHeader,
        steps: Vec<pb::DemoStep>,
        chunk: usize,
        mut progress: UploadProgress,
    ) -> Result<pb::Demonstration, tonic::Status> {
        let mut messages = vec![(
            0,
            pb::UploadDemonstrationRequest {
                header: Some(header),
                steps: Vec::new(),
            },
        )];
        for c in steps.chunks(chunk.max(1)) {
            messages.push((
                c.len() as u64,
                pb::UploadDemonstrationRequest {
                    header: None,
                    steps: c.to_vec(),
                },
            ));
        }
        let stream = tokio_stream::iter(messages).map(move |(units, m)| {
            progress(units);
            m
        });
        Ok(self.demos.upload_demonstration(stream).await?.into_inner())
    }
}
