//! How the engine runs its sessions: threads, workers, queues, batching, provider.

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;
use std::time::Duration;

use serde::{Deserialize, Serialize};

/// An ONNX Runtime execution provider.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Provider {
    /// The CPU provider (always there).
    #[default]
    Cpu,
    /// CUDA; falls back to the CPU (and says so) when the library or the GPU lacks it.
    Cuda,
    /// TensorRT, then CUDA, then the CPU: the first that opens the session is used (and the
    /// ones that did not, and why, are said).
    TensorRt,
}

impl Provider {
    /// The lowercase name (`cpu`, `cuda`).
    pub fn as_str(&self) -> &'static str {
        match self {
            Provider::Cpu => "cpu",
            Provider::Cuda => "cuda",
            Provider::TensorRt => "tensorrt",
        }
    }
}

impl fmt::Display for Provider {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Provider {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "cpu" => Ok(Provider::Cpu),
            "cuda" | "gpu" => Ok(Provider::Cuda),
            "tensorrt" | "trt" => Ok(Provider::TensorRt),
            other => Err(format!("unknown execution provider '{other}' (expected cpu, cuda or tensorrt)")),
        }
    }
}

/// Engine settings; [`Default`] gives the values below.
#[derive(Debug, Clone, PartialEq)]
pub struct EngineOptions {
    /// The ONNX Runtime library to load (`--ort-lib`); `None` searches (see [`crate::ortlib`]).
    pub ort_lib: Option<PathBuf>,
    /// Intra-op threads per session; 0 (default) with `workers` 0 is the adaptive
    /// [`SessionPlan`]; 0 with `workers` set leaves ONNX Runtime's default (one per core).
    pub intra_threads: usize,
    /// Whether idle intra-op threads spin (`session.intra_op.allow_spinning`). Off by default:
    /// with a detector and a keypoint model on 2 cores, spinning pools fight each other
    /// (measured: 46–54 ms a frame with spinning, 40 ms without).
    pub intra_spinning: bool,
    /// Worker threads (each with its own session) per model; 0 (default) with
    /// `intra_threads` 0 is the adaptive [`SessionPlan`].
    pub workers: usize,
    /// Requests waiting per model before `run` answers `Overloaded`; default 16.
    pub queue_capacity: usize,
    /// Most batch rows merged into one run by dynamic batching; default 8. 1 turns batching
    /// off. A single request larger than this still runs, alone.
    pub max_batch: usize,
    /// How long a worker waits for more requests to fill a batch once it holds one; default 0:
    /// take what is queued now, never wait (Triton's `max_queue_delay_microseconds`).
    pub max_delay: Duration,
    /// The execution provider asked for; the one in use is reported per model.
    pub provider: Provider,
    /// ONNX Runtime's CPU memory arena and memory patterns. On (ONNX Runtime's default), each
    /// session keeps the peak of every batch shape it has run, and with the adaptive plan's
    /// several sessions per model that is most of a server's memory; off (our default),
    /// tensors are allocated per run and freed after it, which with the `cutpose` binary's
    /// jemalloc was also faster (see docs/reliability.md, "Memory").
    pub cpu_arena: bool,
}

impl Default for EngineOptions {
    fn default() -> Self {
        Self {
            ort_lib: None,
            intra_threads: 0,
            intra_spinning: false,
            workers: 0,
            queue_capacity: 16,
            max_batch: 8,
            max_delay: Duration::ZERO,
            provider: Provider::Cpu,
            cpu_arena: false,
        }
    }
}

/// The sessions each model gets, from `workers` and `intra_threads`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SessionPlan {
    /// `workers` sessions of `intra_threads` threads each (0: ONNX Runtime's default), all
    /// fed by one queue: what `--workers` / `--intra-threads` ask for.
    Fixed {
        /// Sessions per model.
        workers: usize,
        /// Intra-op threads per session; 0 leaves ONNX Runtime's default.
        intra_threads: usize,
    },
    /// The default: one session with `cores` intra-op threads, which takes a run that
    /// arrives while the engine has nothing else to do (a lone request gets every core),
    /// and `cores` one-thread sessions, which take runs that arrive while others are in
    /// progress (under load, one request per core, as side-by-side one-thread sessions run
    /// fastest). ONNX Runtime fixes a session's threads when it is created, hence two kinds.
    Adaptive {
        /// Cores to use (the wide session's threads, and the number of narrow sessions).
        cores: usize,
    },
}

impl SessionPlan {
    /// Intra-op threads of the first session (the one the repository opens for its checks).
    pub fn first_threads(&self) -> usize {
        match *self {
            SessionPlan::Fixed { intra_threads, .. } => intra_threads,
            SessionPlan::Adaptive { cores } => cores,
        }
    }

