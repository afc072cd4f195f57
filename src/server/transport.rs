//! gRPC codes for what tonic's transport refuses before a handler answers. tonic reports an
//! expired client deadline (`grpc-timeout`) as CANCELLED and a request over the message limit
//! as OUT_OF_RANGE; the API promises DEADLINE_EXCEEDED and RESOURCE_EXHAUSTED naming the
//! limit. [`StatusLayer`] wraps the router: it enforces the deadline itself, a moment before
//! tonic's own timer (whose error cannot be rewritten), and rewrites oversize refusals.

use std::future::{Future, poll_fn};
use std::pin::Pin;
use std::task::{Context, Poll};
use std::time::Duration;
use tokio::time::Instant;
use tonic::Status;
use tonic::body::Body;
use tonic::codegen::Service;
use tonic::codegen::http::{HeaderMap, Request, Response};

/// The config key named in oversize errors.
const LIMIT_KEY: &str = "max_message_bytes";

#[derive(Clone, Copy, Debug, Default)]
pub struct StatusLayer;

impl<S> tower_layer::Layer<S> for StatusLayer {
    type Service = StatusService<S>;

    fn layer(&self, inner: S) -> StatusService<S> {
        StatusService { inner }
    }
}

#[derive(Clone, Debug)]
pub struct StatusService<S> {
    inner: S,
}

type BoxFuture<T> = Pin<Box<dyn Future<Output = T> + Send>>;

impl<S, B> Service<Request<B>> for StatusService<S>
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
        // Taken before the inner call returns, so before tonic's timer (created after it)
        // starts: this deadline is never later than tonic's.
        let timeout = grpc_timeout(req.headers());
        let deadline = timeout.map(|t| Instant::now() + t);
        let mut inner = Box::pin(self.inner.call(req));
        Box::pin(async move {
            let Some((timeout, deadline)) = timeout.zip(deadline) else {
                return inner.await.map(rewrite_response);
            };
            let mut sleep = Box::pin(tokio::time::sleep_until(deadline));
            let done = poll_fn(|cx| {
                if let Poll::Ready(r) = inner.as_mut().poll(cx) {
                    return Poll::Ready(Some(r));
                }
                // The clock, not only the timer: when tonic's timer fires, this one has passed.
                if Instant::now() >= deadline || sleep.as_mut().poll(cx).is_ready() {
                    return Poll::Ready(None);
                }
                Poll::Pending
            })
            .await;
            match done {
                Some(r) => r.map(rewrite_response),
                None => Ok(Status::deadline_exceeded(format!(
                    "deadline exceeded: the request's grpc-timeout of {timeout:?} elapsed before the server answered"
                ))
                .into_http()),
            }
        })
    }
}

/// tonic's INTERNAL messages for bytes a client sent that are not a gRPC message of the
/// method's type: bad protobuf, a compressed flag without an encoding or an unknown flag, a
/// length prefix longer than the data, a body that does not decompress.
const CLIENT_FAULTS: [&str; 4] = [
    "failed to decode Protobuf message",
    "protocol error: received message with",
    "Unexpected EOF decoding stream",
    "Error decompressing",
];

/// RESOURCE_EXHAUSTED naming the limit for tonic's "decoded message length too large"
/// (OUT_OF_RANGE); INVALID_ARGUMENT for what tonic calls INTERNAL but is the client's bad
/// bytes ([`CLIENT_FAULTS`]: INTERNAL is firl's own faults only, though gRPC's compression
/// document asks INTERNAL for a compressed flag without an encoding); any other status as it
/// is. Streaming handlers map their stream's errors with it too.
pub fn request_status(status: Status) -> Status {
    const TOO_LARGE: &str = "Error, decoded message length too large";
    if status.code() == tonic::Code::Internal
        && CLIENT_FAULTS.iter().any(|m| status.message().contains(m))
    {
        return Status::invalid_argument(format!(
            "request message: not a well-formed message of this method's type ({})",
            status.message()
        ));
    }
    if status.code() != tonic::Code::OutOfRange || !status.message().starts_with(TOO_LARGE) {
        return status;
    }
    // tonic's message: "...: found {len} bytes, the limit is: {limit} bytes".
    let numbers: Vec<&str> = status
        .message()
        .split(|c: char| !c.is_ascii_digit())
        .filter(|s| !s.is_empty())
        .collect();
    match numbers.as_slice() {
        [found, limit] => Status::resource_exhausted(format!(
            "request message: {found} bytes exceed the server's {LIMIT_KEY} limit of {limit} bytes"
        )),
        _ => Status::resource_exhausted(format!(
            "request message: larger than the server's {LIMIT_KEY} limit"
        )),
    }
}

/// Rewrites a trailers-only error response (the status in the headers, as tonic answers a
/// request it refuses before or after the handler ran).
fn rewrite_response(mut res: Response<Body>) -> Response<Body> {
    let Some(status) = Status::from_header_map(res.headers()) else {
        return res;
    };
    if !matches!(
        status.code(),
        tonic::Code::OutOfRange | tonic::Code::Internal
    ) {
        return res;
    }
    let mapped = request_status(status.clone());
    if mapped.code() == status.code() {
        return res;
    }
    let headers = res.headers_mut();
    for h in ["grpc-status", "grpc-message", "grpc-status-details-bin"] {
        headers.remove(h);
    }
    if mapped.add_header(headers).is_err() {
        tracing::warn!("could not encode a rewritten status");
    }
    res
}

/// The `grpc-timeout` header: up to 8 digits and a unit (H, M, S, m, u, n).
fn grpc_timeout(headers: &HeaderMap) -> Option<Duration> {
    let v = headers.get("grpc-timeout")?.to_str().ok()?;
    if v.len() < 2 || v.len() > 9 {
        return None;
    }
    let (digits, unit) = v.split_at(v.len() - 1);
    let n: u64 = digits.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(n * 3600),
        "M" => Duration::from_secs(n * 60),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timeouts_parse_and_oversize_becomes_resource_exhausted() {
        let mut h = HeaderMap::new();
        assert_eq!(grpc_timeout(&h), None);
        for (v, d) in [
            ("50m", Duration::from_millis(50)),
            ("2S", Duration::from_secs(2)),
            ("1H", Duration::from_secs(3600)),
            ("30000000u", Duration::from_secs(30)),
        ] {
            h.insert("grpc-timeout", v.parse().unwrap());
            assert_eq!(grpc_timeout(&h), Some(d), "{v}");
        }
        h.insert("grpc-timeout", "123456789m".parse().unwrap());
        assert_eq!(grpc_timeout(&h), None);
        let s = request_status(Status::out_of_range(
            "Error, decoded message length too large: found 70000 bytes, the limit is: 65536 bytes",
        ));
        assert_eq!(s.code(), tonic::Code::ResourceExhausted);
        assert_eq!(
            s.message(),
            "request message: 70000 bytes exceed the server's max_message_bytes limit of 65536 bytes"
        );
        let other = request_status(Status::out_of_range("something else"));
        assert_eq!(other.code(), tonic::Code::OutOfRange);
    }
}
