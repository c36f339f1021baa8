//! Bring your own 2D (`options.targets`, issue 13) through the real binary, served from a
//! repository that holds no tomato model at all (only the tomato-cloud colour classifier):
//! the scenes of the fusion accuracy suite (`server/cutpose-core/tests/common/scene.rs`,
//! rendered here with their depth noise) go in as a depth PNG and their keypoints as
//! `options.targets`, over HTTP and gRPC.
//!
//! Known answers: each cut pose equals `fuse_pedicel` run in-process on the same quantised
//! depth (so the service runs the geometry and only the geometry, and the suite's figures
//! are the service's), and lies near the scene's true pedicel. Malformed targets are 422 /
//! `INVALID_ARGUMENT`.
//!
//! The accuracy suite through the binary: `CUTPOSE_E2E_SCENES=150 cargo test -p cutpose-e2e
//! --test given_targets_e2e -- --nocapture` sends 150 scenes per keypoint case and prints
//! the errors' median and 90th percentile (docs/fusion.md); the default is 6 scenes.

mod common;

#[path = "../../server/cutpose-core/tests/common/scene.rs"]
mod scene;

use common::{Server, classifier_only_repo, post_frame};
use cutpose::grpc::pb::cutpose as v1;
use cutpose_core::boxes::BBox;
use cutpose_core::depth::DepthImage;
use cutpose_core::fusion::{DepthFusion, FusionParams, PedicelObservation, fuse_pedicel};
use image::{DynamicImage, ImageBuffer, Luma, RgbImage};
use scene::{DepthNoise, HEIGHT, KeypointNoise, Scene, WIDTH};
use serde_json::{Value, json};
use tonic::Code;

/// Depth PNG units: 0.1 mm (a D405's), so quantisation stays far below the 1 % noise.
const DEPTH_SCALE: f64 = 0.0001;

/// One scene as the wire carries it, and the observation the service will see.
struct Sent {
    scene: Scene,
    depth_png: Vec<u8>,
    depth: DepthImage,
    obs: PedicelObservation,
}

fn render(seed: u64, noise: &KeypointNoise) -> Sent {
    let scene = Scene::generate(1000 + seed, seed.is_multiple_of(3));
    let metres = scene.depth(&DepthNoise::realsense(1.0), 7919 * seed + 2);
    let units: Vec<u16> = metres
        .as_slice()
        .iter()
        .map(|&z| (f64::from(z) / DEPTH_SCALE).round().clamp(0.0, 65535.0) as u16)
        .collect();
    let depth = DepthImage::from_u16(WIDTH, HEIGHT, &units, DEPTH_SCALE).expect("size");
    let img: ImageBuffer<Luma<u16>, Vec<u16>> =
        ImageBuffer::from_raw(WIDTH as u32, HEIGHT as u32, units).expect("buffer");
    let mut obs = scene.noisy_obs(noise, 104_729 * seed + 1);
    let b = obs.bbox;
    let (w, h) = (WIDTH as f32, HEIGHT as f32);
    obs.bbox =
        BBox { x1: b.x1.clamp(0.0, w - 1.0), y1: b.y1.clamp(0.0, h - 1.0), x2: b.x2.min(w), y2: b.y2.min(h) };
    Sent { scene, depth_png: common::png(DynamicImage::ImageLuma16(img)), depth, obs }
}

fn camera_json(s: &Scene) -> Vec<u8> {
    let c = &s.camera;
    json!({"fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy, "depth_scale": DEPTH_SCALE})
        .to_string()
        .into_bytes()
}

fn keypoints(obs: &PedicelObservation) -> [[f64; 2]; 4] {
    let lost = [0.0, 0.0];
    [obs.branch_uv.unwrap_or(lost), obs.abscission_uv, obs.calyx_uv, obs.fruit_center_uv.unwrap_or(lost)]
}

fn target_json(obs: &PedicelObservation) -> Value {
    let b = obs.bbox;
    let kps: Vec<Value> =
        keypoints(obs).iter().zip(obs.scores).map(|(k, s)| json!([k[0], k[1], s])).collect();
    json!({"bbox": [b.x1, b.y1, b.x2, b.y2], "class": "tomato", "score": 0.8, "keypoints": kps,
           "sigma_px": obs.sigma_px.map(|s| s.to_vec())})
}

fn blank_rgb() -> Vec<u8> {
    common::png(DynamicImage::ImageRgb8(RgbImage::new(WIDTH as u32, HEIGHT as u32)))
}

/// The angle between two unit vectors, degrees.
fn angle_deg(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]).clamp(-1.0, 1.0).acos().to_degrees()
}

