//! `firl serve`: its flags, and the server configuration they make with the config file and
//! the environment; `firl quickstart`, the client walkthrough against a server.

use super::access;
use crate::env::Color;
use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct ServeArgs {
    /// TOML config file (every key documented in deploy/firl.toml); FIRL_* environment
    /// variables override it and these flags override both.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Listen address [default: 127.0.0.1:50051].
    #[arg(long)]
    pub listen: Option<std::net::SocketAddr>,
    /// Data directory for the database and blobs [default: ./firl-data].
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
    /// Where the library lives: `sled` (embedded, in the data directory) or
    /// `etcd://host:port[,host:port…][/prefix]`, shared by every replica [default: sled].
    #[arg(long, value_name = "STORE")]
    pub store: Option<String>,
    /// Do not seed the built-in skills into an empty database.
    #[arg(long)]
    pub no_seed: bool,
    /// Which built-in pool to seed [default: unseen-cells].
    #[arg(long, value_enum)]
    pub builtin_pool: Option<crate::policy::builtin::BuiltinPool>,
    /// Log JSON lines.
    #[arg(long)]
    pub json_logs: bool,
    #[command(flatten)]
    pub access: access::ServeAccessArgs,
    /// Serve Prometheus metrics over HTTP at ADDR/metrics [default: off]. The page has no
    /// access control and its labels name tasks and skills: keep ADDR on loopback or behind a
    /// firewall (the server warns when it is not loopback).
    #[arg(long, value_name = "ADDR")]
    pub metrics_listen: Option<std::net::SocketAddr>,
}

#[derive(Args, Debug)]
pub struct QuickstartArgs {
    #[command(flatten)]
    pub connect: access::ConnectArgs,
    /// Task name to create (reused if it exists with the same order); default
    /// `opendoors-` and the order, e.g. `opendoors-red-blue-yellow`.
    #[arg(long)]
    pub task_name: Option<String>,
    /// Door order.
    #[arg(long, value_delimiter = ',', default_value = "red,blue,yellow")]
    pub order: Vec<Color>,
    /// Episodes to play through ActStream.
    #[arg(long, default_value_t = 100)]
    pub episodes: usize,
    /// Seed of the demonstration (and of the held-out episodes).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// The effective server configuration: defaults < file < environment < flags.
pub fn serve_config(
    args: &ServeArgs,
    env: impl Fn(&str) -> Option<String>,
) -> Result<crate::server::ServeConfig> {
    let mut cfg = match &args.config {
        Some(path) => crate::server::ServeConfig::from_toml(
            &std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?,
        )
        .with_context(|| format!("in {}", path.display()))?,
        None => crate::server::ServeConfig::default(),
    };
    cfg.apply_env(env)?;
    if let Some(l) = args.listen {
        cfg.listen = l;
    }
    if let Some(d) = &args.data_dir {
        cfg.data_dir = d.clone();
    }
    if let Some(store) = &args.store {
        cfg.set_store(store).context("--store")?;
    }
    if args.no_seed {
        cfg.seed_builtin_skills = false;
    }
    if let Some(pool) = args.builtin_pool {
        cfg.builtin_pool = pool;
    }
    if args.json_logs {
        cfg.json_logs = true;
    }
    args.access.apply(&mut cfg);
    if let Some(m) = args.metrics_listen {
        cfg.metrics_listen = Some(m);
    }
    cfg.validate()?;
    Ok(cfg)
}

pub fn run(args: &ServeArgs) -> Result<()> {
    let cfg = serve_config(args, |k| std::env::var(k).ok())?;
    crate::telemetry::init_tracing(cfg.json_logs);
    let rt = tokio::runtime::Runtime::new()?;
    let served = rt.block_on(crate::server::serve(cfg));
    // The server has flushed the store and returned within its shutdown deadline; a fit
    // thread still inside an epoch (it stops at the next) must not hold the exit, and its
    // job resumes at the next start.
    rt.shutdown_timeout(std::time::Duration::from_millis(100));
    served
}

/// `firl quickstart`: the client walkthrough against a running server.
pub fn quickstart(args: QuickstartArgs) -> Result<()> {
    let rt = tokio::runtime::Runtime::new()?;
    let name = args.task_name.clone().unwrap_or_else(|| {
        let order: Vec<&str> = args.order.iter().map(|c| c.name()).collect();
        format!("opendoors-{}", order.join("-"))
    });
    rt.block_on(crate::client::quickstart(
        &args.connect.connect(),
        &name,
        args.order,
        args.episodes,
        args.seed,
    ))?;
    Ok(())
}
