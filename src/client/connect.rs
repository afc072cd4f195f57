//! How a client reaches a server: the address (`host:port`, or an `http://` or `https://`
//! URL), a bearer token sent as `authorization: Bearer <token>` on every call, and for
//! `https://` the CA to trust and optionally a client certificate (mutual TLS).

use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::Interceptor;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint, Identity};

/// The channel every generated client of [`super::Client`] runs on.
pub type Transport = InterceptedService<Channel, Credentials>;

/// The one reading of a server address, shared by every client (`--server`, [`Connect`]): a
/// bare `host:port` (as `firl serve --listen` takes) means `http://host:port`; a URL must be
/// `http://` or `https://` with a host and nothing after the authority but `/`. Returns the
/// URL to dial.
pub fn server_url(server: &str) -> Result<String, String> {
    let server = server.trim();
    let url = match server.split_once("://") {
        Some(("http" | "https", rest)) if rest.trim_end_matches('/').is_empty() => {
            return Err(format!("{server:?}: no host"));
        }
        Some(("http" | "https", _)) => server.trim_end_matches('/').to_string(),
        Some((scheme, _)) => {
            return Err(format!(
                "{server:?}: scheme {scheme:?} is not http or https (or give host:port)"
            ));
        }
        None => {
            let port = server.rsplit_once(':').map(|(_, p)| p);
            if !port.is_some_and(|p| !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit())) {
                return Err(format!(
                    "{server:?}: expected host:port (e.g. 127.0.0.1:50051) or an http(s):// URL"
                ));
            }
            format!("http://{server}")
        }
    };
    let uri: tonic::codegen::http::Uri = url
        .parse()
        .map_err(|e| format!("{server:?} is not a server address: {e}"))?;
    if uri.host().is_none_or(str::is_empty) {
        return Err(format!("{server:?}: no host"));
    }
    let authority = uri.authority().map_or("", |a| a.as_str());
    let port_digits = authority
        .rsplit_once(':')
        .is_some_and(|(_, p)| !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit()));
    if port_digits && uri.port_u16().is_none() {
        return Err(format!("{server:?}: the port is not in 1..=65535"));
    }
    if uri.path_and_query().is_some_and(|p| p.as_str() != "/") {
        return Err(format!(
            "{server:?}: a server address has no path (give host:port or scheme://host:port)"
        ));
    }
    Ok(url)
}

/// Where and how to connect.
#[derive(Clone, Debug, Default)]
pub struct Connect {
    /// The server: `host:port` or an `http(s)://` URL (read by [`server_url`]).
    pub url: String,
    /// The bearer token (`firl token create`); none: calls carry no `authorization`.
    pub token: Option<String>,
    /// For `https://`: the CA that signed the server's certificate (PEM); none: the roots
    /// enabled in this build (none by default, so a server's CA must be named).
    pub ca_file: Option<PathBuf>,
    /// For mutual TLS: this client's certificate and key (PEM).
    pub cert_file: Option<PathBuf>,
    pub key_file: Option<PathBuf>,
}

impl Connect {
    pub fn new(url: impl Into<String>) -> Connect {
        Connect {
            url: url.into(),
            ..Connect::default()
        }
    }

    pub fn token(mut self, token: impl Into<String>) -> Connect {
        self.token = Some(token.into());
        self
    }

    pub fn ca(mut self, ca_file: impl Into<PathBuf>) -> Connect {
        self.ca_file = Some(ca_file.into());
        self
    }

    pub fn identity(
        mut self,
        cert_file: impl Into<PathBuf>,
        key_file: impl Into<PathBuf>,
    ) -> Connect {
        self.cert_file = Some(cert_file.into());
        self.key_file = Some(key_file.into());
        self
    }

