//! Prometheus metrics, served on their own HTTP port (`metrics_listen`, off by default) at
//! `/metrics` in the text exposition format. One [`Registry`] per server, not the process's
//! default one, so servers in one process (the tests) count apart.
//!
//! Counted as they happen: every gRPC call by service, method and final code ([`layer`]);
//! the latency of answered `Act`, `ActBatch` and `ActStream` steps; fits by final state and
//! their duration. Read from the store at each scrape: pool size per task, the database's
//! size on disk, blob count and bytes.

pub mod http;
pub mod layer;

use crate::records::JobStateRecord;
use crate::service::Library;
use crate::service::jobs::FitObserver;
use anyhow::Result;
use prometheus::{
    Encoder, HistogramOpts, HistogramVec, IntCounterVec, IntGauge, IntGaugeVec, Opts, Registry,
    TextEncoder,
};
use std::time::Instant;

/// The acting RPCs whose latency is recorded.
#[derive(Clone, Copy, Debug)]
pub enum ActRpc {
    Act,
    ActBatch,
    /// One step (request message → reply message) of a stream.
    ActStream,
}

impl ActRpc {
    fn label(self) -> &'static str {
        match self {
            ActRpc::Act => "Act",
            ActRpc::ActBatch => "ActBatch",
            ActRpc::ActStream => "ActStream",
        }
    }
}

pub struct Metrics {
    registry: Registry,
    grpc_handled: IntCounterVec,
    grpc_seconds: HistogramVec,
    act_seconds: HistogramVec,
    fits: IntCounterVec,
    fit_seconds: HistogramVec,
    pool_size: IntGaugeVec,
    episodes: IntGaugeVec,
    successes: IntGaugeVec,
    db_bytes: IntGauge,
    blobs: IntGauge,
    blob_bytes: IntGauge,
}

fn histogram(name: &str, help: &str, labels: &[&str], buckets: Vec<f64>) -> Result<HistogramVec> {
    Ok(HistogramVec::new(
        HistogramOpts::new(name, help).buckets(buckets),
        labels,
    )?)
}

impl Metrics {
    pub fn new() -> Result<Metrics> {
        let m = Metrics {
            registry: Registry::new(),
            grpc_handled: IntCounterVec::new(
                Opts::new(
                    "firl_grpc_server_handled_total",
                    "gRPC calls completed, by service, method and status code (CANCELLED also when the client went away)",
                ),
                &["grpc_service", "grpc_method", "grpc_code"],
            )?,
            grpc_seconds: histogram(
                "firl_grpc_server_handling_seconds",
                "Time from a gRPC call's arrival to its status (a stream's whole life)",
                &["grpc_service", "grpc_method"],
                prometheus::exponential_buckets(1e-4, 4.0, 9)?,
            )?,
            act_seconds: histogram(
                "firl_act_seconds",
                "Time to answer an Act or ActBatch request or one ActStream step, from decoding to the reply (answered ones only)",
                &["rpc"],
                vec![
                    1e-5, 2.5e-5, 5e-5, 1e-4, 2.5e-4, 5e-4, 1e-3, 2.5e-3, 5e-3, 1e-2, 2.5e-2, 0.1,
                    1.0,
                ],
            )?,
            fits: IntCounterVec::new(
                Opts::new("firl_fits_total", "Fit jobs ended, by final state"),
                &["state"],
            )?,
            fit_seconds: histogram(
                "firl_fit_duration_seconds",
                "Time a fit job ran (running to its final state), by final state",
                &["state"],
                vec![
                    0.1, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0, 300.0, 600.0, 1800.0,
                ],
            )?,
            pool_size: IntGaugeVec::new(
                Opts::new("firl_task_pool_size", "Skills in each task's pool"),
                &["task"],
            )?,
            episodes: IntGaugeVec::new(
                Opts::new(
                    "firl_controller_episodes",
                    "Episodes reported for the live and candidate controller versions of each task",
                ),
                &["task", "version", "role"],
            )?,
            successes: IntGaugeVec::new(
                Opts::new(
                    "firl_controller_successes",
                    "Successful episodes reported for the live and candidate controller versions of each task",
                ),
                &["task", "version", "role"],
            )?,
            db_bytes: IntGauge::new(
                "firl_store_disk_bytes",
                "Bytes the database (sled, db/) takes on disk, blobs not included",
            )?,
            blobs: IntGauge::new(
                "firl_blobs",
                "Blob files (skill weights, large demonstrations)",
            )?,
            blob_bytes: IntGauge::new("firl_blob_bytes", "Bytes of all blob files")?,
        };
        let r = &m.registry;
        r.register(Box::new(m.grpc_handled.clone()))?;
        r.register(Box::new(m.grpc_seconds.clone()))?;
        r.register(Box::new(m.act_seconds.clone()))?;
        r.register(Box::new(m.fits.clone()))?;
        r.register(Box::new(m.fit_seconds.clone()))?;
        r.register(Box::new(m.pool_size.clone()))?;
        r.register(Box::new(m.episodes.clone()))?;
        r.register(Box::new(m.successes.clone()))?;
        r.register(Box::new(m.db_bytes.clone()))?;
        r.register(Box::new(m.blobs.clone()))?;
        r.register(Box::new(m.blob_bytes.clone()))?;
        Ok(m)
    }

