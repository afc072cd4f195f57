//! The Fits service: background fit jobs, watched and cancelled.

use super::*;

#[tonic::async_trait]
impl fits_server::Fits for Api {
    async fn start_fit(&self, request: Request<pb::StartFitRequest>) -> Rpc<pb::Job> {
        let r = request.into_inner();
        name("task", &r.task)?;
        note_ids(&r.task, "");
        let job = self
            .jobs
            .start(&r.task, "user", r.force)
            .await
            .map_err(err)?;
        Ok(Response::new(convert::job(&job)))
    }

    async fn get_job(&self, request: Request<pb::GetJobRequest>) -> Rpc<pb::Job> {
        let id = convert::job_id("id", &request.into_inner().id).map_err(err)?;
        Ok(Response::new(convert::job(
            &self.jobs.get(id).map_err(err)?,
        )))
    }

    async fn list_jobs(&self, request: Request<pb::ListJobsRequest>) -> Rpc<pb::ListJobsResponse> {
        let r = request.into_inner();
        check_optional_name("task", &r.task).map_err(err)?;
        let jobs = self.jobs.list(&r.task).map_err(err)?;
        Ok(Response::new(pb::ListJobsResponse {
            jobs: jobs.iter().map(convert::job).collect(),
        }))
    }

    type WatchJobStream = BoxStream<pb::Job>;

    async fn watch_job(&self, request: Request<pb::GetJobRequest>) -> Rpc<Self::WatchJobStream> {
        let id = convert::job_id("id", &request.into_inner().id).map_err(err)?;
        let mut rx = self.jobs.watch(id).map_err(err)?;
        let (jobs, closing) = (self.jobs.clone(), self.closing.clone());
        let stream = async_stream(move |tx| async move {
            loop {
                let current = rx.borrow_and_update().clone();
                if tx.send(Ok(convert::job(&current))).await.is_err() {
                    return;
                }
                if current.state.is_final() {
                    return;
                }
                let changed = tokio::select! {
                    changed = rx.changed() => changed.is_ok(),
                    _ = closing.closed() => {
                        let _ = tx.send(Err(super::super::shutdown::shutting_down())).await;
                        return;
                    }
                };
                if !changed {
                    // The sender went away: report the stored state, final unless a shutdown
                    // put the job back in the queue.
                    if let Ok(j) = jobs.get(id) {
                        let _ = tx.send(Ok(convert::job(&j))).await;
                        if !j.state.is_final() {
                            let _ = tx.send(Err(super::super::shutdown::shutting_down())).await;
                        }
                    }
                    return;
                }
            }
        });
        Ok(Response::new(stream))
    }

    async fn cancel_job(&self, request: Request<pb::CancelJobRequest>) -> Rpc<pb::Job> {
        let id = convert::job_id("id", &request.into_inner().id).map_err(err)?;
        Ok(Response::new(convert::job(
            &self.jobs.cancel(id).await.map_err(err)?,
        )))
    }
}
