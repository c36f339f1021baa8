//! `tritonclient` (Python) against both servers, when a Python with `tritonclient[grpc,http]`
//! and numpy is named by `CUTPOSE_TRITONCLIENT_PYTHON`; otherwise the test says so and
//! passes. The script also checks that every field of our `inference` proto has Triton's
//! number, type and label.

use cutpose::http::{HttpConfig, router};

use super::common::{GrpcServer, service};

#[tokio::test]
async fn tritonclient_talks_to_both_servers() {
    let Ok(python) = std::env::var("CUTPOSE_TRITONCLIENT_PYTHON") else {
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
