//! Pipeline P4 through the real binary: `cutpose train-svm` on a CSV and on a folder of
//! images with label masks (the classifier it writes then finds the peduncles of rendered
//! trusses it has not seen); `options.pipeline = "tomato-cloud"` over HTTP (a `cloud` part,
//! PLY and PCD, and an RGB-D frame) and gRPC (cloud bytes, unary and stream) from a
//! repository holding only the colour classifier; `cutpose score --pipeline tomato-cloud`
//! over a folder of clouds and frames with `--gt`; and malformed clouds refused with 4xx.
//!
//! Known answers: the demo cloud `examples/cloud/truss.ply` and its truth
//! (`examples/cloud/truth.json`, written with it by `cloud_bench --write-demo`), and scenes
//! rendered here: every cut point within 5 mm of its peduncle's axis, bunches nearest first.

mod common;

use std::process::Command;

use common::{Server, classifier_only_repo, post_frame, root};
use cutpose::grpc::pb::cutpose as v1;
use cutpose_core::cloud::eval::{BunchTruth, CloudTruth};
use cutpose_core::cloud::synthetic::{SceneParams, TrussScene, render_trusses};
use cutpose_core::cloud::{CloudParams, ColorClassifier, cloud_cut_poses, points_from_frame, read_cloud};
use cutpose_core::pipeline::Timings;
use tonic::Code;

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

