//! `cutpose serve`: bind the listeners, load and warm the repository in the background
//! (liveness answers at once, readiness once every model is warm), serve HTTP and gRPC
//! from one [`Service`], and shut both down on one signal, letting requests in flight
//! finish.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use cutpose_core::engine::Engine;
use cutpose_core::pipeline::{ModelChoice, PipelineKind};
use cutpose_engine::{EngineOptions, OrtEngine, PipelineEntry, Repository};
use tokio::net::TcpListener;
use tokio::sync::watch;

use crate::cli::{EngineArgs, ServeArgs};
use crate::http::{self, HttpConfig};
use crate::metrics::Metrics;
use crate::service::{Catalog, ModelIo, Service, ServiceConfig};

/// Engine options from the command line.
pub fn engine_options(args: &EngineArgs, ort_lib: Option<PathBuf>) -> anyhow::Result<EngineOptions> {
    Ok(EngineOptions {
        ort_lib,
        intra_threads: args.intra_threads,
        workers: args.workers.max(1),
        queue_capacity: args.queue_capacity.max(1),
        max_batch: args.max_batch.max(1),
        max_delay: Duration::from_micros(args.max_queue_delay_us),
        provider: args.provider,
        ..EngineOptions::default()
    })
}

/// Opens the repository, warms every model and describes it for the service.
pub fn load(dir: &Path, opts: &EngineOptions) -> anyhow::Result<(Arc<OrtEngine>, Catalog)> {
    let engine =
        OrtEngine::open(dir, opts).with_context(|| format!("loading model repository {}", dir.display()))?;
    engine.warm_up().context("warming up the models")?;
    let catalog = catalog(&engine)?;
    Ok((Arc::new(engine), catalog))
}

/// The service's view of a loaded engine.
pub fn catalog(engine: &OrtEngine) -> anyhow::Result<Catalog> {
    let repo = engine.repository();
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
    let catalog = Catalog { specs, io, pipelines, listing };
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
            Ok((kind, model_choice(entry)))
        })
        .collect()
}

/// A manifest pipeline table's models by slot (an `instance_segmenter` is a detector that
/// also gives masks).
pub fn model_choice(entry: &PipelineEntry) -> ModelChoice {
    ModelChoice {
        detector: entry.detector.clone().or_else(|| entry.instance_segmenter.clone()),
        keypoints: entry.keypoints.clone(),
        segmenter: entry.segmenter.clone(),
    }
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

/// Runs `cutpose serve` until a signal; returns once both servers have drained.
pub async fn run(args: ServeArgs, ort_lib: Option<PathBuf>) -> anyhow::Result<()> {
    let opts = engine_options(&args.engine, ort_lib)?;
    let http_listener =
        TcpListener::bind(args.http).await.with_context(|| format!("binding HTTP on {}", args.http))?;
    let grpc_listener =
        TcpListener::bind(args.grpc).await.with_context(|| format!("binding gRPC on {}", args.grpc))?;
    tracing::info!(http = %http_listener.local_addr()?, grpc = %grpc_listener.local_addr()?, "listening");

    let metrics = Metrics::new(&http::route_names()).context("registering metrics")?;
    metrics.register_grpc(&[crate::grpc::cutpose_v1::DETECT_METHOD]);
    let config = ServiceConfig {
        max_in_flight: args.max_in_flight.max(1),
        request_timeout: Duration::from_secs_f64(args.request_timeout_s.max(0.001)),
    };
    let service = Service::new(metrics, config);
    let (stop_tx, stop_rx) = watch::channel(false);
    let stopped = |mut rx: watch::Receiver<bool>| async move {
        let _ = rx.wait_for(|s| *s).await;
    };

    let router =
        http::router(service.clone(), &HttpConfig { max_body_bytes: args.max_body_mib * 1024 * 1024 });
    let http_task = tokio::spawn(
        axum::serve(http_listener, router).with_graceful_shutdown(stopped(stop_rx.clone())).into_future(),
    );
    let grpc_task =
        tokio::spawn(crate::grpc::serve(grpc_listener, service.clone(), stopped(stop_rx.clone())));

    // Load in the background so liveness answers while the models warm up.
    let dir = args.models.clone();
    let loader = tokio::task::spawn_blocking(move || load(&dir, &opts));
    let engine = tokio::select! {
        loaded = loader => match loaded.context("loader task")? {
            Ok((engine, catalog)) => {
                for m in engine.models() {
                    tracing::info!(model = %m.name, format = %m.format, provider = %m.provider, "loaded");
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
    tracing::info!("shutting down: finishing requests in flight");
    let _ = stop_tx.send(true);
    http_task.await.context("HTTP task")?.context("HTTP server")?;
    grpc_task.await.context("gRPC task")?.context("gRPC server")?;
    if let Some(t) = stats_task {
        t.abort();
    }
    if let Some(e) = engine {
        e.shutdown();
    }
    tracing::info!("stopped");
    Ok(())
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
        }
    }
}
