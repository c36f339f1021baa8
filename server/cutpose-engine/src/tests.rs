//! Tests against real graphs: the project's generated models (`models/`) and the genuine
//! Ultralytics export in `shared/fixtures/`.

use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use cutpose_core::engine::{Engine, EngineError, NamedTensors, Tensor};
use cutpose_core::formats::{ModelFormat, ModelRole};
use ndarray::{ArrayD, IxDyn};

use crate::testutil::{TempDir, models_dir, ultralytics_fixture};
use crate::{EngineOptions, OrtEngine, Provider, RepoError, Repository, SessionPlan};

fn write_manifest(dir: &Path, text: &str) {
    std::fs::write(dir.join("manifest.toml"), text).expect("write manifest");
}

/// A manifest with one model pointing at `file` (absolute), plus extra lines.
fn one_model(name: &str, role: &str, format: &str, file: &Path, extra: &str) -> String {
    format!(
        "[[models]]\nname = \"{name}\"\nrole = \"{role}\"\nformat = \"{format}\"\nfile = \"{}\"\n{extra}\n",
        file.display()
    )
}

fn model_error(dir: &Path) -> (String, String) {
    match Repository::open(dir, &EngineOptions::default()) {
        Err(RepoError::Model { model, reason }) => (model, reason),
        other => panic!("expected a model error, got {other:?}"),
    }
}

/// Deterministic pseudo-random values in [0, 1) (no rand dependency for tests).
fn noise(shape: &[usize], seed: u64) -> Tensor {
    let mut state = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    let n: usize = shape.iter().product();
    let values = (0..n)
        .map(|_| {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 40) as f32 / (1u64 << 24) as f32
        })
        .collect();
    Tensor::F32(ArrayD::from_shape_vec(IxDyn(shape), values).expect("shape"))
}

fn image(engine: &OrtEngine, model: &str, batch: usize, seed: u64) -> NamedTensors {
    let spec = engine.spec(model).expect("model");
    let info = engine.repository().model(model).expect("model");
    vec![(info.inputs[0].name.clone(), noise(&[batch, 3, spec.input_h, spec.input_w], seed))]
}

fn assert_close(a: &NamedTensors, b: &NamedTensors) {
    assert_eq!(a.len(), b.len());
    for ((na, ta), (nb, tb)) in a.iter().zip(b) {
        assert_eq!(na, nb);
        assert_eq!(ta.shape(), tb.shape(), "{na}");
        let (x, y) = (ta.to_f32(), tb.to_f32());
        for (u, v) in x.iter().zip(y.iter()) {
            assert!((u - v).abs() <= 1e-4 * (1.0 + u.abs().max(v.abs())), "{na}: {u} vs {v}");
        }
    }
}

#[test]
fn every_generated_model_passes_its_contract() {
    let report = Repository::check(&models_dir(), &EngineOptions::default()).expect("manifest readable");
    for m in &report.models {
        if let Err(e) = &m.result {
            panic!("{}: {e}", m.name);
        }
    }
    assert!(report.all_ok(), "{:?}", report.pipelines);
    assert!(report.models.len() >= 8, "{} models", report.models.len());
    let repo = Repository::open(&models_dir(), &EngineOptions::default()).expect("opens");
    assert_eq!(repo.pipelines().len(), report.pipelines.len());
    let kpt = repo.spec("pedicel-kpt").expect("in the manifest");
    assert_eq!((kpt.input_h, kpt.input_w), (256, 192));
    assert_eq!(kpt.keypoint_names, ["branch_point", "abscission", "calyx", "fruit_center"]);
    let det = repo.model("tomato-det").expect("in the manifest");
    assert_eq!(det.provider, Provider::Cpu);
    assert!(!det.classes.is_empty(), "classes from the graph's names");
}

