//! End-to-end over HTTP through the real binary on the demo repository.

mod common;

use std::time::Duration;

use common::{Server, png, post_frame, root, truth};
use image::{DynamicImage, ImageBuffer, Luma, RgbImage};

const CAMERA: &[u8] = br#"{"fx": 600.0, "fy": 610.0, "cx": 318.0, "cy": 242.0, "depth_scale": 0.0001}"#;
const FX: f64 = 600.0;
const FY: f64 = 610.0;
const CX: f64 = 318.0;
const CY: f64 = 242.0;

/// Image-pixel keypoints of the planted models on a 640×480 frame, computed here from
/// truth.json by the letterbox and RTMPose crop formulas (independently of the server).
fn planted_keypoints() -> Vec<(f64, f64)> {
    let t = truth();
    let det = &t["models"]["tomato-yolov8"]["boxes"];
    let a = det.as_array().expect("boxes").iter().find(|b| b["id"] == "A").expect("box A");
    let c: Vec<f64> =
        a["cxcywh"].as_array().expect("cxcywh").iter().map(|v| v.as_f64().expect("num")).collect();
    // Letterbox 640x480 → 320x320: r = 0.5, pad top 40.
    let (bx1, by1) = ((c[0] - c[2] / 2.0) / 0.5, (c[1] - c[3] / 2.0 - 40.0) / 0.5);
    let (bx2, by2) = ((c[0] + c[2] / 2.0) / 0.5, (c[1] + c[3] / 2.0 - 40.0) / 0.5);
    let (mut w, mut h) = ((bx2 - bx1) * 1.25, (by2 - by1) * 1.25);
    if w > 0.75 * h {
        h = w / 0.75;
    } else {
        w = 0.75 * h;
    }
    let (ccx, ccy) = ((bx1 + bx2) / 2.0, (by1 + by2) / 2.0);
    t["models"]["pedicel-simcc"]["keypoints"]
        .as_array()
        .expect("keypoints")
        .iter()
        .map(|k| {
            let xy = &k["xy"];
            let (x, y) = (xy[0].as_f64().expect("x"), xy[1].as_f64().expect("y"));
            (x / 192.0 * w + ccx - w / 2.0, y / 256.0 * h + ccy - h / 2.0)
        })
        .collect()
}

/// A frame with flat depth patches at the abscission, calyx and fruit centre.
fn frame(z_m: [f64; 3]) -> (Vec<u8>, Vec<u8>) {
    let kps = planted_keypoints();
    let mut depth = ImageBuffer::<Luma<u16>, Vec<u16>>::from_pixel(640, 480, Luma([9000]));
    for (i, z) in [(1usize, z_m[0]), (2, z_m[1]), (3, z_m[2])] {
        let (u, v) = (kps[i].0.round() as i64, kps[i].1.round() as i64);
        for y in v - 4..=v + 4 {
            for x in u - 4..=u + 4 {
                depth.put_pixel(x as u32, y as u32, Luma([(z / 0.0001).round() as u16]));
            }
        }
    }
    (png(DynamicImage::ImageRgb8(RgbImage::new(640, 480))), png(DynamicImage::ImageLuma16(depth)))
}

fn deproject(u: f64, v: f64, z: f64) -> [f64; 3] {
    [(u - CX) * z / FX, (v - CY) * z / FY, z]
}

