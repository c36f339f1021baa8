//! Pipeline P3's fruit model and obstacle map on rendered apple scenes
//! (`tests/common/apple_scene.rs`): timing, and with `--accuracy` the accuracy table.
//!
//! `taskset -c 1 target/release/examples/apple_bench` (after `cargo build --release -p
//! cutpose-core --example apple_bench`) times, on one core, in thread CPU time
//! (`CLOCK_THREAD_CPUTIME_ID`: a loaded machine's time slicing does not count) beside wall
//! time, each the median of 9 blocks of repetitions:
//! - the sphere Hough transform on the points of a fruit at 0.3–0.4 m (2 mm voxels, cap
//!   2,000) and on exactly 2,000 of them, and the grasp;
//! - the whole fruit model from the raw mask points, with the default 3 mm voxels and with
//!   voxels fine enough that the Hough transform gets 2,000 points (and that without the
//!   least-squares refinement);
//! - the obstacle octree of a 640×480 frame: the scene's branch and leaf pixels, every pixel
//!   of the scene an obstacle, and every pixel an obstacle with valid depth (the worst case).
//!
//! `-- --accuracy [SCENES]` prints, per distance bin (the seed's 0.3–0.5, 0.5–0.7, 0.7–0.9
//! m) and occlusion (0, 20, 40, 60 %), at 1 % depth noise with holes, the share of fruit
//! with the centre within 1 cm and the approach within 5° (and within the seed's 5 cm and
//! 10°), for the sphere from the Hough transform alone, Hough refined (the default), the
//! algebraic least-squares fit and the RANSAC/LMedS robust fit, all on the same points and
//! followed by the same grasp stage; then the same with heavy mask bleed (8 px dilation).

#[path = "../tests/common/apple_scene.rs"]
mod apple_scene;
#[path = "../tests/common/scene.rs"]
mod scene;

use std::time::Instant;

use apple_scene::{AppleScene, AppleSpec, BRANCH, LEAF};
use cutpose_core::apple::points::{check_points, denoise_by_centroid, points_under_mask, voxel_downsample};
use cutpose_core::apple::{
    AppleParams, ObstacleLabels, OctreeParams, grasp_orientation, model_fruit, obstacle_boxes, on_sphere,
    sphere_hough,
};
use cutpose_core::fusion::{Sphere, SphereFitParams, fit_sphere_algebraic, fit_sphere_robust};
use nalgebra::{Point3, Vector3};
use scene::DepthNoise;

#[derive(Clone, Copy, PartialEq)]
enum Method {
    Hough,
    HoughRefined,
    LeastSquares,
    Ransac,
}

const METHODS: [(Method, &str); 4] = [
    (Method::Hough, "Hough"),
    (Method::HoughRefined, "Hough+refine"),
    (Method::LeastSquares, "least squares"),
    (Method::Ransac, "RANSAC/LMedS"),
];

/// The sphere of `method` on the downsampled points, then the pipeline's grasp stage.
fn fit(method: Method, raw: &[Point3<f64>], params: &AppleParams) -> Option<(Sphere, Vector3<f64>)> {
    let clean = denoise_by_centroid(raw, params);
    check_points(&clean, params).ok()?;
    let sampled = voxel_downsample(&clean, params.voxel_m, params.max_points);
    let sphere = match method {
        Method::Hough => sphere_hough(&sampled, &params.hough_params()).ok()?.sphere,
        Method::HoughRefined => {
            model_fruit(raw, &AppleParams { refine: true, ..params.clone() }).ok()?.sphere
        }
        Method::LeastSquares => fit_sphere_algebraic(&sampled)?,
        Method::Ransac => {
            let p = SphereFitParams {
                radius_min_m: params.radius_min_m,
                radius_max_m: params.radius_max_m,
                ..SphereFitParams::default()
            };
            fit_sphere_robust(&sampled, &p, None)?.sphere
        }
    };
    let pts = on_sphere(raw, &sphere, params.refine_band_frac * sphere.radius_m);
    let g = grasp_orientation(&pts, &sphere, params.grasp_weighting, params.max_angle_rad)?;
    Some((sphere, g.approach))
}

#[derive(Default, Clone, Copy)]
struct Tally {
    n: usize,
    failed: usize,
    centre_1cm: usize,
    angle_5deg: usize,
    both: usize,
    seed_both: usize,
}

impl Tally {
    fn pct(&self, k: usize) -> f64 {
        100.0 * k as f64 / self.n.max(1) as f64
    }
}

