//! Issue 20's hostile-client suite, on loopback against the real server: malformed protobuf
//! and gRPC framing on every method, unknown method names, raw HTTP/2 abuse (ping floods,
//! idle sockets that only ping, rapid resets, many streams, zero-window readers). Throughout,
//! the server's resident memory and open file descriptors stay bounded, a well-behaved client
//! keeps being served, and what is stored stays intact (`firl admin verify` clean at the end).
//! Each test prints its figures; `scripts/hostile.sh` runs the suite with larger counts
//! (`FIRL_HOSTILE_SCALE`).

use super::raw_h2::*;
use super::service::config;
use firl::api::v1 as pb;
use firl::server::start;
use std::net::SocketAddr;
use std::time::{Duration, Instant};
use tokio::net::TcpStream;
use tonic::Code;
use tonic::codegen::http;

/// One gRPC call over a bare HTTP/2 stream with `body` as the whole request body: the status
/// from the trailers-only headers or the trailers.
async fn raw_call(
    addr: SocketAddr,
    path: &str,
    body: Vec<u8>,
    headers: &[(&str, &str)],
) -> tonic::Status {
    let tcp = TcpStream::connect(addr).await.unwrap();
    let (h2, conn) = h2::client::handshake(tcp).await.unwrap();
    tokio::spawn(conn);
    let mut h2 = h2.ready().await.unwrap();
    let mut req = http::Request::builder()
        .method("POST")
        .uri(format!("http://{addr}{path}"))
        .header("content-type", "application/grpc")
        .header("te", "trailers");
    for (k, v) in headers {
        req = req.header(*k, *v);
    }
    let (response, mut send) = h2.send_request(req.body(()).unwrap(), false).unwrap();
    // The server may answer (and end the stream) before reading the body, as it does when
    // it refuses a call on its headers: the body then has nowhere to go.
    let _ = send.send_data(body.into(), true);
    let response = response.await.unwrap();
    if let Some(status) = tonic::Status::from_header_map(response.headers()) {
        return status;
    }
    let mut body = response.into_body();
    while let Some(chunk) = body.data().await {
        let chunk = chunk.unwrap();
        let _ = body.flow_control().release_capacity(chunk.len());
    }
    let trailers = body.trailers().await.unwrap().expect("trailers");
    tonic::Status::from_header_map(&trailers).expect("a status in the trailers")
}

fn framed(compressed: u8, claimed: u32, payload: &[u8]) -> Vec<u8> {
    let mut out = vec![compressed];
    out.extend(claimed.to_be_bytes());
    out.extend(payload);
    out
}

/// Item 9: bytes that are not a message of the method's type, and bad gRPC framing, get
/// INVALID_ARGUMENT on every firl method (29 of 29 got INTERNAL), and never INTERNAL.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_messages_and_framing_are_invalid_argument_on_every_method() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(dir.path());
    cfg.seed_builtin_skills = false;
    let server = start(&cfg).await.unwrap();
    // Payloads no protobuf message decodes: a key with wire type 7, a length-delimited field
    // claiming more bytes than follow, an unterminated varint.
    let bad_protobuf: [&[u8]; 3] = [&[0x0f], &[0x0a, 0x05, 0x01], &[0x08, 0xff, 0xff]];
    let mut answered = std::collections::BTreeMap::<String, usize>::new();
    for (path, _) in firl::server::auth::METHOD_ROLES {
        type Case<'a> = (String, Vec<u8>, Vec<(&'a str, &'a str)>);
        let mut cases: Vec<Case> = bad_protobuf
            .iter()
            .map(|p| {
                (
                    format!("protobuf {p:02x?}"),
                    framed(0, p.len() as u32, p),
                    vec![],
                )
            })
            .collect();
        cases.push((
            "a length prefix beyond the data".into(),
            framed(0, 50, &[0x0a, 0x01]),
            vec![],
        ));
        cases.push((
            "the compressed flag, no encoding".into(),
            framed(1, 2, &[0x0a, 0x00]),
            vec![],
        ));
        cases.push((
            "compression flag 7".into(),
            framed(7, 2, &[0x0a, 0x00]),
            vec![],
        ));
        cases.push((
            "gzip that is not gzip".into(),
            framed(1, 3, &[1, 2, 3]),
            vec![("grpc-encoding", "gzip")],
        ));
        for (what, body, headers) in cases {
            let status = raw_call(server.addr, path, body, &headers).await;
            *answered.entry(format!("{:?}", status.code())).or_default() += 1;
            assert_ne!(status.code(), Code::Internal, "{path}, {what}: {status:?}");
            if status.code() != Code::Unimplemented {
                assert_eq!(
                    status.code(),
                    Code::InvalidArgument,
                    "{path}, {what}: {status:?}"
                );
            }
        }
    }
    println!(
        "{} methods × 7 malformed requests: {answered:?}",
        firl::server::auth::METHOD_ROLES.len()
    );
    server.stop().await.unwrap();
}

