//! Known answers of pipeline P5 on a synthetic row (`common::row`): registration within
//! 2 px of the truth, every truss found, plots right, mean radius within 2 %, harvested
//! trusses right against a post-harvest run. The fruit model is a fake engine computing
//! the planted row segmenter's colour rule.

mod common;

use std::collections::BTreeMap;

use common::row::{CLASSES, RowRun, RowSpec, RowWorld, class_logits};
use cutpose_core::engine::{EngineError, NamedTensors, Tensor};
use cutpose_core::formats::{ModelFormat, ModelRole, ModelSpec};
use cutpose_core::frame::Frame;
use cutpose_core::phenotype::assemble::{
    RowParams, RowResult, apply_harvest, assemble_row, correlate_weights,
};
use cutpose_core::phenotype::chain::{
    ChainParams, OffsetSource, RigGeometry, camera_offsets, column_offset, row_layout, vertical_subset,
};
use cutpose_core::phenotype::fruit::FruitRejection;
use cutpose_core::phenotype::image::{ImageAnalysis, ImageParams, RowModels, analyse_batch};
use cutpose_core::phenotype::register::PhaseCorrelator;
use cutpose_core::phenotype::row::{ImageObservations, RowLayout, compose_column};
use cutpose_core::pipeline::Timings;
use cutpose_core::testing::FakeEngine;
use ndarray::Array4;

const KEPT: usize = 3;

fn seg_spec(spec: &RowSpec) -> ModelSpec {
    let mut s = cutpose_core::testing::spec(
        "row-seg",
        ModelRole::SemanticSegmenter,
        ModelFormat::Semantic,
        spec.height as usize,
        spec.width as usize,
    );
    s.class_names = CLASSES.iter().map(|c| c.to_string()).collect();
    s
}

/// The colour rule on an ImageNet-normalised input.
fn colour_model(inputs: &NamedTensors) -> Result<NamedTensors, EngineError> {
    let x = inputs[0].1.as_f32().expect("f32 input");
    let (b, plane) = (x.shape()[0], x.shape()[2] * x.shape()[3]);
    let x = x.as_slice().expect("contiguous");
    let (mean, std) = ([123.675f32, 116.28, 103.53], [58.395f32, 57.12, 57.375]);
    let mut out = vec![0f32; b * 4 * plane];
    for i in 0..b {
        let (src, dst) = (&x[i * 3 * plane..], &mut out[i * 4 * plane..(i + 1) * 4 * plane]);
        for p in 0..plane {
            let c = |k: usize| src[k * plane + p] * std[k] + mean[k];
            for (k, l) in class_logits(c(0), c(1), c(2)).iter().enumerate() {
                dst[k * plane + p] = *l;
            }
        }
    }
    let shape = inputs[0].1.shape();
    let logits = Array4::from_shape_vec((b, 4, shape[2], shape[3]), out).expect("shape");
    Ok(vec![("logits".to_string(), Tensor::F32(logits.into_dyn()))])
}

struct Scored {
    row: RowResult,
    layout: RowLayout,
    rejected: BTreeMap<FruitRejection, usize>,
    registered: usize,
}

