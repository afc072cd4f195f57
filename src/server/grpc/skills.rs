//! The Skills service: versioned skill uploads, lookups and deprecation.

use super::*;

#[tonic::async_trait]
impl skills_server::Skills for Api {
    async fn put_skill(
        &self,
        request: Request<Streaming<pb::PutSkillRequest>>,
    ) -> Rpc<pb::SkillVersion> {
        let mut stream = request.into_inner();
        let mut manifest: Option<pb::SkillManifest> = None;
        let mut weights = Vec::new();
        while let Some(msg) = self.closing.next(&mut stream).await {
            let msg = msg.map_err(super::super::transport::request_status)?;
            if let Some(m) = msg.manifest {
                if manifest.is_some() {
                    return Err(err(invalid(
                        "manifest: sent twice; send it in the first message only",
                    )));
                }
                manifest = Some(m);
            } else if manifest.is_none() {
                return Err(err(invalid(
                    "manifest: the first message must carry the manifest",
                )));
            }
            weights.extend_from_slice(&msg.weights_chunk);
            self.lib
                .limits
                .check_weights_received(weights.len())
                .map_err(err)?;
        }
        let m = manifest.ok_or_else(|| err(invalid("manifest: the stream was empty")))?;
        name("manifest.name", &m.name)?;
        note_ids("", &m.name);
        if m.weights_sha256.is_empty() {
            return Err(err(invalid(
                "manifest.weights_sha256: required (hex SHA-256 of the weights bytes)",
            )));
        }
        let actual = crate::policy::skill::sha256_hex(&weights);
        if !actual.eq_ignore_ascii_case(&m.weights_sha256) {
            return Err(err(invalid(format!(
                "manifest.weights_sha256: {} does not match the uploaded weights ({actual}, {} bytes)",
                shown(&m.weights_sha256),
                weights.len()
            ))));
        }
        let decoded = match pb::WeightsFormat::try_from(m.weights_format) {
            Ok(pb::WeightsFormat::FirlSafetensors) => {
                weights_from_safetensors(&weights).map(|l| (l, None))
            }
            Ok(pb::WeightsFormat::TorchSequentialSafetensors) => {
                weights_from_torch_sequential(&weights).map(|l| (l, None))
            }
            Ok(pb::WeightsFormat::Sb3PolicySafetensors) => {
                weights_from_sb3(&weights).map(|(l, p)| (l, Some(p)))
            }
            _ => {
                return Err(err(invalid(
                    "manifest.weights_format: choose FIRL_SAFETENSORS, TORCH_SEQUENTIAL_SAFETENSORS or SB3_POLICY_SAFETENSORS",
                )));
            }
        };
        let (layers, sb3) = decoded.map_err(|e| err(invalid(format!("weights_chunk: {e:#}"))))?;
        let default_activation = sb3.map_or(Activation::Tanh, Sb3Policy::default_activation);
        let action = convert::parse_action_spec(m.action.as_ref()).map_err(err)?;
        if let Some(policy) = sb3 {
            convert::check_sb3_action(policy, &action).map_err(err)?;
        }
        let new = NewSkill {
            name: m.name.clone(),
            description: m.description.clone(),
            labels: m.labels.clone().into_iter().collect(),
            observation: convert::observation_spec(m.observation.as_ref()).map_err(err)?,
            action,
            network: convert::network(m.network.as_ref(), &layers, default_activation)
                .map_err(err)?,
            weights: layers,
            breaking_change: m.breaking_change,
        };
        let record = self.lib.put_skill(new).await.map_err(err)?;
        Ok(Response::new(convert::skill_version(&record)))
    }

    async fn get_skill(&self, request: Request<pb::GetSkillRequest>) -> Rpc<pb::GetSkillResponse> {
        let r = request.into_inner();
        name("name", &r.name)?;
        note_ids("", &r.name);
        let record = self.lib.skill_version(&r.name, r.version).map_err(err)?;
        let (weights, held) = if r.include_weights {
            let held = self.sending_weights.reserve(record.weights_bytes)?;
            (self.lib.skill_weights(&record).map_err(err)?, Some(held))
        } else {
            (Vec::new(), None)
        };
        let mut response = Response::new(pb::GetSkillResponse {
            skill: Some(convert::skill_version(&record)),
            weights,
        });
        if let Some(held) = held {
            response.extensions_mut().insert(held);
        }
        Ok(response)
    }

    async fn list_skills(
        &self,
        request: Request<pb::ListSkillsRequest>,
    ) -> Rpc<pb::ListSkillsResponse> {
        let r = request.into_inner();
        let page = Page::new(r.page_size, &r.page_token).map_err(err)?;
        let labels = r.label_filter.into_iter().collect();
        let (skills, next) = self.lib.list_skills(&labels, page).map_err(err)?;
        Ok(Response::new(pb::ListSkillsResponse {
            skills: skills.iter().map(convert::skill_version).collect(),
            next_page_token: next.unwrap_or_default(),
        }))
    }

    async fn list_skill_versions(
        &self,
        request: Request<pb::ListSkillVersionsRequest>,
    ) -> Rpc<pb::ListSkillVersionsResponse> {
        let r = request.into_inner();
        name("name", &r.name)?;
        let versions = self.lib.skill_versions(&r.name).map_err(err)?;
        Ok(Response::new(pb::ListSkillVersionsResponse {
            versions: versions.iter().map(convert::skill_version).collect(),
        }))
    }

    async fn deprecate_skill_version(
        &self,
        request: Request<pb::DeprecateSkillVersionRequest>,
    ) -> Rpc<pb::SkillVersion> {
        let r = request.into_inner();
        name("name", &r.name)?;
        note_ids("", &r.name);
        let record = self.lib.deprecate(&r.name, r.version).await.map_err(err)?;
        Ok(Response::new(convert::skill_version(&record)))
    }
}
