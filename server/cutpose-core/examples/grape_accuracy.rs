//! Accuracy of the grape cut points on rendered vineyard scenes (`grape::vineyard`): for
//! each scene kind, how many visible stems get a `segmented` point on the stem (within the
//! stem radius + 3 mm of its axis), the median distance to the stem axis, the methods used,
//! and how many hidden stems get a `segmented` answer (there should be none).
//!
//! `cargo run -p cutpose-core --example grape_accuracy [-- SEEDS_PER_KIND [KIND]]` (default
//! 30 seeds of every kind; KIND one of `visible`, `wide-shoulder`, `leaf-hides-stem`,
//! `close-stems`). Misses go to stderr with their error's components.
//! The figures do not depend on the build profile; release only makes it faster.

use cutpose_core::grape::synthetic::{ColourSegmenter, planted_spec};
use cutpose_core::grape::vineyard::{VineScene, VineSceneKind};
use cutpose_core::grape::{GrapeMethod, GrapeParams, grape_cut_points};
use cutpose_core::pipeline::Timings;

#[derive(Default)]
struct Tally {
    visible: usize,
    visible_on_stem_segmented: usize,
    hidden: usize,
    hidden_segmented: usize,
    distances_mm: Vec<f64>,
    methods: [usize; 3],
    none: usize,
}

impl Tally {
    fn add(&mut self, other: &Tally) {
        self.visible += other.visible;
        self.visible_on_stem_segmented += other.visible_on_stem_segmented;
        self.hidden += other.hidden;
        self.hidden_segmented += other.hidden_segmented;
        self.distances_mm.extend(&other.distances_mm);
        for (a, b) in self.methods.iter_mut().zip(other.methods) {
            *a += b;
        }
        self.none += other.none;
    }

    fn row(&mut self, name: &str) {
        self.distances_mm.sort_by(f64::total_cmp);
        let median = match self.distances_mm.len() {
            0 => f64::NAN,
            n => self.distances_mm[n / 2],
        };
        let pct = |a: usize, b: usize| if b == 0 { f64::NAN } else { 100.0 * a as f64 / b as f64 };
        println!(
            "| {name} | {}/{} ({:.1} %) | {:.1} mm | {}/{} | {} / {} / {} / {} |",
            self.visible_on_stem_segmented,
            self.visible,
            pct(self.visible_on_stem_segmented, self.visible),
            median,
            self.hidden_segmented,
            self.hidden,
            self.methods[0],
            self.methods[1],
            self.methods[2],
            self.none,
        );
    }
}

fn main() {
    let seeds: u64 = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(30);
    let mut spec = planted_spec("grape-stem-semantic", 8);
    // Label cells of about 1.5 image pixels on these ROIs (the 128×128 demo model's 6 px
    // cells are wider than the 2–4 mm stems at 0.5 m).
    spec.input_h = 512;
    spec.input_w = 512;
    let engine = ColourSegmenter::new();
    let params = GrapeParams::default();
    println!(
        "{seeds} scenes per kind (seeds 1000..{}), visible-stem distances over all methods",
        1000 + seeds
    );
    println!(
        "| scenes | visible stems: segmented on the stem | median distance to the stem axis | hidden stems answered segmented | methods seg / g&b / grape-only / none |"
    );
    println!("|---|---|---|---|---|");
    let mut total = Tally::default();
    let only = std::env::args().nth(2);
    for kind in VineSceneKind::ALL.into_iter().filter(|k| only.as_deref().is_none_or(|o| o == k.name())) {
        let mut t = Tally::default();
        for seed in 1000..1000 + seeds {
            let scene = VineScene::render(kind, seed);
            let (dets, idx) = scene.detections();
            let results =
                match grape_cut_points(&scene.frame, &dets, &spec, &engine, &params, &mut Timings::default())
                {
                    Ok(r) => r,
                    Err(e) => {
                        eprintln!("pipeline failed on {} seed {seed}: {e}", kind.name());
                        std::process::exit(1);
                    }
                };
            for (r, &i) in results.iter().zip(&idx) {
                let truth = &scene.clusters[i];
                match r.method {
                    Some(m) => {
                        t.methods[GrapeMethod::BY_PRIORITY.iter().position(|x| *x == m).unwrap_or(2)] += 1
                    }
                    None => t.none += 1,
                }
                let segmented = r.method == Some(GrapeMethod::Segmented);
                if truth.stem_hidden {
                    t.hidden += 1;
                    t.hidden_segmented += usize::from(segmented);
                } else {
                    t.visible += 1;
                    if let Some(p) = r.cut_point {
                        t.distances_mm.push(truth.stem_axis_distance_m(&p) * 1e3);
                        let hit = segmented && truth.on_stem(&p);
                        t.visible_on_stem_segmented += usize::from(hit);
                        if !hit {
                            // Misses go to stderr with the error's components (camera frame).
                            let ab = truth.stem_top - truth.stem_bottom;
                            let s = ((p - truth.stem_bottom).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
                            let e = (p - (truth.stem_bottom + ab * s)) * 1e3;
                            eprintln!(
                                "miss {} seed {seed} cluster {i}: {:?} {:.1} mm off (x {:+.1}, y {:+.1}, z {:+.1}; along {s:.2}; radius {:.1} mm) {:?}",
                                kind.name(),
                                r.method,
                                e.norm(),
                                e.x,
                                e.y,
                                e.z,
                                truth.stem_radius_m * 1e3,
                                r.target.reason
                            );
                        }
                    }
                }
            }
        }
        t.row(kind.name());
        total.add(&t);
    }
    total.row("all");
}