#[test]
fn known_answer_cut_pose_through_the_real_binary() {
    let server = Server::start(&root().join("models"), &[]);
    let z = [0.4700, 0.4900, 0.5200];
    let (rgb, depth) = frame(z);
    let options = br#"{"depth_fusion": "sample"}"#;
    let (status, json) =
        post_frame(&server, &[("rgb", &rgb), ("depth", &depth), ("camera", CAMERA), ("options", options)]);
    assert_eq!(status, 200, "{json}");
    let targets = json["targets"].as_array().expect("targets");
    assert_eq!(targets.len(), 1, "box B is suppressed by NMS and C is under conf: {json}");
    let kps = planted_keypoints();
    let a = deproject(kps[1].0, kps[1].1, z[0]);
    let c = deproject(kps[2].0, kps[2].1, z[1]);
    let want_pos: Vec<f64> = (0..3).map(|i| c[i] + 0.5 * (a[i] - c[i])).collect();
    let len = ((0..3).map(|i| (a[i] - c[i]).powi(2)).sum::<f64>()).sqrt();
    let want_dir: Vec<f64> = (0..3).map(|i| (a[i] - c[i]) / len).collect();
    let pose = &targets[0]["cut_pose"];
    let got = |k: &str, i: usize| pose[k][i].as_f64().expect("number");
    for (i, want) in want_pos.iter().enumerate() {
        assert!((got("position", i) - want).abs() < 1e-3, "position {i}: {pose}");
    }
    let dot: f64 = (0..3).map(|i| got("direction", i) * want_dir[i]).sum();
    assert!(dot.clamp(-1.0, 1.0).acos().to_degrees() < 0.5, "direction off by more than 0.5°: {pose}");
    for (i, k) in targets[0]["keypoints"].as_array().expect("kps").iter().enumerate() {
        assert!((k["uv"][0].as_f64().expect("u") - kps[i].0).abs() < 1e-6);
        assert!((k["uv"][1].as_f64().expect("v") - kps[i].1).abs() < 1e-6);
    }
}