    pub fn credentials(&self) -> Result<Credentials> {
        let header = match &self.token {
            None => None,
            Some(t) => {
                let mut v: MetadataValue<Ascii> =
                    format!("Bearer {}", t.trim()).parse().map_err(|_| {
                        anyhow::anyhow!("--token: not a valid header value (printable ASCII)")
                    })?;
                v.set_sensitive(true);
                Some(v)
            }
        };
        Ok(Credentials { header })
    }

    pub fn endpoint(&self) -> Result<Endpoint> {
        let url = server_url(&self.url).map_err(anyhow::Error::msg)?;
        let endpoint = Endpoint::from_shared(url.clone())
            .with_context(|| format!("{:?} is not a server URL", self.url))?;
        let https = url.starts_with("https://");
        let tls_flags =
            self.ca_file.is_some() || self.cert_file.is_some() || self.key_file.is_some();
        if !https {
            if tls_flags {
                bail!(
                    "--ca, --cert and --key need an https:// server URL (got {})",
                    self.url
                );
            }
            return Ok(endpoint);
        }
        let mut tls = ClientTlsConfig::new();
        tls = match &self.ca_file {
            Some(ca) => tls.ca_certificate(Certificate::from_pem(read(ca, "--ca")?)),
            None => tls.with_enabled_roots(),
        };
        match (&self.cert_file, &self.key_file) {
            (Some(c), Some(k)) => {
                tls = tls.identity(Identity::from_pem(read(c, "--cert")?, read(k, "--key")?))
            }
            (None, None) => {}
            _ => bail!("--cert and --key go together"),
        }
        endpoint.tls_config(tls).context("TLS settings")
    }

    pub async fn channel(&self) -> Result<Channel> {
        self.endpoint()?
            .connect()
            .await
            .with_context(|| format!("connecting to {}", self.url))
    }
}

fn read(path: &Path, flag: &str) -> Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("{flag}: reading {}", path.display()))
}

/// Adds the bearer token to every request (marked sensitive, so it is never logged).
#[derive(Clone, Default)]
pub struct Credentials {
    header: Option<MetadataValue<Ascii>>,
}

impl std::fmt::Debug for Credentials {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let token = if self.header.is_some() {
            "<token>"
        } else {
            "none"
        };
        f.debug_struct("Credentials")
            .field("bearer", &token)
            .finish()
    }
}

impl Interceptor for Credentials {
    fn call(&mut self, mut req: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        if let Some(h) = &self.header {
            req.metadata_mut().insert("authorization", h.clone());
        }
        Ok(req)
    }
}

#[cfg(test)]
mod tests {
    use super::server_url;

    #[test]
    fn bare_host_port_and_urls_read_alike() {
        let ok = [
            ("127.0.0.1:50062", "http://127.0.0.1:50062"),
            ("localhost:50051", "http://localhost:50051"),
            ("[::1]:50051", "http://[::1]:50051"),
            (" 127.0.0.1:1 ", "http://127.0.0.1:1"),
            ("http://127.0.0.1:50051", "http://127.0.0.1:50051"),
            ("http://127.0.0.1:50051/", "http://127.0.0.1:50051"),
            ("https://firl.example:443", "https://firl.example:443"),
            ("https://localhost", "https://localhost"),
        ];
        for (given, url) in ok {
            assert_eq!(server_url(given).as_deref(), Ok(url), "{given}");
        }
    }

    #[test]
    fn bad_addresses_are_refused_with_the_reason() {
        for (given, says) in [
            ("127.0.0.1", "expected host:port"),
            ("localhost:", "expected host:port"),
            ("localhost:http", "expected host:port"),
            ("", "expected host:port"),
            ("ftp://127.0.0.1:21", "is not http or https"),
            ("http://", "no host"),
            ("http://127.0.0.1:50051/firl.v1", "no path"),
            ("127.0.0.1:99999999", "port is not in"),
        ] {
            let err = server_url(given).unwrap_err();
            assert!(err.contains(says), "{given:?}: {err}");
        }
    }
}
