//! How a client reaches a server: the URL (`http://` or `https://`), a bearer token sent as
//! `authorization: Bearer <token>` on every call, and for `https://` the CA to trust and
//! optionally a client certificate (mutual TLS).

use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::Interceptor;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint, Identity};

/// The channel every generated client of [`super::Client`] runs on.
pub type Transport = InterceptedService<Channel, Credentials>;

/// Where and how to connect.
#[derive(Clone, Debug, Default)]
pub struct Connect {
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
        let endpoint = Endpoint::from_shared(self.url.clone())
            .with_context(|| format!("{:?} is not a server URL", self.url))?;
        let https = self.url.starts_with("https://");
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
