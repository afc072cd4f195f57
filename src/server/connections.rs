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
//!
//! `Conn` also follows the HTTP/2 frame headers both ways ([`FrameCursor`]), so frames that
//! carry no call keep nothing open: only a new stream's HEADERS postpones the idle close (a
//! PING does not), and PINGs are policed as gRPC's own servers do (grpc-core's defaults): a
//! PING that comes less than [`MIN_PING_INTERVAL`] after the previous one, with no HEADERS or
//! DATA sent by the server in between, is a strike; after [`MAX_PING_STRIKES`] the connection
//! gets GOAWAY ENHANCE_YOUR_CALM "too_many_pings" and is closed. An idle close sends GOAWAY
//! NO_ERROR first. Both are written at a frame boundary of what the server writes.
//!
//! (About 700 lines in one file: the frame cursor, the idle close, the ping policing and the
//! stream count all read and write `Conn`'s private state on its read and write paths.)

use std::future::Future;
use std::io;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::task::{Context, Poll, ready};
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

/// A HEADERS frame read within this long before the idle timer fires postpones the close: it
/// may open a stream the service has not counted yet.
const READ_GUARD: Duration = Duration::from_secs(1);
/// PINGs closer than this with nothing sent between are strikes (grpc-core's
/// min_recv_ping_interval_without_data).
pub const MIN_PING_INTERVAL: Duration = Duration::from_secs(300);
/// Strikes allowed before GOAWAY too_many_pings (grpc-core's max_ping_strikes).
pub const MAX_PING_STRIKES: u32 = 2;

const PREFACE_LEN: usize = 24;
const FRAME_DATA: u8 = 0;
const FRAME_HEADERS: u8 = 1;
const FRAME_PING: u8 = 6;
const ENHANCE_YOUR_CALM: u32 = 0xb;
const NO_ERROR: u32 = 0;

/// Where a byte stream of HTTP/2 frames is: the preface (client side), a frame header being
/// read, or a payload being skipped.
#[derive(Debug)]
struct FrameCursor {
    preface_left: usize,
    header: [u8; 9],
    have: usize,
    payload_left: usize,
}

impl FrameCursor {
    fn new(preface: usize) -> FrameCursor {
        FrameCursor {
            preface_left: preface,
            header: [0; 9],
            have: 0,
            payload_left: 0,
        }
    }

    /// Whether the next byte starts a frame.
    fn at_boundary(&self) -> bool {
        self.preface_left == 0 && self.have == 0 && self.payload_left == 0
    }

    /// Follows `bytes`, calling `frame(type, flags, stream id)` at each complete header.
    fn feed(&mut self, mut bytes: &[u8], mut frame: impl FnMut(u8, u8, u32)) {
        while !bytes.is_empty() {
            if self.preface_left > 0 {
                let n = self.preface_left.min(bytes.len());
                self.preface_left -= n;
                bytes = &bytes[n..];
            } else if self.payload_left > 0 {
                let n = self.payload_left.min(bytes.len());
                self.payload_left -= n;
                bytes = &bytes[n..];
            } else {
                let n = (9 - self.have).min(bytes.len());
                self.header[self.have..self.have + n].copy_from_slice(&bytes[..n]);
                self.have += n;
                bytes = &bytes[n..];
                if self.have == 9 {
                    let h = self.header;
                    self.have = 0;
                    self.payload_left = u32::from_be_bytes([0, h[0], h[1], h[2]]) as usize;
                    let stream = u32::from_be_bytes([h[5], h[6], h[7], h[8]]) & 0x7fff_ffff;
                    frame(h[3], h[4], stream);
                }
            }
        }
    }
}

/// A GOAWAY frame: the last stream the server will process, an error code and debug text.
fn goaway(last_stream: u32, code: u32, debug: &str) -> Vec<u8> {
    let len = 8 + debug.len();
    let mut f = vec![
        (len >> 16) as u8,
        (len >> 8) as u8,
        len as u8,
        7,
        0,
        0,
        0,
        0,
        0,
    ];
    f.extend(last_stream.to_be_bytes());
    f.extend(code.to_be_bytes());
    f.extend(debug.as_bytes());
    f
}

/// What the frames read and written say about a connection.
#[derive(Debug)]
struct Frames {
    read: FrameCursor,
    written: FrameCursor,
    last_headers: Option<Instant>,
    last_ping: Option<Instant>,
    /// The server sent HEADERS or DATA since the last PING.
    sent_since_ping: bool,
    strikes: u32,
    highest_stream: u32,
}

