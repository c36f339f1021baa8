//! `cutpose serve`: bind the listeners, load and warm the repository in the background
//! (liveness answers at once, readiness once every model is warm), serve HTTP and gRPC
//! from one [`Service`], and shut both down on one signal, letting requests in flight
//! finish (for at most `--shutdown-grace-s`; a second signal exits at once).

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use cutpose_core::engine::Engine;
use cutpose_core::pipeline::{ModelChoice, PipelineKind};
use cutpose_engine::{EngineOptions, OrtEngine, Repository};
use tokio::net::TcpListener;
use tokio::sync::watch;

use crate::cli::{EngineArgs, ServeArgs};
use crate::conn::{self, Acceptor, Connections};
use crate::grpc::GrpcListen;
use crate::http::{self, HttpConfig};
use crate::metrics::Metrics;
use crate::service::{Catalog, ModelIo, Service, ServiceConfig};

/// Engine options from the command line.
pub fn engine_options(args: &EngineArgs, ort_lib: Option<PathBuf>) -> anyhow::Result<EngineOptions> {
    Ok(EngineOptions {
        ort_lib,
        intra_threads: args.intra_threads,
        workers: args.workers,
        queue_capacity: args.queue_capacity.max(1),
        max_batch: args.max_batch.max(1),
        max_delay: Duration::from_micros(args.max_queue_delay_us),
        provider: args.provider,
        cpu_arena: args.ort_arena,
        ..EngineOptions::default()
    })
}

/// Opens the repository, warms every model and describes it for the service.
pub fn load(dir: &Path, opts: &EngineOptions) -> anyhow::Result<(Arc<OrtEngine>, Catalog)> {
    open_and_start(dir, opts, None)
}

/// Opens the repository for a batch job of one pipeline (`score`, `phenotype`): every model
/// is checked and described as [`load`] does, but only the models `kind` runs get sessions
/// and are warmed up — the others' check sessions are closed before the engine starts, so
/// that an unused model costs no memory per session (e.g. the bench repository's second
/// detector: about 40 MB per session, docs/benchmarks.md).
pub fn load_for(
    dir: &Path,
    opts: &EngineOptions,
    kind: PipelineKind,
) -> anyhow::Result<(Arc<OrtEngine>, Catalog)> {
    open_and_start(dir, opts, Some(kind))
}

/// [`load`] (`only: None`) and [`load_for`]: the repository checked and described, then the
/// engine started on its models (or only those `only` runs) and warmed up.
fn open_and_start(
    dir: &Path,
    opts: &EngineOptions,
    only: Option<PipelineKind>,
) -> anyhow::Result<(Arc<OrtEngine>, Catalog)> {
    let mut repo =
        Repository::open(dir, opts).with_context(|| format!("loading model repository {}", dir.display()))?;
    let catalog = catalog(&repo)?;
    if let Some(kind) = only {
        let used: HashSet<String> = catalog
            .resolve(kind, &ModelChoice::default())
            .map_err(|e| anyhow::anyhow!("{e}"))?
            .roles()
            .into_values()
            .collect();
        repo.retain_graphs(|name| used.contains(name));
    }
    let engine =
        OrtEngine::start(repo).with_context(|| format!("starting the models of {}", dir.display()))?;
    engine.warm_up().context("warming up the models")?;
    Ok((Arc::new(engine), catalog))
}

/// The service's view of a repository.
pub fn catalog(repo: &Repository) -> anyhow::Result<Catalog> {
    let specs = repo.specs().into_iter().map(|s| (s.name.clone(), s.clone())).collect();
    let io: HashMap<String, ModelIo> = repo
        .models()
        .into_iter()
        .map(|m| (m.name.clone(), ModelIo { inputs: m.inputs.clone(), outputs: m.outputs.clone() }))
        .collect();
    let pipelines = pipeline_defaults(repo)?;
    let listing = serde_json::json!({
        "ort": repo.ort(),
        "pipelines": repo.pipelines(),
        "models": repo.models(),
    });
    let classifiers =
        repo.classifiers().into_iter().map(|(name, weights)| (name.to_string(), weights.clone())).collect();
    let catalog = Catalog { specs, io, pipelines, listing, classifiers };
    // Refuse at load what every request would refuse: a pipeline whose models don't fit it.
    for kind in catalog.pipelines.keys() {
        catalog
            .resolve(*kind, &ModelChoice::default())
            .map_err(|e| anyhow::anyhow!("[pipelines.{kind}]: {e}"))?;
    }
    Ok(catalog)
}

