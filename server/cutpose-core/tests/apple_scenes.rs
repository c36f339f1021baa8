//! Known answers of pipeline P3's fruit model and obstacle map on rendered apple scenes
//! (`tests/common/apple_scene.rs`): centre, radius and approach axis at 0.3–0.7 m under up
//! to 40 % occlusion with 1 % depth noise and holes; reasons for fruit that cannot be
//! modelled; the obstacle boxes against a brute-force count of the branch's points. The full
//! accuracy table (distance bins × occlusion, Hough versus least squares and RANSAC) is
//! `examples/apple_bench.rs -- --accuracy`.

mod common;

use std::collections::HashMap;

use common::apple_scene::{AppleScene, AppleSpec, BRANCH, LEAF};
use common::scene::DepthNoise;
use cutpose_core::apple::points::points_under_mask;
use cutpose_core::apple::{
    AppleParams, FruitReason, ObstacleLabels, OctreeParams, model_fruit, obstacle_boxes,
};
use cutpose_core::fusion::Sphere;

/// Centre error (m) and approach error (°) of one scene, or the reason it failed.
fn errors(scene: &AppleScene, noise: &DepthNoise, seed: u64) -> Result<(f64, f64, f64), FruitReason> {
    let params = AppleParams::default();
    let depth = scene.depth(noise, seed);
    let raw = points_under_mask(
        &depth,
        &scene.camera,
        scene.mask.iter().copied(),
        params.min_depth_m,
        params.max_depth_m,
    );
    let m = model_fruit(&raw, &params)?;
    let t = &scene.truth;
    Ok((
        (m.sphere.center - t.center).norm(),
        (m.sphere.radius_m - t.radius_m).abs(),
        m.grasp.approach.angle(&t.approach).to_degrees(),
    ))
}

#[test]
fn centre_and_approach_within_1_cm_and_5_degrees_at_working_range() {
    let noise = DepthNoise::realsense(1.0);
    let mut good = 0;
    let n = 18u64;
    for s in 0..n {
        let occlusion = [0.0, 0.2, 0.4][(s % 3) as usize];
        let spec = AppleSpec { depth_m: (0.3, 0.7), occlusion, ..AppleSpec::default() };
        let scene = AppleScene::generate(100 + s, &spec);
        let e = errors(&scene, &noise, 7 * s + 1);
        eprintln!("scene {s}: z {:.2} occ {:.2} {:?}", scene.truth.center.z, scene.truth.occlusion, e);
        if let Ok((dc, dr, da)) = e
            && dc < 0.01
            && da < 5.0
            && dr < 0.01
        {
            good += 1;
        }
    }
    assert!(good >= n - 1, "{good} of {n} within 1 cm and 5°");
}

#[test]
fn exact_depth_gives_a_millimetre_and_a_couple_of_degrees() {
    let none = DepthNoise {
        sigma_frac: 0.0,
        hole_edge_prob: 0.0,
        hole_near_edge_prob: 0.0,
        hole_base_prob: 0.0,
        flying_prob: 0.0,
    };
    for s in 0..4 {
        let spec = AppleSpec {
            depth_m: (0.3, 0.9),
            occlusion: 0.1 * s as f64,
            mask_dilate_px: 0,
            ..AppleSpec::default()
        };
        let scene = AppleScene::generate(500 + s, &spec);
        let (dc, dr, da) = errors(&scene, &none, 1).expect("model");
        // The angle keeps a bias of 1–2° on exact data: the rim's pixel-area weights are
        // floored (grasp::Weighting::PixelArea) and the rim's last pixels straddle the edge.
        assert!(dc < 0.001 && dr < 0.001 && da < 2.5, "scene {s}: {dc} {dr} {da}");
    }
}