/// Sends the scene; checks the answer against the in-process fusion; returns the direction
/// and cut-point errors against the truth (degrees, mm), or `None` when the fusion failed
/// (then the service must say why, as the in-process call does).
fn check_scene(server: &Server, rgb: &[u8], sent: &Sent) -> Option<(f64, f64)> {
    let options = json!({"targets": [target_json(&sent.obs)]}).to_string();
    let parts: [(&str, &[u8]); 4] = [
        ("rgb", rgb),
        ("depth", &sent.depth_png),
        ("camera", &camera_json(&sent.scene)),
        ("options", options.as_bytes()),
    ];
    let (status, body) = post_frame(server, &parts);
    assert_eq!(status, 200, "{body}");
    assert_eq!(body["models"], json!({}), "no model plays a role");
    assert!(body["timings_ms"].as_object().is_some_and(|t| !t.keys().any(|k| k.starts_with("infer"))));
    let target = &body["targets"][0];
    let want =
        fuse_pedicel(&sent.depth, &sent.scene.camera, &sent.obs, DepthFusion::Fit, &FusionParams::default());
    let Ok(want) = want else {
        assert!(target["cut_pose"].is_null() && target["reason"].is_string(), "{target}");
        return None;
    };
    let pose = &target["cut_pose"];
    let got = |k: &str| -> [f64; 3] { std::array::from_fn(|i| pose[k][i].as_f64().expect("number")) };
    let (position, direction) = (got("position"), got("direction"));
    for i in 0..3 {
        assert!(
            (position[i] - want.cut_point[i]).abs() < 1e-9,
            "position {i}: {position:?} vs {}",
            want.cut_point
        );
        assert!((direction[i] - want.direction[i]).abs() < 1e-9, "direction {i}");
    }
    assert_eq!(pose["direction_std_deg"].as_f64(), Some(want.direction_std_deg));
    assert_eq!(pose["method"], "keypoints-fit");
    let t = &sent.scene.truth;
    let dir_err = angle_deg(&direction, &[t.direction.x, t.direction.y, t.direction.z]);
    let cut_err = ((position[0] - t.cut_point.x).powi(2)
        + (position[1] - t.cut_point.y).powi(2)
        + (position[2] - t.cut_point.z).powi(2))
    .sqrt()
        * 1e3;
    Some((dir_err, cut_err))
}

fn percentile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

#[test]
fn given_targets_run_only_the_geometry_from_a_repository_without_tomato_models() {
    let server = Server::start(&classifier_only_repo("given"), &[]);
    let rgb = blank_rgb();
    let scenes: u64 = std::env::var("CUTPOSE_E2E_SCENES").ok().and_then(|s| s.parse().ok()).unwrap_or(6);
    for (label, noise, dir_bound, cut_bound) in [
        ("exact keypoints", KeypointNoise::exact(0.0), 8.0, 2.0),
        ("σ 2 px", KeypointNoise { gross_prob: 0.0, ..KeypointNoise::with_gross(2.0) }, 20.0, 5.0),
    ] {
        let mut dirs = Vec::new();
        let mut cuts = Vec::new();
        for seed in 0..scenes {
            if let Some((d, c)) = check_scene(&server, &rgb, &render(seed, &noise)) {
                dirs.push(d);
                cuts.push(c);
            }
        }
        assert!(dirs.len() as u64 * 10 >= scenes * 9, "{label}: {} of {scenes} fused", dirs.len());
        let (dm, dp) = (percentile(&mut dirs, 0.5), percentile(&mut dirs, 0.9));
        let (cm, cp) = (percentile(&mut cuts, 0.5), percentile(&mut cuts, 0.9));
        println!(
            "through the binary, {label}: {} scenes, direction median {dm:.2}° p90 {dp:.2}°, cut point median {cm:.2} mm p90 {cp:.2} mm",
            dirs.len()
        );
        // The planted answer: the scenes' true pedicels (the suite's p90s are well inside).
        assert!(dm < dir_bound && cm < cut_bound, "{label}: {dm:.2}° / {cm:.2} mm");
    }

    // Without targets the same request finds no tomato pipeline in this repository.
    let sent = render(1, &KeypointNoise::exact(0.0));
    let camera = camera_json(&sent.scene);
    let (status, _) = post_frame(&server, &[("rgb", &rgb), ("depth", &sent.depth_png), ("camera", &camera)]);
    assert_eq!(status, 404);
}

