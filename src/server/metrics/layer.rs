//! A tower layer around the gRPC router that counts every call by service, method and final
//! status code. The code is read where gRPC puts it: the response headers of a trailers-only
//! answer (most refusals), else the trailers at the end of the body; a body dropped before its
//! trailers (the client went away) counts as CANCELLED. Paths that are not a served method
//! (not in the access table, or UNIMPLEMENTED under an open service) are counted under
//! `unknown`, whatever status they got, so clients cannot grow the number of series.

use super::Metrics;
use http_body::Frame;
use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Instant;
use tonic::body::Body;
use tonic::codegen::http::{HeaderMap, Request, Response};
use tonic::codegen::{Bytes, Service};
use tonic::{Code, Status};

#[derive(Clone)]
pub struct GrpcMetricsLayer {
    metrics: Arc<Metrics>,
}

impl GrpcMetricsLayer {
    pub fn new(metrics: Arc<Metrics>) -> Self {
        GrpcMetricsLayer { metrics }
    }
}

impl<S> tower_layer::Layer<S> for GrpcMetricsLayer {
    type Service = GrpcMetricsService<S>;

    fn layer(&self, inner: S) -> GrpcMetricsService<S> {
        GrpcMetricsService {
            inner,
            metrics: self.metrics.clone(),
        }
    }
}

#[derive(Clone)]
pub struct GrpcMetricsService<S> {
    inner: S,
    metrics: Arc<Metrics>,
}

type BoxFuture<T> = Pin<Box<dyn Future<Output = T> + Send>>;

impl<S, B> Service<Request<B>> for GrpcMetricsService<S>
where
    S: Service<Request<B>, Response = Response<Body>>,
    S::Future: Send + 'static,
    S::Error: Send + 'static,
{
    type Response = Response<Body>;
    type Error = S::Error;
    type Future = BoxFuture<Result<Response<Body>, S::Error>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), S::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: Request<B>) -> Self::Future {
        let call = Call {
            metrics: self.metrics.clone(),
            path: req.uri().path().to_string(),
            started: Instant::now(),
            done: false,
        };
        let inner = self.inner.call(req);
        Box::pin(async move {
            let mut call = call;
            let res = match inner.await {
                Ok(res) => res,
                Err(e) => {
                    call.finish(Code::Unknown);
                    return Err(e);
                }
            };
            if let Some(code) = code_of(res.headers()) {
                call.finish(code);
                return Ok(res);
            }
            Ok(res.map(|inner| Body::new(CountedBody { inner, call })))
        })
    }
}

/// One call until its code is known; counted once.
struct Call {
    metrics: Arc<Metrics>,
    path: String,
    started: Instant,
    done: bool,
}

impl Call {
    fn finish(&mut self, code: Code) {
        if std::mem::replace(&mut self.done, true) {
            return;
        }
        // Only firl's own methods and the open services' answered ones get their own series:
        // a path refused before routing (UNAUTHENTICATED with tokens on) is `unknown` too.
        let served = |service: &str| {
            crate::server::auth::METHOD_ROLES
                .iter()
                .any(|(p, _)| *p == self.path)
                || (code != Code::Unimplemented
                    && crate::server::auth::OPEN_SERVICES.contains(&service))
        };
        let (service, method) = match split_path(&self.path) {
            Some((service, method)) if served(service) => (service, method),
            _ => ("unknown", "unknown"),
        };
        self.metrics
            .grpc_call(service, method, code, self.started.elapsed().as_secs_f64());
    }
}

impl Drop for Call {
    fn drop(&mut self) {
        self.finish(Code::Cancelled);
    }
}

/// The `grpc-status` a header map carries, if any.
fn code_of(headers: &HeaderMap) -> Option<Code> {
    Some(Code::from_bytes(headers.get("grpc-status")?.as_bytes()))
}

/// `/package.Service/Method` → (`package.Service`, `Method`).
fn split_path(path: &str) -> Option<(&str, &str)> {
    let (service, method) = path.strip_prefix('/')?.split_once('/')?;
    let ok = |s: &str| {
        !s.is_empty()
            && s.len() <= 128
            && s.bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'.' || b == b'_')
    };
    (ok(service) && ok(method)).then_some((service, method))
}

struct CountedBody {
    inner: Body,
    call: Call,
}

impl http_body::Body for CountedBody {
    type Data = Bytes;
    type Error = Status;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, Status>>> {
        let this = &mut *self;
        let polled = Pin::new(&mut this.inner).poll_frame(cx);
        match &polled {
            Poll::Ready(Some(Ok(frame))) => {
                if let Some(trailers) = frame.trailers_ref() {
                    this.call.finish(code_of(trailers).unwrap_or(Code::Unknown));
                }
            }
            Poll::Ready(Some(Err(status))) => this.call.finish(status.code()),
            Poll::Ready(None) => this.call.finish(Code::Unknown),
            Poll::Pending => {}
        }
        polled
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> http_body::SizeHint {
        self.inner.size_hint()
    }
}

#[cfg(test)]
mod tests {
    use super::split_path;

    #[test]
    fn paths_split_into_service_and_method() {
        assert_eq!(
            split_path("/firl.v1.Acting/Act"),
            Some(("firl.v1.Acting", "Act"))
        );
        assert_eq!(split_path("/no-method"), None);
        assert_eq!(split_path("/a/b/c"), None);
        assert_eq!(split_path("firl.v1.Acting/Act"), None);
    }
}
