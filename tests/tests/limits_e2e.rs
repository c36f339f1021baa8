//! What a client can exhaust, bounded, through the real binary: places in flight taken
//! before bodies are read, stalled bodies, silent and idle connections, a flood of
//! connections under a low fd limit, the drain deadline, work past its deadline, and the
//! pixel budget. Small limits via flags keep each case to seconds.

mod common;

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use common::{Launch, Server, png, post_frame, root};
use image::{DynamicImage, RgbImage};

/// The head of a multipart POST to `/v1/cut-poses` announcing `len` body bytes.
fn post_head(len: usize) -> String {
    format!(
        "POST /v1/cut-poses HTTP/1.1\r\nHost: test\r\nContent-Type: multipart/form-data; boundary=b\r\n\
         Content-Length: {len}\r\n\r\n"
    )
}

/// The start of a body part, so the server is inside the `rgb` part when the body stalls.
const PART_START: &[u8] = b"--b\r\nContent-Disposition: form-data; name=\"rgb\"\r\n\r\n";

fn connect(addr: &str) -> TcpStream {
    let s = TcpStream::connect(addr).expect("connects");
    s.set_nodelay(true).expect("nodelay");
    s
}

/// The response head read within `limit`, if one came.
fn response_within(stream: &mut TcpStream, limit: Duration) -> Option<String> {
    let deadline = Instant::now() + limit;
    let mut got = Vec::new();
    let mut buf = [0u8; 4096];
    while Instant::now() < deadline {
        stream.set_read_timeout(Some(Duration::from_millis(50))).expect("timeout");
        match stream.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => {
                got.extend_from_slice(&buf[..n]);
                if got.windows(4).any(|w| w == b"\r\n\r\n") {
                    return Some(String::from_utf8_lossy(&got).to_lowercase());
                }
            }
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
            Err(_) => break,
        }
    }
    (!got.is_empty()).then(|| String::from_utf8_lossy(&got).to_lowercase())
}

/// Whether the server closes `stream` within `limit` (reads end or fail).
fn closed_within(stream: &mut TcpStream, limit: Duration) -> bool {
    let deadline = Instant::now() + limit;
    let mut buf = [0u8; 4096];
    while Instant::now() < deadline {
        stream.set_read_timeout(Some(Duration::from_millis(50))).expect("timeout");
        match stream.read(&mut buf) {
            Ok(0) => return true,
            Ok(_) => {}
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
            Err(_) => return true,
        }
    }
    false
}

fn live(server: &Server, limit: Duration) -> Option<u16> {
    reqwest::blocking::Client::new()
        .get(format!("{}/health/live", server.http))
        .timeout(limit)
        .send()
        .ok()
        .map(|r| r.status().as_u16())
}

fn small_frame() -> Vec<u8> {
    png(DynamicImage::ImageRgb8(RgbImage::new(64, 48)))
}

#[test]
fn overload_is_answered_before_the_body_is_read_and_a_stalled_body_gets_408() {
    let server =
        Server::start(&root().join("models"), &["--max-in-flight", "1", "--body-idle-timeout-s", "1.5"]);
    // A takes the only place and stalls inside its body.
    let mut a = connect(server.http_addr());
    a.write_all(post_head(1_000_000).as_bytes()).expect("head");
    a.write_all(PART_START).expect("part");
    a.write_all(&[7u8; 1000]).expect("some body");
    std::thread::sleep(Duration::from_millis(300));
    // B announces a large body and sends none of it: 429 at once, nothing read.
    let started = Instant::now();
    let mut b = connect(server.http_addr());
    b.write_all(post_head(30_000_000).as_bytes()).expect("head");
    let head = response_within(&mut b, Duration::from_secs(1)).unwrap_or_default();
    assert!(head.starts_with("http/1.1 429"), "over the limit, before the body: {head:?}");
    assert!(head.contains("retry-after: 1"), "{head}");
    assert!(started.elapsed() < Duration::from_secs(1));
    assert_eq!(live(&server, Duration::from_secs(2)), Some(200));
    // A's body made no progress for 1.5 s: dropped with 408, and its place is free again.
    let head = response_within(&mut a, Duration::from_secs(4)).unwrap_or_default();
    assert!(head.starts_with("http/1.1 408"), "stalled body: {head:?}");
    let (status, json) = post_frame(&server, &[("rgb", &small_frame())]);
    assert_eq!(status, 200, "{json}");
}

