//! The Tasks service: tasks, their pools and controllers.

use super::*;
use crate::service::rollout;

#[tonic::async_trait]
impl tasks_server::Tasks for Api {
    async fn create_task(&self, request: Request<pb::CreateTaskRequest>) -> Rpc<pb::Task> {
        let spec = request
            .into_inner()
            .spec
            .ok_or_else(|| err(invalid("spec: required")))?;
        name("spec.name", &spec.name)?;
        note_ids(&spec.name, "");
        let record = convert::task_record(&spec).map_err(err)?;
        let task = self.lib.create_task(record).await.map_err(err)?;
        Ok(Response::new(convert::task(&task)))
    }

    async fn get_task(&self, request: Request<pb::GetTaskRequest>) -> Rpc<pb::Task> {
        let r = request.into_inner();
        name("name", &r.name)?;
        let task = self.lib.task(&r.name).map_err(err)?;
        Ok(Response::new(convert::task(&task)))
    }

    async fn list_tasks(
        &self,
        request: Request<pb::ListTasksRequest>,
    ) -> Rpc<pb::ListTasksResponse> {
        let r = request.into_inner();
        let page = Page::new(r.page_size, &r.page_token).map_err(err)?;
        let (tasks, next) = self.lib.list_tasks_page(page).map_err(err)?;
        Ok(Response::new(pb::ListTasksResponse {
            tasks: tasks.iter().map(convert::task).collect(),
            next_page_token: next.unwrap_or_default(),
        }))
    }

    async fn update_pool(&self, request: Request<pb::UpdatePoolRequest>) -> Rpc<pb::Task> {
        let r = request.into_inner();
        name("task", &r.task)?;
        note_ids(&r.task, "");
        let pool: Vec<SkillRefRecord> = r.pool.iter().map(convert::skill_ref).collect();
        let task = self.lib.update_pool(&r.task, pool).await.map_err(err)?;
        Ok(Response::new(convert::task(&task)))
    }

    async fn get_controller(
        &self,
        request: Request<pb::GetControllerRequest>,
    ) -> Rpc<pb::Controller> {
        let r = request.into_inner();
        name("task", &r.task)?;
        note_ids(&r.task, "");
        let c = self
            .lib
            .controller_record(&r.task, r.version)
            .map_err(err)?;
        let task = self.lib.task(&r.task).map_err(err)?;
        let outcomes = self.lib.version_outcomes(&r.task, c.version).map_err(err)?;
        Ok(Response::new(convert::controller(
            &c,
            &outcomes,
            rollout::role(&task, c.version),
        )))
    }

    async fn promote_controller(
        &self,
        request: Request<pb::PromoteControllerRequest>,
    ) -> Rpc<pb::Task> {
        let r = request.into_inner();
        name("task", &r.task)?;
        note_ids(&r.task, "");
        let task = self.lib.promote(&r.task, r.version).await.map_err(err)?;
        Ok(Response::new(convert::task(&task)))
    }

    async fn rollback_controller(
        &self,
        request: Request<pb::RollbackControllerRequest>,
    ) -> Rpc<pb::Task> {
        let r = request.into_inner();
        name("task", &r.task)?;
        note_ids(&r.task, "");
        let task = self
            .lib
            .rollback(&r.task, r.to_version)
            .await
            .map_err(err)?;
        Ok(Response::new(convert::task(&task)))
    }

    async fn set_rollout(&self, request: Request<pb::SetRolloutRequest>) -> Rpc<pb::Task> {
        let r = request.into_inner();
        name("task", &r.task)?;
        note_ids(&r.task, "");
        let policy = r
            .rollout
            .as_ref()
            .ok_or_else(|| err(invalid("rollout: required")))
            .and_then(|p| convert::rollout_policy(Some(p), "rollout.").map_err(err))?;
        let task = self.lib.set_rollout(&r.task, policy).await.map_err(err)?;
        Ok(Response::new(convert::task(&task)))
    }

    async fn set_fit(&self, request: Request<pb::SetFitRequest>) -> Rpc<pb::Task> {
        let r = request.into_inner();
        name("task", &r.task)?;
        note_ids(&r.task, "");
        let fit = r
            .fit
            .as_ref()
            .ok_or_else(|| err(invalid("fit: required")))?;
        let options = convert::fit_options(Some(fit)).map_err(|e| err(e.under("fit")))?;
        let task = self.lib.set_fit(&r.task, options).await.map_err(err)?;
        Ok(Response::new(convert::task(&task)))
    }

    async fn get_task_stats(
        &self,
        request: Request<pb::GetTaskStatsRequest>,
    ) -> Rpc<pb::GetTaskStatsResponse> {
        let r = request.into_inner();
        name("task", &r.task)?;
        note_ids(&r.task, "");
        let task = self.lib.task(&r.task).map_err(err)?;
        let versions = self
            .lib
            .outcomes(&r.task)
            .map_err(err)?
            .into_iter()
            .map(|(version, counts)| pb::VersionStats {
                version,
                role: rollout::role(&task, version).name().into(),
                stats: Some(convert::episode_stats(&counts)),
            })
            .collect();
        Ok(Response::new(pb::GetTaskStatsResponse {
            task: r.task,
            versions,
        }))
    }
}
