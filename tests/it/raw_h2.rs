//! Tools of the hostile-client suites: raw HTTP/2 frames and sockets, a request's HPACK
//! block, and the process's memory and descriptors.

use super::service::config;
use firl::api::v1 as pb;
use firl::server::ServeConfig;
use std::net::SocketAddr;
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

/// Multiplies the suite's counts (`FIRL_HOSTILE_SCALE`, default 1).
pub(super) fn scale() -> usize {
    std::env::var("FIRL_HOSTILE_SCALE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1)
}

/// This process's resident memory in MB and its open file descriptors (the server runs
/// in-process, so these are the server's plus the test's own).
pub(super) fn rss_and_fds() -> (f64, usize) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let kb: f64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap_or(0.0);
    let fds = std::fs::read_dir("/proc/self/fd").map_or(0, |d| d.count());
    (kb / 1024.0, fds)
}

/// This process's TCP sockets whose local port is `port`: a server's listener and its ends of
/// its connections. Unlike the descriptor count, it does not move with what tests running
/// beside this one open.
pub(super) fn sockets_on_port(port: u16) -> usize {
    let ours: std::collections::HashSet<String> = std::fs::read_dir("/proc/self/fd")
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|fd| std::fs::read_link(fd.path()).ok())
        .filter_map(|target| {
            let t = target.to_string_lossy();
            Some(t.strip_prefix("socket:[")?.strip_suffix(']')?.to_string())
        })
        .collect();
    ["/proc/net/tcp", "/proc/net/tcp6"]
        .iter()
        .filter_map(|table| std::fs::read_to_string(table).ok())
        .flat_map(|text| {
            text.lines()
                .skip(1)
                .filter_map(|line| {
                    let fields: Vec<&str> = line.split_whitespace().collect();
                    let local_port = fields.get(1)?.rsplit(':').next()?;
                    let local_port = u16::from_str_radix(local_port, 16).ok()?;
                    Some((local_port, fields.get(9)?.to_string()))
                })
                .collect::<Vec<_>>()
        })
        .filter(|(p, inode)| *p == port && ours.contains(inode))
        .count()
}

pub(super) const PREFACE: &[u8] = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n";

pub(super) fn frame(kind: u8, flags: u8, stream: u32, payload: &[u8]) -> Vec<u8> {
    let len = payload.len();
    let mut f = vec![(len >> 16) as u8, (len >> 8) as u8, len as u8, kind, flags];
    f.extend(stream.to_be_bytes());
    f.extend(payload);
    f
}

pub(super) const SETTINGS: u8 = 4;
pub(super) const PING: u8 = 6;
pub(super) const GOAWAY: u8 = 7;

pub(super) type Events = (Option<(u32, String)>, Option<Instant>);

/// A raw HTTP/2 client socket: the preface and an empty SETTINGS sent; a reader task follows
/// the server's frames and reports a GOAWAY's code and debug text, and when the socket closed.
pub(super) struct RawConn {
    write: tokio::net::tcp::OwnedWriteHalf,
    events: tokio::sync::watch::Receiver<Events>,
}

impl RawConn {
    pub(super) async fn open(addr: SocketAddr) -> RawConn {
        let tcp = TcpStream::connect(addr).await.unwrap();
        let (mut read, mut write) = tcp.into_split();
        write.write_all(PREFACE).await.unwrap();
        write.write_all(&frame(SETTINGS, 0, 0, &[])).await.unwrap();
        let (tx, events) = tokio::sync::watch::channel::<Events>((None, None));
        tokio::spawn(async move {
            let mut buf = Vec::new();
            let mut chunk = [0u8; 4096];
            loop {
                match read.read(&mut chunk).await {
                    Ok(0) | Err(_) => break,
                    Ok(n) => buf.extend_from_slice(&chunk[..n]),
                }
                while buf.len() >= 9 {
                    let len = u32::from_be_bytes([0, buf[0], buf[1], buf[2]]) as usize;
                    if buf.len() < 9 + len {
                        break;
                    }
                    if buf[3] == GOAWAY && len >= 8 {
                        let code = u32::from_be_bytes(buf[13..17].try_into().unwrap());
                        let debug = String::from_utf8_lossy(&buf[17..9 + len]).to_string();
                        tx.send_modify(|e| e.0 = Some((code, debug)));
                    }
                    buf.drain(..9 + len);
                }
            }
            tx.send_modify(|e| e.1 = Some(Instant::now()));
        });
        RawConn { write, events }
    }

    pub(super) async fn send(&mut self, bytes: &[u8]) -> bool {
        self.write.write_all(bytes).await.is_ok()
    }

    pub(super) fn closed(&self) -> bool {
        self.events.borrow().1.is_some()
    }

    pub(super) fn goaway(&self) -> Option<(u32, String)> {
        self.events.borrow().0.clone()
    }
}

pub(super) async fn ping_ok(addr: SocketAddr) -> bool {
    let connect = tokio::time::timeout(Duration::from_secs(2), async {
        let mut c = firl::client::Client::connect(&format!("http://{addr}"))
            .await
            .ok()?;
        c.acting.ping(pb::PingRequest::default()).await.ok()
    });
    matches!(connect.await, Ok(Some(_)))
}

pub(super) fn idle_server(dir: &std::path::Path, max_connections: usize) -> ServeConfig {
    let mut cfg = config(dir);
    cfg.seed_builtin_skills = false;
    cfg.idle_timeout_seconds = 2;
    cfg.max_connections = max_connections;
    cfg
}

/// A request's HEADERS block in HPACK with literal fields only (no Huffman).
pub(super) fn request_headers(addr: SocketAddr, path: &str) -> Vec<u8> {
    let mut block = vec![0x83, 0x86]; // :method POST, :scheme http (static table)
    let mut literal = |prefix: &[u8], name: Option<&str>, value: &str| {
        block.extend_from_slice(prefix);
        if let Some(name) = name {
            block.push(name.len() as u8);
            block.extend_from_slice(name.as_bytes());
        }
        block.push(value.len() as u8);
        block.extend_from_slice(value.as_bytes());
    };
    // Literals without indexing: name by static index (:path 4, :authority 1,
    // content-type 31), or new ("te").
    literal(&[0x04], None, path);
    literal(&[0x01], None, &addr.to_string());
    literal(&[0x0f, 0x10], None, "application/grpc");
    literal(&[0x00], Some("te"), "trailers");
    block
}

pub(super) const HEADERS: u8 = 1;
pub(super) const RST_STREAM: u8 = 3;