#[test]
fn silent_half_header_and_idle_keep_alive_connections_are_closed() {
    let server = Server::start(&root().join("models"), &["--header-read-timeout-s", "0.5"]);
    let mut silent = connect(server.http_addr());
    let mut half = connect(server.http_addr());
    half.write_all(b"GET /health/live HTTP/1.1\r\nHo").expect("half a head");
    let mut idle = connect(server.http_addr());
    idle.write_all(b"GET /health/live HTTP/1.1\r\nHost: test\r\n\r\n").expect("request");
    let head = response_within(&mut idle, Duration::from_secs(2)).unwrap_or_default();
    assert!(head.starts_with("http/1.1 200"), "{head:?}");
    for (name, conn) in [("silent", &mut silent), ("half-header", &mut half), ("idle keep-alive", &mut idle)]
    {
        assert!(closed_within(conn, Duration::from_secs(3)), "{name} connection still open");
    }
    assert_eq!(live(&server, Duration::from_secs(2)), Some(200));
}

/// CPU seconds the process has used (user + system).
fn cpu_seconds(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).expect("stat");
    let fields: Vec<&str> = stat.rsplit_once(')').expect("comm").1.split_whitespace().collect();
    // Fields 14 and 15 of stat(5), counted from the state field (3).
    let ticks: f64 = fields[11].parse::<f64>().expect("utime") + fields[12].parse::<f64>().expect("stime");
    ticks / 100.0
}

#[test]
fn a_connection_flood_under_a_low_fd_limit_leaves_health_reachable_and_the_cpu_idle() {
    let log = std::env::temp_dir().join(format!("cutpose-flood-{}.log", std::process::id()));
    let launch = Launch { nofile: Some(160), log: Some(log.clone()) };
    // Long header timeout: eviction, not the timeout, must keep the server reachable.
    let server = Server::launch(&root().join("models"), &["--header-read-timeout-s", "60"], &launch);
    let mut flood: Vec<TcpStream> = (0..300).map(|_| connect(server.http_addr())).collect();
    std::thread::sleep(Duration::from_millis(500));
    for _ in 0..3 {
        assert_eq!(live(&server, Duration::from_secs(3)), Some(200), "HTTP flood locked out /health/live");
    }
    flood.extend((0..300).map(|_| connect(server.grpc_addr())));
    std::thread::sleep(Duration::from_millis(500));
    let pid = server.child.id();
    let before = cpu_seconds(pid);
    std::thread::sleep(Duration::from_secs(2));
    let used = cpu_seconds(pid) - before;
    assert!(used < 0.5, "{used:.2} CPU seconds in 2 s with idle gRPC connections");
    assert_eq!(live(&server, Duration::from_secs(3)), Some(200), "gRPC flood locked out /health/live");
    drop(flood);
    let text = std::fs::read_to_string(&log).unwrap_or_default();
    let _ = std::fs::remove_file(&log);
    assert!(text.matches("Too many open files").count() <= 1, "log:\n{text}");
}

/// Sends a multipart head and then one body byte every 100 ms until the connection fails.
fn trickle(addr: String) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let mut s = connect(&addr);
        let _ = s.write_all(post_head(1_000_000).as_bytes());
        let _ = s.write_all(PART_START);
        for _ in 0..600 {
            if s.write_all(b"x").is_err() {
                return;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    })
}

#[test]
fn sigterm_drains_until_its_deadline_and_a_second_signal_exits_at_once() {
    let mut server = Server::start(&root().join("models"), &["--shutdown-grace-s", "1"]);
    let _upload = trickle(server.http_addr().to_string());
    std::thread::sleep(Duration::from_millis(300));
    server.terminate();
    let exit = server.wait_exit(Duration::from_secs(6)).expect("exits after the 1 s drain deadline");
    assert!(exit.success(), "{exit:?}");

    let mut server = Server::start(&root().join("models"), &["--shutdown-grace-s", "60"]);
    let _upload = trickle(server.http_addr().to_string());
    std::thread::sleep(Duration::from_millis(300));
    server.terminate();
    std::thread::sleep(Duration::from_millis(300));
    assert!(server.child.try_wait().expect("try_wait").is_none(), "still draining");
    server.signal("INT");
    assert!(server.wait_exit(Duration::from_secs(3)).is_some(), "a second signal exits at once");
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 == 1 { (crc >> 1) ^ 0xEDB8_8320 } else { crc >> 1 };
        }
    }
    !crc
}

/// A PNG that declares `w`×`h` RGBA16 in a valid header, followed by junk image data.
fn declared_png(w: u32, h: u32) -> Vec<u8> {
    let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut chunk = |kind: &[u8], data: &[u8]| {
        out.extend_from_slice(&(data.len() as u32).to_be_bytes());
        let mut body = kind.to_vec();
        body.extend_from_slice(data);
        out.extend_from_slice(&body);
        out.extend_from_slice(&crc32(&body).to_be_bytes());
    };
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&w.to_be_bytes());
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[16, 6, 0, 0, 0]);
    chunk(b"IHDR", &ihdr);
    chunk(b"IDAT", &[0x78, 0x9c, 1, 2, 3, 4]);
    chunk(b"IEND", &[]);
    out
}