fn score_run(spec: &RowSpec, run: &RowRun) -> Scored {
    let engine = FakeEngine::new().with_model("row-seg", colour_model);
    let model = seg_spec(spec);
    let models = RowModels { fruit: &model, ribbons: None };
    let params = ImageParams::default();
    let kept: Vec<_> = run.images.iter().filter(|i| i.camera < KEPT).collect();
    let frames: Vec<Frame> = kept
        .iter()
        .map(|i| Frame::rgbd(i.rgb.clone(), i.depth(spec.width, spec.height), run.camera).expect("frame"))
        .collect();
    let refs: Vec<&Frame> = frames.iter().collect();
    let mut timings = Timings::default();
    let analyses: Vec<ImageAnalysis> =
        analyse_batch(&refs, &models, &params, &engine, &mut timings).expect("analysis");
    let mut rejected = BTreeMap::new();
    for a in &analyses {
        for (k, v) in &a.rejected {
            *rejected.entry(*k).or_insert(0) += v;
        }
    }
    let geometry = RigGeometry {
        camera_heights_mm: spec.heights_mm[..KEPT].to_vec(),
        plant_distance_m: spec.plant_distance_m,
        focal_px: spec.focal_px,
        scale: params.registration_scale(spec.width, spec.height),
    };
    let chain = ChainParams::default();
    let mix = |stop: usize, cam: usize| {
        kept.iter().position(|i| i.stop == stop && i.camera == cam).map(|k| &analyses[k].mix)
    };
    let mut pc = PhaseCorrelator::new();
    let subset: Vec<Vec<_>> =
        vertical_subset(spec.stops, &chain).iter().map(|s| (0..KEPT).map(|c| mix(*s, c)).collect()).collect();
    let (cams, _) = camera_offsets(&mut pc, &subset, &geometry, &chain);
    let (w, h) = (spec.width as usize, spec.height as usize);
    let column =
        |stop: usize| compose_column(&(0..KEPT).map(|c| mix(stop, c)).collect::<Vec<_>>(), &cams, w, h);
    let odometer: Vec<f64> =
        (0..spec.stops).map(|s| kept.iter().find(|i| i.stop == s).expect("stop").name.odometer_mm).collect();
    let mut steps = Vec::new();
    let mut registered = 0;
    let mut previous = column(0);
    for stop in 1..spec.stops {
        let current = column(stop);
        let predicted = geometry.predicted_horizontal(odometer[stop - 1], odometer[stop]);
        let r = column_offset(&mut pc, &previous, &current, predicted, &geometry, &chain);
        registered += usize::from(r.source == OffsetSource::Registered);
        steps.push(r.offset);
        previous = current;
    }
    let layout =
        row_layout(&cams, &steps, params.registration_scale(spec.width, spec.height), f64::from(spec.height));
    let observations: Vec<ImageObservations> = kept
        .iter()
        .zip(&analyses)
        .map(|(i, a)| ImageObservations {
            image: i.stem(),
            column: i.stop,
            slot: i.camera,
            fruit: a.fruit.clone(),
            ribbons: a.ribbons.clone(),
        })
        .collect();
    let row_params = RowParams { ribbon_merge_px: 150.0 * spec.px_per_mm(), ..RowParams::default() };
    Scored { row: assemble_row(&observations, &layout, &row_params), layout, rejected, registered }
}

/// The found truss of each true truss (every fruit of a true truss must be found, in one
/// found truss).
fn truss_matches(
    spec: &RowSpec,
    world: &RowWorld,
    first_stop_mm: f64,
    row: &RowResult,
) -> Vec<Option<usize>> {
    let mut found: Vec<Vec<Option<usize>>> = vec![Vec::new(); world.trusses.len()];
    for f in &world.fruit {
        let (x, y) = spec.to_row_px(first_stop_mm, f.x_mm, f.y_mm);
        let r_px = f.r_mm * spec.px_per_mm();
        let nearest = row
            .fruit
            .iter()
            .min_by(|a, b| (a.x_px - x).hypot(a.y_px - y).total_cmp(&(b.x_px - x).hypot(b.y_px - y)));
        let hit = nearest.filter(|n| (n.x_px - x).hypot(n.y_px - y) < 0.5 * r_px);
        found[f.truss].push(hit.and_then(|n| n.truss));
    }
    found
        .into_iter()
        .map(|ids| {
            let first = ids.first().copied().flatten();
            (first.is_some() && ids.iter().all(|i| *i == first)).then_some(first).flatten()
        })
        .collect()
}