/// The demo classifier (`models/generate.py` trains it, in Python, on the samples it writes
/// beside it) is what `cutpose train-svm` makes of those samples: the same solver.
#[test]
fn train_svm_on_the_committed_samples_gives_the_demo_classifier() {
    let dir = temp_dir("demo-svm");
    let samples = root().join("models/classifier/tomato-color-samples.csv");
    let out = train(&samples, &dir.join("svm.json"));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let ours = ColorClassifier::from_json(&std::fs::read(dir.join("svm.json")).expect("json")).expect("ours");
    let demo = ColorClassifier::from_json(
        &std::fs::read(root().join("models/classifier/tomato-color-svm.json")).expect("demo"),
    )
    .expect("demo classifier");
    let (a, b) =
        ([ours.weights.as_slice(), &[ours.bias]].concat(), [demo.weights.as_slice(), &[demo.bias]].concat());
    let norm = b.iter().map(|v| v * v).sum::<f64>().sqrt();
    let gap = a.iter().zip(&b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>().sqrt();
    assert!(gap <= 0.02 * norm, "train-svm {ours:?} vs the committed {demo:?}");
    let csv = std::fs::read_to_string(&samples).expect("samples");
    for row in csv.lines().skip(1) {
        let f: Vec<&str> = row.split(',').collect();
        let rgb = [0, 1, 2].map(|k| f[k].parse::<f32>().expect("channel") / 255.0);
        assert_eq!(ours.is_tomato(rgb), demo.is_tomato(rgb), "{row}");
        assert_eq!(demo.is_tomato(rgb), f[3] == "tomato", "{row}");
    }
}

#[test]
fn train_svm_from_images_and_masks_finds_unseen_peduncles() {
    let dir = temp_dir("images");
    let params = SceneParams { width: 480, height: 360, ..SceneParams::default() };
    let scene = render_trusses(&params, 500);
    scene.frame.rgb().save(dir.join("frame.png")).expect("png");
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

fn demo_cloud() -> Vec<u8> {
    std::fs::read(root().join("examples/cloud/truss.ply")).expect("demo cloud")
}

fn demo_truth() -> Vec<BunchTruth> {
    let text = std::fs::read(root().join("examples/cloud/truth.json")).expect("demo truth");
    let mut truth: CloudTruth = serde_json::from_slice(&text).expect("truth");
    truth.frames.remove("truss.ply").expect("truss.ply")
}

/// The same points as a binary PCD with a packed `rgb` (PCL's layout).
fn as_binary_pcd(ply: &[u8]) -> Vec<u8> {
    let points = read_cloud(ply, 1 << 24).expect("the demo cloud reads");
    let mut out = format!(
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F U\n\
         COUNT 1 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n",
        n = points.len()
    )
    .into_bytes();
    for p in &points {
        p.xyz_m.iter().for_each(|v| out.extend_from_slice(&v.to_le_bytes()));
        let [r, g, b] = p.rgb.map(u32::from);
        out.extend_from_slice(&(r << 16 | g << 8 | b).to_le_bytes());
    }
    out
}

fn truth_of(scene: &TrussScene) -> Vec<BunchTruth> {
    scene
        .trusses
        .iter()
        .map(|t| BunchTruth {
            peduncle: [t.peduncle_bottom.coords.into(), t.peduncle_top.coords.into()],
            peduncle_visible: t.peduncle_visible,
        })
        .collect()
}

/// A rendered RGB-D frame: colour PNG, 16-bit depth PNG (mm), camera JSON, and its truth.
fn rendered_frame(seed: u64) -> (Vec<u8>, Vec<u8>, Vec<u8>, Vec<BunchTruth>) {
    let scene =
        render_trusses(&SceneParams { width: 480, height: 360, wall: false, ..SceneParams::default() }, seed);
    let depth = scene.frame.depth().expect("depth");
    let mm: Vec<u16> =
        depth.as_slice().iter().map(|&z| (z * 1000.0).round().clamp(0.0, 65535.0) as u16).collect();
    let depth_png = image::ImageBuffer::<image::Luma<u16>, _>::from_raw(480, 360, mm).expect("depth image");
    let c = scene.frame.camera().expect("camera");
    let camera = format!(
        r#"{{"fx": {}, "fy": {}, "cx": {}, "cy": {}, "depth_scale": 0.001}}"#,
        c.fx, c.fy, c.cx, c.cy
    );
    (
        common::png(image::DynamicImage::ImageRgb8(scene.frame.rgb().clone())),
        common::png(image::DynamicImage::ImageLuma16(depth_png)),
        camera.into_bytes(),
        truth_of(&scene),
    )
}

fn position(t: &serde_json::Value) -> [f64; 3] {
    [0, 1, 2].map(|i| t["cut_pose"]["position"][i].as_f64().unwrap_or(f64::NAN))
}

/// One target per bunch, nearest first, each peduncle in view cut within 5 mm of its axis.
fn assert_known_answer(json: &serde_json::Value, truth: &[BunchTruth]) {
    let targets = json["targets"].as_array().expect("targets");
    assert_eq!(targets.len(), truth.len(), "{json}");
    for (i, (t, b)) in targets.iter().zip(truth).enumerate() {
        assert_eq!(t["class"], "tomato-bunch");
        if b.peduncle_visible < 0.5 {
            continue;
        }
        assert_eq!(t["cut_pose"]["method"], "cloud-energy", "bunch {i}: {t}");
        let d = b.distance_m(&position(t));
        assert!(d < 0.005, "bunch {i}: cut {:?} is {:.1} mm from the axis", position(t), d * 1e3);
        for key in ["voxel_count", "layer", "energy", "runner_up_energy"] {
            assert!(t["extra"].get(key).is_some(), "bunch {i}: no extra.{key}: {t}");
        }
    }
    let distance = |t: &serde_json::Value| {
        let p = position(t);
        (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt()
    };
    assert!(targets.windows(2).all(|w| distance(&w[0]) <= distance(&w[1])), "nearest first: {json}");
}

#[test]
fn tomato_cloud_over_http_from_a_cloud_part_and_an_rgbd_frame() {
    let repo = classifier_only_repo("http");
    let server = Server::start(&repo, &["--max-body-mib", "1"]);
    let ply = demo_cloud();
    let options: &[u8] = br#"{"pipeline": "tomato-cloud"}"#;
    let (status, json) = post_frame(&server, &[("cloud", &ply), ("options", options)]);
    assert_eq!(status, 200, "{json}");
    assert_eq!(json["pipeline"], "tomato-cloud");
    assert_eq!(json["models"]["color_classifier"], "svm");
    assert_known_answer(&json, &demo_truth());

    // The same points as PCD, without naming the pipeline (a bare cloud implies it), with
    // the defaults spelled out as typed options: the same answer.
    let pcd = as_binary_pcd(&ply);
    let spelled = br#"{"cloud": {"up": [0, -1, 0], "end_effector_m": [0, 0, 0], "sparse_voxel_m": 0.01,
        "dense_voxel_m": 0.004, "lambda_per_m": 10, "gamma": 4}}"#;
    let (status, again) = post_frame(&server, &[("cloud", &pcd), ("options", spelled)]);
    assert_eq!(status, 200, "{again}");
    assert_eq!(again["targets"], json["targets"]);

    // An end effector far to the right reverses which bunch is nearest.
    let right = br#"{"cloud": {"end_effector_m": [2.0, 0, 0.6]}}"#;
    let (status, moved) = post_frame(&server, &[("cloud", &ply), ("options", right)]);
    assert_eq!(status, 200, "{moved}");
    assert!(position(&moved["targets"][0])[0] > position(&moved["targets"][2])[0], "{moved}");

    // An RGB-D frame, deprojected to points.
    let (rgb, depth, camera, truth) = rendered_frame(501);
    let (status, json) =
        post_frame(&server, &[("rgb", &rgb), ("depth", &depth), ("camera", &camera), ("options", options)]);
    assert_eq!(status, 200, "{json}");
    assert_eq!(json["image_size"], serde_json::json!([480, 360]));
    assert_known_answer(&json, &truth);
    assert!(json["targets"][0]["bbox"][2].as_f64().unwrap_or(0.0) > 0.0, "a frame gives image boxes");
}

/// What is sent, its parts, the status and a word of the error.
type BadCase = (&'static str, Vec<(&'static str, Vec<u8>)>, u16, &'static str);

#[test]
fn malformed_clouds_and_options_are_refused_with_4xx() {
    let repo = classifier_only_repo("bad");
    let server = Server::start(&repo, &["--max-body-mib", "1"]);
    let ply = demo_cloud();
    let header_end = ply.windows(11).position(|w| w == b"end_header\n").expect("header") + 11;
    let options: &[u8] = br#"{"pipeline": "tomato-cloud"}"#;
    let mut padded = ply.clone();
    padded.resize(1536 * 1024, 0);
    let count_lie =
        String::from_utf8_lossy(&ply[..header_end]).replace("element vertex ", "element vertex 9");
    let missing_z = String::from_utf8_lossy(&ply[..header_end]).replace("property float z\n", "");
    let cases: Vec<BadCase> = vec![
        ("truncated body", vec![("cloud", ply[..header_end + 1000].to_vec())], 400, "truncated"),
        (
            "more points declared",
            vec![("cloud", [count_lie.as_bytes(), &ply[header_end..]].concat())],
            400,
            "PLY",
        ),
        ("no z", vec![("cloud", [missing_z.as_bytes(), &ply[header_end..]].concat())], 400, "missing field"),
        ("not a cloud", vec![("cloud", b"hello, world".to_vec())], 415, "neither PLY"),
        ("empty", vec![("cloud", Vec::new())], 415, "neither PLY"),
        ("over the body limit", vec![("cloud", padded)], 413, ""),
        ("cloud and rgb", vec![("cloud", ply.clone()), ("rgb", b"x".to_vec())], 400, "not both"),
        (
            "bad voxel sizes",
            vec![("cloud", ply.clone()), ("options", br#"{"cloud": {"dense_voxel_m": 0.05}}"#.to_vec())],
            422,
            "dense",
        ),
        (
            "zero up",
            vec![("cloud", ply.clone()), ("options", br#"{"cloud": {"up": [0, 0, 0]}}"#.to_vec())],
            422,
            "up",
        ),
        (
            "unknown cloud option",
            vec![("cloud", ply.clone()), ("options", br#"{"cloud": {"lambda": 3}}"#.to_vec())],
            422,
            "lambda",
        ),
        (
            "cloud for another pipeline",
            vec![("cloud", ply.clone()), ("options", br#"{"pipeline": "tomato"}"#.to_vec())],
            404,
            "tomato",
        ),
        (
            "rgb without depth",
            vec![("rgb", common::png(image::DynamicImage::new_rgb8(8, 8))), ("options", options.to_vec())],
            422,
            "depth",
        ),
    ];
    for (what, parts, want, needle) in cases {
        let parts: Vec<(&str, &[u8])> = parts.iter().map(|(n, b)| (*n, b.as_slice())).collect();
        let (status, json) = post_frame(&server, &parts);
        assert_eq!(status, want, "{what}: {json}");
        assert!(json["error"].as_str().is_some_and(|e| e.contains(needle)), "{what}: {json}");
    }
    // Still serving.
    let (status, _) = post_frame(&server, &[("cloud", &ply)]);
    assert_eq!(status, 200);
}

#[tokio::test(flavor = "multi_thread")]
async fn tomato_cloud_over_grpc_unary_and_stream() {
    let repo = classifier_only_repo("grpc");
    let server = tokio::task::spawn_blocking(move || Server::start(&repo, &[])).await.expect("start");
    let mut client = v1::cut_pose_service_client::CutPoseServiceClient::connect(server.grpc.clone())
        .await
        .expect("connect");
    let ply = demo_cloud();
    let request = |cloud: Vec<u8>| v1::FrameRequest {
        cloud,
        options: Some(v1::FrameOptions {
            pipeline: Some("tomato-cloud".into()),
            cloud: Some(v1::CloudOptions {
                gamma: Some(4.0),
                up: vec![0.0, -1.0, 0.0],
                ..Default::default()
            }),
            ..Default::default()
        }),
        ..Default::default()
    };
    let resp = client.detect_cut_poses(request(ply.clone())).await.expect("unary").into_inner();
    let truth = demo_truth();
    assert_eq!(resp.targets.len(), truth.len());
    for (t, b) in resp.targets.iter().zip(&truth) {
        let pose = t.cut_pose.as_ref().expect("a cut pose");
        assert_eq!(pose.method, "cloud-energy");
        let p = [pose.position[0], pose.position[1], pose.position[2]];
        assert!(b.distance_m(&p) < 0.005, "{p:?}");
    }

    let bad = client.detect_cut_poses(request(ply[..400].to_vec())).await.expect_err("truncated");
    assert_eq!(bad.code(), Code::InvalidArgument, "{bad:?}");
    assert!(bad.message().contains("part 'cloud'"), "{bad:?}");
    let mut wrong = request(ply.clone());
    if let Some(o) = wrong.options.as_mut() {
        o.cloud = Some(v1::CloudOptions { up: vec![1.0, 2.0], ..Default::default() });
    }
    let bad = client.detect_cut_poses(wrong).await.expect_err("two values for up");
    assert_eq!(bad.code(), Code::InvalidArgument, "{bad:?}");

    let frames: Vec<v1::StreamFrame> = (0..3)
        .map(|i| v1::StreamFrame { frame: Some(request(ply.clone())), frame_id: i, tracker: None })
        .collect();
    let mut stream = client.stream_cut_poses(tokio_stream::iter(frames)).await.expect("stream").into_inner();
    let mut answered = 0;
    while let Some(r) = stream.message().await.expect("message") {
        match r.outcome {
            Some(v1::stream_result::Outcome::Response(resp)) => {
                assert_eq!(resp.targets.len(), truth.len());
                answered += 1;
            }
            other => panic!("frame {}: {other:?}", r.frame_id),
        }
    }
    assert_eq!(answered, 3);
}

#[test]
fn score_tomato_cloud_over_clouds_and_frames_with_ground_truth() {
    let repo = classifier_only_repo("score");
    let dir = temp_dir("score-src");
    let ply = demo_cloud();
    std::fs::write(dir.join("truss.ply"), &ply).expect("write");
    std::fs::write(dir.join("truss.pcd"), as_binary_pcd(&ply)).expect("write");
    let (rgb, depth, camera, frame_truth) = rendered_frame(501);
    std::fs::write(dir.join("scene.png"), rgb).expect("write");
    std::fs::write(dir.join("scene_depth.png"), depth).expect("write");
    std::fs::write(dir.join("camera.json"), camera).expect("write");
    let truth = CloudTruth {
        frames: [
            ("truss.ply".to_string(), demo_truth()),
            ("truss.pcd".to_string(), demo_truth()),
            ("scene.png".to_string(), frame_truth.clone()),
        ]
        .into(),
    };
    let gt = dir.join("truth.json");
    std::fs::write(&gt, serde_json::to_vec(&truth).expect("json")).expect("write");
    let out = temp_dir("score-out");
    let run = Command::new(common::binary())
        .args(["score", dir.to_str().expect("utf-8"), "--pipeline", "tomato-cloud"])
        .args(["--models", repo.to_str().expect("utf-8"), "--out", out.to_str().expect("utf-8")])
        .args(["--gt", gt.to_str().expect("utf-8")])
        .output()
        .expect("cutpose runs");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{stdout}{}", String::from_utf8_lossy(&run.stderr));
    assert!(stdout.contains("scored 3 new frames"), "{stdout}");
    let metrics: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("metrics.json")).expect("metrics.json"))
            .expect("json");
    let in_view = 6 + frame_truth.iter().filter(|b| b.peduncle_visible >= 0.5).count();
    assert_eq!(metrics["peduncles"], in_view, "{metrics}");
    assert_eq!(metrics["hits"], in_view, "{metrics}");
    assert_eq!(metrics["order_right"], 3, "{metrics}");
    let csv = std::fs::read_to_string(out.join("targets.csv")).expect("targets.csv");
    assert!(csv.contains("cloud-energy"), "{csv}");

    // Two shards (scene.png in 0/2, the clouds in 1/2), merged with the same truth: the
    // union is scored like the one run above.
    let score = |extra: &[&str]| {
        let run = Command::new(common::binary())
            .args(["score", dir.to_str().expect("utf-8"), "--pipeline", "tomato-cloud"])
            .args(["--models", repo.to_str().expect("utf-8")])
            .args(extra)
            .output()
            .expect("cutpose runs");
        assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    };
    let shards = [temp_dir("score-shard0"), temp_dir("score-shard1")];
    for (i, s) in shards.iter().enumerate() {
        score(&["--shard", &format!("{i}/2"), "--out", s.to_str().expect("utf-8")]);
    }
    let merged = temp_dir("score-merged");
    let run = Command::new(common::binary())
        .args(["score", "merge"])
        .args(shards.iter().map(|s| s.to_str().expect("utf-8")))
        .args(["--out", merged.to_str().expect("utf-8"), "--gt", gt.to_str().expect("utf-8")])
        .output()
        .expect("cutpose runs");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{stdout}{}", String::from_utf8_lossy(&run.stderr));
    assert!(stdout.contains("merged 2 shards: 3 frames"), "{stdout}");
    for file in ["metrics.json", "targets.csv"] {
        assert_eq!(
            std::fs::read_to_string(merged.join(file)).expect("merged output"),
            std::fs::read_to_string(out.join(file)).expect("unsharded output"),
            "{file}"
        );
    }
    for d in [&dir, &out, &merged, &shards[0], &shards[1]] {
        let _ = std::fs::remove_dir_all(d);
    }
}
