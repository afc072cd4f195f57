//! `firl serve`: the gRPC server (firl.v1 services, grpc.health.v1, server reflection v1 and
//! v1alpha) over the skill library, with background fits and graceful shutdown.

pub mod auth;
pub mod builtin;
pub mod config;
pub mod connections;
pub mod convert;
pub mod grpc;
pub mod load;
pub mod metrics;
mod replica;
pub mod shutdown;
pub mod tls;
pub mod tokens;
pub mod transport;

use crate::api::v1::{
    acting_server, demonstrations_server, fits_server, skills_server, tasks_server,
};
use crate::service::jobs::Jobs;
use crate::service::session_keys::SessionKeys;
use crate::service::{Library, ServiceError};
use crate::store::Store;
use anyhow::{Context, Result};
pub use config::ServeConfig;
use grpc::Api;
use std::net::SocketAddr;
use std::sync::Arc;
use tokio::net::TcpListener;

/// A running server (for tests and embedding): its address and a way to stop it.
pub struct Running {
    pub addr: SocketAddr,
    /// Where metrics are served (`metrics_listen`), if they are.
    pub metrics_addr: Option<SocketAddr>,
    pub lib: Arc<Library>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    grace: std::time::Duration,
    handle: tokio::task::JoinHandle<Result<()>>,
}

impl Running {
    /// Graceful stop (see [`shutdown`]): NOT_SERVING, stop accepting, cancel fits, end open
    /// streams at the grace deadline, flush; returns within the grace period + 1 s.
    pub async fn stop(mut self) -> Result<()> {
        let deadline = std::time::Instant::now() + self.grace + std::time::Duration::from_secs(1);
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        (&mut self.handle).await.context("server task")??;
        // Streams and jobs spawned by requests may still hold the library for a moment after
        // the last connection closed; the database closes (and its lock is released) only when
        // the last holder is gone, so wait for that (up to the deadline) before reporting the
        // server stopped.
        while Arc::strong_count(&self.lib) > 1 {
            if std::time::Instant::now() > deadline {
                anyhow::bail!("the store is still in use a second after the shutdown deadline");
            }
            tokio::time::sleep(std::time::Duration::from_millis(5)).await;
        }
        Ok(())
    }
}

/// Binds `cfg.listen`, then opens the store, seeds the built-in pool if asked, resumes jobs and
/// serves in the background until [`Running::stop`] (or until `shutdown` resolves, for `firl serve`).
pub async fn start(cfg: &ServeConfig) -> Result<Running> {
    start_with_shutdown(cfg, std::future::pending()).await
}

