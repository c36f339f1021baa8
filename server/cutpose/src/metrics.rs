//! Prometheus metrics, every series registered at start (an empty `/metrics` before the
//! first request is a known complaint about other servers).

use prometheus::{
    Encoder, HistogramOpts, HistogramVec, IntCounterVec, IntGauge, IntGaugeVec, Opts, Registry, TextEncoder,
};

/// gRPC status codes pre-registered for every gRPC method.
const GRPC_CODES: [&str; 7] =
    ["OK", "INVALID_ARGUMENT", "NOT_FOUND", "RESOURCE_EXHAUSTED", "UNAVAILABLE", "INTERNAL", "UNKNOWN"];

/// The upper-case name of a gRPC status code, as the label value.
fn grpc_code_name(code: tonic::Code) -> &'static str {
    match code {
        tonic::Code::Ok => "OK",
        tonic::Code::InvalidArgument => "INVALID_ARGUMENT",
        tonic::Code::NotFound => "NOT_FOUND",
        tonic::Code::ResourceExhausted => "RESOURCE_EXHAUSTED",
        tonic::Code::Unavailable => "UNAVAILABLE",
        tonic::Code::Internal => "INTERNAL",
        _ => "UNKNOWN",
    }
}

/// Statuses pre-registered for every route.
const STATUSES: [&str; 9] = ["200", "400", "404", "413", "415", "422", "429", "500", "503"];

/// The service's metrics.
#[derive(Clone)]
pub struct Metrics {
    registry: Registry,
    /// Requests by route and status.
    pub requests: IntCounterVec,
    /// Seconds per pipeline stage (`decode`, `preprocess`, `infer:<model>`, `postprocess`,
    /// `fusion`, `total`).
    pub stage_seconds: HistogramVec,
    /// Requests being processed now.
    pub in_flight: IntGauge,
    /// Requests waiting in each model's engine queue.
    pub queue_depth: IntGaugeVec,
    /// Engine runs per model (a counter, mirrored from the engine).
    pub engine_runs: IntGaugeVec,
    /// Batch rows the engine ran per model; `rows / runs` is the mean batch size.
    pub engine_rows: IntGaugeVec,
    /// Runs per model that took the wide session because the engine had nothing else to run
    /// (adaptive plan; `alone / runs` says how often a run got every core).
    pub engine_alone: IntGaugeVec,
    /// The allocator's view of memory, refreshed at every scrape (see [`MemoryKind`]).
    pub memory: IntGaugeVec,
}

/// What `cutpose_memory_bytes{kind}` reports, from jemalloc's statistics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MemoryKind {
    /// Bytes in live allocations (what the process holds on purpose).
    Allocated,
    /// Bytes in physically resident pages the allocator maps (live + not yet purged).
    Resident,
    /// Bytes the allocator keeps mapped for reuse but has returned to the system.
    Retained,
}

impl MemoryKind {
    /// Every kind, in exposition order.
    pub const ALL: [MemoryKind; 3] = [MemoryKind::Allocated, MemoryKind::Resident, MemoryKind::Retained];

    /// The `kind` label.
    pub fn label(self) -> &'static str {
        match self {
            MemoryKind::Allocated => "allocated",
            MemoryKind::Resident => "resident",
            MemoryKind::Retained => "retained",
        }
    }

    /// The current figure; `None` where the statistics cannot be read (jemalloc not linked
    /// in as the allocator cannot happen in the binary, but a failed `mallctl` is not fatal).
    pub fn read(self) -> Option<u64> {
        use tikv_jemalloc_ctl::{epoch, stats};
        // Statistics are cached until the epoch advances.
        epoch::advance().ok()?;
        let bytes = match self {
            MemoryKind::Allocated => stats::allocated::read(),
            MemoryKind::Resident => stats::resident::read(),
            MemoryKind::Retained => stats::retained::read(),
        };
        bytes.ok().map(|b| b as u64)
    }
}

