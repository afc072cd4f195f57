//! Issue 20's hostile suite, under load: a CONTINUATION flood (CVE-2024-27316's shape: one
//! header block that never ends), and a well-behaved client's Act latency measured side by
//! side, alone and while ping floods, rapid resets, CONTINUATION floods and zero-window
//! readers run at once. Latencies are printed (machines are shared: no timed asserts); every
//! good call must succeed and memory and descriptors stay bounded.

use super::float_fields::fitted_task;
use super::raw_h2::*;
use super::service::config;
use firl::api::v1 as pb;
use firl::client::Client;
use firl::server::start;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

const CONTINUATION: u8 = 9;

/// HPACK literal fields without indexing, new names: `count` fields of about 100 bytes.
fn header_filler(count: usize) -> Vec<u8> {
    let mut block = Vec::new();
    for i in 0..count {
        let name = format!("x-filler-{i:06}");
        block.push(0x00);
        block.push(name.len() as u8);
        block.extend(name.as_bytes());
        block.push(80);
        block.extend([b'a'; 80]);
    }
    block
}

/// Sends one header block that never ends: HEADERS without END_HEADERS, then CONTINUATION
/// frames of ~16 KB until `budget` bytes went out or the server closed the socket. Returns
/// the bytes sent.
async fn continuation_flood(conn: &mut RawConn, addr: SocketAddr, budget: usize) -> usize {
    let first = request_headers(addr, "/firl.v1.Acting/Ping");
    let mut sent = first.len();
    if !conn.send(&frame(HEADERS, 0, 1, &first)).await {
        return sent;
    }
    let filler = header_filler(150);
    while sent < budget && !conn.closed() {
        if !conn.send(&frame(CONTINUATION, 0, 1, &filler)).await {
            break;
        }
        sent += filler.len();
    }
    sent
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn continuation_floods_are_cut_off_and_bounded() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(dir.path());
    cfg.seed_builtin_skills = false;
    let server = start(&cfg).await.unwrap();
    let (rss0, fds0) = rss_and_fds();
    let held0 = sockets_on_port(server.addr.port());
    let n = 20 * scale();
    let mut results = Vec::new();
    let started = Instant::now();
    for _ in 0..n {
        let mut conn = RawConn::open(server.addr).await;
        let sent = continuation_flood(&mut conn, server.addr, 64 << 20).await;
        tokio::time::sleep(Duration::from_millis(50)).await;
        results.push((sent, conn.closed(), conn.goaway()));
    }
    let peak = rss_and_fds();
    let held = sockets_on_port(server.addr.port());
    assert!(ping_ok(server.addr).await, "a good client is served");
    let closed = results.iter().filter(|r| r.1).count();
    let most = results.iter().map(|r| r.0).max().unwrap_or(0);
    println!(
        "{n} CONTINUATION floods: {closed} closed by the server, at most {most} header bytes sent (into socket buffers) of a 64 MB budget before the close, GOAWAY {:?}; in {:?}; RSS {rss0:.0} -> {:.0} MB, fds {fds0} -> {} (the process's), server's sockets {held0} -> {held}",
        results[0].2,
        started.elapsed(),
        peak.0,
        peak.1
    );
    assert_eq!(closed, n, "every flood ends its connection");
    assert!(most < 16 << 20, "{most} bytes of one header block went out");
    assert!(peak.0 < rss0 + 64.0, "RSS {rss0} -> {}", peak.0);
    assert!(held < held0 + 20, "the server's sockets: {held0} -> {held}");
    server.stop().await.unwrap();
}

/// `calls` sequential Acts from one client: latencies in µs, sorted; panics on a failure.
async fn act_latencies(client: &mut Client, calls: usize) -> Vec<u128> {
    let mut out = Vec::with_capacity(calls);
    for _ in 0..calls {
        let t = Instant::now();
        client
            .acting
            .act(pb::ActRequest {
                task: "t".into(),
                observation: Some(pb::Observation {
                    observation: vec![0.1, 0.2, 0.3, 0.4],
                    minimal: vec![1.0],
                    features: Vec::new(),
                }),
                ..Default::default()
            })
            .await
            .expect("a good client's Act is served");
        out.push(t.elapsed().as_micros());
    }
    out.sort_unstable();
    out
}

