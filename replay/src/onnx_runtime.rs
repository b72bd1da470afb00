//! Finds and loads ONNX Runtime (`load-dynamic`): the library is not linked at build time,
//! so sitecap looks for it where `make setup` puts it, or where ORT_DYLIB_PATH points.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The ONNX Runtime release sitecap is built and tested against.
pub const ORT_VERSION: &str = "1.31.1";
const LIB_NAME: &str = "libonnxruntime.so.1.31.1";

#[derive(Debug, Clone, thiserror::Error)]
pub enum RuntimeError {
    #[error("ORT_DYLIB_PATH points at {0}, which does not exist; unset it to use the copy `make setup` installs, or point it at {LIB_NAME}")]
    EnvPathMissing(PathBuf),
    #[error("ONNX Runtime {ORT_VERSION} not found (looked for {LIB_NAME} in: {looked}). Run `make setup` in the sitecap checkout (it fetches the onnxruntime=={ORT_VERSION} wheel into .sitecap/onnxruntime/), or set ORT_DYLIB_PATH to the library")]
    NotFound { looked: String },
    #[error("cannot load ONNX Runtime from {path}: {reason}")]
    Load { path: PathBuf, reason: String },
}

/// The places the library is looked for, in order. The checkout's `.sitecap/` is known at
/// build time, so the binary finds it wherever the cargo target directory lives.
pub fn candidates() -> Result<Vec<PathBuf>, RuntimeError> {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()) {
        let p = PathBuf::from(p);
        return if p.exists() {
            Ok(vec![p])
        } else {
            Err(RuntimeError::EnvPathMissing(p))
        };
    }
    // SITECAP_ORT_DIR replaces the default places (for packagers, and to test the error).
    if let Some(dir) = std::env::var_os("SITECAP_ORT_DIR").filter(|p| !p.is_empty()) {
        return Ok(vec![PathBuf::from(dir).join(LIB_NAME)]);
    }
    let mut dirs = Vec::new();
    if let Ok(exe) = std::env::current_exe() {
        if let Some(dir) = exe.parent() {
            dirs.push(dir.join("onnxruntime"));
            dirs.extend(wheel_dirs(dir));
        }
    }
    let checkout = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    dirs.push(checkout.join(".sitecap/onnxruntime"));
    if let Ok(cwd) = std::env::current_dir() {
        dirs.push(cwd.join(".sitecap/onnxruntime"));
    }
    Ok(dirs.into_iter().map(|d| d.join(LIB_NAME)).collect())
}

/// A pip-installed sitecap (the wheel, docs/fleet.md) lives in `ENV/bin/`; the
/// `onnxruntime` wheel it depends on keeps the library in the same environment's
/// `lib/python3.*/site-packages/onnxruntime/capi/`.
fn wheel_dirs(bin: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(bin.join("../lib")) else {
        return Vec::new();
    };
    let mut dirs: Vec<PathBuf> = entries
        .flatten()
        .map(|e| e.path().join("site-packages/onnxruntime/capi"))
        .filter(|d| d.is_dir())
        .collect();
    dirs.sort();
    dirs
}

/// Path of the library that will be loaded.
pub fn locate() -> Result<PathBuf, RuntimeError> {
    let all = candidates()?;
    all.iter()
        .find(|p| p.is_file())
        .cloned()
        .ok_or_else(|| RuntimeError::NotFound {
            looked: all
                .iter()
                .filter_map(|p| p.parent())
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", "),
        })
}

/// What was loaded: the library's path and ONNX Runtime's own build string.
#[derive(Debug, Clone)]
pub struct RuntimeInfo {
    pub path: PathBuf,
    pub build_info: String,
    pub version: String,
}