#[test]
fn genuine_ultralytics_export_loads_as_yolov8() {
    let Some(fixture) = ultralytics_fixture() else { return };
    let tmp = TempDir::new("fixture");
    write_manifest(tmp.path(), &one_model("yolov8n", "detector", "yolov8", &fixture, ""));
    let repo = Repository::open(tmp.path(), &EngineOptions::default()).expect("a real export loads as it is");
    let spec = repo.spec("yolov8n").expect("loaded");
    assert_eq!(spec.class_names.len(), 80);
    assert_eq!(spec.class_names[7], "7");
    assert_eq!((spec.input_h, spec.input_w), (640, 640));
    assert_eq!(spec.max_batch, 1, "static batch axis");
    let info = repo.model("yolov8n").expect("loaded");
    assert_eq!(info.task.as_deref(), Some("detect"));
    assert_eq!(info.outputs[0].shape, [Some(1), Some(84), Some(8400)]);

    // The same graph declared as what it is not.
    for (format, role, needle) in
        [("yolov8-pose", "detector", "task 'detect'"), ("simcc", "keypoints", "no Ultralytics task")]
    {
        write_manifest(tmp.path(), &one_model("yolov8n", role, format, &fixture, ""));
        let (model, reason) = model_error(tmp.path());
        assert_eq!(model, "yolov8n");
        assert!(reason.contains(needle), "{format}: {reason}");
    }
    // yolov8 and yolo-end2end name one family: the graph says which layout it has.
    write_manifest(tmp.path(), &one_model("yolov8n", "detector", "yolo-end2end", &fixture, ""));
    let repo = Repository::open(tmp.path(), &EngineOptions::default()).expect("recognised");
    assert_eq!(repo.spec("yolov8n").expect("loaded").format, ModelFormat::Yolov8);
    write_manifest(
        tmp.path(),
        &one_model("yolov8n", "detector", "yolov8", &fixture, "classes = [\"tomato\"]"),
    );
    let (_, reason) = model_error(tmp.path());
    assert!(reason.contains("manifest lists 1 classes, metadata names has 80"), "{reason}");
    write_manifest(
        tmp.path(),
        &one_model("yolov8n", "detector", "yolov8", &fixture, "input_size = [320, 320]"),
    );
    let (_, reason) = model_error(tmp.path());
    assert!(reason.contains("the graph says 640, manifest input_size says 320"), "{reason}");
}

#[test]
fn mismatched_entries_are_refused_with_the_model_and_the_mismatch() {
    let models = models_dir();
    let simcc = models.join("tiny/pedicel-simcc.onnx");
    let tmp = TempDir::new("mismatch");
    write_manifest(tmp.path(), &one_model("tomato-det", "detector", "yolov8", &simcc, ""));
    let (model, reason) = model_error(tmp.path());
    assert_eq!(model, "tomato-det");
    assert!(
        reason.contains("yolov8 expects input 'images'") && reason.contains("found inputs [input"),
        "{reason}"
    );
    let message = Repository::open(tmp.path(), &EngineOptions::default()).expect_err("refused").to_string();
    assert!(message.starts_with("model 'tomato-det': "), "{message}");

    let pose = models.join("tiny/tomato-pose.onnx");
    write_manifest(tmp.path(), &one_model("pose-as-det", "detector", "yolov8", &pose, ""));
    let (model, reason) = model_error(tmp.path());
    assert_eq!(model, "pose-as-det");
    assert!(reason.contains("task 'pose'") && reason.contains("yolov8-pose"), "{reason}");

    let seg = models.join("tiny/tomato-seg.onnx");
    write_manifest(tmp.path(), &one_model("seg-as-semantic", "semantic_segmenter", "semantic", &seg, ""));
    let (model, _) = model_error(tmp.path());
    assert_eq!(model, "seg-as-semantic");

    write_manifest(tmp.path(), &one_model("ghost", "detector", "yolov8", &tmp.path().join("ghost.onnx"), ""));
    let (model, reason) = model_error(tmp.path());
    assert_eq!(model, "ghost");
    assert!(reason.contains("not found"), "{reason}");

    // `check` reports every model, not just the first failure.
    let good = models.join("tiny/tomato-yolov8.onnx");
    let text = one_model("bad", "detector", "yolov8", &simcc, "")
        + &one_model("good", "detector", "yolov8", &good, "")
        + &one_model("worse", "detector", "yolov8", &good, "confidence = 0.3");
    write_manifest(tmp.path(), &text);
    let report = Repository::check(tmp.path(), &EngineOptions::default()).expect("a manifest");
    let verdicts: Vec<(&str, bool)> =
        report.models.iter().map(|m| (m.name.as_str(), m.result.is_ok())).collect();
    assert_eq!(verdicts, [("bad", false), ("good", true), ("worse", false)]);
    let worse = report.models[2].result.as_ref().expect_err("unknown key");
    assert!(worse.contains("confidence"), "{worse}");
}

