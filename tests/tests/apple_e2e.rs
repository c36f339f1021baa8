//! Apple pipeline P3 through the real binary: the demo repository's planted detector sees
//! the apple of `examples/apple/` (a sphere of radius 40 mm centred at (0, 0.02, 0.5) m,
//! ray-cast exactly; `scripts/make_apple_frame.py`) and its planted segmenter classifies
//! the painted branch and leaf, so the answer is known: the fruit, the approach along the
//! line of sight, obstacle boxes on the branch and the leaf, none near the fruit. Also bad
//! input (absurd radius range, no depth under the box) and `cutpose score --pipeline apple`.

mod common;

use std::process::Command;

use common::{Server, binary, post_frame, root};

const CENTRE: [f64; 3] = [0.0, 0.02, 0.5];

fn frame_parts() -> (Vec<u8>, Vec<u8>, Vec<u8>) {
    let dir = root().join("examples/apple");
    let read = |f: &str| std::fs::read(dir.join(f)).expect("demo frame");
    (read("rgb.png"), read("depth.png"), read("camera.json"))
}

fn vec3(v: &serde_json::Value) -> [f64; 3] {
    [0, 1, 2].map(|i| v[i].as_f64().unwrap_or(f64::NAN))
}

fn box_distance(o: &serde_json::Value, p: [f64; 3]) -> f64 {
    let (lo, hi) = (vec3(&o["min"]), vec3(&o["max"]));
    (0..3).map(|k| (lo[k] - p[k]).max(p[k] - hi[k]).max(0.0).powi(2)).sum::<f64>().sqrt()
}

#[test]
fn the_demo_apple_is_modelled_with_its_grasp_and_obstacles() {
    let server = Server::start(&root().join("models"), &[]);
    let (rgb, depth, camera) = frame_parts();
    let options = br#"{"pipeline": "apple"}"#;
    let (status, json) =
        post_frame(&server, &[("rgb", &rgb), ("depth", &depth), ("camera", &camera), ("options", options)]);
    assert_eq!(status, 200, "{json}");
    assert_eq!(json["pipeline"], "apple");
    let t = &json["targets"][0];
    assert_eq!(t["class"], "apple", "{json}");
    let c = vec3(&t["fruit"]["center"]);
    let err_mm = (0..3).map(|k| (c[k] - CENTRE[k]).powi(2)).sum::<f64>().sqrt() * 1e3;
    assert!(err_mm < 3.0, "centre {c:?}: {json}");
    let r = t["fruit"]["radius_m"].as_f64().unwrap_or(f64::NAN);
    assert!((r - 0.04).abs() < 0.002, "radius {r}");
    let g = &t["grasp_pose"];
    assert_eq!(g["method"], "sphere-hough");
    // In plain view the approach is the line of sight through the centre: yaw 0,
    // pitch atan(0.02 / 0.5) = 2.29° (down).
    let d = vec3(&g["direction"]);
    let n = (CENTRE[0].powi(2) + CENTRE[1].powi(2) + CENTRE[2].powi(2)).sqrt();
    let cos = (0..3).map(|k| d[k] * CENTRE[k] / n).sum::<f64>();
    assert!(cos.clamp(-1.0, 1.0).acos().to_degrees() < 2.0, "approach {d:?}");
    assert!(g["yaw_deg"].as_f64().is_some_and(|v| v.abs() < 2.0), "{g}");
    assert!(g["pitch_deg"].as_f64().is_some_and(|v| (v - 2.29).abs() < 2.0), "{g}");

    // Obstacles: the branch (x ≈ 0.08–0.1 m at 0.55 m) and the leaf (x < 0, 0.45 m), away
    // from the fruit by 10 cm beyond its surface.
    let obstacles = json["obstacles"].as_array().expect("obstacles");
    assert!(!obstacles.is_empty(), "{json}");
    for o in obstacles {
        assert!(box_distance(o, CENTRE) >= 0.04 + 0.10 - 1e-9, "{o} too close to the fruit");
        assert!(o["points"].as_u64().is_some_and(|p| p >= 50), "{o}");
    }
    let covers = |x: f64, z: f64| {
        obstacles.iter().any(|o| {
            let (lo, hi) = (vec3(&o["min"]), vec3(&o["max"]));
            lo[0] <= x && x <= hi[0] && lo[2] <= z && z <= hi[2]
        })
    };
    assert!(covers(0.09, 0.55), "no box on the branch: {json}");
    assert!(covers(-0.12, 0.45), "no box on the leaf: {json}");

    // With base_from_camera: the centre and boxes also in the base frame (here a shift).
    let options = br#"{"pipeline": "apple", "base_from_camera": [[1,0,0,1],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}"#;
    let (status, json) =
        post_frame(&server, &[("rgb", &rgb), ("depth", &depth), ("camera", &camera), ("options", options)]);
    assert_eq!(status, 200, "{json}");
    let cb = vec3(&json["targets"][0]["fruit"]["center_base"]);
    assert!((cb[0] - 1.0).abs() < 0.003 && (cb[2] - 0.5).abs() < 0.003, "{cb:?}");
    assert!(json["targets"][0]["grasp_pose"]["position_base"].is_array());
    assert!(json["obstacles"][0]["min_base"].is_array(), "{json}");
}

