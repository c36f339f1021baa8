//! Client and repository mistakes through the real binary: every one is a clear 4xx /
//! `INVALID_ARGUMENT` (or a refusal at load) naming what is wrong, never a 500, and the server
//! stays healthy.

mod common;

use std::path::{Path, PathBuf};

use common::{Server, post_frame, root};
use cutpose::grpc::pb::cutpose as v1;
use tonic::Code;

fn demo_frame() -> (Vec<u8>, Vec<u8>, Vec<u8>) {
    let d = root().join("examples/frame");
    let read = |n: &str| std::fs::read(d.join(n)).expect("demo frame");
    (read("rgb.png"), read("depth.png"), read("camera.json"))
}

/// The binary run from the repository root (the shared harness's runner).
fn run(args: &[&str]) -> (i32, String, String) {
    common::run_cli(args, &root())
}

/// A repository folder holding `manifest` (graph paths may point into the demo repository).
fn repo(tag: &str, manifest: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cutpose-mistakes-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    std::fs::write(d.join("manifest.toml"), manifest).expect("manifest");
    d
}

fn demo_model(file: &str) -> String {
    root().join("models").join(file).display().to_string()
}

fn entry(name: &str, role: &str, format: &str, file: &str, extra: &str) -> String {
    format!(
        "[[models]]\nname = \"{name}\"\nrole = \"{role}\"\nformat = \"{format}\"\nfile = \"{}\"\n{extra}\n",
        demo_model(file)
    )
}