#[test]
fn cuda_unavailable_falls_back_to_cpu_and_says_so() {
    for requested in [Provider::Cuda, Provider::TensorRt] {
        let opts = EngineOptions { provider: requested, ..Default::default() };
        let tmp = TempDir::new("cuda");
        let file = models_dir().join("tiny/tomato-yolov8.onnx");
        write_manifest(tmp.path(), &one_model("det", "detector", "yolov8", &file, ""));
        let repo = Repository::open(tmp.path(), &opts).expect("opens");
        let info = repo.model("det").expect("loaded");
        assert_eq!(info.provider_requested, requested);
        // The `onnxruntime` wheel the suite runs on has no CUDA or TensorRT provider, so the
        // one right answer there is CPU with a note naming each accelerator tried and ONNX
        // Runtime's reason; under an ONNX Runtime with them and a GPU it is an accelerator.
        match info.provider {
            Provider::Cpu => {
                let note = info.provider_note.as_deref().unwrap_or_default();
                assert!(note.contains("cuda unavailable (") && note.ends_with("using the CPU"), "{info:?}");
                if requested == Provider::TensorRt {
                    assert!(note.starts_with("tensorrt unavailable ("), "{note}");
                }
            }
            Provider::Cuda | Provider::TensorRt => assert_ne!(info.provider, Provider::Cpu),
        }
    }
}

fn engine_with(models: &[(&str, &str, &str, &str)], opts: EngineOptions) -> (TempDir, OrtEngine) {
    let tmp = TempDir::new("engine");
    let text: String = models
        .iter()
        .map(|(name, role, format, file)| one_model(name, role, format, &models_dir().join(file), ""))
        .collect();
    write_manifest(tmp.path(), &text);
    let engine = OrtEngine::open(tmp.path(), &opts).expect("engine starts");
    (tmp, engine)
}

