//! Connection limits. At most `max_connections` connections are open at once: one beyond it
//! is accepted and closed at once (so the listen backlog never fills with clients that wait
//! for ever, and the server keeps file descriptors for its own work). A connection that
//! carries no gRPC stream for `idle_timeout_seconds` is closed.
//!
//! Each accepted socket is wrapped in a [`Conn`] that holds its connection permit and a
//! [`ConnState`] counting the streams it carries; [`StreamLayer`], in front of every service,
//! finds that state in the request (tonic puts each connection's [`ConnInfo`] into its
//! requests' extensions) and counts the stream until its response body ends. `Conn` reports
//! end-of-file to hyper once the connection has been idle long enough, which closes it.

use std::future::Future;
use std::io;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::task::{Context, Poll};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tokio::time::{Instant, Sleep};
use tokio_stream::{Stream, StreamExt};
use tonic::body::Body;
use tonic::codegen::http::{Request, Response};
use tonic::codegen::{Bytes, Service};
use tonic::transport::server::{Connected, TcpConnectInfo, TcpIncoming, TlsConnectInfo};

/// Bytes read within this long before the idle timer fires postpone the close: they may be a
/// new stream's headers that the service has not counted yet.
const READ_GUARD: Duration = Duration::from_secs(1);

/// The accepted connections, at most `max_connections` open at once (`TCP_NODELAY` on each:
/// small replies must not wait for delayed ACKs, 40 ms stalls otherwise).
pub fn incoming(
    listener: TcpListener,
    max_connections: usize,
    idle_timeout: Option<Duration>,
) -> impl Stream<Item = io::Result<Conn>> {
    let permits = Arc::new(Semaphore::new(max_connections));
    TcpIncoming::from(listener)
        .with_nodelay(Some(true))
        .filter_map(move |accepted| match accepted {
            Err(e) => Some(Err(e)),
            Ok(stream) => match permits.clone().try_acquire_owned() {
                Ok(permit) => Some(Ok(Conn::new(stream, permit, idle_timeout))),
                Err(_) => {
                    tracing::debug!(
                        max_connections,
                        peer = ?stream.peer_addr().ok(),
                        "refusing a connection: max_connections are open"
                    );
                    None
                }
            },
        })
}

/// What a connection's requests know of it (tonic's `TcpConnectInfo` plus its stream count).
#[derive(Clone, Debug)]
pub struct ConnInfo {
    pub tcp: TcpConnectInfo,
    state: Arc<ConnState>,
}

#[derive(Debug)]
struct ConnState {
    streams: AtomicUsize,
    /// When the stream count last dropped to zero (or the connection opened).
    idle_since: Mutex<Instant>,
}

impl ConnState {
    fn idle_since(&self) -> Instant {
        *self.idle_since.lock().expect("lock")
    }
}

/// An accepted socket with its connection permit and idle timer.
pub struct Conn {
    io: TcpStream,
    state: Arc<ConnState>,
    idle: Option<(Duration, Pin<Box<Sleep>>)>,
    last_read: Instant,
    _permit: OwnedSemaphorePermit,
}

impl Conn {
    fn new(io: TcpStream, permit: OwnedSemaphorePermit, timeout: Option<Duration>) -> Conn {
        let now = Instant::now();
        Conn {
            io,
            state: Arc::new(ConnState {
                streams: AtomicUsize::new(0),
                idle_since: Mutex::new(now),
            }),
            idle: timeout.map(|t| (t, Box::pin(tokio::time::sleep_until(now + t)))),
            last_read: now,
            _permit: permit,
        }
    }

    /// Whether the connection has carried no stream for its idle timeout; otherwise re-arms
    /// the timer for the earliest moment it could be (and registers the waker).
    fn idle_expired(&mut self, cx: &mut Context<'_>) -> bool {
        let Some((timeout, sleep)) = &mut self.idle else {
            return false;
        };
        while sleep.as_mut().poll(cx).is_ready() {
            let now = Instant::now();
            let next = if self.state.streams.load(Ordering::SeqCst) > 0 {
                now + *timeout
            } else {
                (self.state.idle_since() + *timeout).max(self.last_read + READ_GUARD)
            };
            if next <= now {
                return true;
            }
            sleep.as_mut().reset(next);
        }
        false
    }
}

