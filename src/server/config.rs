//! `firl serve` configuration: embedded defaults, then a TOML file, then `FIRL_*`
//! environment variables, then command-line flags (each overrides the one before).

use super::tls::{AuthConfig, TlsConfig, parse_bool};
use crate::service::Limits;
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServeConfig {
    /// Address to listen on.
    pub listen: SocketAddr,
    /// Where the database and blobs live (with `[etcd]`: only what stays per replica, the
    /// session keys).
    pub data_dir: PathBuf,
    /// The library in etcd, shared by replicas (`--store etcd://…`); `None`: sled in
    /// `data_dir`, the embedded default.
    pub etcd: Option<crate::store::etcd::EtcdOptions>,
    /// Seed the six built-in OpenDoors colour skills into an empty database.
    pub seed_builtin_skills: bool,
    /// Which built-in pool is seeded: "unseen-cells" (the best), "door-memory" or
    /// "memoryless".
    pub builtin_pool: super::builtin::BuiltinPool,
    /// Concurrent background fits.
    pub fit_workers: usize,
    /// Concurrent acting computations (0: one per CPU core).
    pub act_workers: usize,
    /// Largest gRPC message in bytes (requests and replies).
    pub max_message_bytes: usize,
    /// Seconds to finish in-flight work after SIGINT/SIGTERM; then open streams end with
    /// UNAVAILABLE and the server exits (within a second more).
    pub shutdown_grace_seconds: u64,
    /// Acting requests that may wait for a busy act slot; more get RESOURCE_EXHAUSTED at once.
    pub max_pending_acts: usize,
    /// Open connections at most; one beyond it is closed at once.
    pub max_connections: usize,
    /// Close a connection that carried no gRPC stream for this many seconds (0: never).
    pub idle_timeout_seconds: u64,
    /// Concurrent streams one connection may open (HTTP/2 SETTINGS_MAX_CONCURRENT_STREAMS).
    pub max_streams_per_connection: u32,
    /// Skill weights being sent (GetSkill with include_weights) at once, over all clients;
    /// a reader beyond it gets RESOURCE_EXHAUSTED until others finish.
    pub max_sending_weights_bytes: u64,
    /// Close a connection that leaves a reply unread this many seconds (its reader stopped
    /// opening its HTTP/2 window); 0: never.
    pub send_stall_timeout_seconds: u64,
    /// Send an HTTP/2 PING on a connection silent for this many seconds (0: never).
    pub http2_keepalive_interval_seconds: u64,
    /// Close a connection whose PING is not answered within this many seconds.
    pub http2_keepalive_timeout_seconds: u64,
    /// Log as JSON lines instead of text.
    pub json_logs: bool,
    /// Where to serve Prometheus metrics over HTTP (`/metrics`); `None`: not served.
    pub metrics_listen: Option<SocketAddr>,
    pub limits: Limits,
    /// Bearer tokens (`[auth]`, see `server::auth`).
    pub auth: AuthConfig,
    /// Certificates (`[tls]`, see `server::tls`).
    pub tls: TlsConfig,
}

impl Default for ServeConfig {
    fn default() -> Self {
        ServeConfig {
            listen: "127.0.0.1:50051".parse().expect("valid default address"),
            data_dir: PathBuf::from("./firl-data"),
            etcd: None,
            seed_builtin_skills: true,
            builtin_pool: super::builtin::BuiltinPool::default(),
            fit_workers: 1,
            act_workers: 0,
            max_message_bytes: 16 * 1024 * 1024,
            shutdown_grace_seconds: 10,
            max_pending_acts: 64,
            max_connections: 200,
            idle_timeout_seconds: 300,
            max_streams_per_connection: 100,
            max_sending_weights_bytes: 256 * 1024 * 1024,
            send_stall_timeout_seconds: 30,
            http2_keepalive_interval_seconds: 60,
            http2_keepalive_timeout_seconds: 20,
            json_logs: false,
            metrics_listen: None,
            limits: Limits::default(),
            auth: AuthConfig::default(),
            tls: TlsConfig::default(),
        }
    }
}

