//! The metrics endpoint: plain HTTP/1.1 on its own listener, `GET /metrics` (anything else is
//! 404). It has no authentication: bind it to loopback or a private interface.

use super::Metrics;
use crate::service::Library;
use anyhow::{Context, Result};
use http_body_util::Full;
use hyper::{Method, StatusCode};
use hyper_util::rt::TokioIo;
use std::net::SocketAddr;
use std::sync::{Arc, Weak};
use tokio::net::TcpListener;
use tonic::codegen::Bytes;

type Reply = hyper::Response<Full<Bytes>>;

/// A bound, not yet serving, metrics listener (bound early, like the gRPC address, so a busy
/// port fails before the data directory is touched).
pub struct Endpoint {
    listener: TcpListener,
    pub addr: SocketAddr,
}

/// The serving endpoint; [`Serving::stop`] ends it and every open connection.
pub struct Serving {
    stop: tokio::sync::oneshot::Sender<()>,
    task: tokio::task::JoinHandle<()>,
}

impl Endpoint {
    pub async fn bind(addr: SocketAddr) -> Result<Endpoint> {
        let listener = TcpListener::bind(addr)
            .await
            .with_context(|| format!("binding the metrics address {addr}"))?;
        let addr = listener.local_addr()?;
        Ok(Endpoint { listener, addr })
    }

    /// Serves until stopped. The library is held weakly: an open scrape connection never keeps
    /// the store open after the server stopped.
    pub fn serve(self, metrics: Arc<Metrics>, lib: Weak<Library>) -> Serving {
        let (stop, mut stopped) = tokio::sync::oneshot::channel();
        let listener = self.listener;
        let task = tokio::spawn(async move {
            let mut connections = tokio::task::JoinSet::new();
            loop {
                let stream = tokio::select! {
                    _ = &mut stopped => break,
                    accepted = listener.accept() => match accepted {
                        Ok((stream, _)) => stream,
                        Err(e) => {
                            tracing::warn!(error = %e, "metrics endpoint: accept failed");
                            continue;
                        }
                    },
                };
                let (metrics, lib) = (metrics.clone(), lib.clone());
                let service = hyper::service::service_fn(move |req| {
                    let (metrics, lib) = (metrics.clone(), lib.clone());
                    async move { Ok::<_, std::convert::Infallible>(answer(req, metrics, lib).await) }
                });
                connections.spawn(async move {
                    let conn = hyper::server::conn::http1::Builder::new()
                        .serve_connection(TokioIo::new(stream), service);
                    if let Err(e) = conn.await {
                        tracing::debug!(error = %e, "metrics endpoint: connection ended");
                    }
                });
                // Reap finished connections so the set does not grow.
                while connections.try_join_next().is_some() {}
            }
            connections.shutdown().await;
        });
        Serving { stop, task }
    }
}

impl Serving {
    pub async fn stop(self) {
        let _ = self.stop.send(());
        let _ = self.task.await;
    }
}

fn reply(status: StatusCode, content_type: &str, body: Vec<u8>) -> Reply {
    hyper::Response::builder()
        .status(status)
        .header(hyper::header::CONTENT_TYPE, content_type)
        .body(Full::new(Bytes::from(body)))
        .expect("a valid response")
}

async fn answer<B>(req: hyper::Request<B>, metrics: Arc<Metrics>, lib: Weak<Library>) -> Reply {
    if req.method() != Method::GET || req.uri().path() != "/metrics" {
        return reply(
            StatusCode::NOT_FOUND,
            "text/plain",
            b"firl serves only GET /metrics here\n".to_vec(),
        );
    }
    let Some(lib) = lib.upgrade() else {
        return reply(
            StatusCode::SERVICE_UNAVAILABLE,
            "text/plain",
            b"the server is stopping\n".to_vec(),
        );
    };
    let encoded = tokio::task::spawn_blocking(move || {
        metrics.refresh(&lib)?;
        metrics.encode()
    })
    .await
    .map_err(anyhow::Error::from)
    .and_then(|r| r);
    match encoded {
        Ok(body) => reply(StatusCode::OK, prometheus::TEXT_FORMAT, body),
        Err(e) => {
            tracing::warn!(error = %format!("{e:#}"), "metrics endpoint: could not read the store");
            reply(
                StatusCode::INTERNAL_SERVER_ERROR,
                "text/plain",
                b"could not read the store; see the server log\n".to_vec(),
            )
        }
    }
}
