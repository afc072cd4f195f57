//! Access-control commands and flags: `firl token create`, `firl health`, the server's
//! `--tokens-file/--insecure/--tls-*` flags and the clients' `--server/--token/--ca/--cert/--key`.

use crate::client::Connect;
use crate::server::ServeConfig;
use crate::server::auth::Role;
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use std::path::PathBuf;

#[derive(Subcommand, Debug)]
pub enum TokenCommand {
    /// Print a new random bearer token and the line that grants it a role in the tokens
    /// file (the file keeps only the token's SHA-256; the token is shown once).
    Create {
        #[arg(long, value_parser = parse_role)]
        role: Role,
        /// Names the token in the server's log (letters, digits, . _ @ -) [default: token-<hash prefix>].
        #[arg(long)]
        label: Option<String>,
    },
}

fn parse_role(s: &str) -> Result<Role, String> {
    Role::parse(s).ok_or_else(|| format!("{s:?}: choose reader, instructor or operator"))
}

pub fn run_token(cmd: TokenCommand) -> Result<()> {
    match cmd {
        TokenCommand::Create { role, label } => {
            let (token, entry) = crate::server::tokens::create(role, label.as_deref())?;
            println!("token: {token}");
            println!("line:  {}", entry.line());
            eprintln!(
                "Give the token to the client (FIRL_TOKEN or --token); it is stored nowhere. Add \
                 the line to the tokens file (auth.tokens_file) and restart firl serve."
            );
            Ok(())
        }
    }
}

/// `firl serve`'s access-control flags (each overrides its config key and variable).
#[derive(Args, Debug, Default)]
pub struct ServeAccessArgs {
    /// Tokens file: require bearer tokens (auth.tokens_file, FIRL_TOKENS_FILE).
    #[arg(long)]
    pub tokens_file: Option<PathBuf>,
    /// Serve without tokens even on a non-loopback address (auth.insecure, FIRL_INSECURE).
    #[arg(long)]
    pub insecure: bool,
    /// TLS certificate chain, PEM (tls.cert_file, FIRL_TLS_CERT).
    #[arg(long, requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// TLS private key, PEM (tls.key_file, FIRL_TLS_KEY).
    #[arg(long, requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// Require client certificates signed by this CA, PEM (tls.client_ca_file, FIRL_TLS_CLIENT_CA).
    #[arg(long)]
    pub tls_client_ca: Option<PathBuf>,
}

impl ServeAccessArgs {
    pub fn apply(&self, cfg: &mut ServeConfig) {
        if let Some(f) = &self.tokens_file {
            cfg.auth.tokens_file = Some(f.clone());
        }
        if self.insecure {
            cfg.auth.insecure = true;
        }
        if let Some(f) = &self.tls_cert {
            cfg.tls.cert_file = Some(f.clone());
        }
        if let Some(f) = &self.tls_key {
            cfg.tls.key_file = Some(f.clone());
        }
        if let Some(f) = &self.tls_client_ca {
            cfg.tls.client_ca_file = Some(f.clone());
        }
    }
}

/// How a client command reaches the server.
#[derive(Args, Debug)]
pub struct ConnectArgs {
    /// Server: host:port, or an http:// or https:// URL (https:// for TLS).
    #[arg(long, default_value = "127.0.0.1:50051", value_parser = crate::client::server_url)]
    pub server: String,
    /// Bearer token (prefer the variable: flags show in the process list).
    #[arg(long, env = "FIRL_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// CA certificate (PEM) that signed the server's certificate.
    #[arg(long)]
    pub ca: Option<PathBuf>,
    /// Client certificate (PEM), for servers that require one.
    #[arg(long, requires = "key")]
    pub cert: Option<PathBuf>,
    /// Client private key (PEM).
    #[arg(long, requires = "cert")]
    pub key: Option<PathBuf>,
}

impl ConnectArgs {
    pub fn connect(&self) -> Connect {
        Connect {
            url: self.server.clone(),
            token: self.token.clone(),
            ca_file: self.ca.clone(),
            cert_file: self.cert.clone(),
            key_file: self.key.clone(),
        }
    }
}

/// `firl health`: asks grpc.health.v1 whether the server is SERVING (no token needed); exits
/// non-zero otherwise (the Docker HEALTHCHECK).
pub fn run_health(args: &ConnectArgs) -> Result<()> {
    use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    rt.block_on(async {
        let channel = args.connect().channel().await?;
        let reply = HealthClient::new(channel)
            .check(HealthCheckRequest {
                service: String::new(),
            })
            .await
            .context("grpc.health.v1.Health/Check")?
            .into_inner();
        let status = reply.status();
        println!("{}", status.as_str_name());
        if status != tonic_health::pb::health_check_response::ServingStatus::Serving {
            bail!("the server is not serving");
        }
        Ok(())
    })
}