/// The repository's `[pipelines.NAME]` tables as each pipeline's default models.
pub fn pipeline_defaults(repo: &Repository) -> anyhow::Result<BTreeMap<PipelineKind, ModelChoice>> {
    repo.pipelines()
        .iter()
        .map(|(name, entry)| {
            let kind: PipelineKind = name.parse().map_err(|e| anyhow::anyhow!("[pipelines.{name}]: {e}"))?;
            Ok((kind, entry.choice()))
        })
        .collect()
}

/// Resolves when SIGTERM or Ctrl-C arrives.
async fn signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {}
        () = term => {}
    }
}

/// How `serve` ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stopped {
    /// Every request finished, or the drain deadline passed and the rest was closed.
    Drained,
    /// A second signal came during the drain: exit at once.
    Forced,
}

/// A seconds flag as a duration (finite, ≥ 1 ms).
fn seconds(flag: &str, value: f64) -> anyhow::Result<Duration> {
    Duration::try_from_secs_f64(value.max(0.001))
        .map_err(|_| anyhow::anyhow!("--{flag}: {value} is not a duration"))
}

/// The service, HTTP and connection settings from the command line.
struct Limits {
    service: ServiceConfig,
    http: HttpConfig,
    header_read_timeout: Duration,
    shutdown_grace: Duration,
}

impl Limits {
    fn from_args(args: &ServeArgs) -> anyhow::Result<Self> {
        Ok(Self {
            service: ServiceConfig {
                max_in_flight: args.max_in_flight.max(1),
                request_timeout: seconds("request-timeout-s", args.request_timeout_s)?,
                max_image_pixels: args.max_image_pixels,
            },
            http: HttpConfig {
                max_body_bytes: args.max_body_mib.saturating_mul(1024 * 1024),
                body_idle_timeout: seconds("body-idle-timeout-s", args.body_idle_timeout_s)?,
            },
            header_read_timeout: seconds("header-read-timeout-s", args.header_read_timeout_s)?,
            shutdown_grace: seconds("shutdown-grace-s", args.shutdown_grace_s)?,
        })
    }
}

/// Runs `cutpose serve` until a signal; returns once both servers have drained, the
/// drain deadline has passed, or a second signal came.
pub async fn run(args: ServeArgs, ort_lib: Option<PathBuf>) -> anyhow::Result<Stopped> {
    let opts = engine_options(&args.engine, ort_lib)?;
    let limits = Limits::from_args(&args)?;
    let http_listener =
        TcpListener::bind(args.http).await.with_context(|| format!("binding HTTP on {}", args.http))?;
    let grpc_listener =
        TcpListener::bind(args.grpc).await.with_context(|| format!("binding gRPC on {}", args.grpc))?;
    let connections = Connections::new(conn::effective_cap(args.max_connections));
    tracing::info!(
        http = %http_listener.local_addr()?,
        grpc = %grpc_listener.local_addr()?,
        max_connections = connections.cap(),
        "listening"
    );

    let metrics = Metrics::new(&http::route_names()).context("registering metrics")?;
    metrics.register_grpc(&[crate::grpc::cutpose_v1::DETECT_METHOD]);
    let service = Service::new(metrics, limits.service.clone());
    let (stop_tx, stop_rx) = watch::channel(false);
    let stopped = |mut rx: watch::Receiver<bool>| async move {
        let _ = rx.wait_for(|s| *s).await;
    };

    let router = http::router(service.clone(), &limits.http);
    let http_task = tokio::spawn(http::listener::serve(
        Acceptor::new(http_listener, "http"),
        connections.clone(),
        router,
        limits.header_read_timeout,
        stopped(stop_rx.clone()),
    ));
    let listen = GrpcListen {
        connections: connections.clone(),
        handshake_timeout: limits.header_read_timeout,
        ..GrpcListen::default()
    };
    let grpc_task = tokio::spawn(crate::grpc::serve_with(
        grpc_listener,
        service.clone(),
        listen,
        stopped(stop_rx.clone()),
    ));

    // Load in the background so liveness answers while the models warm up.
    let dir = args.models.clone();
    let loader = tokio::task::spawn_blocking(move || load(&dir, &opts));
    let engine = tokio::select! {
        loaded = loader => match loaded.context("loader task")? {
            Ok((engine, catalog)) => {
                for m in engine.models() {
                    tracing::info!(
                        model = %m.name,
                        format = %m.format,
                        provider_requested = %m.provider_requested,
                        provider = %m.provider,
                        provider_note = m.provider_note.as_deref().unwrap_or(""),
                        "loaded"
                    );
                }
                let dynamic: Arc<dyn Engine> = engine.clone();
                service.install(dynamic, catalog);
                tracing::info!("ready");
                Some(engine)
            }
            Err(e) => {
                let _ = stop_tx.send(true);
                let _ = http_task.await;
                let _ = grpc_task.await;
                return Err(e);
            }
        },
        () = signal() => None,
    };
    let stats_task = engine.clone().map(|e| tokio::spawn(mirror_stats(e, service.clone())));
    if engine.is_some() {
        signal().await;
    }
    tracing::info!(
        grace_s = limits.shutdown_grace.as_secs_f64(),
        "shutting down: finishing requests in flight"
    );
    let _ = stop_tx.send(true);
    let stopped = drain(http_task, grpc_task, &connections, limits.shutdown_grace).await?;
    if let Some(t) = stats_task {
        t.abort();
    }
    match (stopped, engine) {
        (Stopped::Drained, Some(e)) => e.shutdown(),
        // Leave the engine's workers to the process exit.
        (Stopped::Forced, Some(e)) => std::mem::forget(e),
        (_, None) => {}
    }
    tracing::info!("stopped");
    Ok(stopped)
}

