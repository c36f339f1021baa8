//! Benchmark and accuracy sweep of pipeline P4 on rendered trusses
//! (`cargo run --release -p cutpose-core --example cloud_bench`).
//!
//! Speed: one thread, from points (already in memory) to cut poses, at 10k–1M points: the
//! same three-truss scene rendered at growing resolution (the focal length grows with the
//! width, so the scene is the same, sampled more densely). Median of `RUNS` runs after a
//! warm-up, of wall-clock and of thread CPU time (which other processes on a shared machine
//! move least); the stage columns are wall-clock means. `--widths W,W,…` picks the image widths (default
//! 118 to 1165 px: about 10k, 20k, 55k, 126k, 380k and 1M points). Accuracy: `--accuracy N` runs N scenes (3 trusses each) at 640×480 and prints
//! the share of cut points within 5 mm of the peduncle axis, the bunch order and the
//! direction error.
//!
//! `--write-demo [ROOT]` (ROOT: the repository, by default this checkout) writes the demo
//! cloud `examples/cloud/truss.ply` (binary little endian), its truth
//! `examples/cloud/truth.json` (the `cutpose score --gt` format); deterministic (seeded
//! scenes). The demo repository's classifier is not written here: `models/generate.py`
//! makes it (and `--check` proves it reproduces). The speed and accuracy runs train their
//! own on the labelled pixels of another scene.

use std::time::Instant;

use cutpose_core::cloud::eval::{BunchTruth, CloudTruth};
use cutpose_core::cloud::synthetic::{SceneParams, colour_samples, render_trusses};
use cutpose_core::cloud::voxel::voxelise;
use cutpose_core::cloud::{
    CloudParams, ColorClassifier, PointXyzRgb, TrainParams, cloud_cut_poses, points_from_frame,
    train_linear_svm,
};
use cutpose_core::pipeline::Timings;

const RUNS: usize = 31;

fn classifier() -> ColorClassifier {
    let scene = render_trusses(&SceneParams::default(), 1000);
    train_linear_svm(&colour_samples(&scene, 3), &TrainParams::default()).expect("train").0
}

fn points_at(width: u32, seed: u64) -> Vec<PointXyzRgb> {
    let height = width * 3 / 4;
    let p =
        SceneParams { width, height, focal_px: 600.0 * f64::from(width) / 640.0, ..SceneParams::default() };
    let scene = render_trusses(&p, seed);
    points_from_frame(&scene.frame, CloudParams::default().depth_range()).expect("points")
}

/// CPU time of this thread, ms: unlike wall time, not moved by other processes' turns on
/// the core.
fn thread_cpu_ms() -> f64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::ThreadCPUTime);
    t.tv_sec as f64 * 1e3 + t.tv_nsec as f64 * 1e-6
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn speed(classifier: &ColorClassifier, widths: &[u32]) {
    let params = CloudParams::default();
    println!(
        "| points | voxels sparse / dense | median ms | CPU ms | CPU ms per 100k points | voxelise | classify | regions | layers | bunches cut |"
    );
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for &width in widths {
        let points = points_at(width, 7);
        let frame = params.layer_frame().expect("frame");
        let grids = voxelise(&points, &frame, params.sparse_voxel_m, params.dense_voxel_m);
        let voxels = format!("{} / {}", grids.sparse.len(), grids.dense.len());
        drop(grids);
        let (mut wall, mut cpu) = (Vec::with_capacity(RUNS), Vec::with_capacity(RUNS));
        let mut stages = Timings::default();
        let mut cut = 0;
        for run in 0..=RUNS {
            let mut t = Timings::default();
            let (start, cpu_start) = (Instant::now(), thread_cpu_ms());
            let out = cloud_cut_poses(&points, classifier, &params, &mut t).expect("run");
            let (ms, cpu_ms) = (start.elapsed().as_secs_f64() * 1e3, thread_cpu_ms() - cpu_start);
            cut = out.iter().filter(|b| b.cut.is_ok()).count();
            drop(out);
            if run > 0 {
                wall.push(ms);
                cpu.push(cpu_ms);
                stages.merge(&t);
            }
        }
        let (wall, cpu) = (median(&mut wall), median(&mut cpu));
        let per = |s: &str| stages.total_of(s) / RUNS as f64;
        println!(
            "| {} | {voxels} | {wall:.2} | {cpu:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {cut} |",
            points.len(),
            cpu / points.len() as f64 * 1e5,
            per("voxelise"),
            per("classify"),
            per("regions"),
            per("layers")
        );
    }
}