#[test]
fn runs_return_the_declared_outputs() {
    let (_tmp, engine) = engine_with(
        &[
            ("det", "detector", "yolov8", "tiny/tomato-yolov8.onnx"),
            ("rtm", "detector", "rtmdet", "tiny/tomato-rtmdet.onnx"),
            ("kpt", "keypoints", "simcc", "tiny/pedicel-simcc.onnx"),
            ("seg", "instance_segmenter", "yolov8-seg", "tiny/tomato-seg.onnx"),
        ],
        EngineOptions::default(),
    );
    assert!(!engine.is_ready());
    engine.warm_up().expect("warm-up");
    assert!(engine.is_ready());
    for name in ["det", "kpt", "seg", "rtm"] {
        let info = engine.repository().model(name).expect("model").clone();
        let outputs = engine.run(name, image(&engine, name, 2, 7)).expect("runs");
        let names: Vec<&str> = outputs.iter().map(|(n, _)| n.as_str()).collect();
        let declared: Vec<&str> = info.outputs.iter().map(|t| t.name.as_str()).collect();
        assert_eq!(names, declared, "{name}: outputs in declared order");
        for ((_, t), d) in outputs.iter().zip(&info.outputs) {
            assert_eq!(t.shape().len(), d.shape.len(), "{name}");
            assert_eq!(t.shape()[0], 2, "{name}: batch of 2");
            for (got, want) in t.shape().iter().zip(&d.shape).skip(1) {
                if let Some(w) = want {
                    assert_eq!(got, w, "{name} {}", d.name);
                }
            }
        }
    }
    let rtm = engine.run("rtm", image(&engine, "rtm", 1, 3)).expect("runs");
    assert!(matches!(rtm[1].1, Tensor::I64(_)), "labels stay int64");
    let spec = engine.spec("kpt").expect("spec");
    assert_eq!((spec.role, spec.format), (ModelRole::Keypoints, ModelFormat::Simcc));
    assert!(matches!(engine.run("nope", vec![]), Err(EngineError::UnknownModel(_))));
    engine.shutdown();
    assert!(!engine.is_ready());
    assert_eq!(engine.run("det", image(&engine, "det", 1, 1)), Err(EngineError::ShuttingDown));
}

#[test]
fn dynamic_batching_equals_individual_runs() {
    // A long delay that is never waited out: 1 + 1 + 2 rows fill max_batch 4 at once (one
    // worker, so that all three wait in its queue).
    let opts =
        EngineOptions { workers: 1, max_batch: 4, max_delay: Duration::from_secs(10), ..Default::default() };
    let (_tmp, engine) = engine_with(&[("kpt", "keypoints", "simcc", "tiny/pedicel-simcc.onnx")], opts);
    let requests: Vec<NamedTensors> =
        [1, 1, 2].iter().zip(0..).map(|(&b, seed)| image(&engine, "kpt", b, seed)).collect();
    let (_tmp2, reference) = engine_with(
        &[("kpt", "keypoints", "simcc", "tiny/pedicel-simcc.onnx")],
        EngineOptions { max_batch: 1, ..Default::default() },
    );
    let alone: Vec<NamedTensors> =
        requests.iter().map(|r| reference.run("kpt", r.clone()).expect("runs alone")).collect();
    let pending: Vec<_> = requests.iter().map(|r| engine.submit("kpt", r.clone()).expect("queued")).collect();
    let together: Vec<NamedTensors> = pending.into_iter().map(|p| p.wait().expect("runs merged")).collect();
    for (a, t) in alone.iter().zip(&together) {
        assert_close(a, t);
    }
    let stats = &engine.stats().models[0];
    assert_eq!((stats.requests, stats.runs, stats.rows, stats.merged_requests), (3, 1, 4, 3), "{stats:?}");
    assert_eq!(stats.runs_by_requests, [0, 0, 1, 0]);
    assert_eq!(reference.stats().models[0].runs, 3);
}

#[test]
fn a_request_that_does_not_fit_starts_the_next_batch() {
    let opts = EngineOptions { max_batch: 4, max_delay: Duration::from_millis(300), ..Default::default() };
    let (_tmp, engine) = engine_with(&[("kpt", "keypoints", "simcc", "tiny/pedicel-simcc.onnx")], opts);
    let requests: Vec<NamedTensors> =
        [3, 2].iter().zip(10..).map(|(&b, seed)| image(&engine, "kpt", b, seed)).collect();
    let pending: Vec<_> = requests.iter().map(|r| engine.submit("kpt", r.clone()).expect("queued")).collect();
    let outputs: Vec<NamedTensors> = pending.into_iter().map(|p| p.wait().expect("runs")).collect();
    for (r, out) in requests.iter().zip(&outputs) {
        assert_eq!(out[0].1.shape()[0], r[0].1.shape()[0]);
        assert_close(out, &engine.run("kpt", r.clone()).expect("runs alone"));
    }
    let stats = &engine.stats().models[0];
    assert_eq!(stats.merged_requests, 0, "{stats:?}");
}

