//! The flags every operator command shares (`--server`, `--token`, TLS, `--json`) and the
//! connection they make, with its failures sorted into exit codes (`output::Failure`).

use super::access::ConnectArgs;
use super::output::{Failure, Printer};
use crate::client::Client;
use anyhow::Result;
use clap::Args;
use std::time::Duration;

/// How an operator command reaches the server and prints its result.
#[derive(Args, Debug)]
pub struct RemoteArgs {
    #[command(flatten)]
    pub connect: ConnectArgs,
    /// Print JSON for scripts (fields documented in docs/operator-cli.md) instead of a
    /// table.
    #[arg(long)]
    pub json: bool,
}

impl RemoteArgs {
    pub fn printer(&self) -> Printer {
        Printer { json: self.json }
    }

    /// Connects; a bad address, token or TLS file is a usage error, a server that does not
    /// answer within 10 s or refuses the connection is unreachable.
    pub async fn client(&self) -> Result<Client> {
        let how = self.connect.connect();
        let usage = |e: anyhow::Error| Failure::Usage(format!("{e:#}"));
        let credentials = how.credentials().map_err(usage)?;
        let endpoint = how
            .endpoint()
            .map_err(usage)?
            .connect_timeout(Duration::from_secs(10));
        let channel = endpoint.connect().await.map_err(|e| {
            let mut why = e.to_string();
            let mut source = std::error::Error::source(&e);
            while let Some(s) = source {
                // hyper and tonic repeat their cause in their own text.
                let text = s.to_string();
                if !why.contains(&text) {
                    why = format!("{why}: {text}");
                }
                source = s.source();
            }
            Failure::Unreachable(format!("cannot connect to {}: {why}", how.url))
        })?;
        Ok(Client::with_credentials(channel, credentials))
    }
}

/// Runs one operator command's async body on a small runtime of its own.
pub fn block_on<T>(body: impl Future<Output = Result<T>>) -> Result<T> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?
        .block_on(body)
}

/// Reads a JSON input file (or `-` for stdin); a missing or malformed file is a usage error
/// naming it.
pub fn read_input(path: &std::path::Path, what: &str) -> Result<Vec<u8>> {
    let bytes = if path.as_os_str() == "-" {
        let mut buf = Vec::new();
        std::io::Read::read_to_end(&mut std::io::stdin(), &mut buf).map(|_| buf)
    } else {
        std::fs::read(path)
    };
    bytes.map_err(|e| Failure::Usage(format!("{what}: reading {}: {e}", path.display())).into())
}

/// A usage error (exit code 2) with this message.
pub fn usage(message: impl Into<String>) -> anyhow::Error {
    Failure::Usage(message.into()).into()
}