/// Serves `cfg` until [`Running::stop`] or until `shutdown` resolves, in named steps: bind,
/// open the library, start the fit runner, build the router, serve.
pub async fn start_with_shutdown(
    cfg: &ServeConfig,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<Running> {
    cfg.validate()?;
    let bound = bind(cfg).await?;
    let metrics = Arc::new(metrics::Metrics::new()?);
    let (reporter, health) = tonic_health::server::health_reporter();
    set_health(&reporter, tonic_health::ServingStatus::NotServing).await;
    let lib = open_library(cfg).await?;
    let jobs = start_jobs(cfg, &lib, &metrics).await?;
    let (tree, closing) = shutdown::Shutdown::new();
    let session_keys = Arc::new(session_keys(cfg, &lib).await?);
    replica::follow(
        &lib,
        &jobs,
        &session_keys,
        reporter.clone(),
        tree.draining(),
    )?;
    let api = api(
        cfg,
        &lib,
        jobs.clone(),
        session_keys,
        closing,
        metrics.clone(),
    );
    let transport = Transport {
        listener: bound.listener,
        tokens: bound.tokens,
        tls: bound.tls,
    };
    let serve = serving(cfg, api, health, transport, &metrics, tree.draining())?;
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let grace = std::time::Duration::from_secs(cfg.shutdown_grace_seconds);
    let metrics_serving = bound
        .metrics
        .map(|e| e.serve(metrics, Arc::downgrade(&lib)));
    let parts = shutdown::Parts {
        tree,
        grace,
        jobs,
        lib: lib.clone(),
        health: reporter.clone(),
    };
    let handle = tokio::spawn(async move {
        let signal = async move {
            tokio::select! {
                _ = stop_rx => {}
                _ = shutdown => {}
            }
        };
        let result = shutdown::serve_then_shut_down(serve, signal, parts).await;
        if let Some(m) = metrics_serving {
            m.stop().await;
        }
        result
    });
    // The listener is bound, so connections queue until the router runs: report SERVING.
    set_health(&reporter, tonic_health::ServingStatus::Serving).await;
    let addr = bound.addr;
    tracing::info!(%addr, data_dir = %cfg.data_dir.display(), "firl serving");
    config::log_access(cfg, addr, bound.token_count);
    if let Some(m) = bound.metrics_addr {
        tracing::info!(addr = %m, "metrics at http://{m}/metrics");
    }
    Ok(Running {
        addr,
        metrics_addr: bound.metrics_addr,
        lib,
        stop: Some(stop_tx),
        grace,
        handle,
    })
}

/// What [`bind`] holds before anything touches the data directory.
struct Bound {
    listener: TcpListener,
    addr: SocketAddr,
    tokens: Option<tokens::Tokens>,
    token_count: Option<usize>,
    tls: Option<tonic::transport::ServerTlsConfig>,
    metrics: Option<metrics::http::Endpoint>,
    metrics_addr: Option<SocketAddr>,
}

/// Reads the tokens and certificates (which touch nothing), then binds the gRPC and the
/// metrics addresses: a busy address must fail before the data directory is created,
/// migrated or seeded, and before any job starts.
async fn bind(cfg: &ServeConfig) -> Result<Bound> {
    let tokens = cfg
        .auth
        .tokens_file
        .as_deref()
        .map(tokens::Tokens::load)
        .transpose()?;
    let token_count = tokens.as_ref().map(|t| t.len());
    let tls = cfg.tls.server_config()?;
    let listener = TcpListener::bind(cfg.listen)
        .await
        .with_context(|| format!("binding {}", cfg.listen))?;
    let addr = listener.local_addr()?;
    let metrics = match cfg.metrics_listen {
        Some(a) => {
            if !a.ip().is_loopback() {
                // The page has no access control and its labels name tasks and skills.
                tracing::warn!(
                    metrics_listen = %a,
                    "metrics are served beyond loopback without access control; their labels \
                     name tasks and skills: bind 127.0.0.1 or keep the port behind a firewall"
                );
            }
            Some(metrics::http::Endpoint::bind(a).await?)
        }
        None => None,
    };
    let metrics_addr = metrics.as_ref().map(|e| e.addr);
    Ok(Bound {
        listener,
        addr,
        tokens,
        token_count,
        tls,
        metrics,
        metrics_addr,
    })
}

/// Opens the store (migrating it) under the configured limits and seeds the built-in pool
/// if asked.
async fn open_library(cfg: &ServeConfig) -> Result<Arc<Library>> {
    let store = {
        let (dir, etcd) = (cfg.data_dir.clone(), cfg.etcd.clone());
        tokio::task::spawn_blocking(move || match etcd {
            Some(etcd) => Store::open_etcd(&dir, &etcd),
            None => Store::open(&dir),
        })
        .await??
    };
    let limits = crate::service::library::Limits {
        max_reply_bytes: cfg.max_message_bytes as u64,
        ..cfg.limits.clone()
    };
    let lib = Arc::new(Library::new(store, limits));
    if cfg.seed_builtin_skills {
        let seeded = builtin::seed(&lib, cfg.builtin_pool)
            .await
            .map_err(|e| anyhow::anyhow!("seeding built-in skills: {e}"))?;
        if seeded > 0 {
            tracing::info!(
                skills = seeded,
                pool = cfg.builtin_pool.name(),
                "seeded the built-in OpenDoors skill pool"
            );
        }
    }
    Ok(lib)
}

/// Starts the fit runner (counted by the metrics) and resumes the fits a previous process
/// left unfinished.
async fn start_jobs(
    cfg: &ServeConfig,
    lib: &Arc<Library>,
    metrics: &Arc<metrics::Metrics>,
) -> Result<Arc<Jobs>> {
    let jobs = Jobs::new(lib.clone(), cfg.fit_workers, metrics.clone())
        .map_err(|e| anyhow::anyhow!("starting the fit runner: {e}"))?;
    let resumed = jobs
        .resume()
        .await
        .map_err(|e: ServiceError| anyhow::anyhow!("resuming jobs: {e}"))?;
    if resumed > 0 {
        tracing::info!(jobs = resumed, "resumed unfinished fits");
    }
    Ok(jobs)
}

/// The keys unary Act seals `session_state` with: the data directory's, or a shared
/// library's (which its replicas follow).
async fn session_keys(cfg: &ServeConfig, lib: &Arc<Library>) -> Result<SessionKeys> {
    let (dir, lib) = (cfg.data_dir.clone(), lib.clone());
    tokio::task::spawn_blocking(move || match lib.store.is_shared() {
        true => SessionKeys::load_or_create_shared(&lib.store),
        false => SessionKeys::load_or_create(&dir),
    })
    .await?
}

/// The adapters' shared state: the library, the session keys, the fit runner, the acting
/// slots and the reply budget.
fn api(
    cfg: &ServeConfig,
    lib: &Arc<Library>,
    jobs: Arc<Jobs>,
    session_keys: Arc<SessionKeys>,
    closing: shutdown::Closing,
    metrics: Arc<metrics::Metrics>,
) -> Api {
    let act_workers = if cfg.act_workers == 0 {
        std::thread::available_parallelism().map_or(2, |n| n.get())
    } else {
        cfg.act_workers
    };
    Api {
        session_keys,
        sending_weights: Arc::new(grpc::SendBudget::new(cfg.max_sending_weights_bytes)),
        lib: lib.clone(),
        jobs,
        act_slots: Arc::new(load::ActSlots::new(act_workers, cfg.max_pending_acts)),
        closing,
        metrics,
    }
}

/// The bound listener and what guards its connections.
struct Transport {
    listener: TcpListener,
    tokens: Option<tokens::Tokens>,
    tls: Option<tonic::transport::ServerTlsConfig>,
}

/// The serving future: the services (health, reflection v1 and v1alpha, the firl.v1
/// adapters with their message limits) behind the layers (metrics, stream accounting,
/// status mapping, the request span, access control), over the bounded connections, until
/// `draining` resolves.
fn serving<H: tonic_health::pb::health_server::Health>(
    cfg: &ServeConfig,
    api: Api,
    health: tonic_health::pb::health_server::HealthServer<H>,
    listening: Transport,
    metrics: &Arc<metrics::Metrics>,
    draining: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<impl std::future::Future<Output = Result<(), tonic::transport::Error>> + Send + 'static>
{
    let reflection_v1 = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(crate::api::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;
    let reflection_v1alpha = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(crate::api::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1alpha()?;
    let max = cfg.max_message_bytes;
    let mut builder = tonic::transport::Server::builder()
        .max_concurrent_streams(Some(cfg.max_streams_per_connection))
        .http2_keepalive_interval(cfg.http2_keepalive_interval())
        .http2_keepalive_timeout(cfg.http2_keepalive_timeout());
    if let Some(tls) = listening.tls {
        builder = builder
            .tls_config(tls)
            .context("tls: the certificate or key")?;
    }
    let router = builder
        .layer(metrics::layer::GrpcMetricsLayer::new(metrics.clone()))
        .layer(connections::StreamLayer)
        .layer(transport::StatusLayer)
        .trace_fn(|req| {
            tracing::info_span!(
                "rpc",
                method = %req.uri().path(),
                task = tracing::field::Empty,
                skill = tracing::field::Empty
            )
        })
        .layer(auth::AuthLayer::new(listening.tokens))
        .add_service(health)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .add_service(
            skills_server::SkillsServer::new(api.clone())
                .max_decoding_message_size(max)
                .max_encoding_message_size(max),
        )
        .add_service(tasks_server::TasksServer::new(api.clone()).max_decoding_message_size(max))
        .add_service(
            demonstrations_server::DemonstrationsServer::new(api.clone())
                .max_decoding_message_size(max),
        )
        .add_service(fits_server::FitsServer::new(api.clone()).max_decoding_message_size(max))
        .add_service(
            acting_server::ActingServer::new(api)
                .max_decoding_message_size(max)
                .max_encoding_message_size(max),
        );
    let incoming = connections::incoming(
        listening.listener,
        cfg.max_connections,
        cfg.idle_timeout(),
        cfg.send_stall_timeout(),
        !cfg.tls.enabled(),
    );
    Ok(router.serve_with_incoming_shutdown(incoming, draining))
}

/// Sets every firl.v1 service and the server as a whole ("") to `status`.
async fn set_health(
    reporter: &tonic_health::server::HealthReporter,
    status: tonic_health::ServingStatus,
) {
    for name in SERVICE_NAMES.into_iter().chain([""]) {
        reporter.set_service_status(name, status).await;
    }
}

/// Fully qualified names of the firl.v1 services (as health checks and reflection name them).
pub const SERVICE_NAMES: [&str; 5] = [
    "firl.v1.Skills",
    "firl.v1.Tasks",
    "firl.v1.Demonstrations",
    "firl.v1.Fits",
    "firl.v1.Acting",
];

/// `firl serve`: runs until SIGINT or SIGTERM.
pub async fn serve(cfg: ServeConfig) -> Result<()> {
    // The handlers are installed here, before the server reports SERVING: made inside the
    // shutdown future they waited for its first poll, and a SIGTERM right after readiness
    // killed the process instead of shutting it down in order.
    #[cfg(unix)]
    let shutdown = {
        use tokio::signal::unix::{SignalKind, signal};
        let mut term = signal(SignalKind::terminate()).context("installing the SIGTERM handler")?;
        let mut int = signal(SignalKind::interrupt()).context("installing the SIGINT handler")?;
        async move {
            tokio::select! {
                _ = term.recv() => {}
                _ = int.recv() => {}
            }
        }
    };
    #[cfg(not(unix))]
    let shutdown = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    let running = start_with_shutdown(&cfg, shutdown).await?;
    running.handle.await.context("server task")?
}