impl Frames {
    fn new() -> Frames {
        Frames {
            read: FrameCursor::new(PREFACE_LEN),
            written: FrameCursor::new(0),
            last_headers: None,
            last_ping: None,
            sent_since_ping: false,
            strikes: 0,
            highest_stream: 0,
        }
    }

    /// Follows bytes the client sent; true when its PINGs are over the limit.
    fn client_sent(&mut self, bytes: &[u8]) -> bool {
        let now = Instant::now();
        let mut flood = false;
        let Frames {
            read,
            last_headers,
            last_ping,
            sent_since_ping,
            strikes,
            highest_stream,
            ..
        } = self;
        read.feed(bytes, |kind, flags, stream| match kind {
            FRAME_HEADERS => {
                *last_headers = Some(now);
                *highest_stream = (*highest_stream).max(stream);
            }
            FRAME_PING if flags & 1 == 0 => {
                let early = last_ping.is_some_and(|t| now.duration_since(t) < MIN_PING_INTERVAL);
                if early && !*sent_since_ping {
                    *strikes += 1;
                    flood |= *strikes > MAX_PING_STRIKES;
                }
                *last_ping = Some(now);
                *sent_since_ping = false;
            }
            _ => {}
        });
        flood
    }

    fn server_sent(&mut self, bytes: &[u8]) {
        let Frames {
            written,
            sent_since_ping,
            strikes,
            ..
        } = self;
        written.feed(bytes, |kind, _, _| {
            if kind == FRAME_HEADERS || kind == FRAME_DATA {
                *sent_since_ping = true;
                *strikes = 0;
            }
        });
    }
}