/// Item 5: with tokens on, unauthenticated calls to made-up method names all count under the
/// one `unknown` series; the metrics page does not grow with them.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn made_up_method_names_do_not_grow_the_metrics() {
    let dir = tempfile::tempdir().unwrap();
    let (_, entry) =
        firl::server::tokens::create(firl::server::auth::Role::Reader, Some("r")).unwrap();
    std::fs::write(dir.path().join("tokens"), entry.line() + "\n").unwrap();
    let mut cfg = config(&dir.path().join("data"));
    cfg.seed_builtin_skills = false;
    cfg.auth.tokens_file = Some(dir.path().join("tokens"));
    cfg.metrics_listen = Some("127.0.0.1:0".parse().unwrap());
    let server = start(&cfg).await.unwrap();
    let maddr = server.metrics_addr.unwrap();
    let (_, before) = super::ops::http_get(maddr, "/metrics").await;
    let calls = 300 * scale();
    for i in 0..calls {
        let status = raw_call(
            server.addr,
            &format!("/firl.v1.Skills/Made{i}Up"),
            framed(0, 0, &[]),
            &[],
        )
        .await;
        assert_eq!(status.code(), Code::Unauthenticated, "{status:?}");
    }
    let (_, after) = super::ops::http_get(maddr, "/metrics").await;
    let series = |text: &str| {
        text.lines()
            .filter(|l| l.starts_with("firl_grpc_server_handled_total{"))
            .count()
    };
    println!(
        "{calls} calls to made-up methods: handled_total series {} -> {}, page {} -> {} bytes",
        series(&before),
        series(&after),
        before.len(),
        after.len()
    );
    assert!(
        !after.contains("Made"),
        "a made-up name reached the metrics"
    );
    assert!(series(&after) <= series(&before) + 1);
    assert!(after.contains(
        r#"firl_grpc_server_handled_total{grpc_code="UNAUTHENTICATED",grpc_method="unknown",grpc_service="unknown"}"#
    ));
    server.stop().await.unwrap();
}