/// The environment variables `firl serve` reads (each maps to one config key).
pub const ENV_VARS: [(&str, &str); 14] = [
    ("FIRL_LISTEN", "listen"),
    ("FIRL_DATA_DIR", "data_dir"),
    ("FIRL_STORE", "store"),
    ("FIRL_SEED_BUILTIN_SKILLS", "seed_builtin_skills"),
    ("FIRL_BUILTIN_POOL", "builtin_pool"),
    ("FIRL_FIT_WORKERS", "fit_workers"),
    ("FIRL_JSON_LOGS", "json_logs"),
    ("FIRL_SHUTDOWN_GRACE_SECONDS", "shutdown_grace_seconds"),
    ("FIRL_METRICS_LISTEN", "metrics_listen"),
    ("FIRL_MAX_PENDING_ACTS", "max_pending_acts"),
    ("FIRL_MAX_CONNECTIONS", "max_connections"),
    ("FIRL_IDLE_TIMEOUT_SECONDS", "idle_timeout_seconds"),
    (
        "FIRL_HTTP2_KEEPALIVE_INTERVAL_SECONDS",
        "http2_keepalive_interval_seconds",
    ),
    (
        "FIRL_HTTP2_KEEPALIVE_TIMEOUT_SECONDS",
        "http2_keepalive_timeout_seconds",
    ),
];

impl ServeConfig {
    pub fn from_toml(text: &str) -> Result<ServeConfig> {
        toml::from_str(text).context("parsing the config file")
    }

    /// Applies `FIRL_*` variables from `lookup` (the process environment in `firl serve`).
    pub fn apply_env(&mut self, lookup: impl Fn(&str) -> Option<String>) -> Result<()> {
        for (var, key) in ENV_VARS {
            let Some(value) = lookup(var) else { continue };
            let bad = |e: &dyn std::fmt::Display| anyhow::anyhow!("{var}={value:?}: {e}");
            match key {
                "listen" => self.listen = value.parse().map_err(|e| bad(&e))?,
                "data_dir" => self.data_dir = PathBuf::from(&value),
                "store" => self.set_store(&value).map_err(|e| bad(&format!("{e:#}")))?,
                "seed_builtin_skills" => {
                    self.seed_builtin_skills = parse_bool(&value).map_err(|e| bad(&e))?
                }
                "builtin_pool" => self.builtin_pool = value.parse().map_err(|e: String| bad(&e))?,
                "fit_workers" => self.fit_workers = value.parse().map_err(|e| bad(&e))?,
                "json_logs" => self.json_logs = parse_bool(&value).map_err(|e| bad(&e))?,
                "shutdown_grace_seconds" => {
                    self.shutdown_grace_seconds = value.parse().map_err(|e| bad(&e))?
                }
                "metrics_listen" => {
                    self.metrics_listen = match value.as_str() {
                        "" | "off" => None,
                        v => Some(v.parse().map_err(|e| bad(&e))?),
                    }
                }
                "max_pending_acts" => self.max_pending_acts = value.parse().map_err(|e| bad(&e))?,
                "max_connections" => self.max_connections = value.parse().map_err(|e| bad(&e))?,
                "idle_timeout_seconds" => {
                    self.idle_timeout_seconds = value.parse().map_err(|e| bad(&e))?
                }
                "http2_keepalive_interval_seconds" => {
                    self.http2_keepalive_interval_seconds = value.parse().map_err(|e| bad(&e))?
                }
                "http2_keepalive_timeout_seconds" => {
                    self.http2_keepalive_timeout_seconds = value.parse().map_err(|e| bad(&e))?
                }
                _ => unreachable!("every variable maps to a key"),
            }
        }
        super::tls::apply_env(&mut self.auth, &mut self.tls, &lookup)
    }

    /// `--store`/`FIRL_STORE`: `sled` (the default, in `data_dir`) or
    /// `etcd://host:port[,host:port…][/prefix]`, which keeps the `[etcd]` table's other keys
    /// (TLS, user, blobs_dir, limits).
    pub fn set_store(&mut self, store: &str) -> Result<()> {
        if store == "sled" {
            self.etcd = None;
            return Ok(());
        }
        let url = crate::store::etcd::EtcdOptions::from_url(store)?;
        match &mut self.etcd {
            Some(etcd) => {
                etcd.endpoints = url.endpoints;
                etcd.prefix = url.prefix;
            }
            None => self.etcd = Some(url),
        }
        Ok(())
    }

    pub fn validate(&self) -> Result<()> {
        if self.fit_workers == 0 {
            bail!("fit_workers must be at least 1");
        }
        if self.max_message_bytes < 1024 {
            bail!("max_message_bytes must be at least 1024");
        }
        if self.max_connections == 0 {
            bail!("max_connections must be at least 1");
        }
        if self.max_streams_per_connection == 0 {
            bail!("max_streams_per_connection must be at least 1");
        }
        if self.http2_keepalive_interval_seconds > 0 && self.http2_keepalive_timeout_seconds == 0 {
            bail!("http2_keepalive_timeout_seconds must be at least 1 when keepalive is on");
        }
        self.tls.validate()?;
        super::auth::check_exposure(
            self.listen,
            self.auth.tokens_file.is_some(),
            self.auth.insecure,
        )
    }
}

