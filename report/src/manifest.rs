//! `manifest.json` of a metrics or compare directory (`sitecap-manifest/1`). Every field
//! defaults, so a manifest from an older or newer writer still shows what it has; the
//! signature (`manifest.sig`) is the audit's business, not the report's.

use crate::error::ReportError;
use serde::Deserialize;
use std::path::Path;

pub const MANIFEST_FILE: &str = "manifest.json";
pub const FORMAT: &str = "sitecap-manifest/1";

#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(default)]
pub struct Manifest {
    pub format: String,
    pub kind: String,
    pub sitecap_version: String,
    pub git_commit: String,
    pub binary_sha256: String,
    pub command: String,
    pub outputs: Vec<Output>,
    pub inputs: Vec<Input>,
    pub public_key: Option<String>,
}

#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(default)]
pub struct Output {
    pub path: String,
    pub sha256: String,
    pub bytes: Option<u64>,
}

#[derive(Clone, Debug, Default, Deserialize, PartialEq)]
#[serde(default)]
pub struct Input {
    pub role: String,
    pub path: String,
    pub sha256: String,
    pub bytes: Option<u64>,
    pub note: Option<String>,
}

/// The manifest in `dir`, or `None` where the directory has none.
pub fn load(dir: &Path) -> Result<Option<Manifest>, ReportError> {
    let path = dir.join(MANIFEST_FILE);
    if !path.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path).map_err(|e| ReportError::io(&path, e))?;
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|source| ReportError::Manifest { path, source })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn partial_manifest_reads_with_defaults_and_bad_json_names_the_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        assert_eq!(load(dir.path()).expect("absent"), None);
        let p = dir.path().join(MANIFEST_FILE);
        std::fs::write(
            &p,
            r#"{"kind":"metrics","inputs":[{"role":"run","path":"r.mcap"}]}"#,
        )
        .expect("write");
        let m = load(dir.path()).expect("load").expect("present");
        assert_eq!(m.kind, "metrics");
        assert_eq!(m.inputs[0].role, "run");
        assert_eq!(m.inputs[0].bytes, None);
        std::fs::write(&p, "{").expect("write");
        let e = load(dir.path()).expect_err("bad json").to_string();
        assert!(
            e.contains("manifest.json") && e.contains("not a valid manifest"),
            "{e}"
        );
    }
}