#[test]
fn malformed_targets_are_422_and_invalid_argument() {
    let server = Server::start(&classifier_only_repo("given-bad"), &[]);
    let rgb = blank_rgb();
    let sent = render(2, &KeypointNoise::exact(0.0));
    let camera = camera_json(&sent.scene);
    let good = target_json(&sent.obs);
    let with = |f: &dyn Fn(&mut Value)| {
        let mut t = good.clone();
        f(&mut t);
        t
    };
    let cases: Vec<(Value, &str)> = vec![
        (json!({"targets": [with(&|t| t["keypoints"] = json!([[1, 2, 0.9]]))]}), "takes 4 keypoints"),
        (json!({"targets": [with(&|t| t["bbox"] = json!([0, 0, 641, 10]))]}), "outside the 640x480 image"),
        (json!({"targets": [with(&|t| t["bbox"] = json!([30, 0, 10, 10]))]}), "inverted"),
        (json!({"targets": [with(&|t| t["keypoints"][1][2] = json!(2.0))]}), "'abscission' score 2"),
        (json!({"targets": [with(&|t| t["sigma_px"] = json!([[1, 1]]))]}), "1 pairs for 4"),
        (json!({"targets": vec![good.clone(); 257]}), "at most 256"),
        (json!({"targets": [good.clone()], "detector": "x"}), "options.detector"),
        (json!({"targets": [good.clone()], "pipeline": "grape"}), "tomato pipeline only"),
        (json!({"targets": [with(&|t| t["kp"] = json!(1))]}), "unknown field"),
    ];
    for (options, want) in cases {
        let options = options.to_string();
        let parts: [(&str, &[u8]); 4] =
            [("rgb", &rgb), ("depth", &sent.depth_png), ("camera", &camera), ("options", options.as_bytes())];
        let (status, body) = post_frame(&server, &parts);
        assert_eq!(status, 422, "{want}: {body}");
        assert!(body["error"].as_str().is_some_and(|m| m.contains(want)), "{want}: {body}");
    }
    // An empty list is a frame without targets, answered.
    let options = json!({"targets": []}).to_string();
    let parts: [(&str, &[u8]); 4] =
        [("rgb", &rgb), ("depth", &sent.depth_png), ("camera", &camera), ("options", options.as_bytes())];
    let (status, body) = post_frame(&server, &parts);
    assert_eq!((status, body["targets"].as_array().map(Vec::len)), (200, Some(0)), "{body}");

    // gRPC: the same answer as HTTP, and INVALID_ARGUMENT for a malformed target.
    let rt = tokio::runtime::Runtime::new().expect("runtime");
    rt.block_on(async {
        let mut client = v1::cut_pose_service_client::CutPoseServiceClient::connect(server.grpc.clone())
            .await
            .expect("connect");
        let b = sent.obs.bbox;
        let s = sent.obs.sigma_px.expect("sigmas");
        let kps: Vec<v1::GivenKeypoint> = keypoints(&sent.obs)
            .iter()
            .zip(sent.obs.scores)
            .zip(s)
            .map(|((k, score), s)| v1::GivenKeypoint { u: k[0], v: k[1], score, sigma_px: s.to_vec() })
            .collect();
        let given = v1::GivenTarget {
            bbox: [b.x1, b.y1, b.x2, b.y2].map(f64::from).to_vec(),
            class: Some("tomato".into()),
            class_id: 0,
            score: Some(0.8),
            keypoints: kps,
        };
        let c = &sent.scene.camera;
        let request = |targets: Vec<v1::GivenTarget>| v1::FrameRequest {
            rgb: rgb.clone(),
            depth: sent.depth_png.clone(),
            camera: Some(v1::CameraIntrinsics {
                fx: c.fx,
                fy: c.fy,
                cx: c.cx,
                cy: c.cy,
                depth_scale: Some(DEPTH_SCALE),
            }),
            options: Some(v1::FrameOptions {
                targets: Some(v1::GivenTargets { targets }),
                ..Default::default()
            }),
            ..Default::default()
        };
        let resp = client.detect_cut_poses(request(vec![given.clone()])).await.expect("unary").into_inner();
        let want = fuse_pedicel(&sent.depth, c, &sent.obs, DepthFusion::Fit, &FusionParams::default())
            .expect("fuses");
        let pose = resp.targets[0].cut_pose.as_ref().expect("a pose");
        assert!((0..3).all(|i| (pose.position[i] - want.cut_point[i]).abs() < 1e-12), "{pose:?}");
        assert_eq!(resp.targets[0].keypoints[2].name, "calyx");

        let mut bad = given.clone();
        bad.keypoints[0].u = f64::NAN;
        let err = client.detect_cut_poses(request(vec![bad])).await.expect_err("refused");
        assert_eq!(err.code(), Code::InvalidArgument, "{err:?}");
        assert!(err.message().contains("'branch_point' [NaN"), "{}", err.message());
        let mut bad = given;
        bad.keypoints[1].sigma_px.clear();
        let err = client.detect_cut_poses(request(vec![bad])).await.expect_err("refused");
        assert!(err.code() == Code::InvalidArgument && err.message().contains("give all or none"), "{err:?}");
    });
}