fn seconds(s: u64) -> Option<Duration> {
    (s > 0).then(|| Duration::from_secs(s))
}

impl ServeConfig {
    pub fn send_stall_timeout(&self) -> Option<Duration> {
        seconds(self.send_stall_timeout_seconds)
    }

    pub fn idle_timeout(&self) -> Option<Duration> {
        seconds(self.idle_timeout_seconds)
    }

    pub fn http2_keepalive_interval(&self) -> Option<Duration> {
        seconds(self.http2_keepalive_interval_seconds)
    }

    pub fn http2_keepalive_timeout(&self) -> Option<Duration> {
        seconds(self.http2_keepalive_timeout_seconds)
    }
}

/// Says in the log who may call the server and how the traffic travels.
pub fn log_access(cfg: &ServeConfig, addr: SocketAddr, tokens: Option<usize>) {
    let remote = !addr.ip().is_loopback();
    match (tokens, &cfg.auth.tokens_file) {
        (Some(n), Some(file)) => {
            tracing::info!(tokens = n, file = %file.display(), "bearer tokens required (health and reflection open)")
        }
        _ if remote => tracing::warn!(
            %addr,
            "--insecure: no authentication on a non-loopback address; any client that reaches it may change the library"
        ),
        _ => tracing::info!("no authentication (loopback only)"),
    }
    if cfg.tls.enabled() {
        let client_certs = cfg.tls.client_ca_file.is_some();
        tracing::info!(client_certificates_required = client_certs, "TLS on");
    } else if remote && tokens.is_some() {
        tracing::warn!(
            "TLS off on a non-loopback address: tokens travel in clear text (set tls.cert_file and tls.key_file, or terminate TLS in front)"
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_file_and_env_layer_in_order() {
        let d = ServeConfig::default();
        assert_eq!(d.listen.to_string(), "127.0.0.1:50051");
        assert_eq!(d.data_dir, PathBuf::from("./firl-data"));
        // The documented example config parses and equals the defaults.
        let example = include_str!("../../deploy/firl.toml");
        assert_eq!(ServeConfig::from_toml(example).unwrap(), d);
        let mut c =
            ServeConfig::from_toml("fit_workers = 3\n[limits]\nmax_demo_steps = 10\n").unwrap();
        assert_eq!((c.fit_workers, c.limits.max_demo_steps), (3, 10));
        c.apply_env(|k| (k == "FIRL_FIT_WORKERS").then(|| "5".to_string()))
            .unwrap();
        assert_eq!(c.fit_workers, 5);
        c.apply_env(|k| match k {
            "FIRL_MAX_CONNECTIONS" => Some("7".into()),
            "FIRL_MAX_PENDING_ACTS" => Some("3".into()),
            "FIRL_IDLE_TIMEOUT_SECONDS" => Some("0".into()),
            _ => None,
        })
        .unwrap();
        assert_eq!((c.max_connections, c.max_pending_acts), (7, 3));
        assert_eq!(c.idle_timeout(), None);
        c.max_connections = 0;
        assert!(c.validate().is_err());
        let err = c
            .apply_env(|k| (k == "FIRL_JSON_LOGS").then(|| "maybe".to_string()))
            .unwrap_err();
        assert!(err.to_string().contains("FIRL_JSON_LOGS"));
        let m = ServeConfig::from_toml("metrics_listen = \"127.0.0.1:9464\"").unwrap();
        assert_eq!(m.metrics_listen, Some("127.0.0.1:9464".parse().unwrap()));
        let mut m2 = m.clone();
        m2.apply_env(|k| (k == "FIRL_METRICS_LISTEN").then(|| "off".to_string()))
            .unwrap();
        assert_eq!(m2.metrics_listen, None);
        m2.apply_env(|k| (k == "FIRL_METRICS_LISTEN").then(|| "127.0.0.1:9999".to_string()))
            .unwrap();
        assert_eq!(m2.metrics_listen, Some("127.0.0.1:9999".parse().unwrap()));
        assert!(ServeConfig::from_toml("no_such_key = 1").is_err());
    }
}