impl Metrics {
    /// Registers every series for the given routes (per-model series come with
    /// [`Metrics::register_models`]).
    pub fn new(routes: &[&str]) -> Result<Self, prometheus::Error> {
        let registry = Registry::new();
        let requests = IntCounterVec::new(
            Opts::new("cutpose_requests_total", "Requests by route and HTTP-equivalent status"),
            &["route", "status"],
        )?;
        let stage_seconds = HistogramVec::new(
            HistogramOpts::new("cutpose_stage_seconds", "Time per pipeline stage")
                .buckets(vec![0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0]),
            &["stage"],
        )?;
        let in_flight = IntGauge::new("cutpose_requests_in_flight", "Requests being processed")?;
        let queue_depth = IntGaugeVec::new(
            Opts::new("cutpose_engine_queue_depth", "Requests queued per model"),
            &["model"],
        )?;
        let engine_runs = IntGaugeVec::new(
            Opts::new("cutpose_engine_runs_total", "ONNX Runtime runs per model"),
            &["model"],
        )?;
        let engine_rows = IntGaugeVec::new(
            Opts::new("cutpose_engine_batch_rows_total", "Batch rows run per model (rows/runs = mean batch)"),
            &["model"],
        )?;
        let engine_alone = IntGaugeVec::new(
            Opts::new(
                "cutpose_engine_alone_runs_total",
                "Runs per model that had the engine to themselves and took the all-core session",
            ),
            &["model"],
        )?;
        registry.register(Box::new(engine_alone.clone()))?;
        registry.register(Box::new(requests.clone()))?;
        registry.register(Box::new(stage_seconds.clone()))?;
        registry.register(Box::new(in_flight.clone()))?;
        registry.register(Box::new(queue_depth.clone()))?;
        registry.register(Box::new(engine_runs.clone()))?;
        let memory = IntGaugeVec::new(
            Opts::new("cutpose_memory_bytes", "Allocator memory by kind (allocated, resident, retained)"),
            &["kind"],
        )?;
        registry.register(Box::new(engine_rows.clone()))?;
        registry.register(Box::new(memory.clone()))?;
        for kind in MemoryKind::ALL {
            memory.with_label_values(&[kind.label()]);
        }
        for route in routes {
            for status in STATUSES {
                requests.with_label_values(&[*route, status]);
            }
        }
        for stage in ["options", "decode", "preprocess", "postprocess", "fusion", "other", "total"] {
            stage_seconds.with_label_values(&[stage]);
        }
        Ok(Self {
            registry,
            requests,
            stage_seconds,
            in_flight,
            queue_depth,
            engine_runs,
            engine_rows,
            engine_alone,
            memory,
        })
    }

    /// Pre-registers gRPC methods with the gRPC status codes they answer.
    pub fn register_grpc(&self, methods: &[&str]) {
        for m in methods {
            for code in GRPC_CODES {
                self.requests.with_label_values(&[*m, code]);
            }
        }
    }

    /// Counts one gRPC call by method and status code name.
    pub fn count_grpc(&self, method: &str, code: tonic::Code) {
        self.requests.with_label_values(&[method, grpc_code_name(code)]).inc();
    }

    /// Registers the per-model series (inference stage, queue depth, batch size).
    pub fn register_models(&self, model_names: &[String]) {
        for m in model_names {
            self.stage_seconds.with_label_values(&[&format!("infer:{m}")]);
            self.queue_depth.with_label_values(&[m]);
            self.engine_runs.with_label_values(&[m]);
            self.engine_rows.with_label_values(&[m]);
            self.engine_alone.with_label_values(&[m]);
        }
    }

    /// Counts one request.
    pub fn count(&self, route: &str, status: u16) {
        self.requests.with_label_values(&[route, &status.to_string()]).inc();
    }

    /// Records stage timings (milliseconds).
    pub fn observe_stages(&self, stages: &[(String, f64)]) {
        for (stage, ms) in stages {
            self.stage_seconds.with_label_values(&[stage]).observe(ms / 1e3);
        }
    }

    /// The Prometheus text exposition.
    pub fn render(&self) -> String {
        for kind in MemoryKind::ALL {
            if let Some(bytes) = kind.read() {
                self.memory.with_label_values(&[kind.label()]).set(i64::try_from(bytes).unwrap_or(i64::MAX));
            }
        }
        let mut buf = Vec::new();
        // Encoding into a Vec cannot fail on I/O; a failure would be an invalid metric name.
        if TextEncoder::new().encode(&self.registry.gather(), &mut buf).is_err() {
            return String::new();
        }
        String::from_utf8(buf).unwrap_or_default()
    }
}
