//! Finding and loading the ONNX Runtime shared library, once per process.
//!
//! ort is built with `load-dynamic`: nothing is linked at build time, so the library is
//! searched at start in this order:
//! 1. an explicit path (`--ort-lib`);
//! 2. `ORT_DYLIB_PATH`;
//! 3. the project virtualenv (`.venv/lib/python3*/site-packages/onnxruntime/capi/
//!    libonnxruntime.so.1.31*`) in the current directory and its ancestors, then in the
//!    executable's directory and its ancestors (the binary lives at
//!    `<repo>/target/release/cutpose`);
//! 4. the system library (`libonnxruntime.so.1.31*`, then `libonnxruntime.so`) in the usual
//!    library directories.
//!
//! [`discover`] is the pure search (the roots are injected, so tests don't depend on the
//! process environment); [`ensure_loaded`] searches with the process's roots, loads the
//! library with `ort::init_from` and builds the one ONNX Runtime environment the process
//! may have.

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use ort::environment::Environment;
use serde::Serialize;

/// The ONNX Runtime minor version the bindings are built for (`api-31`).
pub const ORT_MINOR: u32 = ort::MINOR_VERSION;

/// The fix printed when no library is found.
pub const SETUP_HINT: &str =
    "run `scripts/setup` (creates .venv with onnxruntime 1.31), or pass --ort-lib / set ORT_DYLIB_PATH";

/// Where to look for the library. [`SearchRoots::from_process`] fills it from the process;
/// tests build it by hand.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SearchRoots {
    /// A path given on the command line; when set, nothing else is tried.
    pub explicit: Option<PathBuf>,
    /// The value of `ORT_DYLIB_PATH`, when set and non-empty; when set, nothing after it is tried.
    pub env_path: Option<PathBuf>,
    /// Directories whose ancestors (themselves included) may hold the project's `.venv/`.
    pub venv_starts: Vec<PathBuf>,
    /// System library directories.
    pub system_dirs: Vec<PathBuf>,
}

impl SearchRoots {
    /// The roots of this process: `explicit`, `ORT_DYLIB_PATH`, the current directory and
    /// the executable's directory, and the usual library directories (plus `LD_LIBRARY_PATH`).
    pub fn from_process(explicit: Option<&Path>) -> Self {
        let env_path = std::env::var_os("ORT_DYLIB_PATH").filter(|v| !v.is_empty()).map(PathBuf::from);
        let mut venv_starts = Vec::new();
        if let Ok(cwd) = std::env::current_dir() {
            venv_starts.push(cwd);
        }
        if let Some(dir) = std::env::current_exe().ok().and_then(|exe| exe.parent().map(Path::to_path_buf)) {
            venv_starts.push(dir);
        }
        let mut system_dirs: Vec<PathBuf> = std::env::var_os("LD_LIBRARY_PATH")
            .map(|v| std::env::split_paths(&v).filter(|p| !p.as_os_str().is_empty()).collect())
            .unwrap_or_default();
        system_dirs.extend(
            [
                "/usr/local/lib",
                "/usr/local/lib64",
                "/usr/lib/x86_64-linux-gnu",
                "/usr/lib/aarch64-linux-gnu",
                "/usr/lib64",
                "/usr/lib",
                "/lib/x86_64-linux-gnu",
                "/lib",
            ]
            .map(PathBuf::from),
        );
        Self { explicit: explicit.map(Path::to_path_buf), env_path, venv_starts, system_dirs }
    }
}

/// Why ONNX Runtime could not be found or loaded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OrtError {
    /// A path that was named explicitly does not exist or is not a file.
    #[error("ONNX Runtime library {path} (from {origin}) does not exist or is not a file; {SETUP_HINT}")]
    Missing {
        /// The path as given.
        path: PathBuf,
        /// Who named it: `--ort-lib` or `ORT_DYLIB_PATH`.
        origin: &'static str,
    },
    /// Nothing was found anywhere.
    #[error("ONNX Runtime 1.{ORT_MINOR} not found; searched {}; {SETUP_HINT}", .searched.join(", "))]
    NotFound {
        /// What was searched, in order.
        searched: Vec<String>,
    },
    /// The file exists but could not be loaded (not a library, too old, …).
    #[error("could not load ONNX Runtime from {path}: {reason}")]
    Load {
        /// The library file.
        path: PathBuf,
        /// The loader's message.
        reason: String,
    },
    /// ONNX Runtime is loaded already, from another file: a process holds only one.
    #[error("ONNX Runtime is already loaded from {loaded}; cannot also load {requested}")]
    AlreadyLoaded {
        /// The library in use.
        loaded: PathBuf,
        /// The one asked for now.
        requested: PathBuf,
    },
    /// Creating the ONNX Runtime environment failed.
    #[error("could not create the ONNX Runtime environment: {0}")]
    Environment(String),
}

