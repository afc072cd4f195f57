//! `Acting.ActSkill`: one skill as a policy (predict by skill name, as model servers do),
//! beside the task-driven methods of `acting.rs`.

use super::*;

impl Api {
    pub(super) async fn act_one_skill(
        &self,
        request: Request<pb::ActSkillRequest>,
    ) -> Rpc<pb::ActSkillResponse> {
        let r = request.into_inner();
        name("skill", &r.skill)?;
        note_ids("", &r.skill);
        self.lib.check_batch(r.observations.len()).map_err(err)?;
        let _slot = self.act_slots.acquire().await?;
        // A few observations cost less than the hand-off to the blocking pool (as in Act).
        let inline = r.observations.len() <= super::acting::INLINE_ACT_BATCH;
        let lib = self.lib.clone();
        let act = move || {
            let values: Vec<&[f32]> = r
                .observations
                .iter()
                .map(|o| o.observation.as_slice())
                .collect();
            lib.act_skill(&r.skill, r.version, &values)
        };
        let (record, actions) = if inline {
            act()
        } else {
            tokio::task::spawn_blocking(act)
                .await
                .map_err(|e| Status::internal(format!("acting task failed: {e}")))?
        }
        .map_err(err)?;
        Ok(Response::new(pb::ActSkillResponse {
            skill: Some(pb::SkillRef {
                name: record.name,
                version: record.version,
            }),
            actions: actions
                .into_iter()
                .map(|a| {
                    let (action, continuous_action) = a.into_wire();
                    pb::SkillActionResult {
                        action,
                        continuous_action,
                    }
                })
                .collect(),
        }))
    }
}
