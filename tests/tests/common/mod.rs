//! Shared helpers: build and spawn the real `cutpose serve` on free ports, wait for
//! readiness, send frames.

#![allow(dead_code)]

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use image::DynamicImage;

/// The repository root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Builds the binary once per test process and returns its path.
pub fn binary() -> PathBuf {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_string());
        let status = Command::new(cargo)
            .args(["build", "--bin", "cutpose"])
            .current_dir(root())
            .status()
            .expect("cargo runs");
        assert!(status.success(), "building cutpose failed");
        let target = std::env::var("CARGO_TARGET_DIR").map_or_else(|_| root().join("target"), PathBuf::from);
        target.join("debug").join("cutpose")
    })
    .clone()
}

/// A free loopback port (bound and released; good enough for tests on one machine).
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).map(|a| a.port()).expect("free port")
}

/// A running `cutpose serve`, killed on drop.
pub struct Server {
    pub child: Child,
    pub http: String,
    pub grpc: String,
}

/// How [`Server::launch`] starts the server, beyond [`Server::start`]'s arguments.
#[derive(Debug, Default)]
pub struct Launch {
    /// Run under `ulimit -n` of this many file descriptors.
    pub nofile: Option<u32>,
    /// Write the server's stderr (its log) to this file.
    pub log: Option<PathBuf>,
}

impl Server {
    /// Starts the server on `models` with extra args and waits until `/health/ready` is 200.
    pub fn start(models: &Path, extra: &[&str]) -> Server {
        Self::launch(models, extra, &Launch::default())
    }

    /// [`Server::start`] with an fd limit and a log file.
    pub fn launch(models: &Path, extra: &[&str], launch: &Launch) -> Server {
        let (hp, gp) = (free_port(), free_port());
        let mut command = match launch.nofile {
            // `exec` keeps the shell's pid, so the child is the server itself.
            Some(n) => {
                let mut c = Command::new("sh");
                c.arg("-c").arg(format!("ulimit -n {n} && exec \"$0\" \"$@\"")).arg(binary());
                c
            }
            None => Command::new(binary()),
        };
        let stderr = match &launch.log {
            Some(path) => Stdio::from(std::fs::File::create(path).expect("log file")),
            None => Stdio::null(),
        };
        let child = command
            .arg("serve")
            .args(["--models", models.to_str().expect("utf-8 path")])
            .args(["--http", &format!("127.0.0.1:{hp}"), "--grpc", &format!("127.0.0.1:{gp}")])
            .args(extra)
            .current_dir(root())
            .stdout(Stdio::null())
            .stderr(stderr)
            .spawn()
            .expect("spawns");
        let server =
            Server { child, http: format!("http://127.0.0.1:{hp}"), grpc: format!("http://127.0.0.1:{gp}") };
        let client = reqwest::blocking::Client::new();
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            if let Ok(r) = client.get(format!("{}/health/ready", server.http)).send()
                && r.status().is_success()
            {
                return server;
            }
            assert!(Instant::now() < deadline, "server did not become ready");
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Sends SIGTERM.
    pub fn terminate(&self) {
        self.signal("TERM");
    }

    /// Sends a signal by name (`TERM`, `INT`).
    pub fn signal(&self, name: &str) {
        let status = Command::new("kill")
            .args([&format!("-{name}"), &self.child.id().to_string()])
            .status()
            .expect("kill runs");
        assert!(status.success());
    }

    /// `host:port` of the HTTP listener.
    pub fn http_addr(&self) -> &str {
        self.http.trim_start_matches("http://")
    }

    /// `host:port` of the gRPC listener.
    pub fn grpc_addr(&self) -> &str {
        self.grpc.trim_start_matches("http://")
    }

    /// Waits up to `limit` for the server to exit.
    pub fn wait_exit(&mut self, limit: Duration) -> Option<std::process::ExitStatus> {
        let deadline = Instant::now() + limit;
        while Instant::now() < deadline {
            if let Some(status) = self.child.try_wait().expect("try_wait") {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// PNG bytes of an image.
pub fn png(img: DynamicImage) -> Vec<u8> {
    cutpose_testkit::png(&img)
}

/// A multipart body and its content type.
pub fn multipart(parts: &[(&str, &[u8])]) -> (String, Vec<u8>) {
    cutpose_testkit::multipart_body(parts)
}

/// POSTs a frame to `/v1/cut-poses`; returns status and JSON body.
pub fn post_frame(server: &Server, parts: &[(&str, &[u8])]) -> (u16, serde_json::Value) {
    post_frame_to(&server.http, parts)
}

/// [`post_frame`] to a base URL.
pub fn post_frame_to(http: &str, parts: &[(&str, &[u8])]) -> (u16, serde_json::Value) {
    let (ct, body) = multipart(parts);
    let resp = reqwest::blocking::Client::new()
        .post(format!("{http}/v1/cut-poses"))
        .header("content-type", ct)
        .body(body)
        .timeout(Duration::from_secs(60))
        .send()
        .expect("request");
    let status = resp.status().as_u16();
    (status, resp.json().unwrap_or(serde_json::Value::Null))
}

/// The planted truth of the demo models.
pub fn truth() -> serde_json::Value {
    let text = std::fs::read_to_string(root().join("models/planted/truth.json")).expect("truth.json");
    serde_json::from_str(&text).expect("json")
}

/// Runs the binary with `args` in `cwd` and returns (exit code, stdout, stderr).
pub fn run_cli(args: &[&str], cwd: &Path) -> (i32, String, String) {
    let out = Command::new(binary()).args(args).current_dir(cwd).output().expect("runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// A fresh, empty temporary folder named after `tag` and this process.
pub fn fresh_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cutpose-e2e-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// A model repository holding only the demo colour classifier (the tomato-cloud pipeline's):
/// no neural network, no tomato models.
pub fn classifier_only_repo(tag: &str) -> PathBuf {
    let dir = fresh_dir(&format!("repo-{tag}"));
    std::fs::create_dir_all(dir.join("classifier")).expect("mkdir");
    std::fs::copy(
        root().join("models/classifier/tomato-color-svm.json"),
        dir.join("classifier/tomato-color-svm.json"),
    )
    .expect("copy the demo classifier");
    std::fs::write(
        dir.join("manifest.toml"),
        "[[models]]\nname = \"svm\"\nrole = \"color_classifier\"\nformat = \"linear-svm\"\n\
         file = \"classifier/tomato-color-svm.json\"\n\n[pipelines.tomato-cloud]\ncolor_classifier = \"svm\"\n",
    )
    .expect("manifest");
    dir
}

/// Equal JSON (same keys in the same order, same strings), numbers to 1e-12; `at` names
/// the place in a failure.
pub fn assert_json_close(a: &serde_json::Value, b: &serde_json::Value, at: &str) {
    use serde_json::Value;
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap_or(f64::NAN), y.as_f64().unwrap_or(f64::NAN));
            assert!((x - y).abs() <= 1e-12, "{at}: {x} vs {y}");
        }
        (Value::Array(x), Value::Array(y)) => {
            assert_eq!(x.len(), y.len(), "{at}");
            for (i, (x, y)) in x.iter().zip(y).enumerate() {
                assert_json_close(x, y, &format!("{at}[{i}]"));
            }
        }
        (Value::Object(x), Value::Object(y)) => {
            assert_eq!(x.keys().collect::<Vec<_>>(), y.keys().collect::<Vec<_>>(), "{at}");
            for (k, v) in x {
                assert_json_close(v, &y[k], &format!("{at}.{k}"));
            }
        }
        _ => assert_eq!(a, b, "{at}"),
    }
}