impl Connected for Conn {
    type ConnectInfo = ConnInfo;

    fn connect_info(&self) -> ConnInfo {
        ConnInfo {
            tcp: self.io.connect_info(),
            state: self.state.clone(),
        }
    }
}

impl AsyncRead for Conn {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        match Pin::new(&mut self.io).poll_read(cx, buf) {
            Poll::Ready(r) => {
                if buf.filled().len() > before {
                    self.last_read = Instant::now();
                }
                Poll::Ready(r)
            }
            Poll::Pending if self.idle_expired(cx) => {
                tracing::debug!(peer = ?self.io.peer_addr().ok(), "closing an idle connection");
                // End of file: hyper ends the connection and drops the socket.
                Poll::Ready(Ok(()))
            }
            Poll::Pending => Poll::Pending,
        }
    }
}

impl AsyncWrite for Conn {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.io).poll_write(cx, buf)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.io).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.io).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.io).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.io.is_write_vectored()
    }
}

/// Counts each request as a stream of its connection until its response body ends.
#[derive(Clone, Copy, Debug, Default)]
pub struct StreamLayer;

impl<S> tower_layer::Layer<S> for StreamLayer {
    type Service = StreamService<S>;

    fn layer(&self, inner: S) -> StreamService<S> {
        StreamService { inner }
    }
}

#[derive(Clone, Debug)]
pub struct StreamService<S> {
    inner: S,
}

/// One open stream of a connection; dropping it ends the stream.
struct StreamGuard(Arc<ConnState>);

impl StreamGuard {
    fn new(state: Arc<ConnState>) -> StreamGuard {
        state.streams.fetch_add(1, Ordering::SeqCst);
        StreamGuard(state)
    }
}

impl Drop for StreamGuard {
    fn drop(&mut self) {
        let mut since = self.0.idle_since.lock().expect("lock");
        if self.0.streams.fetch_sub(1, Ordering::SeqCst) == 1 {
            *since = Instant::now();
        }
    }
}

type BoxFuture<T> = Pin<Box<dyn Future<Output = T> + Send>>;

impl<S, B> Service<Request<B>> for StreamService<S>
where
    S: Service<Request<B>, Response = Response<Body>>,
    S::Future: Send + 'static,
{
    type Response = Response<Body>;
    type Error = S::Error;
    type Future = BoxFuture<Result<Response<Body>, S::Error>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), S::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: Request<B>) -> Self::Future {
        let ext = req.extensions();
        let state = ext
            .get::<ConnInfo>()
            .or_else(|| ext.get::<TlsConnectInfo<ConnInfo>>().map(|t| t.get_ref()))
            .map(|info| info.state.clone());
        // Counted from here, before the handler runs, so a stream is never idle time.
        let guard = state.map(StreamGuard::new);
        let inner = self.inner.call(req);
        Box::pin(async move {
            let res = inner.await?;
            Ok(match guard {
                None => res,
                Some(guard) => res.map(|body| {
                    Body::new(Guarded {
                        body,
                        _guard: guard,
                    })
                }),
            })
        })
    }
}

/// A response body that keeps its stream counted until it ends or is dropped.
struct Guarded {
    body: Body,
    _guard: StreamGuard,
}

impl http_body::Body for Guarded {
    type Data = Bytes;
    type Error = tonic::Status;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<http_body::Frame<Bytes>, tonic::Status>>> {
        Pin::new(&mut self.body).poll_frame(cx)
    }

    fn is_end_stream(&self) -> bool {
        self.body.is_end_stream()
    }

    fn size_hint(&self) -> http_body::SizeHint {
        self.body.size_hint()
    }
}