fn accuracy(classifier: &ColorClassifier, scenes: u64) {
    let params = CloudParams::default();
    let (mut seen, mut hidden, mut within, mut order_right, mut no_cut) = (0, 0, 0, 0, 0);
    let mut errors_mm = Vec::new();
    let mut angles = Vec::new();
    for seed in 0..scenes {
        let scene = render_trusses(&SceneParams::default(), 10_000 + seed);
        let points = points_from_frame(&scene.frame, params.depth_range()).expect("points");
        let out = cloud_cut_poses(&points, classifier, &params, &mut Timings::default()).expect("run");
        let order = out.len() == scene.trusses.len()
            && out.iter().zip(&scene.trusses).all(|(b, t)| {
                t.fruit_centres.iter().map(|c| (c - b.centroid).norm()).fold(f64::MAX, f64::min) < 0.08
            });
        order_right += usize::from(order);
        for (b, t) in out.iter().zip(&scene.trusses) {
            if t.peduncle_visible < 0.5 {
                hidden += 1;
                continue;
            }
            seen += 1;
            match &b.cut {
                Ok(c) => {
                    let d = t.distance_to_axis_m(&c.position);
                    within += usize::from(d <= 0.005);
                    errors_mm.push(d * 1e3);
                    let truth = (t.peduncle_top - t.peduncle_bottom).normalize();
                    angles.push(c.direction.dot(&truth).clamp(-1.0, 1.0).acos().to_degrees());
                }
                Err(_) => no_cut += 1,
            }
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    };
    let p95 = |v: &Vec<f64>| v.get(v.len() * 95 / 100).copied().unwrap_or(f64::NAN);
    println!(
        "scenes {scenes}: bunch order right in {order_right}; peduncles seen {seen} (hidden by leaves {hidden})"
    );
    println!(
        "cut within 5 mm of the axis: {within}/{seen} = {:.1} %; no cut {no_cut}; distance median {:.2} mm, p95 {:.2} mm",
        100.0 * within as f64 / seen.max(1) as f64,
        median(&mut errors_mm),
        p95(&errors_mm)
    );
    println!("direction error median {:.1}°, p95 {:.1}°", median(&mut angles), p95(&angles));
}

fn write_demo(root: &std::path::Path) {
    // A small demo: 480×360 at f = 450 px (a D435's field of view), no wall (≈ 40k points,
    // about 600 kB), the resolution of the suite's accuracy subset.
    let demo =
        SceneParams { width: 480, height: 360, focal_px: 450.0, wall: false, ..SceneParams::default() };
    let scene = render_trusses(&demo, 42);
    let points = points_from_frame(&scene.frame, CloudParams::default().depth_range()).expect("points");
    let mut ply = format!(
        "ply\nformat binary_little_endian 1.0\ncomment cutpose demo: three rendered trusses (cloud_bench --write-demo)\n\
element vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\n\
property uchar blue\nend_header\n",
        points.len()
    )
    .into_bytes();
    for p in &points {
        for v in p.xyz_m {
            ply.extend_from_slice(&v.to_le_bytes());
        }
        ply.extend_from_slice(&p.rgb);
    }
    let examples = root.join("examples/cloud");
    std::fs::create_dir_all(&examples).expect("mkdir");
    std::fs::write(examples.join("truss.ply"), ply).expect("write ply");
    let round = |p: &nalgebra::Point3<f64>| p.coords.map(|v| (v * 1e6).round() / 1e6).into();
    let bunches = scene
        .trusses
        .iter()
        .map(|t| BunchTruth {
            peduncle: [round(&t.peduncle_bottom), round(&t.peduncle_top)],
            peduncle_visible: (t.peduncle_visible * 1e3).round() / 1e3,
        })
        .collect();
    let truth = CloudTruth { frames: [("truss.ply".to_string(), bunches)].into() };
    let json = serde_json::to_string_pretty(&truth).expect("json") + "\n";
    std::fs::write(examples.join("truth.json"), json).expect("write truth");
    println!("wrote {} points to {} and its truth", points.len(), examples.display());
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(k) = args.iter().position(|a| a == "--write-demo") {
        let here = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        write_demo(&args.get(k + 1).map_or(here, std::path::PathBuf::from));
        return;
    }
    let classifier = classifier();
    if let Some(k) = args.iter().position(|a| a == "--accuracy") {
        accuracy(&classifier, args.get(k + 1).and_then(|s| s.parse().ok()).unwrap_or(100));
        return;
    }
    let widths = match args.iter().position(|a| a == "--widths") {
        Some(k) => {
            args.get(k + 1).map_or(Vec::new(), |s| s.split(',').filter_map(|w| w.parse().ok()).collect())
        }
        None => vec![118, 170, 273, 414, 720, 1165],
    };
    speed(&classifier, &widths);
}