/// The ONNX Runtime in use.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct OrtInfo {
    /// The library file that was loaded (canonical path).
    pub path: PathBuf,
    /// `major.minor` as the library itself reports it (`OrtGetApiBase()->GetVersionString`,
    /// through `ort::util::probe`; ort exposes no safe call for the patch level).
    pub version: String,
    /// ONNX Runtime's build string (`GetBuildInfoString`: git commit, build type).
    pub build_info: String,
    /// The C API version the bindings use.
    pub api_version: u32,
}

struct Loaded {
    info: OrtInfo,
    environment: Environment,
}

static LOADED: OnceLock<Loaded> = OnceLock::new();
static LOADING: Mutex<()> = Mutex::new(());

/// Finds the library with the process's roots, loads it and creates the process's ONNX
/// Runtime environment, all once; later calls return the same [`OrtInfo`]. An `explicit`
/// path naming another file than the one loaded already is refused.
pub fn ensure_loaded(explicit: Option<&Path>) -> Result<OrtInfo, OrtError> {
    if let Some(loaded) = LOADED.get() {
        return check_same(&loaded.info, explicit);
    }
    // A poisoned lock only means another thread panicked while loading; the OnceLock below
    // still tells whether it finished.
    let _guard = LOADING.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(loaded) = LOADED.get() {
        return check_same(&loaded.info, explicit);
    }
    let path = discover(&SearchRoots::from_process(explicit))?;
    let loaded = load(&path)?;
    let info = loaded.info.clone();
    tracing::info!(path = %info.path.display(), version = %info.version, "loaded ONNX Runtime");
    // Cannot already be set: we hold LOADING and checked above.
    let _ = LOADED.set(loaded);
    Ok(info)
}

/// The process's ONNX Runtime environment, once [`ensure_loaded`] has succeeded.
pub(crate) fn environment() -> Option<&'static Environment> {
    LOADED.get().map(|l| &l.environment)
}

/// What [`ensure_loaded`] loaded, if it has.
pub fn loaded() -> Option<OrtInfo> {
    LOADED.get().map(|l| l.info.clone())
}

fn check_same(info: &OrtInfo, explicit: Option<&Path>) -> Result<OrtInfo, OrtError> {
    match explicit {
        Some(p) if fs::canonicalize(p).ok().as_deref() != Some(info.path.as_path()) => {
            Err(OrtError::AlreadyLoaded { loaded: info.path.clone(), requested: p.to_path_buf() })
        }
        _ => Ok(info.clone()),
    }
}

fn load(path: &Path) -> Result<Loaded, OrtError> {
    // ort resolves a relative path against the executable's directory, and panics if it
    // cannot find the executable: hand it an absolute one.
    let path = fs::canonicalize(path)
        .map_err(|e| OrtError::Load { path: path.to_path_buf(), reason: e.to_string() })?;
    // `init_from` dlopens the file and checks its version (>= 1.31) but returns Ok without
    // looking at the path once a library is loaded; LOADED guards against that.
    let builder =
        ort::init_from(&path).map_err(|e| OrtError::Load { path: path.clone(), reason: e.to_string() })?;
    let environment = builder
        .with_name("cutpose")
        .with_telemetry(false)
        .build()
        .map_err(|e| OrtError::Environment(e.to_string()))?;
    let version = match ort::util::probe(&path) {
        Some(minor) => format!("1.{minor}"),
        None => "unknown".to_string(),
    };
    let info = OrtInfo { path, version, build_info: ort::info().to_string(), api_version: ORT_MINOR };
    Ok(Loaded { info, environment })
}

/// Searches `roots` in order and returns the first library found (no loading).
pub fn discover(roots: &SearchRoots) -> Result<PathBuf, OrtError> {
    if let Some(path) = &roots.explicit {
        return existing_file(path, "--ort-lib");
    }
    if let Some(path) = &roots.env_path {
        return existing_file(path, "ORT_DYLIB_PATH");
    }
    let mut searched = Vec::new();
    let wanted = format!("libonnxruntime.so.1.{ORT_MINOR}");
    for start in &roots.venv_starts {
        for dir in start.ancestors() {
            let lib = dir.join(".venv/lib");
            if let Some(found) = venv_library(&lib, &wanted) {
                return Ok(found);
            }
        }
        searched.push(format!(
            "{}/.venv/lib/python3*/site-packages/onnxruntime/capi/{wanted}* and in its ancestors",
            start.display()
        ));
    }
    for dir in &roots.system_dirs {
        if let Some(found) = newest_match(dir, &wanted) {
            return Ok(found);
        }
        let plain = dir.join("libonnxruntime.so");
        if plain.is_file() {
            return Ok(plain);
        }
    }
    if !roots.system_dirs.is_empty() {
        let dirs: Vec<String> = roots.system_dirs.iter().map(|d| d.display().to_string()).collect();
        searched.push(format!("{wanted}* / libonnxruntime.so in {}", dirs.join(":")));
    }
    Err(OrtError::NotFound { searched })
}