/// Waits for both servers to finish their connections, at most `grace`; then closes what
/// is left. A second signal ends the wait at once.
async fn drain(
    http_task: tokio::task::JoinHandle<()>,
    grpc_task: tokio::task::JoinHandle<Result<(), tonic::transport::Error>>,
    connections: &Connections,
    grace: Duration,
) -> anyhow::Result<Stopped> {
    let servers = async {
        http_task.await.context("HTTP task")?;
        grpc_task.await.context("gRPC task")?.context("gRPC server")
    };
    let mut servers = std::pin::pin!(servers);
    tokio::select! {
        done = &mut servers => return done.map(|()| Stopped::Drained),
        () = tokio::time::sleep(grace) => {}
        () = signal() => {
            tracing::warn!("second signal: exiting now");
            return Ok(Stopped::Forced);
        }
    }
    tracing::warn!(open = connections.len(), "drain deadline passed: closing the connections left");
    connections.close_all();
    tokio::select! {
        done = &mut servers => done.map(|()| Stopped::Drained),
        () = tokio::time::sleep(Duration::from_secs(1)) => Ok(Stopped::Drained),
        () = signal() => Ok(Stopped::Forced),
    }
}

/// Mirrors the engine's counters into the Prometheus gauges once a second.
async fn mirror_stats(engine: Arc<OrtEngine>, service: Service) {
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    loop {
        tick.tick().await;
        let m = service.metrics();
        for s in engine.stats().models {
            m.queue_depth.with_label_values(&[&s.name]).set(s.queue_depth as i64);
            m.engine_runs.with_label_values(&[&s.name]).set(s.runs as i64);
            m.engine_rows.with_label_values(&[&s.name]).set(s.rows as i64);
            m.engine_alone.with_label_values(&[&s.name]).set(s.alone as i64);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_batch_job_opens_only_its_pipelines_models() {
        let demo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models");
        let (engine, catalog) = load_for(&demo, &EngineOptions::default(), PipelineKind::Grape)
            .expect("the demo repository loads");
        let graphs: Vec<String> = engine.stats().models.into_iter().map(|m| m.name).collect();
        assert_eq!(graphs, ["grape-det", "grape-stem"]);
        // The catalog still describes the whole repository, as `serve` would.
        assert!(catalog.specs.contains_key("tomato-det"));
        assert!(catalog.resolve(PipelineKind::Tomato, &ModelChoice::default()).is_ok());
        // The cloud pipeline runs no graph: no sessions at all, its classifier still there.
        let (engine, catalog) = load_for(&demo, &EngineOptions::default(), PipelineKind::TomatoCloud)
            .expect("the demo repository loads");
        assert!(engine.stats().models.is_empty());
        assert!(catalog.classifiers.contains_key("tomato-color-svm"));
    }
}