#[test]
fn models_of_the_wrong_role_are_422_naming_model_and_slot() {
    let server = Server::start(&root().join("models"), &[]);
    let (rgb, depth, camera) = demo_frame();
    let cases: [(&str, &str, &[&str]); 5] = [
        (r#"{"keypoints": "tomato-det"}"#, "'tomato-det'", &["keypoints", "simcc"]),
        (r#"{"pipeline": "grape", "detector": "grape-stem"}"#, "'grape-stem'", &["detector"]),
        (r#"{"pipeline": "grape", "detector": "pedicel-kpt"}"#, "'pedicel-kpt'", &["detector"]),
        (r#"{"pipeline": "grape", "segmenter": "tomato-seg"}"#, "'tomato-seg'", &["semantic"]),
        (r#"{"segmenter": "tomato-seg"}"#, "'tomato-seg'", &["no segmenter slot", "as `detector`"]),
    ];
    for (options, model, words) in cases {
        let parts =
            [("rgb", &rgb[..]), ("depth", &depth), ("camera", &camera), ("options", options.as_bytes())];
        let (status, json) = post_frame(&server, &parts);
        assert_eq!(status, 422, "{options}: {json}");
        let msg = json["error"].as_str().unwrap_or_default();
        assert!(msg.contains(model), "{options}: {msg}");
        for w in words {
            assert!(msg.contains(w), "{options}: '{w}' not in {msg}");
        }
        assert_eq!(json["type"], "invalid_input");
    }
    let (ok, json) = post_frame(&server, &[("rgb", &rgb), ("depth", &depth), ("camera", &camera)]);
    assert_eq!(ok, 200, "{json}");
}

#[test]
fn a_pose_detector_next_to_simcc_gives_real_boxes_not_fifty_two_classes() {
    let server = Server::start(&root().join("models"), &[]);
    let (rgb, depth, camera) = demo_frame();
    let options = br#"{"detector": "tomato-pose-planted"}"#;
    let (status, json) =
        post_frame(&server, &[("rgb", &rgb), ("depth", &depth), ("camera", &camera), ("options", options)]);
    assert_eq!(status, 200, "{json}");
    assert_eq!(json["models"]["detector"], "tomato-pose-planted");
    assert_eq!(json["models"]["keypoints"], "pedicel-kpt");
    let targets = json["targets"].as_array().expect("targets");
    assert!(!targets.is_empty(), "{json}");
    for t in targets {
        assert_eq!(t["class"], "tomato", "{t}");
        let score = t["score"].as_f64().expect("score");
        assert!((0.0..=1.0).contains(&score), "score {score}");
    }
    // The pose model alone, named as the keypoint source, gives boxes and keypoints at once.
    let options = br#"{"keypoints": "tomato-pose-planted"}"#;
    let (status, json) =
        post_frame(&server, &[("rgb", &rgb), ("depth", &depth), ("camera", &camera), ("options", options)]);
    assert_eq!(status, 200, "{json}");
    assert_eq!(json["models"]["detector"], "tomato-pose-planted");
    assert!(json["models"].get("keypoints").is_none(), "{json}");
}

#[test]
fn quiet_acceptance_is_refused_with_a_clear_4xx() {
    let server = Server::start(&root().join("models"), &[]);
    let (rgb, depth, camera) = demo_frame();
    let typo = br#"{"fx": 600, "fy": 600, "cx": 320, "cy": 240, "depth_scal": 0.0001}"#;
    let array = br#"[600, 600, 320, 240]"#;
    let overflow = br#"{"depth_raw": {"dtype": "f32", "width": 4611686018427387906, "height": 1}}"#;
    type Parts<'a> = Vec<(&'a str, &'a [u8])>;
    let cases: Vec<(&str, Parts, u16, &str)> = vec![
        (
            "rgb twice",
            vec![("rgb", &rgb), ("rgb", &rgb), ("depth", &depth), ("camera", &camera)],
            400,
            "'rgb'",
        ),
        ("camera twice", vec![("rgb", &rgb), ("camera", &camera), ("camera", &camera)], 400, "'camera'"),
        ("camera key typo", vec![("rgb", &rgb), ("depth", &depth), ("camera", typo)], 422, "depth_scal"),
        ("camera as array", vec![("rgb", &rgb), ("depth", &depth), ("camera", array)], 422, "JSON object"),
        ("options as array", vec![("rgb", &rgb), ("options", b"[1, 2]")], 422, "JSON object"),
        ("unknown pipeline", vec![("rgb", &rgb), ("options", br#"{"pipeline": "pear"}"#)], 422, "pear"),
        ("unknown fusion", vec![("rgb", &rgb), ("options", br#"{"depth_fusion": "magic"}"#)], 422, "magic"),
        (
            "depth_raw overflow",
            vec![("rgb", &rgb), ("depth", &[0u8; 8]), ("camera", &camera), ("options", overflow)],
            422,
            "needs more than",
        ),
    ];
    for (name, parts, want, words) in &cases {
        let (status, json) = post_frame(&server, parts);
        assert_eq!(status, *want, "{name}: {json}");
        let msg = json["error"].as_str().unwrap_or_default();
        assert!(msg.contains(words), "{name}: '{words}' not in {msg}");
    }
    let (ok, json) = post_frame(&server, &[("rgb", &rgb), ("depth", &depth), ("camera", &camera)]);
    assert_eq!(ok, 200, "{json}");
}

#[tokio::test(flavor = "multi_thread")]
async fn grpc_mistakes_have_the_documented_codes_and_error_type() {
    let server =
        tokio::task::spawn_blocking(|| Server::start(&root().join("models"), &[])).await.expect("start");
    let (rgb, depth, _) = demo_frame();
    let mut client = v1::cut_pose_service_client::CutPoseServiceClient::connect(server.grpc.clone())
        .await
        .expect("connect")
        .max_encoding_message_size(usize::MAX);
    let camera =
        v1::CameraIntrinsics { fx: 600.0, fy: 600.0, cx: 320.0, cy: 240.0, depth_scale: Some(0.001) };
    let frame = |options: Option<v1::FrameOptions>, rgb: Vec<u8>| v1::FrameRequest {
        rgb,
        depth: depth.clone(),
        camera: Some(camera),
        options,
        timestamp_s: None,
        ..Default::default()
    };
    let kind = |s: &tonic::Status| {
        s.metadata().get("cutpose-error-type").and_then(|v| v.to_str().ok()).map(String::from)
    };

    let wrong = v1::FrameOptions {
        pipeline: Some("grape".into()),
        detector: Some("pedicel-kpt".into()),
        ..Default::default()
    };
    let err = client.detect_cut_poses(frame(Some(wrong), rgb.clone())).await.expect_err("refused");
    assert_eq!(err.code(), Code::InvalidArgument, "{err:?}");
    assert!(err.message().contains("pedicel-kpt"), "{err:?}");
    assert_eq!(kind(&err).as_deref(), Some("invalid_input"));

    let pipeline = v1::FrameOptions { pipeline: Some("pear".into()), ..Default::default() };
    let err = client.detect_cut_poses(frame(Some(pipeline), rgb.clone())).await.expect_err("refused");
    assert_eq!(err.code(), Code::InvalidArgument, "{err:?}");

    let huge = vec![0u8; cutpose::grpc::MAX_MESSAGE_BYTES + 1024];
    let err = client.detect_cut_poses(frame(None, huge)).await.expect_err("refused");
    assert_eq!(err.code(), Code::ResourceExhausted, "{err:?}");
    assert_eq!(kind(&err).as_deref(), Some("payload_too_large"), "{err:?}");

    let ok = client.detect_cut_poses(frame(None, rgb.clone())).await.expect("still serving");
    assert!(!ok.into_inner().targets.is_empty());
}

#[tokio::test(flavor = "multi_thread")]
async fn grpc_garbage_is_invalid_argument_with_the_error_type() {
    let server =
        tokio::task::spawn_blocking(|| Server::start(&root().join("models"), &[])).await.expect("start");
    // Bytes that are not a FrameRequest, sent through a raw unary call with a bytes codec.
    let channel = tonic::transport::Endpoint::from_shared(server.grpc.clone())
        .expect("endpoint")
        .connect()
        .await
        .expect("connect");
    let mut grpc = tonic::client::Grpc::new(channel);
    grpc.ready().await.expect("ready");
    let path =
        tonic::codegen::http::uri::PathAndQuery::from_static("/cutpose.v1.CutPoseService/DetectCutPoses");
    let garbage = vec![0xffu8, 0xff, 0xff, 0xff, 0x0f, 0x01];
    let err = grpc
        .unary::<Vec<u8>, Vec<u8>, _>(tonic::Request::new(garbage), path, RawCodec)
        .await
        .expect_err("refused");
    assert_eq!(err.code(), Code::InvalidArgument, "{err:?}");
    let kind = err.metadata().get("cutpose-error-type").and_then(|v| v.to_str().ok());
    assert_eq!(kind, Some("malformed_request"), "{err:?}");
}

/// Sends and receives raw bytes.
#[derive(Debug, Clone, Default)]
struct RawCodec;

impl tonic::codec::Codec for RawCodec {
    type Encode = Vec<u8>;
    type Decode = Vec<u8>;
    type Encoder = RawCodec;
    type Decoder = RawCodec;

    fn encoder(&mut self) -> Self::Encoder {
        RawCodec
    }

    fn decoder(&mut self) -> Self::Decoder {
        RawCodec
    }
}

impl tonic::codec::Encoder for RawCodec {
    type Item = Vec<u8>;
    type Error = tonic::Status;

    fn encode(&mut self, item: Vec<u8>, dst: &mut tonic::codec::EncodeBuf<'_>) -> Result<(), tonic::Status> {
        use tonic::codegen::Bytes;
        let bytes = Bytes::from(item);
        bytes::BufMut::put(dst, bytes);
        Ok(())
    }
}

impl tonic::codec::Decoder for RawCodec {
    type Item = Vec<u8>;
    type Error = tonic::Status;

    fn decode(&mut self, src: &mut tonic::codec::DecodeBuf<'_>) -> Result<Option<Vec<u8>>, tonic::Status> {
        use bytes::Buf;
        let mut out = vec![0; src.remaining()];
        src.copy_to_slice(&mut out);
        Ok(Some(out))
    }
}

#[test]
fn every_route_is_counted_under_its_own_label() {
    let server = Server::start(&root().join("models"), &[]);
    let client = reqwest::blocking::Client::new();
    for path in ["/v2", "/v2/models/tomato-det", "/v2/models/tomato-det/ready"] {
        let r = client.get(format!("{}{path}", server.http)).send().expect("get");
        assert_eq!(r.status().as_u16(), 200, "{path}");
    }
    let metrics =
        client.get(format!("{}/metrics", server.http)).send().expect("metrics").text().expect("text");
    for route in ["/v2", "/v2/models/{name}", "/v2/models/{name}/ready"] {
        let line = metrics
            .lines()
            .find(|l| {
                l.starts_with("cutpose_requests_total")
                    && l.contains(&format!("route=\"{route}\""))
                    && l.contains("status=\"200\"")
            })
            .unwrap_or_default();
        assert!(line.ends_with(" 1"), "route {route}: '{line}' in\n{metrics}");
    }
}

fn check(dir: &Path) -> (i32, String) {
    let (code, out, err) = run(&["models", "check", dir.to_str().expect("utf-8")]);
    (code, format!("{out}{err}"))
}

#[test]
fn broken_repositories_fail_check_and_serve_with_the_reason() {
    let det = entry("det", "detector", "yolov8", "planted/tomato-yolov8.onnx", "");
    let kpt = entry("kpt", "keypoints", "simcc", "planted/pedicel-simcc.onnx", "");
    let pose_as_kpt = entry(
        "pose",
        "keypoints",
        "yolov8-pose",
        "planted/tomato-pose.onnx",
        "keypoints = [\"branch_point\", \"abscission\", \"calyx\", \"fruit_center\"]",
    );
    let broken = entry("broken", "detector", "yolov8", "planted/pedicel-simcc.onnx", "");
    let cases: Vec<(&str, String, &[&str])> = vec![
        ("empty", String::new(), &["lists no models"]),
        (
            "no-keypoints",
            format!("{det}[pipelines.tomato]\ndetector = \"det\"\n"),
            &["FAIL  pipeline tomato", "no keypoints"],
        ),
        (
            "broken-detector",
            format!("{broken}{kpt}[pipelines.tomato]\ndetector = \"broken\"\nkeypoints = \"kpt\"\n"),
            &["FAIL  pipeline tomato: its detector 'broken' failed to load"],
        ),
        ("toml-syntax", "[[models]\nname = ".to_string(), &["manifest.toml"]),
        (
            "unknown-pipeline",
            format!("{det}[pipelines.pear]\ndetector = \"det\"\n"),
            &["unknown pipeline 'pear'"],
        ),
    ];
    for (tag, manifest, words) in &cases {
        let dir = repo(tag, manifest);
        let (code, out) = check(&dir);
        assert_ne!(code, 0, "{tag}: {out}");
        for w in *words {
            assert!(out.contains(w), "{tag}: '{w}' not in {out}");
        }
        let (code, _, err) = run(&[
            "serve",
            "--models",
            dir.to_str().expect("utf-8"),
            "--http",
            "127.0.0.1:0",
            "--grpc",
            "127.0.0.1:0",
        ]);
        assert_ne!(code, 0, "{tag}: serve must refuse to start");
        assert!(!err.is_empty(), "{tag}: serve says why");
    }
    // A yolov8-pose model in the keypoints slot is served as the detector and keypoint source,
    // whichever role it declares: what fits a slot is the resolver's rule, not the manifest's.
    for (tag, role) in [("pose-keypoints", "keypoints"), ("pose-detector", "detector")] {
        let pose = pose_as_kpt.replace("role = \"keypoints\"", &format!("role = \"{role}\""));
        let dir = repo(tag, &format!("{pose}[pipelines.tomato]\nkeypoints = \"pose\"\n"));
        let (code, out) = check(&dir);
        assert_eq!(code, 0, "{tag}: {out}");
        assert!(out.contains("OK    pipeline tomato"), "{tag}: {out}");
    }
}

#[test]
fn a_file_that_is_not_onnx_is_named_as_such() {
    let dir = repo(
        "not-onnx",
        "[[models]]\nname = \"junk\"\nrole = \"detector\"\nformat = \"yolov8\"\nfile = \"junk.onnx\"\n",
    );
    std::fs::write(dir.join("junk.onnx"), b"this is a text file, not a graph").expect("write");
    let (code, out) = check(&dir);
    assert_ne!(code, 0);
    assert!(out.contains("is not an ONNX model"), "{out}");
}