#[test]
fn bad_inputs_get_clear_errors_and_the_server_stays_healthy() {
    let server = Server::start(&root().join("models"), &["--max-body-mib", "1"]);
    let (rgb, depth) = frame([0.47, 0.49, 0.52]);
    let depth8 = png(DynamicImage::ImageLuma8(image::GrayImage::new(640, 480)));
    let small = png(DynamicImage::ImageLuma16(ImageBuffer::from_pixel(320, 240, Luma([5000u16]))));
    let zero = png(DynamicImage::ImageRgb8(RgbImage::new(1, 1)));
    let nan_camera = br#"{"fx": NaN, "fy": 600, "cx": 320, "cy": 240}"#;
    let oversize = vec![1u8; 2 * 1024 * 1024];
    type Parts<'a> = Vec<(&'a str, &'a [u8])>;
    let cases: Vec<(&str, Parts, u16)> = vec![
        ("truncated png", vec![("rgb", &rgb[..rgb.len() / 2]), ("depth", &depth), ("camera", CAMERA)], 400),
        ("8-bit depth", vec![("rgb", &rgb), ("depth", &depth8), ("camera", CAMERA)], 422),
        ("mismatched sizes", vec![("rgb", &rgb), ("depth", &small), ("camera", CAMERA)], 422),
        ("missing rgb", vec![("depth", &depth), ("camera", CAMERA)], 400),
        ("oversize body", vec![("rgb", &oversize)], 413),
        ("NaN intrinsics", vec![("rgb", &rgb), ("depth", &depth), ("camera", nan_camera)], 422),
        ("unknown model", vec![("rgb", &rgb), ("options", br#"{"detector": "nope"}"#)], 404),
    ];
    for (name, parts, want) in &cases {
        let (status, json) = post_frame(&server, parts);
        assert_eq!(status, *want, "{name}: {json}");
        assert!(json["error"].is_string() && json["type"].is_string(), "{name}: {json}");
        let (ok, json) = post_frame(&server, &[("rgb", &rgb), ("depth", &depth), ("camera", CAMERA)]);
        assert_eq!(ok, 200, "after {name}: {json}");
    }
    // A 1×1 image is valid input: the detector still runs (the planted box is clipped away).
    let (status, json) = post_frame(&server, &[("rgb", &zero)]);
    assert!(status == 200, "tiny image: {json}");
    let ready = reqwest::blocking::get(format!("{}/health/ready", server.http)).expect("ready");
    assert_eq!(ready.status().as_u16(), 200);
    let metrics =
        reqwest::blocking::get(format!("{}/metrics", server.http)).expect("metrics").text().expect("text");
    let count = |status: &str| -> f64 {
        let key = format!("cutpose_requests_total{{route=\"/v1/cut-poses\",status=\"{status}\"}} ");
        metrics.lines().find_map(|l| l.strip_prefix(&key)).and_then(|v| v.trim().parse().ok()).unwrap_or(-1.0)
    };
    assert_eq!(count("200"), (cases.len() + 1) as f64, "{metrics}");
    assert_eq!(count("422"), 3.0);
    assert!(metrics.contains("cutpose_stage_seconds_count{stage=\"infer:tomato-det\"}"));
}

#[test]
fn models_endpoint_reports_runtime_and_provider() {
    let server = Server::start(&root().join("models"), &[]);
    let json: serde_json::Value =
        reqwest::blocking::get(format!("{}/v1/models", server.http)).expect("models").json().expect("json");
    assert!(json["ort"]["version"].as_str().is_some_and(|v| v.starts_with("1.31")), "{json}");
    let models = json["models"].as_array().expect("models");
    assert!(models.len() >= 8);
    assert!(models.iter().all(|m| m["provider"] == "cpu"), "{json}");
}

#[test]
fn sigterm_lets_requests_in_flight_finish_and_exits_zero() {
    let mut server = Server::start(&root().join("models"), &[]);
    let (rgb, depth) = frame([0.47, 0.49, 0.52]);
    let http = server.http.clone();
    let (ct, body) = common::multipart(&[("rgb", &rgb), ("depth", &depth), ("camera", CAMERA)]);
    let inflight = std::thread::spawn(move || {
        reqwest::blocking::Client::new()
            .post(format!("{http}/v1/cut-poses"))
            .header("content-type", ct)
            .body(body)
            .timeout(Duration::from_secs(60))
            .send()
            .map(|r| r.status().as_u16())
    });
    std::thread::sleep(Duration::from_millis(30));
    server.terminate();
    let status = inflight.join().expect("thread");
    assert_eq!(status.ok(), Some(200), "the request in flight completed");
    let exit = server.child.wait().expect("waits");
    assert!(exit.success(), "exit status {exit:?}");
}

/// Requests one after another each find the engine idle: with the default (adaptive) plan
/// every detector run takes the all-core session, and /metrics says so.
#[test]
fn metrics_count_the_runs_that_had_the_engine_to_themselves() {
    let server = Server::start(&root().join("models"), &[]);
    let (rgb, depth) = frame([0.47, 0.49, 0.52]);
    for _ in 0..3 {
        let (status, json) = post_frame(&server, &[("rgb", &rgb), ("depth", &depth), ("camera", CAMERA)]);
        assert_eq!(status, 200, "{json}");
    }
    let series = |metrics: &str, name: &str| -> f64 {
        let key = format!("{name}{{model=\"tomato-det\"}} ");
        metrics.lines().find_map(|l| l.strip_prefix(&key)).and_then(|v| v.trim().parse().ok()).unwrap_or(-1.0)
    };
    // The engine's counters reach the gauges once a second.
    let mut metrics = String::new();
    for _ in 0..50 {
        metrics = reqwest::blocking::get(format!("{}/metrics", server.http))
            .expect("metrics")
            .text()
            .expect("text");
        if series(&metrics, "cutpose_engine_runs_total") >= 3.0 {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(series(&metrics, "cutpose_engine_runs_total"), 3.0, "{metrics}");
    let adaptive = std::thread::available_parallelism().map_or(1, |n| n.get()) > 1;
    let alone = series(&metrics, "cutpose_engine_alone_runs_total");
    assert_eq!(alone, if adaptive { 3.0 } else { 0.0 }, "{metrics}");
}