/// Item 3, pings: a socket that sends a PING every 50 ms with no call gets GOAWAY
/// ENHANCE_YOUR_CALM "too_many_pings" after its third strike and is closed, as gRPC's own
/// servers answer; 200 such sockets are all closed and a well-behaved client is served.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ping_floods_get_too_many_pings_and_are_closed() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&idle_server(dir.path(), 1000)).await.unwrap();
    let (rss0, fds0) = rss_and_fds();
    let n = 200 * scale();
    let mut conns = Vec::new();
    for _ in 0..n {
        conns.push(RawConn::open(server.addr).await);
    }
    let started = Instant::now();
    let mut peak = (rss0, fds0);
    for k in 0..10u64 {
        for c in &mut conns {
            c.send(&frame(PING, 0, 0, &k.to_be_bytes())).await;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
        let now = rss_and_fds();
        peak = (peak.0.max(now.0), peak.1.max(now.1));
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    let goaways = conns
        .iter()
        .filter(|c| c.goaway() == Some((0xb, "too_many_pings".into())))
        .count();
    let closed = conns.iter().filter(|c| c.closed()).count();
    assert!(ping_ok(server.addr).await, "a good client is served");
    drop(conns);
    tokio::time::sleep(Duration::from_millis(200)).await;
    let after = rss_and_fds();
    println!(
        "{n} ping-flooding sockets: {goaways} got GOAWAY too_many_pings, {closed} closed within {:?}; RSS {rss0:.0} MB -> peak {:.0} -> after {:.0}; fds {fds0} -> peak {} -> after {}",
        started.elapsed(),
        peak.0,
        after.0,
        peak.1,
        after.1
    );
    assert_eq!(goaways, n);
    assert_eq!(closed, n);
    server.stop().await.unwrap();
}

/// Item 3, idle: sockets that carry no call are closed after the idle timeout whatever frames
/// they send (here a SETTINGS frame every 0.5 s; PINGs were the issue's, and strike out above),
/// so they cannot hold `max_connections` against new clients.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sockets_without_calls_are_closed_after_the_idle_timeout_whatever_they_send() {
    let dir = tempfile::tempdir().unwrap();
    let n = 20;
    let server = start(&idle_server(dir.path(), n)).await.unwrap();
    let mut conns = Vec::new();
    for _ in 0..n {
        conns.push(RawConn::open(server.addr).await);
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert!(!ping_ok(server.addr).await, "max_connections are held");
    let started = Instant::now();
    while started.elapsed() < Duration::from_secs(5) && !conns.iter().all(RawConn::closed) {
        for c in &mut conns {
            c.send(&frame(SETTINGS, 0, 0, &[])).await;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    let closed = conns.iter().filter(|c| c.closed()).count();
    let idle = conns
        .iter()
        .filter(|c| c.goaway().is_some_and(|(code, _)| code == 0))
        .count();
    println!(
        "{n} sockets sending SETTINGS every 0.5 s, idle timeout 2 s: {closed} closed ({idle} with GOAWAY NO_ERROR) after {:?}",
        started.elapsed()
    );
    assert_eq!(closed, n);
    assert!(ping_ok(server.addr).await, "new clients are served again");
    server.stop().await.unwrap();
}

/// Item 2: readers that never open their HTTP/2 window cannot pin memory. One connection
/// opens 60 GetSkill(include_weights) streams with a stream window of 0: the replies being
/// sent are bounded by max_sending_weights_bytes (the rest get RESOURCE_EXHAUSTED naming it),
/// and the connection is closed at the send stall timeout, which frees the budget for a
/// well-behaved reader. Memory is printed before, at the peak and after.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn zero_window_readers_are_bounded_and_closed_at_the_stall_timeout() {
    use prost::Message;
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(dir.path());
    cfg.max_sending_weights_bytes = 8 * 1024 * 1024;
    cfg.send_stall_timeout_seconds = 2;
    let server = start(&cfg).await.unwrap();
    let addr = server.addr;
    let (rss0, fds0) = rss_and_fds();
    let tcp = TcpStream::connect(addr).await.unwrap();
    let (h2, conn) = h2::client::Builder::new()
        .initial_window_size(0)
        .handshake::<_, tonic::codegen::Bytes>(tcp)
        .await
        .unwrap();
    let closed_at = std::sync::Arc::new(std::sync::Mutex::new(None));
    let closed = closed_at.clone();
    tokio::spawn(async move {
        let _ = conn.await;
        *closed.lock().unwrap() = Some(Instant::now());
    });
    let request = pb::GetSkillRequest {
        name: "open-red".into(),
        version: 0,
        include_weights: true,
    }
    .encode_to_vec();
    let opened = Instant::now();
    let mut responses = Vec::new();
    for _ in 0..60 {
        let mut h2 = h2.clone().ready().await.unwrap();
        let req = http::Request::builder()
            .method("POST")
            .uri(format!("http://{addr}/firl.v1.Skills/GetSkill"))
            .header("content-type", "application/grpc")
            .header("te", "trailers")
            .body(())
            .unwrap();
        let (response, mut send) = h2.send_request(req, false).unwrap();
        let _ = send.send_data(framed(0, request.len() as u32, &request).into(), true);
        responses.push(response);
    }
    let (mut sending, mut refused) = (0, 0);
    // Kept, unread: dropping one would reset its stream.
    let mut unread = Vec::new();
    for r in responses {
        let Ok(Ok(r)) = tokio::time::timeout(Duration::from_secs(5), r).await else {
            continue;
        };
        match tonic::Status::from_header_map(r.headers()) {
            Some(s) if s.code() == Code::ResourceExhausted => {
                assert!(s.message().contains("max_sending_weights_bytes"), "{s:?}");
                refused += 1;
            }
            Some(s) => panic!("{s:?}"),
            None => sending += 1,
        }
        unread.push(r);
    }
    let peak = rss_and_fds();
    // A good reader is refused while the budget is held, then served once the stalled
    // connection is closed.
    let mut good = super::service::connect(addr).await;
    let get = pb::GetSkillRequest {
        name: "open-red".into(),
        version: 0,
        include_weights: true,
    };
    let mut served_after = None;
    while opened.elapsed() < Duration::from_secs(6) {
        if good.skills.get_skill(get.clone()).await.is_ok() {
            served_after = Some(opened.elapsed());
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let closed_after = closed_at.lock().unwrap().map(|t| t - opened);
    drop(unread);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let after = rss_and_fds();
    println!(
        "60 zero-window GetSkill streams: {sending} sending, {refused} refused; stalled connection closed after {closed_after:?}, good reader served after {served_after:?}; RSS {rss0:.0} MB -> peak {:.0} -> after {:.0}; fds {fds0} -> {} -> {}",
        peak.0, after.0, peak.1, after.1
    );
    assert!(sending <= 8, "{sending} replies pinned at once");
    assert!(refused >= 50, "{refused}");
    let closed_after = closed_after.expect("the stalled connection is closed");
    assert!(closed_after < Duration::from_secs(5), "{closed_after:?}");
    assert!(served_after.is_some(), "the good reader is served");
    server.stop().await.unwrap();
}

/// Rapid reset (CVE-2023-44487): a socket opens streams and resets each at once, 2,000 times.
/// The server ends that connection (h2's pending-reset bound answers GOAWAY) or absorbs it; a
/// well-behaved client is served throughout, and memory and descriptors stay bounded.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rapid_resets_do_not_hurt_other_clients() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&idle_server(dir.path(), 1000)).await.unwrap();
    let (rss0, fds0) = rss_and_fds();
    let held0 = sockets_on_port(server.addr.port());
    let mut conn = RawConn::open(server.addr).await;
    let block = request_headers(server.addr, "/firl.v1.Acting/Ping");
    let started = Instant::now();
    let mut sent = 0;
    for k in 0..2000u32 * scale() as u32 {
        let stream = 2 * k + 1;
        let mut bytes = frame(HEADERS, 0x4, stream, &block); // END_HEADERS
        bytes.extend(frame(RST_STREAM, 0, stream, &8u32.to_be_bytes())); // CANCEL
        if !conn.send(&bytes).await || conn.closed() {
            break;
        }
        sent += 1;
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    let served = ping_ok(server.addr).await;
    let peak = rss_and_fds();
    let held = sockets_on_port(server.addr.port());
    println!(
        "rapid reset: {sent} streams opened and reset in {:?}; connection closed: {}, GOAWAY {:?}; a good client served: {served}; RSS {rss0:.0} -> {:.0} MB, fds {fds0} -> {} (the process's), server's sockets {held0} -> {held}",
        started.elapsed(),
        conn.closed(),
        conn.goaway(),
        peak.0,
        peak.1
    );
    assert!(served);
    assert!(held < held0 + 20, "the server's sockets: {held0} -> {held}");
    server.stop().await.unwrap();
}