    /// An acting request (or stream step) that started at `started` was answered.
    pub fn act_answered(&self, rpc: ActRpc, started: Instant) {
        self.act_seconds
            .with_label_values(&[rpc.label()])
            .observe(started.elapsed().as_secs_f64());
    }

    fn grpc_call(&self, service: &str, method: &str, code: tonic::Code, seconds: f64) {
        self.grpc_handled
            .with_label_values(&[service, method, crate::api::code_name(code)])
            .inc();
        self.grpc_seconds
            .with_label_values(&[service, method])
            .observe(seconds);
    }

    /// Reads the gauges that describe what is stored (blocking: it lists the blob files).
    pub fn refresh(&self, lib: &Library) -> Result<()> {
        let tasks = lib.store.tasks()?;
        self.pool_size.reset();
        self.episodes.reset();
        self.successes.reset();
        for t in &tasks {
            self.pool_size
                .with_label_values(&[t.name.as_str()])
                .set(t.pool.len() as i64);
            for (version, role) in [
                (t.controller_version, "live"),
                (t.rollout_state.candidate, "candidate"),
            ] {
                if version == 0 {
                    continue;
                }
                let counts = lib.version_outcomes(&t.name, version)?;
                let labels = [t.name.as_str(), &version.to_string(), role];
                self.episodes
                    .with_label_values(&labels)
                    .set(counts.episodes as i64);
                self.successes
                    .with_label_values(&labels)
                    .set(counts.successes as i64);
            }
        }
        self.db_bytes.set(lib.store.db_bytes_on_disk()? as i64);
        let (n, bytes) = lib.store.blobs.usage()?;
        self.blobs.set(n as i64);
        self.blob_bytes.set(bytes as i64);
        Ok(())
    }

    /// Everything in the text exposition format.
    pub fn encode(&self) -> Result<Vec<u8>> {
        let mut out = Vec::new();
        TextEncoder::new().encode(&self.registry.gather(), &mut out)?;
        Ok(out)
    }
}

/// The fit runner's counts (`service::jobs` tells them; the domain knows no metrics).
impl FitObserver for Metrics {
    /// A fit job reached `state` (counted once per job, when its final state is stored).
    fn fit_ended(&self, state: JobStateRecord) {
        self.fits.with_label_values(&[state_label(state)]).inc();
    }

    /// A fit that ran for `seconds` ended in `state`.
    fn fit_ran(&self, state: JobStateRecord, seconds: f64) {
        self.fit_seconds
            .with_label_values(&[state_label(state)])
            .observe(seconds);
    }
}

fn state_label(state: JobStateRecord) -> &'static str {
    match state {
        JobStateRecord::Queued => "QUEUED",
        JobStateRecord::Running => "RUNNING",
        JobStateRecord::Succeeded => "SUCCEEDED",
        JobStateRecord::Failed => "FAILED",
        JobStateRecord::Cancelled => "CANCELLED",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_appear_in_the_exposition() {
        let m = Metrics::new().unwrap();
        m.grpc_call("firl.v1.Acting", "Act", tonic::Code::InvalidArgument, 0.001);
        m.act_answered(ActRpc::ActStream, Instant::now());
        m.fit_ended(JobStateRecord::Succeeded);
        let text = String::from_utf8(m.encode().unwrap()).unwrap();
        assert!(text.contains(
            r#"firl_grpc_server_handled_total{grpc_code="INVALID_ARGUMENT",grpc_method="Act",grpc_service="firl.v1.Acting"} 1"#
        ), "{text}");
        assert!(
            text.contains(r#"firl_act_seconds_count{rpc="ActStream"} 1"#),
            "{text}"
        );
        assert!(
            text.contains(r#"firl_fits_total{state="SUCCEEDED"} 1"#),
            "{text}"
        );
    }
}
