//! The floor under Act: a tonic server on loopback whose Act returns a stored reply without
//! looking at the request (tonic still decodes it), with none of firl's request layers. Act's
//! latency above this one's is what firl adds: its layers, the session record, decoding the
//! observation into the skills' inputs, and the acting work.

use crate::api::v1 as pb;
use pb::acting_server::{Acting, ActingServer};
use std::net::SocketAddr;
use std::pin::Pin;
use tokio_stream::Stream;
use tonic::{Request, Response, Status};

struct Canned {
    reply: pb::ActResponse,
}

type Rpc<T> = Result<Response<T>, Status>;

#[tonic::async_trait]
impl Acting for Canned {
    async fn act(&self, _: Request<pb::ActRequest>) -> Rpc<pb::ActResponse> {
        Ok(Response::new(self.reply.clone()))
    }
    async fn act_batch(&self, _: Request<pb::ActBatchRequest>) -> Rpc<pb::ActBatchResponse> {
        Err(Status::unimplemented(
            "the canned server answers Act and Ping only",
        ))
    }
    async fn act_skill(&self, _: Request<pb::ActSkillRequest>) -> Rpc<pb::ActSkillResponse> {
        Err(Status::unimplemented(
            "the canned server answers Act and Ping only",
        ))
    }
    type ActStreamStream = Pin<Box<dyn Stream<Item = Result<pb::ActResponse, Status>> + Send>>;
    async fn act_stream(
        &self,
        _: Request<tonic::Streaming<pb::ActStreamRequest>>,
    ) -> Rpc<Self::ActStreamStream> {
        Err(Status::unimplemented(
            "the canned server answers Act and Ping only",
        ))
    }
    async fn report_episode(
        &self,
        _: Request<pb::ReportEpisodeRequest>,
    ) -> Rpc<pb::ReportEpisodeResponse> {
        Err(Status::unimplemented(
            "the canned server answers Act and Ping only",
        ))
    }
    async fn ping(&self, _: Request<pb::PingRequest>) -> Rpc<pb::PingResponse> {
        Ok(Response::new(pb::PingResponse {}))
    }
}

/// Serves `reply` to every Act on a loopback port until the returned sender is dropped or
/// sent to.
pub async fn serve(
    reply: pb::ActResponse,
) -> anyhow::Result<(SocketAddr, tokio::sync::oneshot::Sender<()>)> {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let addr = listener.local_addr()?;
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    // TCP_NODELAY on every accepted connection, as firl's server sets it.
    let incoming = tokio_stream::StreamExt::map(
        tokio_stream::wrappers::TcpListenerStream::new(listener),
        |conn| {
            if let Ok(c) = &conn {
                let _ = c.set_nodelay(true);
            }
            conn
        },
    );
    tokio::spawn(
        tonic::transport::Server::builder()
            .add_service(ActingServer::new(Canned { reply }))
            .serve_with_incoming_shutdown(incoming, async {
                let _ = stopped.await;
            }),
    );
    Ok((addr, stop))
}