#[test]
fn bad_apple_input_is_refused_or_explained() {
    let server = Server::start(&root().join("models"), &[]);
    let (rgb, depth, camera) = frame_parts();
    for bad in [
        &br#"{"pipeline": "apple", "radius_range_m": [0.2, 0.1]}"#[..],
        br#"{"pipeline": "apple", "radius_range_m": [0.0, 5.0]}"#,
        br#"{"pipeline": "tomato", "radius_range_m": [0.02, 0.05]}"#,
    ] {
        let (status, json) =
            post_frame(&server, &[("rgb", &rgb), ("depth", &depth), ("camera", &camera), ("options", bad)]);
        assert_eq!(status, 422, "{json}");
        assert!(json["error"].as_str().is_some_and(|e| e.contains("radius_range_m")), "{json}");
    }
    // A radius range the apple is not in: a reason, no fruit, no NaN.
    let small = br#"{"pipeline": "apple", "radius_range_m": [0.01, 0.02]}"#;
    let (status, json) =
        post_frame(&server, &[("rgb", &rgb), ("depth", &depth), ("camera", &camera), ("options", small)]);
    assert_eq!(status, 200, "{json}");
    assert!(json["targets"][0]["fruit"].is_null());
    assert!(json["targets"][0]["reason"].as_str().is_some_and(|r| r.contains("[0.01, 0.02]")), "{json}");
    // No depth under the box: a reason.
    let zeros = common::png(image::DynamicImage::ImageLuma16(image::ImageBuffer::from_pixel(
        640,
        480,
        image::Luma([0u16]),
    )));
    let options = br#"{"pipeline": "apple"}"#;
    let (status, json) =
        post_frame(&server, &[("rgb", &rgb), ("depth", &zeros), ("camera", &camera), ("options", options)]);
    assert_eq!(status, 200, "{json}");
    assert!(json["targets"][0]["reason"].as_str().is_some_and(|r| r.contains("no valid depth")), "{json}");
    assert!(!json.to_string().contains("NaN"));
}

#[test]
fn score_runs_the_apple_pipeline_with_obstacles_and_images() {
    let tmp = |tag: &str| {
        let d = std::env::temp_dir().join(format!("cutpose-e2e-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).expect("temp dir");
        d
    };
    let (src, out) = (tmp("score-apple"), tmp("score-apple-out"));
    let frame = root().join("examples/apple");
    std::fs::copy(frame.join("rgb.png"), src.join("a.png")).expect("copy");
    std::fs::copy(frame.join("depth.png"), src.join("a_depth.png")).expect("copy");
    std::fs::copy(frame.join("camera.json"), src.join("camera.json")).expect("copy");
    let output = Command::new(binary())
        .args(["score", src.to_str().expect("utf-8"), "--out", out.to_str().expect("utf-8")])
        .args(["--pipeline", "apple", "--save-images"])
        .current_dir(root())
        .output()
        .expect("runs");
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let csv = std::fs::read_to_string(out.join("targets.csv")).expect("csv");
    let header: Vec<&str> = csv.lines().next().unwrap_or_default().split(',').collect();
    let row: Vec<&str> = csv.lines().nth(1).unwrap_or_default().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).and_then(|i| row.get(i).copied());
    assert_eq!(col("method"), Some("sphere-hough"), "{csv}");
    let z: f64 = col("fruit_z_m").and_then(|v| v.parse().ok()).unwrap_or(f64::NAN);
    assert!((z - 0.5).abs() < 0.003, "{csv}");
    let obstacles = std::fs::read_to_string(out.join("obstacles.csv")).expect("obstacles.csv");
    assert!(obstacles.lines().count() > 1, "{obstacles}");
    let image = image::open(out.join("images/a.jpg")).expect("annotated image").to_rgb8();
    // The approach arrow (blue) seen nearly end-on: a dot or a stub on the apple's centre
    // (320, 264).
    let blue = (316..=324).any(|u| {
        (260..=268).any(|v| {
            let p = image.get_pixel(u, v).0;
            p[2] > 150 && p[0] < 100
        })
    });
    assert!(blue, "no approach mark on the apple");
}