#[test]
fn a_full_queue_answers_overloaded() {
    let opts = EngineOptions { queue_capacity: 1, max_batch: 1, ..Default::default() };
    let (_tmp, engine) =
        engine_with(&[("seg", "instance_segmenter", "yolov8-seg", "tiny/tomato-seg.onnx")], opts);
    let input = image(&engine, "seg", 1, 5);
    // Submitting takes microseconds, a run milliseconds: the queue of one fills at once.
    let mut pending = Vec::new();
    let mut overloaded = 0;
    for _ in 0..50 {
        match engine.submit("seg", input.clone()) {
            Ok(p) => pending.push(p),
            Err(EngineError::Overloaded(model)) => {
                assert_eq!(model, "seg");
                overloaded += 1;
            }
            Err(e) => panic!("{e}"),
        }
    }
    assert!(overloaded > 0);
    for p in pending {
        p.wait().expect("accepted requests complete");
    }
    assert_eq!(engine.stats().models[0].overloaded, overloaded);
}

#[test]
fn bad_input_is_refused_and_the_worker_carries_on() {
    let (_tmp, engine) =
        engine_with(&[("det", "detector", "yolov8", "tiny/tomato-yolov8.onnx")], EngineOptions::default());
    let spec = engine.spec("det").expect("spec").clone();
    let (h, w) = (spec.input_h, spec.input_w);
    let bad_inputs: Vec<(NamedTensors, &str)> = vec![
        (vec![("input".into(), noise(&[1, 3, h, w], 1))], "unknown input 'input'"),
        (vec![("images".into(), noise(&[3, h, w], 1))], "rank 4"),
        (vec![("images".into(), noise(&[1, 3, h, w + 32], 1))], "axis 3"),
        (vec![("images".into(), noise(&[1, 4, h, w], 1))], "axis 1"),
        (vec![("images".into(), Tensor::I64(ArrayD::zeros(vec![1, 3, h, w])))], "float32"),
    ];
    for (inputs, needle) in bad_inputs {
        match engine.run("det", inputs) {
            Err(EngineError::BadInput { model, reason }) => {
                assert_eq!(model, "det");
                assert!(reason.contains(needle), "{reason}");
            }
            other => panic!("expected BadInput, got {other:?}"),
        }
    }
    let outputs = engine.run("det", image(&engine, "det", 1, 9)).expect("still works");
    assert_eq!(outputs[0].1.shape()[0], 1);
}

#[test]
fn many_threads_share_the_workers() {
    let opts = EngineOptions { workers: 2, queue_capacity: 64, ..Default::default() };
    let (_tmp, engine) = engine_with(&[("det", "detector", "yolov8", "tiny/tomato-yolov8.onnx")], opts);
    let engine = Arc::new(engine);
    let expected = engine.run("det", image(&engine, "det", 1, 42)).expect("runs");
    let threads: Vec<_> = (0..4)
        .map(|_| {
            let engine = Arc::clone(&engine);
            std::thread::spawn(move || {
                for _ in 0..3 {
                    let input = image(&engine, "det", 1, 42);
                    engine.run("det", input).expect("runs");
                }
                engine.run("det", image(&engine, "det", 1, 42)).expect("runs")
            })
        })
        .collect();
    for t in threads {
        assert_close(&t.join().expect("thread"), &expected);
    }
    assert_eq!(engine.stats().models[0].workers, 2);
}