/// The accepted connections, at most `max_connections` open at once (`TCP_NODELAY` on each:
/// small replies must not wait for delayed ACKs, 40 ms stalls otherwise).
/// `plaintext`: the sockets carry HTTP/2 itself, so its frames can be followed; under TLS
/// they carry ciphertext, and any bytes read postpone the idle close as a HEADERS frame
/// would, up to twice the idle timeout.
pub fn incoming(
    listener: TcpListener,
    max_connections: usize,
    idle_timeout: Option<Duration>,
    stall_timeout: Option<Duration>,
    plaintext: bool,
) -> impl Stream<Item = io::Result<Conn>> {
    let permits = Arc::new(Semaphore::new(max_connections));
    TcpIncoming::from(listener)
        .with_nodelay(Some(true))
        .filter_map(move |accepted| match accepted {
            Err(e) => Some(Err(e)),
            Ok(stream) => match permits.clone().try_acquire_owned() {
                Ok(permit) => Some(Ok(Conn::new(
                    stream,
                    permit,
                    idle_timeout,
                    stall_timeout,
                    plaintext,
                ))),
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
    /// Streams that handed hyper a reply frame and were not polled since, by stream number,
    /// with when: a stream stays here while its reader leaves the reply unread.
    waiting: Mutex<std::collections::HashMap<u64, Instant>>,
    next_stream: std::sync::atomic::AtomicU64,
    /// Reply bytes handed to hyper, and bytes written to the socket: their difference is
    /// about what h2 holds for a slow reader ([`CONN_SEND_BUFFER`] at most).
    produced: std::sync::atomic::AtomicU64,
    written: std::sync::atomic::AtomicU64,
    /// Replies held back until the socket takes more.
    gated: Mutex<Vec<std::task::Waker>>,
}

/// Reply bytes one connection may have handed to hyper beyond what its socket took: h2
/// buffers a reply whole whatever the reader's window, so replies wait here instead (and
/// keep their send permits) while a reader does not read.
pub const CONN_SEND_BUFFER: u64 = 4 * 1024 * 1024;

impl ConnState {
    fn buffered(&self) -> u64 {
        self.produced
            .load(Ordering::SeqCst)
            .saturating_sub(self.written.load(Ordering::SeqCst))
    }

    fn wrote(&self, n: usize) {
        self.written.fetch_add(n as u64, Ordering::SeqCst);
        self.wake_gated();
    }

    /// Lets the replies waiting for room in the send buffer look again.
    fn wake_gated(&self) {
        let wakers = std::mem::take(&mut *self.gated.lock().expect("lock"));
        for w in wakers {
            w.wake();
        }
    }
}

/// Permits of the server's send budget that a reply holds until its body ends (put in the
/// response's extensions by the handler; [`StreamLayer`] keeps them with the body).
#[derive(Clone, Debug)]
pub struct HeldBytes(#[allow(dead_code)] Arc<OwnedSemaphorePermit>);

impl HeldBytes {
    pub fn new(permit: OwnedSemaphorePermit) -> HeldBytes {
        HeldBytes(Arc::new(permit))
    }
}

impl ConnState {
    fn idle_since(&self) -> Instant {
        *self.idle_since.lock().expect("lock")
    }
}

/// An accepted socket with its connection permit, idle timer and frame tracking.
pub struct Conn {
    io: TcpStream,
    state: Arc<ConnState>,
    idle: Option<(Duration, Pin<Box<Sleep>>)>,
    /// How long a reply may stay unread, and the timer that checks.
    stall: Option<(Duration, Pin<Box<Sleep>>)>,
    frames: Frames,
    /// Whether `frames` follows the bytes (plaintext); else they are ciphertext.
    plaintext: bool,
    last_read: Instant,
    /// Set once the connection is being closed: reads end, writes are discarded.
    closing: bool,
    _permit: OwnedSemaphorePermit,
}

impl Conn {
    fn new(
        io: TcpStream,
        permit: OwnedSemaphorePermit,
        timeout: Option<Duration>,
        stall: Option<Duration>,
        plaintext: bool,
    ) -> Conn {
        let now = Instant::now();
        Conn {
            io,
            state: Arc::new(ConnState {
                streams: AtomicUsize::new(0),
                idle_since: Mutex::new(now),
                waiting: Mutex::default(),
                next_stream: Default::default(),
                produced: Default::default(),
                written: Default::default(),
                gated: Mutex::default(),
            }),
            stall: stall.map(|t| (t, Box::pin(tokio::time::sleep_until(now + t)))),
            idle: timeout.map(|t| (t, Box::pin(tokio::time::sleep_until(now + t)))),
            frames: Frames::new(),
            plaintext,
            last_read: now,
            closing: false,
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
                let since = self.state.idle_since();
                let idle_end = since + *timeout;
                match self.frames.last_headers {
                    Some(t) if self.plaintext => idle_end.max(t + READ_GUARD),
                    _ if self.plaintext => idle_end,
                    _ => idle_end
                        .max(self.last_read + READ_GUARD)
                        .min(since + 2 * *timeout),
                }
            };
            if next <= now {
                return true;
            }
            sleep.as_mut().reset(next);
        }
        false
    }

    /// Whether a reply has stayed unread for the stall timeout; otherwise re-arms the timer
    /// for when the oldest waiting one would be.
    fn stalled(&mut self, cx: &mut Context<'_>) -> bool {
        let Some((timeout, sleep)) = &mut self.stall else {
            return false;
        };
        while sleep.as_mut().poll(cx).is_ready() {
            let now = Instant::now();
            let oldest = self
                .state
                .waiting
                .lock()
                .expect("lock")
                .values()
                .min()
                .copied();
            let next = oldest.map_or(now + *timeout, |t| t + *timeout);
            if next <= now {
                return true;
            }
            sleep.as_mut().reset(next);
        }
        false
    }

    /// Sends GOAWAY (when the server's writes are at a frame boundary and the socket takes it
    /// at once) and marks the connection closing; the caller reports end-of-file.
    fn close_with(&mut self, cx: &mut Context<'_>, code: u32, debug: &str) {
        if self.plaintext && !self.closing && self.frames.written.at_boundary() {
            let frame = goaway(self.frames.highest_stream, code, debug);
            let _ = Pin::new(&mut self.io).poll_write(cx, &frame);
        }
        self.closing = true;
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
        if self.closing {
            return Poll::Ready(Ok(()));
        }
        let before = buf.filled().len();
        match Pin::new(&mut self.io).poll_read(cx, buf) {
            Poll::Ready(Ok(())) => {
                let this = &mut *self;
                if buf.filled().len() > before {
                    this.last_read = Instant::now();
                }
                if this.plaintext && this.frames.client_sent(&buf.filled()[before..]) {
                    tracing::info!(peer = ?this.io.peer_addr().ok(), "closing a connection: too many pings");
                    this.close_with(cx, ENHANCE_YOUR_CALM, "too_many_pings");
                    // What was read is dropped: the connection ends here.
                    buf.set_filled(before);
                }
                Poll::Ready(Ok(()))
            }
            Poll::Ready(r) => Poll::Ready(r),
            Poll::Pending if self.stalled(cx) => {
                tracing::info!(peer = ?self.io.peer_addr().ok(), "closing a connection: its reader left a reply unread past send_stall_timeout_seconds");
                self.close_with(cx, ENHANCE_YOUR_CALM, "reply left unread");
                Poll::Ready(Ok(()))
            }
            Poll::Pending if self.idle_expired(cx) => {
                tracing::debug!(peer = ?self.io.peer_addr().ok(), "closing an idle connection");
                self.close_with(cx, NO_ERROR, "idle timeout");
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
        if self.closing {
            // After our GOAWAY nothing more goes out; hyper is ending the connection.
            return Poll::Ready(Ok(buf.len()));
        }
        let written = ready!(Pin::new(&mut self.io).poll_write(cx, buf))?;
        self.state.wrote(written);
        if self.plaintext {
            self.frames.server_sent(&buf[..written]);
        }
        Poll::Ready(Ok(written))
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
        if self.closing {
            return Poll::Ready(Ok(bufs.iter().map(|b| b.len()).sum()));
        }
        let mut left = ready!(Pin::new(&mut self.io).poll_write_vectored(cx, bufs))?;
        let written = left;
        self.state.wrote(written);
        if !self.plaintext {
            return Poll::Ready(Ok(written));
        }
        for b in bufs {
            let n = left.min(b.len());
            self.frames.server_sent(&b[..n]);
            left -= n;
            if left == 0 {
                break;
            }
        }
        Poll::Ready(Ok(written))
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
struct StreamGuard(Arc<ConnState>, u64);

impl StreamGuard {
    fn new(state: Arc<ConnState>) -> StreamGuard {
        state.streams.fetch_add(1, Ordering::SeqCst);
        let n = state.next_stream.fetch_add(1, Ordering::Relaxed);
        StreamGuard(state, n)
    }

    /// The reply handed hyper a frame: it waits for the reader until polled again.
    fn waiting(&self, yes: bool) {
        let mut waiting = self.0.waiting.lock().expect("lock");
        if yes {
            waiting.insert(self.1, Instant::now());
        } else {
            waiting.remove(&self.1);
        }
    }
}

impl Drop for StreamGuard {
    fn drop(&mut self) {
        self.waiting(false);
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
            let mut res = inner.await?;
            let held = res.extensions_mut().remove::<HeldBytes>();
            Ok(match guard {
                None if held.is_none() => res,
                guard => res.map(|body| {
                    Body::new(Guarded {
                        body,
                        guard,
                        _held: held,
                        produced: 0,
                        ended: false,
                    })
                }),
            })
        })
    }
}

/// A response body that keeps its stream counted (and its send permits held) until it ends
/// or is dropped, and notes when it waits for its reader.
struct Guarded {
    body: Body,
    guard: Option<StreamGuard>,
    _held: Option<HeldBytes>,
    /// Reply bytes this body handed hyper, and whether it reached its end (trailers).
    produced: u64,
    ended: bool,
}

impl Drop for Guarded {
    /// A body dropped before its end belongs to a stream that was reset (a client's deadline
    /// or cancel): h2 discards what it still held of it, which the socket will never take,
    /// so it stops counting against the connection's send buffer. What the socket did take
    /// of it is unknown; `buffered` stays at least 0, and the send budget and the stall
    /// timeout still bound what a connection holds.
    fn drop(&mut self) {
        let Some(guard) = &self.guard else { return };
        if self.ended || self.produced == 0 {
            return;
        }
        let state = &guard.0;
        let written = state.written.load(Ordering::SeqCst);
        let forgive = self.produced;
        let _ = state
            .produced
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |p| {
                Some(p.saturating_sub(forgive).max(written))
            });
        state.wake_gated();
    }
}

impl http_body::Body for Guarded {
    type Data = Bytes;
    type Error = tonic::Status;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<http_body::Frame<Bytes>, tonic::Status>>> {
        if let Some(guard) = &self.guard {
            let state = &guard.0;
            if state.buffered() > CONN_SEND_BUFFER {
                state.gated.lock().expect("lock").push(cx.waker().clone());
                // Checked again after registering: a write may have come between.
                if state.buffered() > CONN_SEND_BUFFER {
                    guard.waiting(true);
                    return Poll::Pending;
                }
            }
        }
        let polled = Pin::new(&mut self.body).poll_frame(cx);
        if let Some(guard) = &self.guard {
            let data = match &polled {
                Poll::Ready(Some(Ok(f))) => f.data_ref().map(|d| d.len() as u64),
                _ => None,
            };
            if let Some(n) = data {
                guard.0.produced.fetch_add(n, Ordering::SeqCst);
            }
            let end = match &polled {
                Poll::Ready(Some(Ok(f))) => f.is_trailers(),
                Poll::Ready(_) => true,
                Poll::Pending => false,
            };
            // hyper polls again once the frame handed over is on its way to the reader.
            guard.waiting(data.is_some());
            self.produced += data.unwrap_or(0);
            self.ended |= end;
        }
        polled
    }

    fn is_end_stream(&self) -> bool {
        self.body.is_end_stream()
    }

    fn size_hint(&self) -> http_body::SizeHint {
        self.body.size_hint()
    }
}