fn accuracy(scenes: u64, dilate: usize) {
    let noise = DepthNoise::realsense(1.0);
    let params = AppleParams::default();
    println!("\nmask dilation {dilate} px, 1 % depth noise with holes, {scenes} scenes per cell");
    println!(
        "| distance m | occlusion | method | centre ≤ 1 cm | approach ≤ 5° | both | seed's 5 cm & 10° | no model |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for (lo, hi) in [(0.3, 0.5), (0.5, 0.7), (0.7, 0.9)] {
        for occ in [0.0, 0.2, 0.4, 0.6] {
            let mut tallies = [Tally::default(); 4];
            for s in 0..scenes {
                let spec = AppleSpec {
                    depth_m: (lo, hi),
                    occlusion: occ,
                    full_frame: false,
                    mask_dilate_px: dilate,
                };
                let seed = 10_000 + s + (lo * 1000.0) as u64 * 7919 + (occ * 100.0) as u64 * 104_729;
                let sc = AppleScene::generate(seed, &spec);
                let depth = sc.depth(&noise, seed ^ 0x5eed);
                let raw = points_under_mask(&depth, &sc.camera, sc.mask.iter().copied(), 0.1, 3.0);
                for (k, (m, _)) in METHODS.iter().enumerate() {
                    let t = &mut tallies[k];
                    t.n += 1;
                    match fit(*m, &raw, &params) {
                        None => t.failed += 1,
                        Some((sphere, a)) => {
                            let dc = (sphere.center - sc.truth.center).norm();
                            let da = a.angle(&sc.truth.approach).to_degrees();
                            t.centre_1cm += usize::from(dc <= 0.01);
                            t.angle_5deg += usize::from(da <= 5.0);
                            t.both += usize::from(dc <= 0.01 && da <= 5.0);
                            t.seed_both += usize::from(dc <= 0.05 && da <= 10.0);
                        }
                    }
                }
            }
            for (k, (_, name)) in METHODS.iter().enumerate() {
                let t = tallies[k];
                println!(
                    "| {lo:.1}–{hi:.1} | {:.0} % | {name} | {:.1} % | {:.1} % | {:.1} % | {:.1} % | {:.1} % |",
                    occ * 100.0,
                    t.pct(t.centre_1cm),
                    t.pct(t.angle_5deg),
                    t.pct(t.both),
                    t.pct(t.seed_both),
                    t.pct(t.failed)
                );
            }
        }
    }
}

/// CPU time of this thread, ms (`CLOCK_THREAD_CPUTIME_ID`): unlike wall time, not moved by
/// other processes' turns on the core.
fn thread_cpu_ms() -> f64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::ThreadCPUTime);
    t.tv_sec as f64 * 1e3 + t.tv_nsec as f64 * 1e-6
}

/// Repetition blocks per figure; each figure is the median block.
const BLOCKS: usize = 9;