#[test]
fn synthetic_row_known_answers() {
    let spec = RowSpec::default();
    let world = spec.world();
    let run = spec.render(&world, false, 5);
    let scored = score_run(&spec, &run);
    let s = spec.px_per_mm();

    // Registration: camera offsets (vertical, median over the subset) and columns.
    for slot in 1..KEPT {
        let (tx, ty) = spec.camera_offset_px(slot);
        let o = scored.layout.camera_offsets[slot];
        assert!((o.dx - tx).abs() < 2.0 && (o.dy - ty).abs() < 2.0, "camera {slot}: {o:?} vs ({tx}, {ty})");
    }
    assert_eq!(scored.registered, spec.stops - 1, "every column registered");
    for (c, o) in scored.layout.column_offsets.iter().enumerate() {
        let truth = (run.stop_mm[c] - run.stop_mm[0]) * s;
        eprintln!("column {c}: error ({:.2}, {:.2}) px", o.dx - truth, o.dy);
        assert!((o.dx - truth).abs() < 2.0 && o.dy.abs() < 2.0, "column {c}: {o:?} vs {truth}");
    }

    // The row behind is dropped by the depth gate.
    assert!(scored.rejected.get(&FruitRejection::NotFrontRow).copied().unwrap_or(0) >= world.back_row.len());

    // Every truss found, one found truss per true truss, no extra.
    let matches = truss_matches(&spec, &world, run.stop_mm[0], &scored.row);
    assert!(matches.iter().all(Option::is_some), "trusses matched: {matches:?}");
    let mut ids: Vec<usize> = matches.iter().flatten().copied().collect();
    ids.sort_unstable();
    ids.dedup();
    assert_eq!(ids.len(), world.trusses.len());
    assert_eq!(scored.row.trusses.len(), world.trusses.len(), "no spurious trusses");
    assert_eq!(scored.row.fruit.len(), world.fruit.len(), "one row fruit per true fruit");

    // Plots: two ribbons, trusses in the right plots, mean radius within 2 %.
    assert_eq!(scored.row.ribbons.len(), 2);
    assert_eq!(scored.row.ribbons[0].class, "ribbon-blue");
    for (t, m) in world.trusses.iter().zip(&matches) {
        let found = &scored.row.trusses[m.expect("matched")];
        assert_eq!(found.plot, t.plot);
    }
    for plot in 0..3 {
        let truth: Vec<f64> =
            world.fruit.iter().filter(|f| world.trusses[f.truss].plot == plot).map(|f| f.r_mm).collect();
        let true_mean = truth.iter().sum::<f64>() / truth.len() as f64;
        let stats = &scored.row.plots[plot];
        assert_eq!(stats.fruit, truth.len(), "plot {plot} fruit");
        let mean = stats.mean_radius_mm.expect("mean");
        eprintln!("plot {plot}: mean radius {mean:.2} mm, truth {true_mean:.2} mm");
        assert!((mean - true_mean).abs() / true_mean < 0.02, "plot {plot}: {mean} vs {true_mean}");
    }

    // Post-harvest run: started 30 mm further along, other jitter.
    let post_spec = RowSpec { start_mm: 30.0, ..spec.clone() };
    let post_run = post_spec.render(&world, true, 9);
    let post = score_run(&post_spec, &post_run);
    let mut pre = scored.row;
    let alignment = apply_harvest(&mut pre, &post.row, &RowParams::default());
    assert!(alignment.by_ribbons);
    for (t, m) in world.trusses.iter().zip(&matches) {
        let found = &pre.trusses[m.expect("matched")];
        assert_eq!(found.harvested, Some(t.harvested), "truss {found:?}");
    }
    let harvested_fruit: usize = pre.plots.iter().filter_map(|p| p.harvested_fruit).sum();
    let true_harvested = world.fruit.iter().filter(|f| world.trusses[f.truss].harvested).count();
    assert_eq!(harvested_fruit, true_harvested);

    // Weights correlate with the plot radius by construction (heavier fruit, larger radius).
    let weights: BTreeMap<usize, f64> = (0..3).map(|p| (p, 0.004 * spec.plot_radius_mm[p].powi(3))).collect();
    let c = correlate_weights(&mut pre.plots, &weights).expect("three plots with harvested fruit");
    assert!(c.r > 0.9, "{c:?}");
}