/// The adaptive plan (the default): a run that has the engine to itself takes the wide
/// session, runs side by side take the one-thread sessions; the answers are the same either
/// way, and every place in the count is given back (a later lone run is alone again).
#[test]
fn the_adaptive_plan_answers_alike_alone_and_side_by_side() {
    let opts = EngineOptions { queue_capacity: 64, ..Default::default() };
    let plan = opts.session_plan();
    let (_tmp, engine) = engine_with(&[("det", "detector", "yolov8", "tiny/tomato-yolov8.onnx")], opts);
    let engine = Arc::new(engine);
    engine.warm_up().expect("every session warms up");
    let expected = engine.run("det", image(&engine, "det", 1, 42)).expect("runs");
    let alone_runs = |e: &OrtEngine| e.stats().models[0].alone;
    let adaptive = matches!(plan, SessionPlan::Adaptive { .. });
    assert_eq!(alone_runs(&engine), u64::from(adaptive), "{plan:?}: a lone run takes the wide session");
    let threads: Vec<_> = (0..4)
        .map(|_| {
            let engine = Arc::clone(&engine);
            std::thread::spawn(move || {
                (0..4)
                    .map(|_| engine.run("det", image(&engine, "det", 1, 42)).expect("runs"))
                    .collect::<Vec<_>>()
            })
        })
        .collect();
    for t in threads {
        for out in t.join().expect("no thread panicked") {
            assert_close(&out, &expected);
        }
    }
    let before = alone_runs(&engine);
    let again = engine.run("det", image(&engine, "det", 1, 42)).expect("runs");
    assert_close(&again, &expected);
    assert_eq!(alone_runs(&engine), before + u64::from(adaptive), "the count went back to zero");
    let stats = &engine.stats().models[0];
    assert_eq!(stats.workers, plan.sessions());
    assert_eq!(stats.requests, 18);
}

/// Requests refused by a full queue give their place back too.
#[test]
fn refused_requests_give_their_place_back() {
    let opts = EngineOptions { queue_capacity: 1, max_batch: 1, ..Default::default() };
    let adaptive = matches!(opts.session_plan(), SessionPlan::Adaptive { .. });
    let (_tmp, engine) =
        engine_with(&[("seg", "instance_segmenter", "yolov8-seg", "tiny/tomato-seg.onnx")], opts);
    let input = image(&engine, "seg", 1, 5);
    let mut pending = Vec::new();
    let mut overloaded = 0;
    for _ in 0..50 {
        match engine.submit("seg", input.clone()) {
            Ok(p) => pending.push(p),
            Err(EngineError::Overloaded(_)) => overloaded += 1,
            Err(e) => panic!("{e}"),
        }
    }
    assert!(overloaded > 0);
    let answers: Vec<NamedTensors> = pending.into_iter().map(|p| p.wait().expect("completes")).collect();
    let before = engine.stats().models[0].alone;
    let lone = engine.run("seg", input).expect("runs");
    assert_close(&lone, &answers[0]);
    assert_eq!(engine.stats().models[0].alone, before + u64::from(adaptive));
}

#[test]
fn an_engine_started_on_retained_graphs_runs_only_those() {
    let tmp = TempDir::new("retain");
    let text: String = [
        ("det", "detector", "yolov8", "tiny/tomato-yolov8.onnx"),
        ("kpt", "keypoints", "simcc", "tiny/pedicel-simcc.onnx"),
    ]
    .iter()
    .map(|(name, role, format, file)| one_model(name, role, format, &models_dir().join(file), ""))
    .collect();
    write_manifest(tmp.path(), &text);
    let mut repo = Repository::open(tmp.path(), &EngineOptions::default()).expect("opens");
    repo.retain_graphs(|name| name == "kpt");
    let engine = OrtEngine::start(repo).expect("starts");
    engine.warm_up().expect("warm-up");
    let names: Vec<&str> = engine.models().iter().map(|m| m.name.as_str()).collect();
    assert_eq!(names, ["kpt"]);
    assert_eq!(engine.stats().models.len(), 1, "no workers for the dropped graph");
    assert!(engine.run("kpt", image(&engine, "kpt", 1, 5)).is_ok());
    assert!(matches!(engine.run("det", vec![]), Err(EngineError::UnknownModel(_))));
}