fn in_flight(server: &Server) -> f64 {
    let text =
        reqwest::blocking::get(format!("{}/metrics", server.http)).expect("metrics").text().expect("text");
    text.lines()
        .find_map(|l| l.strip_prefix("cutpose_requests_in_flight "))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or(-1.0)
}

#[test]
fn work_past_its_deadline_keeps_its_place_and_images_over_the_pixel_budget_are_refused() {
    let args = ["--max-in-flight", "1", "--request-timeout-s", "0.05", "--max-image-pixels", "2100000"];
    let server = Server::start(&root().join("models"), &args);
    // Over the budget, refused from the header: 413 (not 400 for the junk data after it).
    let camera: &[u8] = br#"{"fx": 600, "fy": 600, "cx": 320, "cy": 240}"#;
    let big = png(DynamicImage::ImageRgb8(RgbImage::new(2100, 1001)));
    let bomb = declared_png(8192, 8192);
    let raw_opts: &[u8] = br#"{"depth_raw": {"dtype": "u16", "width": 3000, "height": 1000}}"#;
    let small = small_frame();
    let raw_depth = vec![0u8; 3000 * 1000 * 2];
    type Parts<'a> = Vec<(&'a str, &'a [u8])>;
    let cases: Vec<(&str, Parts)> = vec![
        ("rgb over the budget", vec![("rgb", &big)]),
        ("declared 8192² RGBA16", vec![("rgb", &bomb)]),
        (
            "raw depth over the budget",
            vec![("rgb", &small), ("depth", &raw_depth), ("camera", camera), ("options", raw_opts)],
        ),
    ];
    for (name, parts) in &cases {
        let (status, json) = post_frame(&server, parts);
        assert_eq!(status, 413, "{name}: {json}");
    }
    // 2000×1050 is under the budget but takes longer than 50 ms: 503, yet its work keeps
    // the only place until it ends, so the next request is refused rather than started.
    let frame = png(DynamicImage::ImageRgb8(RgbImage::new(2000, 1050)));
    let (status, json) = post_frame(&server, &[("rgb", &frame)]);
    assert_eq!(status, 503, "{json}");
    let (status, json) = post_frame(&server, &[("rgb", &frame)]);
    assert_eq!(status, 429, "the place is still held by the work past its deadline: {json}");
    let deadline = Instant::now() + Duration::from_secs(30);
    while in_flight(&server) != 0.0 {
        assert!(Instant::now() < deadline, "the work never ended");
        std::thread::sleep(Duration::from_millis(50));
    }
    let (status, json) = post_frame(&server, &[("rgb", &frame)]);
    assert_eq!(status, 503, "admitted again once the work ended: {json}");
}

/// `cutpose_memory_bytes{kind="KIND"}` from `/metrics`.
fn memory_bytes(server: &Server, kind: &str) -> f64 {
    let metrics =
        reqwest::blocking::get(format!("{}/metrics", server.http)).expect("metrics").text().expect("text");
    let key = format!("cutpose_memory_bytes{{kind=\"{kind}\"}} ");
    metrics.lines().find_map(|l| l.strip_prefix(&key)).and_then(|v| v.trim().parse().ok()).unwrap_or(-1.0)
}

#[test]
fn live_memory_returns_to_its_warm_level_after_requests() {
    let server = Server::start(&root().join("models"), &[]);
    let dir = root().join("examples/frame");
    let read = |f: &str| std::fs::read(dir.join(f)).expect("demo frame");
    let (rgb, depth, camera) = (read("rgb.png"), read("depth.png"), read("camera.json"));
    let parts: [(&str, &[u8]); 3] = [("rgb", &rgb), ("depth", &depth), ("camera", &camera)];
    let post = || {
        let (status, json) = post_frame(&server, &parts);
        assert_eq!(status, 200, "{json}");
    };
    // A few requests warm every lazily built structure (thread-local scratch, pools).
    for _ in 0..4 {
        post();
    }
    let warm = memory_bytes(&server, "allocated");
    assert!(warm > 1e6, "the allocator's statistics are exported: {warm}");
    assert!(memory_bytes(&server, "resident") >= warm);
    for _ in 0..24 {
        post();
    }
    // Everything a request allocates (decoded frames, tensors, ONNX Runtime's buffers: its
    // arena is off by default) is freed when it ends: no growth per request.
    let after = memory_bytes(&server, "allocated");
    assert!(after - warm < 2e6, "live memory grew from {warm} to {after} bytes over 24 requests");
}
