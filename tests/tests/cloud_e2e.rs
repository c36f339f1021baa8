//! Pipeline P4's command through the real binary: `cutpose train-svm` on a CSV and on a
//! folder of images with label masks; the classifier it writes then finds the peduncles
//! of rendered trusses it has not seen.

mod common;

use std::process::Command;

use cutpose_core::cloud::synthetic::{SceneParams, render_trusses};
use cutpose_core::cloud::{CloudParams, ColorClassifier, cloud_cut_poses, points_from_frame};
use cutpose_core::pipeline::Timings;

fn temp_dir(tag: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("cutpose-e2e-cloud-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

fn train(samples: &std::path::Path, out: &std::path::Path) -> std::process::Output {
    Command::new(common::binary())
        .args(["train-svm", samples.to_str().expect("utf-8"), "--out", out.to_str().expect("utf-8")])
        .output()
        .expect("cutpose runs")
}

#[test]
fn train_svm_from_a_csv_separates_red_from_green() {
    let dir = temp_dir("csv");
    let mut csv = String::from("r,g,b,label\n");
    for i in 0..50 {
        csv += &format!("{},{},{},tomato\n{},{},{},other\n", 170 + i, 20 + i / 2, 25, 40 + i, 110 + i, 35);
    }
    std::fs::write(dir.join("samples.csv"), csv).expect("write");
    let out = train(&dir.join("samples.csv"), &dir.join("svm.json"));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let c =
        ColorClassifier::from_json(&std::fs::read(dir.join("svm.json")).expect("json")).expect("classifier");
    assert!(c.is_tomato([0.8, 0.1, 0.1]) && !c.is_tomato([0.2, 0.5, 0.15]), "{c:?}");

    std::fs::write(dir.join("bad.csv"), "r,g,b,label\n300,1,2,1\n").expect("write");
    let out = train(&dir.join("bad.csv"), &dir.join("bad.json"));
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("row 2"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn train_svm_from_images_and_masks_finds_unseen_peduncles() {
    let dir = temp_dir("images");
    let params = SceneParams { width: 480, height: 360, ..SceneParams::default() };
    let scene = render_trusses(&params, 500);
    scene.frame.rgb.save(dir.join("frame.png")).expect("png");
    let (w, h) = (params.width, params.height);
    let mask = image::GrayImage::from_fn(w, h, |x, y| {
        image::Luma([u8::from(scene.tomato_mask[(y * w + x) as usize]) * 255])
    });
    mask.save(dir.join("frame_mask.png")).expect("png");
    let out = train(&dir, &dir.join("svm.json"));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let classifier =
        ColorClassifier::from_json(&std::fs::read(dir.join("svm.json")).expect("json")).expect("classifier");
    let scene = render_trusses(&SceneParams { wall: false, ..params }, 501);
    let points = points_from_frame(&scene.frame, CloudParams::default().depth_range()).expect("points");
    let bunches =
        cloud_cut_poses(&points, &classifier, &CloudParams::default(), &mut Timings::default()).expect("run");
    assert_eq!(bunches.len(), scene.trusses.len());
    for (b, t) in bunches.iter().zip(&scene.trusses) {
        let cut = b.cut.as_ref().expect("a cut");
        assert!(t.distance_to_axis_m(&cut.position) < 0.005);
    }
}