/// Milliseconds per call of `f`, `(thread CPU, wall)`: the median over [`BLOCKS`] blocks of
/// `reps` calls (after one warm-up call).
fn time_ms<T>(reps: usize, mut f: impl FnMut() -> T) -> (f64, f64) {
    std::hint::black_box(f());
    let (mut cpu, mut wall) = (Vec::with_capacity(BLOCKS), Vec::with_capacity(BLOCKS));
    for _ in 0..BLOCKS {
        let (start, cpu0) = (Instant::now(), thread_cpu_ms());
        for _ in 0..reps {
            std::hint::black_box(f());
        }
        cpu.push((thread_cpu_ms() - cpu0) / reps as f64);
        wall.push(start.elapsed().as_secs_f64() * 1e3 / reps as f64);
    }
    (median(&mut cpu), median(&mut wall))
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Sums of `(thread CPU, wall)` milliseconds over fruit.
#[derive(Default, Clone, Copy)]
struct Sum(f64, f64);

impl Sum {
    fn add(&mut self, t: (f64, f64)) {
        self.0 += t.0;
        self.1 += t.1;
    }
}

/// `n` points of `pts` at an even stride (all of them when fewer).
fn exactly(pts: &[Point3<f64>], n: usize) -> Vec<Point3<f64>> {
    if pts.len() <= n {
        return pts.to_vec();
    }
    (0..n).map(|i| pts[i * pts.len() / n]).collect()
}

/// One benchmark line: `label`, thread CPU and wall milliseconds.
fn line(label: &str, cpu: f64, wall: f64) {
    println!("| {label} | {cpu:.3} | {wall:.3} |");
}

fn bench() {
    let params = AppleParams::default();
    let noise = DepthNoise::realsense(1.0);
    let (mut hough, mut hough2k, mut grasp, mut model, mut model2k, mut model2k_raw) =
        (Sum::default(), Sum::default(), Sum::default(), Sum::default(), Sum::default(), Sum::default());
    let (mut n_pts, mut n_2k, mut n_raw, mut n_model) = (0, 0, 0, 0);
    let fruits = 20u64;
    // The whole model with its voxel grid fine enough that the Hough transform gets its cap
    // of 2,000 points.
    let params2k = AppleParams { voxel_m: 0.0015, ..params.clone() };
    for s in 0..fruits {
        let spec = AppleSpec { depth_m: (0.3, 0.4), occlusion: 0.2 * (s % 3) as f64, ..AppleSpec::default() };
        let sc = AppleScene::generate(77 + s, &spec);
        let depth = sc.depth(&noise, s);
        let raw = points_under_mask(&depth, &sc.camera, sc.mask.iter().copied(), 0.1, 3.0);
        let clean = denoise_by_centroid(&raw, &params);
        // As before: the 2 mm voxel grid, then the stride cap (fewer than 2,000 here).
        let pts = voxel_downsample(&clean, 0.002, 2000);
        // Exactly 2,000 points: a 1 mm voxel grid, then an even stride.
        let pts2k = exactly(&voxel_downsample(&clean, 0.001, usize::MAX), 2000);
        let hp = params.hough_params();
        hough.add(time_ms(10, || sphere_hough(&pts, &hp)));
        hough2k.add(time_ms(10, || sphere_hough(&pts2k, &hp)));
        let sphere = sphere_hough(&pts, &hp).expect("sphere").sphere;
        let on = on_sphere(&raw, &sphere, 0.01);
        grasp.add(time_ms(10, || {
            grasp_orientation(&on, &sphere, params.grasp_weighting, params.max_angle_rad)
        }));
        model.add(time_ms(5, || model_fruit(&raw, &params)));
        model2k.add(time_ms(5, || model_fruit(&raw, &params2k)));
        let unrefined = AppleParams { refine: false, ..params2k.clone() };
        model2k_raw.add(time_ms(5, || model_fruit(&raw, &unrefined)));
        n_pts += pts.len();
        n_2k += pts2k.len();
        n_raw += raw.len();
        n_model += model_fruit(&raw, &params).map_or(0, |m| m.hough.points);
    }
    let k = fruits as f64;
    let avg = |n: usize| n as f64 / k;
    println!("fruit: {fruits} fruit at 0.3–0.4 m, 0–40 % occlusion, 1 % noise; median of {BLOCKS} blocks");
    println!("| stage | thread CPU ms | wall ms |");
    println!("|---|---:|---:|");
    line(
        &format!("sphere Hough, {:.0} points (2 mm voxels, cap 2,000)", avg(n_pts)),
        hough.0 / k,
        hough.1 / k,
    );
    line(&format!("sphere Hough, {:.0} points (exactly 2,000)", avg(n_2k)), hough2k.0 / k, hough2k.1 / k);
    line("grasp (remap + centroid) on the mask's pixels", grasp.0 / k, grasp.1 / k);
    line(
        &format!(
            "whole fruit model, {:.0} mask points, Hough on {:.0} (default 3 mm voxels)",
            avg(n_raw),
            avg(n_model)
        ),
        model.0 / k,
        model.1 / k,
    );
    line(
        &format!("whole fruit model, {:.0} mask points, Hough on 2,000 (1.5 mm voxels)", avg(n_raw)),
        model2k.0 / k,
        model2k.1 / k,
    );
    line("the same without the least-squares refinement", model2k_raw.0 / k, model2k_raw.1 / k);

    let spec = AppleSpec { depth_m: (0.4, 0.6), occlusion: 0.2, full_frame: true, ..AppleSpec::default() };
    let sc = AppleScene::generate(5, &spec);
    let depth = sc.depth(&noise, 1);
    let fruit = Sphere { center: sc.truth.center, radius_m: sc.truth.radius_m };
    let l = ObstacleLabels { labels: &sc.labels, classes: &[BRANCH, LEAF] };
    let op = OctreeParams::default();
    let n_obs = sc.labels.iter().filter(|c| **c == BRANCH || **c == LEAF).count();
    let (cpu, wall) = time_ms(20, || obstacle_boxes(&depth, &sc.camera, &l, &[fruit], &op));
    let boxes = obstacle_boxes(&depth, &sc.camera, &l, &[fruit], &op).len();
    line(&format!("octree, 640×480 frame, {n_obs} branch/leaf pixels ({boxes} boxes)"), cpu, wall);
    let all = vec![BRANCH; sc.labels.len()];
    let l = ObstacleLabels { labels: &all, classes: &[BRANCH] };
    let n_valid = depth.as_slice().iter().filter(|z| **z > 0.0 && **z <= 3.0).count();
    let (cpu, wall) = time_ms(10, || obstacle_boxes(&depth, &sc.camera, &l, &[fruit], &op));
    let boxes = obstacle_boxes(&depth, &sc.camera, &l, &[fruit], &op).len();
    line(
        &format!("octree, 640×480 frame, every pixel an obstacle ({n_valid} with depth, {boxes} boxes)"),
        cpu,
        wall,
    );
    // The worst case proper: every pixel an obstacle with valid depth (a wall at 0.8 m).
    let wall_depth =
        cutpose_core::depth::DepthImage::from_metres(640, 480, vec![0.8; 640 * 480]).expect("size");
    let (cpu, wall) = time_ms(10, || obstacle_boxes(&wall_depth, &sc.camera, &l, &[fruit], &op));
    let boxes = obstacle_boxes(&wall_depth, &sc.camera, &l, &[fruit], &op).len();
    line(
        &format!("octree, 640×480 frame, 307,200 obstacle points (a wall at 0.8 m, {boxes} boxes)"),
        cpu,
        wall,
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(k) = args.iter().position(|a| a == "--accuracy") {
        let scenes = args.get(k + 1).and_then(|s| s.parse().ok()).unwrap_or(40);
        accuracy(scenes, 2);
        accuracy(scenes, 8);
    } else {
        bench();
    }
}
