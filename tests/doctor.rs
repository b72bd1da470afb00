//! `sitecap doctor`: the set-up's ONNX Runtime is found without any configuration, and
//! its absence gives an error that names the fix.

mod common;
use common::*;

#[test]
fn onnx_runtime_is_found_without_configuration() {
    let o = sitecap()
        .args(["doctor", "--json"])
        .env_remove("ORT_DYLIB_PATH")
        .env_remove("SITECAP_ORT_DIR")
        .output()
        .expect("runs");
    if !o.status.success() {
        assert!(!strict(), "doctor failed under make test:\n{}", stderr(&o));
        eprintln!("skipping: ONNX Runtime not set up: {}", stderr(&o));
        return;
    }
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(v["onnxruntime_version"], "1.31.1");
    assert!(v["onnxruntime_path"]
        .as_str()
        .unwrap_or("")
        .ends_with("libonnxruntime.so.1.31.1"));
}

#[test]
fn a_missing_runtime_names_the_fix() {
    let empty = tempfile::tempdir().expect("tmp");
    let o = sitecap()
        .arg("doctor")
        .env_remove("ORT_DYLIB_PATH")
        .env("SITECAP_ORT_DIR", empty.path())
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(1));
    let err = stderr(&o);
    assert!(
        err.contains("make setup") && err.contains("ORT_DYLIB_PATH"),
        "{err}"
    );
    let o = sitecap()
        .arg("doctor")
        .env("ORT_DYLIB_PATH", "/no/such/libonnxruntime.so")
        .output()
        .expect("runs");
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("/no/such/libonnxruntime.so"),
        "{}",
        stderr(&o)
    );
}
