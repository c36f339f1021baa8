//! `tritonclient` (Python) against both servers: with the Python named by
//! `CUTPOSE_TRITONCLIENT_PYTHON`, else the project's `.venv/bin/python` (scripts/setup
//! installs tritonclient there) when it can import tritonclient; without either the test
//! says so and passes. The script also checks that every field of our `inference` proto has
//! Triton's number, type and label.

use cutpose::http::{HttpConfig, router};

use super::common::{GrpcServer, service};

/// The Python to run the check with, if one can import tritonclient.
fn python_with_tritonclient() -> Option<String> {
    if let Ok(p) = std::env::var("CUTPOSE_TRITONCLIENT_PYTHON") {
        return Some(p);
    }
    let venv = concat!(env!("CARGO_MANIFEST_DIR"), "/../../.venv/bin/python");
    let imports = std::process::Command::new(venv)
        .args(["-c", "import numpy, tritonclient.grpc, tritonclient.http"])
        .output()
        .is_ok_and(|o| o.status.success());
    imports.then(|| venv.to_string())
}

#[tokio::test]
async fn tritonclient_talks_to_both_servers() {
    let Some(python) = python_with_tritonclient() else {
        eprintln!(
            "skipped: set CUTPOSE_TRITONCLIENT_PYTHON to a Python with tritonclient[grpc,http] and numpy"
        );
        return;
    };
    let service = service();
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let http_port = listener.local_addr().expect("addr").port();
    let app = router(service.clone(), &HttpConfig::default());
    let http = tokio::spawn(async move { axum::serve(listener, app).await });
    let grpc = GrpcServer::start(service).await;

    let descriptor = std::env::temp_dir().join(format!("cutpose-descriptor-{}.bin", std::process::id()));
    std::fs::write(&descriptor, cutpose::grpc::FILE_DESCRIPTOR_SET).expect("descriptor written");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/protocols/tritonclient_check.py");
    let args = [
        script.to_string(),
        http_port.to_string(),
        grpc.addr.port().to_string(),
        descriptor.display().to_string(),
    ];
    let out = tokio::task::spawn_blocking(move || std::process::Command::new(python).args(args).output())
        .await
        .expect("task")
        .expect("python runs");
    let _ = std::fs::remove_file(&descriptor);
    println!("{}", String::from_utf8_lossy(&out.stdout));
    assert!(out.status.success(), "tritonclient check failed:\n{}", String::from_utf8_lossy(&out.stderr));
    http.abort();
    grpc.shutdown().await;
}
