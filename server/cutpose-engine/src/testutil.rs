//! Helpers shared by the unit tests.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

/// A fresh directory under the system temp dir, removed on drop.
pub struct TempDir(PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> Self {
        static COUNT: AtomicUsize = AtomicUsize::new(0);
        let n = COUNT.fetch_add(1, Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("cutpose-engine-{}-{tag}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("create temp dir");
        Self(dir)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The repository root (two levels above this crate).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The project's generated models folder.
pub fn models_dir() -> PathBuf {
    repo_root().join("models")
}

/// The genuine Ultralytics export in `shared/fixtures/`, if this checkout has `shared/` beside it.
pub fn ultralytics_fixture() -> Option<PathBuf> {
    let p = repo_root().join("../shared/fixtures/ultralytics-yolov8n-640.onnx");
    if p.is_file() {
        Some(p)
    } else {
        eprintln!("note: {} is absent; skipping the genuine-export check", p.display());
        None
    }
}
