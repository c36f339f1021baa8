//! Benchmark of one `POST /v1/cut-poses` against the pure ONNX Runtime time of the same
//! models, side by side in one run.
//!
//! Run with `scripts/bench` (it generates the realistic-size models first), or:
//! `python models/generate.py --bench && cargo run --release --example bench_request`.
//!
//! Method: the in-process router (multipart parsing, PNG decoding, the whole pipeline, JSON
//! encoding — everything but the socket) on the 640×480 demo frame with the YOLOv8n-like
//! detector (8 GFLOPs, four planted boxes → four targets) and the SimCC-like model
//! (1.6 GFLOPs per crop, one batch of 4). "ORT" is the time the engine's workers spent inside
//! `Session::run` during those same requests (the engine's own counter), so the ratio is
//! measured on exactly the same runs; medians over the iterations. `CUTPOSE_BENCH_FRAME=DIR`
//! takes the frame from `DIR` instead of `examples/frame/`.

use std::sync::Arc;
use std::time::Instant;

use axum::body::Body;
use axum::http::Request;
use cutpose::http::{HttpConfig, route_names, router};
use cutpose::metrics::Metrics;
use cutpose::service::{Service, ServiceConfig};
use cutpose_core::engine::Engine;
use cutpose_core::pipeline::{ModelChoice, PipelineKind};
use cutpose_engine::{EngineOptions, OrtEngine};
use tower::ServiceExt;

/// The server's allocator (`src/main.rs`), so that allocation costs are the server's.
#[global_allocator]
static GLOBAL: tikv_jemallocator::Jemalloc = tikv_jemallocator::Jemalloc;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn multipart(parts: &[(&str, Vec<u8>)]) -> (String, Vec<u8>) {
    let parts: Vec<(&str, &[u8])> = parts.iter().map(|(n, b)| (*n, b.as_slice())).collect();
    cutpose_testkit::multipart_body(&parts)
}

fn busy_s(engine: &OrtEngine) -> f64 {
    engine.stats().models.iter().map(|m| m.busy_s).sum()
}

#[tokio::main(flavor = "multi_thread")]
async fn main() -> anyhow::Result<()> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let iterations: usize = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(20);
    // `CUTPOSE_PROVIDER` (cpu | cuda | tensorrt) for scripts/bench_gpu; the provider each
    // model really runs on is printed below.
    let provider =
        std::env::var("CUTPOSE_PROVIDER").ok().map(|p| p.parse()).transpose().map_err(anyhow::Error::msg)?;
    let opts = EngineOptions { provider: provider.unwrap_or_default(), ..EngineOptions::default() };
    let engine = Arc::new(OrtEngine::open(&root.join("models/bench"), &opts)?);
    engine.warm_up()?;
    let mut catalog = cutpose::serve::catalog(engine.repository())?;
    catalog.pipelines.insert(
        PipelineKind::Tomato,
        ModelChoice {
            detector: Some("yolov8n-like-4".to_string()),
            keypoints: Some("simcc-like".to_string()),
            ..ModelChoice::default()
        },
    );
    let service = Service::new(Metrics::new(&route_names())?, ServiceConfig::default());
    let dynamic: Arc<dyn Engine> = engine.clone();
    service.install(dynamic, catalog);
    let app = router(service, &HttpConfig::default());
    // `CUTPOSE_BENCH_FRAME=DIR`: another frame (rgb.png, depth.png, camera.json), e.g.
    // scripts/bench_load's noisy one, whose PNGs weigh what a camera's do.
    let frame =
        std::env::var_os("CUTPOSE_BENCH_FRAME").map_or_else(|| root.join("examples/frame"), Into::into);
    let parts = vec![
        ("rgb", std::fs::read(frame.join("rgb.png"))?),
        ("depth", std::fs::read(frame.join("depth.png"))?),
        ("camera", std::fs::read(frame.join("camera.json"))?),
    ];
    let (ct, body) = multipart(&parts);

    let mut request_ms = Vec::new();
    let mut ort_ms = Vec::new();
    let mut stages: std::collections::BTreeMap<String, Vec<f64>> = Default::default();
    let mut targets = 0;
    for i in 0..iterations + 3 {
        let req =
            Request::post("/v1/cut-poses").header("content-type", &ct).body(Body::from(body.clone()))?;
        let busy0 = busy_s(&engine);
        let t0 = Instant::now();
        let resp = app.clone().oneshot(req).await?;
        let bytes = axum::body::to_bytes(resp.into_body(), 1 << 24).await?;
        let elapsed = t0.elapsed().as_secs_f64() * 1e3;
        let ort = (busy_s(&engine) - busy0) * 1e3;
        let json: serde_json::Value = serde_json::from_slice(&bytes)?;
        if i < 3 {
            continue; // warm-up
        }
        targets = json["targets"].as_array().map_or(0, Vec::len);
        request_ms.push(elapsed);
        ort_ms.push(ort);
        if let Some(t) = json["timings_ms"].as_object() {
            for (k, v) in t {
                stages.entry(k.clone()).or_default().push(v.as_f64().unwrap_or(0.0));
            }
        }
    }
    let req = median(&mut request_ms);
    let ort = median(&mut ort_ms);
    println!("request benchmark: {iterations} requests, {targets} targets per frame, 640x480");
    for m in engine.models() {
        let note = m.provider_note.as_deref().map(|n| format!(" ({n})")).unwrap_or_default();
        println!("provider {}: requested {}, in use {}{note}", m.name, m.provider_requested, m.provider);
    }
    println!("{:<24} {:>10}", "stage", "median ms");
    for (k, mut v) in stages {
        println!("{k:<24} {:>10.2}", median(&mut v));
    }
    println!("{:<24} {:>10.2}", "whole request", req);
    println!("{:<24} {:>10.2}", "ORT Session::run", ort);
    println!("overhead: request / ORT = {:.3} (+{:.1} %)", req / ort, (req / ort - 1.0) * 100.0);
    engine.shutdown();
    Ok(())
}