fn existing_file(path: &Path, origin: &'static str) -> Result<PathBuf, OrtError> {
    if path.is_file() {
        Ok(path.to_path_buf())
    } else {
        Err(OrtError::Missing { path: path.to_path_buf(), origin })
    }
}

/// `<lib>/python3*/site-packages/onnxruntime/capi/<wanted>*`.
fn venv_library(lib: &Path, wanted: &str) -> Option<PathBuf> {
    let mut pythons: Vec<PathBuf> = fs::read_dir(lib)
        .ok()?
        .filter_map(Result::ok)
        .filter(|e| e.file_name().to_string_lossy().starts_with("python3"))
        .map(|e| e.path())
        .collect();
    pythons.sort();
    pythons.iter().rev().find_map(|py| newest_match(&py.join("site-packages/onnxruntime/capi"), wanted))
}

/// The file in `dir` whose name starts with `prefix` and is longest / last in order
/// (`libonnxruntime.so.1.31.1` over `libonnxruntime.so.1.31`).
fn newest_match(dir: &Path, prefix: &str) -> Option<PathBuf> {
    let mut found: Vec<PathBuf> = fs::read_dir(dir)
        .ok()?
        .filter_map(Result::ok)
        .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
        .map(|e| e.path())
        .filter(|p| p.is_file())
        .collect();
    found.sort();
    found.pop()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::TempDir;

    fn empty_roots(dir: &Path) -> SearchRoots {
        SearchRoots {
            explicit: None,
            env_path: None,
            venv_starts: vec![dir.to_path_buf()],
            system_dirs: vec![dir.join("lib")],
        }
    }

    #[test]
    fn explicit_missing_path_is_named() {
        let tmp = TempDir::new("ortlib-explicit");
        let bad = tmp.path().join("nope/libonnxruntime.so");
        let roots = SearchRoots { explicit: Some(bad.clone()), ..empty_roots(tmp.path()) };
        let err = discover(&roots).expect_err("missing file");
        let msg = err.to_string();
        assert!(msg.contains(&bad.display().to_string()), "{msg}");
        assert!(msg.contains("--ort-lib"), "{msg}");
    }

    #[test]
    fn env_path_missing_is_named() {
        let tmp = TempDir::new("ortlib-env");
        let bad = tmp.path().join("libonnxruntime.so.1.31.9");
        let roots = SearchRoots { env_path: Some(bad.clone()), ..empty_roots(tmp.path()) };
        let msg = discover(&roots).expect_err("missing").to_string();
        assert!(msg.contains("ORT_DYLIB_PATH") && msg.contains(&bad.display().to_string()), "{msg}");
    }

    #[test]
    fn nothing_found_says_how_to_fix() {
        let tmp = TempDir::new("ortlib-empty");
        let msg = discover(&empty_roots(tmp.path())).expect_err("nothing there").to_string();
        assert!(msg.contains("run `scripts/setup`"), "{msg}");
        assert!(msg.contains("--ort-lib / set ORT_DYLIB_PATH"), "{msg}");
        assert!(msg.contains(&tmp.path().display().to_string()), "says where it looked: {msg}");
    }

    #[test]
    fn finds_the_venv_in_an_ancestor() {
        let tmp = TempDir::new("ortlib-venv");
        let capi = tmp.path().join(".venv/lib/python3.11/site-packages/onnxruntime/capi");
        fs::create_dir_all(&capi).expect("mkdir");
        fs::write(capi.join("libonnxruntime.so.1.31.1"), b"").expect("write");
        let nested = tmp.path().join("target/release");
        fs::create_dir_all(&nested).expect("mkdir");
        let roots = SearchRoots { venv_starts: vec![nested], ..empty_roots(tmp.path()) };
        assert_eq!(discover(&roots).expect("found"), capi.join("libonnxruntime.so.1.31.1"));
    }

    #[test]
    fn finds_the_system_library() {
        let tmp = TempDir::new("ortlib-system");
        let lib = tmp.path().join("lib");
        fs::create_dir_all(&lib).expect("mkdir");
        fs::write(lib.join("libonnxruntime.so"), b"").expect("write");
        assert_eq!(discover(&empty_roots(tmp.path())).expect("found"), lib.join("libonnxruntime.so"));
    }

    #[test]
    fn loads_the_project_library_once() {
        let info = ensure_loaded(None).expect("the project's .venv has onnxruntime 1.31 (scripts/setup)");
        assert!(info.version.starts_with("1.31"), "{info:?}");
        assert_eq!(ensure_loaded(None).expect("again"), info);
        // Another file than the one loaded is refused rather than silently ignored.
        let tmp = TempDir::new("ortlib-other");
        let other = tmp.path().join("libonnxruntime.so");
        fs::write(&other, b"").expect("write");
        let err = ensure_loaded(Some(&other)).expect_err("different library");
        assert!(matches!(err, OrtError::AlreadyLoaded { .. }), "{err}");
    }
}