#[test]
fn unmodellable_fruit_say_why() {
    let params = AppleParams::default();
    let scene = AppleScene::generate(9, &AppleSpec::default());
    let depth = scene.depth(&DepthNoise::realsense(1.0), 3);
    // A mask over pixels without depth (outside the rendered region).
    let far: Vec<(usize, usize)> = (0..20).flat_map(|v| (0..20).map(move |u| (u, v))).collect();
    let raw =
        points_under_mask(&depth, &scene.camera, far.iter().copied(), params.min_depth_m, params.max_depth_m);
    assert_eq!(model_fruit(&raw, &params).expect_err("no depth"), FruitReason::NoDepth);
    // A handful of pixels.
    let few = &scene.mask[scene.mask.len() / 2..scene.mask.len() / 2 + 30];
    let raw =
        points_under_mask(&depth, &scene.camera, few.iter().copied(), params.min_depth_m, params.max_depth_m);
    assert!(matches!(model_fruit(&raw, &params), Err(FruitReason::TooFewPoints { .. })));
    // A radius range the fruit is not in.
    let small = params.clone().with_radius_range(0.01, 0.02).expect("range");
    let raw = points_under_mask(&depth, &scene.camera, scene.mask.iter().copied(), 0.1, 3.0);
    let err = model_fruit(&raw, &small).expect_err("out of range");
    assert!(matches!(err, FruitReason::RadiusOutOfRange { .. } | FruitReason::NoSphere { .. }), "{err:?}");
    assert!(AppleParams::default().with_radius_range(0.05, 0.02).is_err());
    assert!(AppleParams::default().with_radius_range(0.0, 0.02).is_err());
    assert!(AppleParams::default().with_radius_range(0.02, f64::NAN).is_err());
}

#[test]
fn obstacle_boxes_are_the_occupied_branch_leaves_clear_of_the_fruit() {
    let spec = AppleSpec { depth_m: (0.4, 0.6), occlusion: 0.2, full_frame: true, ..AppleSpec::default() };
    let scene = AppleScene::generate(42, &spec);
    let depth = scene.clean_depth();
    let params = OctreeParams::default();
    let labels = ObstacleLabels { labels: &scene.labels, classes: &[BRANCH, LEAF] };
    let fruit = Sphere { center: scene.truth.center, radius_m: scene.truth.radius_m };
    let boxes = obstacle_boxes(&depth, &scene.camera, &labels, &[fruit], &params);
    assert!(!boxes.is_empty(), "the branch makes obstacles");

    // Brute force: count the obstacle points per 5 cm leaf.
    let mut count: HashMap<[i64; 3], usize> = HashMap::new();
    for v in 0..depth.height() {
        for u in 0..depth.width() {
            let l = scene.labels[v * depth.width() + u];
            let Some(z) = depth.get(u as i64, v as i64) else { continue };
            if l == BRANCH || l == LEAF {
                let p = scene.camera.deproject(u as f64, v as f64, f64::from(z));
                *count.entry([p.x, p.y, p.z].map(|c| (c / 0.05).floor() as i64)).or_default() += 1;
            }
        }
    }
    let clear = |k: &[i64; 3]| {
        let (lo, hi) = (k.map(|i| i as f64 * 0.05), k.map(|i| (i + 1) as f64 * 0.05));
        let d: f64 =
            (0..3).map(|a| (lo[a] - fruit.center[a]).max(fruit.center[a] - hi[a]).max(0.0).powi(2)).sum();
        d.sqrt() >= fruit.radius_m + 0.10
    };
    let expected: Vec<_> = count.iter().filter(|(k, n)| **n >= 50 && clear(k)).collect();
    let covered = |k: &[i64; 3]| {
        let c = k.map(|i| (i as f64 + 0.5) * 0.05);
        boxes.iter().any(|b| (0..3).all(|a| b.min[a] < c[a] && c[a] < b.max[a]))
    };
    assert!(expected.iter().all(|(k, _)| covered(k)), "an occupied leaf is missing");
    let in_boxes: usize = boxes.iter().map(|b| b.points).sum();
    assert_eq!(in_boxes, expected.iter().map(|(_, n)| **n).sum::<usize>());
    for b in &boxes {
        let d: f64 = (0..3)
            .map(|a| (b.min[a] - fruit.center[a]).max(fruit.center[a] - b.max[a]).max(0.0).powi(2))
            .sum();
        assert!(d.sqrt() >= fruit.radius_m + 0.10 - 1e-9, "{b:?} too close to the fruit");
    }
}
