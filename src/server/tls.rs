//! Transport security for `firl serve` (rustls through tonic's `tls-ring`): the server's
//! certificate and key, and optionally a CA whose signature every client certificate must
//! carry (mutual TLS). Also the `[auth]` and `[tls]` config sections and their `FIRL_*`
//! variables, kept here so the access-control settings live in one place.

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use tonic::transport::{Certificate, Identity, ServerTlsConfig};

/// `[auth]`: bearer tokens.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AuthConfig {
    /// The tokens file (`<role> <hex sha256> <label>` lines); unset: no authentication.
    pub tokens_file: Option<PathBuf>,
    /// Serve without tokens on a non-loopback address anyway.
    pub insecure: bool,
}

/// `[tls]`: PEM files; unset: plaintext HTTP/2.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TlsConfig {
    /// The server's certificate chain (PEM).
    pub cert_file: Option<PathBuf>,
    /// The server's private key (PEM).
    pub key_file: Option<PathBuf>,
    /// Require client certificates signed by this CA (PEM).
    pub client_ca_file: Option<PathBuf>,
}

/// The access-control variables `firl serve` reads, with their config keys.
pub const ENV_VARS: [(&str, &str); 5] = [
    ("FIRL_TOKENS_FILE", "auth.tokens_file"),
    ("FIRL_INSECURE", "auth.insecure"),
    ("FIRL_TLS_CERT", "tls.cert_file"),
    ("FIRL_TLS_KEY", "tls.key_file"),
    ("FIRL_TLS_CLIENT_CA", "tls.client_ca_file"),
];

/// Applies the variables of [`ENV_VARS`] found by `lookup`.
pub fn apply_env(
    auth: &mut AuthConfig,
    tls: &mut TlsConfig,
    lookup: &impl Fn(&str) -> Option<String>,
) -> Result<()> {
    for (var, key) in ENV_VARS {
        let Some(value) = lookup(var) else { continue };
        let path = Some(PathBuf::from(&value));
        match key {
            "auth.tokens_file" => auth.tokens_file = path,
            "auth.insecure" => {
                auth.insecure =
                    parse_bool(&value).map_err(|e| anyhow::anyhow!("{var}={value:?}: {e}"))?
            }
            "tls.cert_file" => tls.cert_file = path,
            "tls.key_file" => tls.key_file = path,
            "tls.client_ca_file" => tls.client_ca_file = path,
            _ => unreachable!("every variable maps to a key"),
        }
    }
    Ok(())
}

impl TlsConfig {
    pub fn enabled(&self) -> bool {
        self.cert_file.is_some()
    }

    pub fn validate(&self) -> Result<()> {
        match (&self.cert_file, &self.key_file) {
            (Some(_), Some(_)) | (None, None) => {}
            _ => bail!("tls.cert_file and tls.key_file go together: set both or neither"),
        }
        if self.client_ca_file.is_some() && !self.enabled() {
            bail!(
                "tls.client_ca_file needs tls.cert_file and tls.key_file (client certificates are checked in the TLS handshake)"
            );
        }
        Ok(())
    }

    /// The rustls server settings, or `None` for plaintext; reads the PEM files.
    pub fn server_config(&self) -> Result<Option<ServerTlsConfig>> {
        self.validate()?;
        let (Some(cert), Some(key)) = (&self.cert_file, &self.key_file) else {
            return Ok(None);
        };
        let mut tls = ServerTlsConfig::new().identity(Identity::from_pem(
            read(cert, "tls.cert_file")?,
            read(key, "tls.key_file")?,
        ));
        if let Some(ca) = &self.client_ca_file {
            tls = tls.client_ca_root(Certificate::from_pem(read(ca, "tls.client_ca_file")?));
        }
        Ok(Some(tls))
    }
}

fn read(path: &Path, key: &str) -> Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("{key}: reading {}", path.display()))
}

/// A boolean setting from the environment or a file: 1/true/yes/on or 0/false/no/off.
pub(crate) fn parse_bool(v: &str) -> Result<bool, String> {
    match v.to_ascii_lowercase().as_str() {
        "1" | "true" | "yes" | "on" => Ok(true),
        "0" | "false" | "no" | "off" => Ok(false),
        _ => Err("expected true or false".into()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn env_sets_the_access_keys_and_tls_files_go_together() {
        let (mut auth, mut tls) = (AuthConfig::default(), TlsConfig::default());
        let env = |k: &str| match k {
            "FIRL_TOKENS_FILE" => Some("/etc/firl/tokens".to_string()),
            "FIRL_INSECURE" => Some("yes".to_string()),
            "FIRL_TLS_CERT" => Some("c.pem".to_string()),
            _ => None,
        };
        apply_env(&mut auth, &mut tls, &env).unwrap();
        assert_eq!(auth.tokens_file, Some(PathBuf::from("/etc/firl/tokens")));
        assert!(auth.insecure);
        let err = tls.validate().unwrap_err().to_string();
        assert!(err.contains("tls.key_file"), "{err}");
        tls.key_file = Some("k.pem".into());
        tls.validate().unwrap();
        let only_ca = TlsConfig {
            client_ca_file: Some("ca.pem".into()),
            ..TlsConfig::default()
        };
        assert!(only_ca.validate().is_err());
        let bad = |k: &str| (k == "FIRL_INSECURE").then(|| "maybe".to_string());
        let err = apply_env(&mut auth, &mut tls, &bad)
            .unwrap_err()
            .to_string();
        assert!(err.contains("FIRL_INSECURE"), "{err}");
    }
}