impl RuntimeInfo {
    /// `sitecap doctor --json`: sitecap's version and the runtime found (keys sorted).
    pub fn doctor_json(&self) -> serde_json::Value {
        serde_json::json!({
            "sitecap_version": schemas::SITECAP_VERSION,
            "onnxruntime_version": self.version,
            "onnxruntime_path": self.path,
            "onnxruntime_build": self.build_info,
        })
    }

    /// `sitecap doctor`'s text: sitecap's version and the runtime's version and path.
    pub fn doctor_text(&self) -> String {
        format!(
            "sitecap      {}\nonnxruntime  {} ({})\n",
            schemas::SITECAP_VERSION,
            self.version,
            self.path.display()
        )
    }

    /// A warning when this is not the runtime sitecap is tested with.
    pub fn version_warning(&self) -> Option<String> {
        (self.version != ORT_VERSION).then(|| {
            format!(
                "warning: sitecap is tested with ONNX Runtime {ORT_VERSION}, this is {}",
                self.version
            )
        })
    }
}

static RUNTIME: OnceLock<Result<(ort::environment::Environment, RuntimeInfo), RuntimeError>> =
    OnceLock::new();

/// Loads ONNX Runtime once per process and creates the shared environment.
pub fn environment() -> Result<&'static ort::environment::Environment, RuntimeError> {
    load().map(|(env, _)| env)
}

/// Information about the loaded runtime (loading it if needed).
pub fn info() -> Result<RuntimeInfo, RuntimeError> {
    load().map(|(_, info)| info.clone())
}

fn load() -> Result<&'static (ort::environment::Environment, RuntimeInfo), RuntimeError> {
    RUNTIME
        .get_or_init(|| {
            let path = locate()?;
            let load_err = |reason: String| RuntimeError::Load {
                path: path.clone(),
                reason,
            };
            let env = ort::environment::init_from(&path)
                .map_err(|e| load_err(e.to_string()))?
                .with_name("sitecap")
                .with_telemetry(false)
                .build()
                .map_err(|e| load_err(e.to_string()))?;
            let build_info = ort::info().to_string();
            let version = library_version(&path).map_err(load_err)?;
            Ok((
                env,
                RuntimeInfo {
                    path: path.clone(),
                    build_info,
                    version,
                },
            ))
        })
        .as_ref()
        .map_err(Clone::clone)
}

/// The library's own version string (`OrtGetApiBase()->GetVersionString()`), asked of the
/// very file that was loaded rather than inferred from its name.
fn library_version(path: &Path) -> Result<String, String> {
    // SAFETY: the file was just loaded by ort as ONNX Runtime, so dlopen returns the same
    // handle; OrtGetApiBase has this signature in every ONNX Runtime release, and the
    // version string it returns is static and NUL-terminated.
    unsafe {
        let lib = libloading::Library::new(path).map_err(|e| e.to_string())?;
        let get_base: libloading::Symbol<unsafe extern "C" fn() -> *const ort::sys::OrtApiBase> =
            lib.get(b"OrtGetApiBase").map_err(|e| e.to_string())?;
        let base = get_base();
        if base.is_null() {
            return Err("OrtGetApiBase returned null".into());
        }
        let s = ((*base).GetVersionString)();
        if s.is_null() {
            return Err("GetVersionString returned null".into());
        }
        Ok(std::ffi::CStr::from_ptr(s).to_string_lossy().into_owned())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_set_up_copy_is_among_the_candidates() {
        if std::env::var_os("ORT_DYLIB_PATH").is_some() {
            return;
        }
        let c = candidates().expect("no env override");
        assert!(c
            .iter()
            .any(|p| p.ends_with(".sitecap/onnxruntime/libonnxruntime.so.1.31.1")));
    }

    #[test]
    fn the_runtime_loads_when_set_up() {
        match locate() {
            Ok(_) => {
                let info = info().expect("the located library loads");
                assert_eq!(info.version, ORT_VERSION, "build info: {}", info.build_info);
            }
            Err(e) => eprintln!("skipping: {e}"),
        }
    }
}
