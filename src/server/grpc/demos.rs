//! The Demonstrations service: streamed uploads checked against the task.

use super::*;

#[tonic::async_trait]
impl demonstrations_server::Demonstrations for Api {
    async fn upload_demonstration(
        &self,
        request: Request<Streaming<pb::UploadDemonstrationRequest>>,
    ) -> Rpc<pb::Demonstration> {
        let mut stream = request.into_inner();
        let mut header: Option<pb::DemoHeader> = None;
        let mut steps = Vec::new();
        while let Some(msg) = self.closing.next(&mut stream).await {
            let msg = msg.map_err(super::super::transport::request_status)?;
            if let Some(h) = msg.header {
                if header.is_some() {
                    return Err(err(invalid("header: sent twice")));
                }
                header = Some(h);
            } else if header.is_none() {
                return Err(err(invalid(
                    "header: the first message must carry the header",
                )));
            }
            for s in &msg.steps {
                self.lib
                    .limits
                    .check_steps_received(steps.len() + 1)
                    .map_err(err)?;
                steps.push(convert::raw_step(s));
            }
        }
        let h = header.ok_or_else(|| err(invalid("header: the stream was empty")))?;
        name("header.task", &h.task)?;
        note_ids(&h.task, "");
        let record = self
            .lib
            .add_demo(&h.task, h.description, h.feature_names, h.grid_size, steps)
            .await
            .map_err(err)?;
        Ok(Response::new(convert::demo(&record)))
    }

    async fn list_demonstrations(
        &self,
        request: Request<pb::ListDemonstrationsRequest>,
    ) -> Rpc<pb::ListDemonstrationsResponse> {
        let r = request.into_inner();
        name("task", &r.task)?;
        let demos = self.lib.demos(&r.task).map_err(err)?;
        Ok(Response::new(pb::ListDemonstrationsResponse {
            demonstrations: demos.iter().map(convert::demo).collect(),
        }))
    }

    async fn delete_demonstration(
        &self,
        request: Request<pb::DeleteDemonstrationRequest>,
    ) -> Rpc<pb::DeleteDemonstrationResponse> {
        let r = request.into_inner();
        name("task", &r.task)?;
        note_ids(&r.task, "");
        self.lib.delete_demo(&r.task, r.id).await.map_err(err)?;
        Ok(Response::new(pb::DeleteDemonstrationResponse {}))
    }
}
