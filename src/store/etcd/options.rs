//! Where the etcd cluster is and how firl talks to it: endpoints, the library's key prefix,
//! TLS and user, and the request limits firl checks before it sends (they must match the
//! cluster's own flags).

use anyhow::{Context, Result, bail};
use etcd_client::{Certificate, ConnectOptions, Identity, TlsOptions};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::Duration;

/// An etcd cluster and the library's place in it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EtcdOptions {
    /// Client URLs of the members (`http://host:2379` or `https://…`; a bare `host:port` is
    /// http, or https with `tls`).
    pub endpoints: Vec<String>,
    /// Every key of the library lives under `<prefix>/`: several libraries can share a
    /// cluster.
    #[serde(default = "default_prefix")]
    pub prefix: String,
    /// etcd's auth: a user and its password (`FIRL_ETCD_PASSWORD` is read when the
    /// password is not given here).
    #[serde(default)]
    pub user: Option<String>,
    #[serde(default, skip_serializing)]
    pub password: Option<String>,
    #[serde(default)]
    pub tls: Option<EtcdTls>,
    /// Where blobs (weights, long demonstrations) live: `None` in etcd as chunks; a
    /// directory shared by every replica (a ReadWriteMany volume) for large libraries.
    #[serde(default)]
    pub blobs_dir: Option<PathBuf>,
    #[serde(default)]
    pub limits: EtcdLimits,
}

/// TLS to etcd: the CA that signed the members' certificates, and a client certificate when
/// the cluster asks for one (`--client-cert-auth`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EtcdTls {
    pub ca: PathBuf,
    #[serde(default)]
    pub cert: Option<PathBuf>,
    #[serde(default)]
    pub key: Option<PathBuf>,
}

/// The cluster's request limits as firl checks them before sending, so an oversized write
/// is refused with RESOURCE_EXHAUSTED naming the flag instead of half-written. Defaults are
/// etcd 3.4's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EtcdLimits {
    /// etcd's `--max-request-bytes`.
    pub max_request_bytes: usize,
    /// etcd's `--max-txn-ops`.
    pub max_txn_ops: usize,
    /// The largest blob firl stores in etcd (weights are at most 64 MiB by default).
    pub max_blob_bytes: u64,
}

impl Default for EtcdLimits {
    fn default() -> Self {
        EtcdLimits {
            max_request_bytes: 1_572_864,
            max_txn_ops: 128,
            max_blob_bytes: 64 * 1024 * 1024,
        }
    }
}

fn default_prefix() -> String {
    "firl".into()
}

impl EtcdOptions {
    /// Options for `endpoints` with every default (prefix `firl`, no TLS, no user).
    pub fn new(endpoints: Vec<String>) -> EtcdOptions {
        EtcdOptions {
            endpoints,
            prefix: default_prefix(),
            user: None,
            password: None,
            tls: None,
            blobs_dir: None,
            limits: EtcdLimits::default(),
        }
    }

    /// Parses `etcd://host:port[,host:port…][/prefix]` (`--store`).
    pub fn from_url(url: &str) -> Result<EtcdOptions> {
        let Some(rest) = url.strip_prefix("etcd://") else {
            bail!("store {url:?}: an etcd store is written etcd://host:port[,host:port…][/prefix]");
        };
        let (hosts, prefix) = match rest.split_once('/') {
            Some((h, p)) => (h, p.trim_end_matches('/')),
            None => (rest, ""),
        };
        let endpoints: Vec<String> = hosts
            .split(',')
            .filter(|h| !h.is_empty())
            .map(str::to_string)
            .collect();
        let mut options = EtcdOptions::new(endpoints);
        if !prefix.is_empty() {
            options.prefix = prefix.to_string();
        }
        options.check().with_context(|| format!("store {url:?}"))?;
        Ok(options)
    }

    pub(super) fn check(&self) -> Result<()> {
        if self.endpoints.is_empty() {
            bail!("etcd endpoints: none given (host:port, comma-separated)");
        }
        for e in &self.endpoints {
            let bare = e
                .strip_prefix("http://")
                .or_else(|| e.strip_prefix("https://"))
                .unwrap_or(e);
            if bare.is_empty() || bare.contains('/') || !bare.contains(':') {
                bail!("etcd endpoint {e:?}: expected host:port (or http(s)://host:port)");
            }
        }
        if self.prefix.is_empty()
            || self.prefix.contains("//")
            || self.prefix.starts_with('/')
            || !self.prefix.bytes().all(|b| b.is_ascii_graphic())
        {
            bail!(
                "etcd prefix {:?}: expected printable ASCII without spaces, not starting with / (e.g. firl or team/firl)",
                self.prefix
            );
        }
        if self.limits.max_request_bytes < 64 * 1024 {
            bail!(
                "etcd max_request_bytes {}: below 64 KiB no record fits",
                self.limits.max_request_bytes
            );
        }
        if self.limits.max_txn_ops < 8 {
            bail!(
                "etcd max_txn_ops {}: firl's transactions need at least 8",
                self.limits.max_txn_ops
            );
        }
        if self
            .tls
            .as_ref()
            .is_some_and(|t| t.cert.is_some() != t.key.is_some())
        {
            bail!("etcd tls: cert and key go together");
        }
        Ok(())
    }

    pub(super) fn connect_options(&self) -> Result<ConnectOptions> {
        let mut options = ConnectOptions::new()
            .with_connect_timeout(Duration::from_secs(5))
            .with_timeout(Duration::from_secs(10))
            .with_keep_alive(Duration::from_secs(10), Duration::from_secs(5))
            .with_require_leader(true);
        if let Some(user) = &self.user {
            let password = match &self.password {
                Some(p) => p.clone(),
                None => std::env::var("FIRL_ETCD_PASSWORD")
                    .context("etcd user given without a password: set FIRL_ETCD_PASSWORD")?,
            };
            // etcd's tokens expire (simple ones after `--auth-token-ttl`, 5 min by default,
            // of not being used; JWTs after their ttl) and a member's restart forgets simple
            // ones: a request refused for its token authenticates again and is retried once,
            // so a long-running replica keeps working.
            options = options
                .with_user(user.clone(), password)
                .with_auto_token_refresh(true);
        }
        if let Some(tls) = &self.tls {
            let read = |p: &PathBuf| {
                std::fs::read(p).with_context(|| format!("reading etcd tls file {}", p.display()))
            };
            let mut config =
                TlsOptions::new().ca_certificate(Certificate::from_pem(read(&tls.ca)?));
            if let (Some(cert), Some(key)) = (&tls.cert, &tls.key) {
                config = config.identity(Identity::from_pem(read(cert)?, read(key)?));
            }
            options = options.with_tls(config);
        }
        Ok(options)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_store_url_gives_endpoints_and_prefix() {
        let o = EtcdOptions::from_url("etcd://10.0.0.1:2379,10.0.0.2:2379/team/firl").unwrap();
        assert_eq!(o.endpoints, ["10.0.0.1:2379", "10.0.0.2:2379"]);
        assert_eq!(o.prefix, "team/firl");
        assert_eq!(EtcdOptions::from_url("etcd://h:1").unwrap().prefix, "firl");
        for bad in [
            "sled://x",
            "etcd://",
            "etcd://host",
            "etcd://h:1//x",
            "etcd://h:1/a b",
        ] {
            assert!(EtcdOptions::from_url(bad).is_err(), "{bad}");
        }
    }
}