    /// Runs of one model in progress at once while several wait (adaptive: the one-thread
    /// sessions; fixed: the workers): how many batches a caller should keep in flight.
    pub fn side_by_side(&self) -> usize {
        match *self {
            SessionPlan::Fixed { workers, .. } => workers.max(1),
            SessionPlan::Adaptive { cores } => cores,
        }
    }

    /// Sessions per model in all.
    pub fn sessions(&self) -> usize {
        match *self {
            SessionPlan::Fixed { workers, .. } => workers.max(1),
            SessionPlan::Adaptive { cores } => cores + 1,
        }
    }
}

impl EngineOptions {
    /// The sessions per model these options ask for. Adaptive when neither `workers` nor
    /// `intra_threads` is set and there is more than one core (with one core both kinds
    /// would be the same one-thread session).
    pub fn session_plan(&self) -> SessionPlan {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        self.session_plan_for(cores)
    }

    /// These options for a caller that keeps a run per core in flight all the time (`score`):
    /// the adaptive plan's wide session would only take the rare run that finds the engine
    /// idle and hold a copy of every model for it, so the default becomes one one-thread
    /// session per core; explicit `--workers` / `--intra-threads` and accelerators are kept.
    pub fn for_throughput(mut self) -> Self {
        if let SessionPlan::Adaptive { cores } = self.session_plan() {
            (self.workers, self.intra_threads) = (cores, 1);
        }
        self
    }

    /// Frames per batch for a caller that batches whole frames (`score`) and was given no
    /// size: 1 on the CPU provider — where one frame per session side by side was as fast
    /// as batches of 8 and held far less memory (docs/benchmarks.md) — and 8 on an
    /// accelerator, where a larger batch is what keeps it busy.
    pub fn frames_per_batch(&self) -> usize {
        match self.provider {
            Provider::Cpu => 1,
            Provider::Cuda | Provider::TensorRt => 8,
        }
    }

    /// [`EngineOptions::session_plan`] on a machine with `cores` cores.
    pub fn session_plan_for(&self, cores: usize) -> SessionPlan {
        match (self.workers, self.intra_threads) {
            (0, 0) if cores > 1 && self.provider == Provider::Cpu => SessionPlan::Adaptive { cores },
            (0, 0) => SessionPlan::Fixed { workers: 1, intra_threads: 0 },
            (workers, intra_threads) => SessionPlan::Fixed { workers: workers.max(1), intra_threads },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn provider_names() {
        assert_eq!("CUDA".parse::<Provider>(), Ok(Provider::Cuda));
        assert_eq!("cpu".parse::<Provider>(), Ok(Provider::Cpu));
        assert_eq!("TensorRT".parse::<Provider>(), Ok(Provider::TensorRt));
        assert_eq!(serde_json::to_string(&Provider::TensorRt).expect("json"), "\"tensorrt\"");
        assert!("tpu".parse::<Provider>().is_err());
        assert_eq!(serde_json::to_string(&Provider::Cuda).expect("json"), "\"cuda\"");
    }

    #[test]
    fn the_default_plan_adapts_and_explicit_flags_fix_it() {
        let d = EngineOptions::default();
        assert_eq!(d.session_plan_for(4), SessionPlan::Adaptive { cores: 4 });
        assert_eq!(d.session_plan_for(4).sessions(), 5);
        assert_eq!(d.session_plan_for(4).side_by_side(), 4);
        assert_eq!(d.session_plan_for(1), SessionPlan::Fixed { workers: 1, intra_threads: 0 });
        let fixed = EngineOptions { workers: 2, intra_threads: 1, ..d.clone() };
        assert_eq!(fixed.session_plan_for(4), SessionPlan::Fixed { workers: 2, intra_threads: 1 });
        assert_eq!(fixed.session_plan_for(4).side_by_side(), 2);
        let threads_only = EngineOptions { intra_threads: 2, ..d.clone() };
        assert_eq!(threads_only.session_plan_for(4), SessionPlan::Fixed { workers: 1, intra_threads: 2 });
        let cuda = EngineOptions { provider: Provider::Cuda, ..d.clone() };
        assert_eq!(cuda.session_plan_for(4), SessionPlan::Fixed { workers: 1, intra_threads: 0 });
        // For throughput: one-thread sessions, one per core, where the plan would adapt.
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let batch = d.clone().for_throughput();
        if cores > 1 {
            assert_eq!(batch.session_plan(), SessionPlan::Fixed { workers: cores, intra_threads: 1 });
        } else {
            assert_eq!(batch.session_plan(), d.session_plan());
        }
        assert_eq!(fixed.clone().for_throughput().session_plan(), fixed.session_plan());
        assert_eq!(cuda.clone().for_throughput().session_plan(), cuda.session_plan());
        assert_eq!(d.frames_per_batch(), 1);
        assert_eq!(cuda.frames_per_batch(), 8);
    }
}