fn percentile(sorted: &[u128], p: f64) -> u128 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// Abusers, each in its own loop until `stop`: ping floods, rapid resets, CONTINUATION
/// floods, and zero-window readers opening GetSkill(include_weights) streams. Returns how
/// many abusive connections were opened.
fn abuse(addr: SocketAddr, stop: Arc<AtomicBool>) -> Vec<tokio::task::JoinHandle<usize>> {
    let mut tasks = Vec::new();
    for kind in 0..4 {
        let stop = stop.clone();
        tasks.push(tokio::spawn(async move {
            let opened = AtomicUsize::new(0);
            while !stop.load(Ordering::Relaxed) {
                let mut conn = RawConn::open(addr).await;
                opened.fetch_add(1, Ordering::Relaxed);
                match kind {
                    0 => {
                        for k in 0..20u64 {
                            if !conn.send(&frame(PING, 0, 0, &k.to_be_bytes())).await {
                                break;
                            }
                        }
                    }
                    1 => {
                        let block = request_headers(addr, "/firl.v1.Acting/Ping");
                        for k in 0..400u32 {
                            let stream = 2 * k + 1;
                            let mut bytes = frame(HEADERS, 0x4, stream, &block);
                            bytes.extend(frame(RST_STREAM, 0, stream, &8u32.to_be_bytes()));
                            if !conn.send(&bytes).await {
                                break;
                            }
                        }
                    }
                    2 => {
                        continuation_flood(&mut conn, addr, 8 << 20).await;
                    }
                    _ => {
                        // Window 0 on every stream: the replies can never be read.
                        let mut settings = Vec::new();
                        settings.extend(4u16.to_be_bytes()); // INITIAL_WINDOW_SIZE
                        settings.extend(0u32.to_be_bytes());
                        conn.send(&frame(SETTINGS, 0, 0, &settings)).await;
                        let block = request_headers(addr, "/firl.v1.Skills/GetSkill");
                        let request = [0x0a, 0x01, b's', 0x18, 0x01]; // name "s", weights
                        let mut body = vec![0, 0, 0, 0, request.len() as u8];
                        body.extend(request);
                        for k in 0..50u32 {
                            let stream = 2 * k + 1;
                            let mut bytes = frame(HEADERS, 0x4, stream, &block);
                            bytes.extend(frame(0, 0x1, stream, &body)); // DATA, END_STREAM
                            if !conn.send(&bytes).await {
                                break;
                            }
                        }
                    }
                }
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
            opened.load(Ordering::Relaxed)
        }));
    }
    tasks
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_good_client_is_served_while_every_abuse_runs_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let (server, mut client) = fitted_task(dir.path()).await;
    let calls = 300 * scale();
    act_latencies(&mut client, 50).await; // warm up
    let (rss0, fds0) = rss_and_fds();
    let held0 = sockets_on_port(server.addr.port());
    let alone = act_latencies(&mut client, calls).await;
    let stop = Arc::new(AtomicBool::new(false));
    let abusers = abuse(server.addr, stop.clone());
    tokio::time::sleep(Duration::from_millis(300)).await;
    let under = act_latencies(&mut client, calls).await;
    let peak = rss_and_fds();
    stop.store(true, Ordering::Relaxed);
    let mut opened = 0;
    for a in abusers {
        opened += a.await.unwrap();
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    let after = rss_and_fds();
    let held = sockets_on_port(server.addr.port());
    println!(
        "good client, {calls} Acts each: alone p50 {} µs p99 {} µs; under abuse ({opened} abusive connections) p50 {} µs p99 {} µs ({:.1}×); RSS {rss0:.0} -> peak {:.0} -> after {:.0} MB; fds {fds0} -> peak {} -> after {} (the process's); server's sockets {held0} -> after {held}",
        percentile(&alone, 0.5),
        percentile(&alone, 0.99),
        percentile(&under, 0.5),
        percentile(&under, 0.99),
        percentile(&under, 0.99) as f64 / percentile(&alone, 0.99) as f64,
        peak.0,
        after.0,
        peak.1,
        after.1
    );
    assert!(peak.0 < rss0 + 256.0, "RSS {rss0} -> {}", peak.0);
    assert!(held < held0 + 20, "the server's sockets: {held0} -> {held}");
    server.stop().await.unwrap();
    let (clean, report) = super::trust::verify(dir.path());
    assert!(clean, "{report}");
}

/// A box skill of about 8.4 MB (4-2048-1024-2), for replies that take a while to read.
fn big_skill(name: &str) -> (pb::SkillManifest, Vec<u8>) {
    let (mut manifest, _) = super::trust::tiny_skill(name, 1);
    let zeros = |n: usize| vec![0.01f32; n];
    let (w0, b0, w1, b1, w2, b2) = (
        zeros(2048 * 4),
        zeros(2048),
        zeros(1024 * 2048),
        zeros(1024),
        zeros(2 * 1024),
        zeros(2),
    );
    let bytes = super::service::safetensors_of(vec![
        ("0.weight".into(), vec![2048, 4], &w0),
        ("0.bias".into(), vec![2048], &b0),
        ("2.weight".into(), vec![1024, 2048], &w1),
        ("2.bias".into(), vec![1024], &b1),
        ("4.weight".into(), vec![2, 1024], &w2),
        ("4.bias".into(), vec![2], &b2),
    ]);
    manifest.network = Some(pb::NetworkConfig {
        sizes: vec![4, 2048, 1024, 2],
        activation: "tanh".into(),
    });
    manifest.weights_sha256 = firl::policy::skill::sha256_hex(&bytes);
    (manifest, bytes)
}

/// A client whose deadline ends a large GetSkill reply mid-way (its stream reset) keeps its
/// connection: the next calls on the same channel are served. The reply's bytes h2 dropped
/// with the stream used to stay counted against the connection's send buffer, so every
/// later reply waited until the stall timeout closed the connection.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reply_cut_by_the_clients_deadline_does_not_wedge_its_connection() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(dir.path());
    cfg.seed_builtin_skills = false;
    let server = start(&cfg).await.unwrap();
    let mut client = super::service::connect(server.addr).await;
    let (manifest, bytes) = big_skill("big");
    super::service::put_skill(&mut client, manifest, &bytes)
        .await
        .unwrap();
    let get = pb::GetSkillRequest {
        name: "big".into(),
        version: 0,
        include_weights: true,
    };
    let mut cut = 0;
    for ms in (1..=40).step_by(3) {
        let call = client.skills.get_skill(get.clone());
        if tokio::time::timeout(Duration::from_millis(ms), call)
            .await
            .is_err()
        {
            cut += 1;
        }
        let ping = client.acting.ping(pb::PingRequest::default());
        let served = tokio::time::timeout(Duration::from_secs(3), ping).await;
        assert!(
            matches!(served, Ok(Ok(_))),
            "after a reply cut at {ms} ms the channel is not served: {served:?}"
        );
        let whole =
            tokio::time::timeout(Duration::from_secs(5), client.skills.get_skill(get.clone()));
        assert!(
            matches!(whole.await, Ok(Ok(_))),
            "a whole reply after the cut at {ms} ms"
        );
    }
    println!("{cut} of 14 GetSkill replies (8.4 MB) cut by the deadline; every later call served");
    assert!(cut > 0, "no reply was cut: the test did not test anything");
    server.stop().await.unwrap();
}

/// PutSkill stored skills whose GetSkill reply was over the message limit (a 16.8 MB skill
/// under 16 MiB), so they could never be read back: such an upload is refused naming the
/// limit, and nothing is stored.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_skill_that_getskill_could_not_return_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(dir.path());
    cfg.seed_builtin_skills = false;
    cfg.max_message_bytes = 4 * 1024 * 1024;
    let server = start(&cfg).await.unwrap();
    let mut client = super::service::connect(server.addr).await;
    let (manifest, bytes) = big_skill("big");
    let refused = super::service::put_skill(&mut client, manifest, &bytes)
        .await
        .unwrap_err();
    assert_eq!(
        refused.code(),
        tonic::Code::ResourceExhausted,
        "{refused:?}"
    );
    assert!(
        refused.message().contains("max_message_bytes"),
        "{refused:?}"
    );
    let listed = client
        .skills
        .list_skills(pb::ListSkillsRequest::default())
        .await
        .unwrap()
        .into_inner();
    assert!(listed.skills.is_empty());
    server.stop().await.unwrap();
}
