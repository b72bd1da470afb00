//! The manifest: what a directory holds and what it was made from, by which binary.

use crate::{write_atomic, AuditError};
use ed25519_dalek::{Signer, SigningKey};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::io::Read;
use std::path::{Path, PathBuf};

/// The manifest's file name inside the directory it describes.
pub const MANIFEST: &str = "manifest.json";
/// The signature's file name: `ed25519 <hex>` over the manifest's exact bytes.
pub const SIGNATURE: &str = "manifest.sig";
const FORMAT: &str = "sitecap-manifest/1";

/// The program that made the directory.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct Tool {
    pub sitecap_version: String,
    pub git_commit: String,
    /// sha256 of the sitecap executable.
    pub binary_sha256: String,
    /// The command line, as run.
    pub command: String,
}

impl Tool {
    /// This process as the program: the running executable's sha256 (empty when it cannot
    /// be read) and its command line, with the version and commit it was built as.
    ///
    /// ```
    /// let tool = audit::Tool::current("0.1.0", "abc123");
    /// assert_eq!(tool.git_commit, "abc123");
    /// assert!(!tool.command.is_empty());
    /// ```
    pub fn current(sitecap_version: &str, git_commit: &str) -> Tool {
        let binary_sha256 = std::env::current_exe()
            .ok()
            .and_then(|p| hash_file(&p).ok())
            .map(|(h, _)| h)
            .unwrap_or_default();
        Tool {
            sitecap_version: sitecap_version.into(),
            git_commit: git_commit.into(),
            binary_sha256,
            command: std::env::args().collect::<Vec<_>>().join(" "),
        }
    }
}

/// A file of the directory, by its path relative to the directory.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct FileEntry {
    pub path: String,
    pub sha256: String,
    pub bytes: u64,
}

/// A file the directory was made from.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct InputEntry {
    /// "run", "gt", "session", "model", "pipeline", "metrics", "compare", ...
    pub role: String,
    pub path: String,
    pub sha256: String,
    pub bytes: u64,
    /// What the file is, where that helps a reader (a model's name@version, a run's id).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub note: String,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Manifest {
    pub format: String,
    /// "metrics", "compare" or "report".
    pub kind: String,
    #[serde(flatten)]
    pub tool: Tool,
    pub outputs: Vec<FileEntry>,
    pub inputs: Vec<InputEntry>,
    /// The signer's public key (hex); None when the manifest is not signed.
    pub public_key: Option<String>,
}

/// sha256 (hex) and size of a file, streamed.
pub fn hash_file(path: &Path) -> Result<(String, u64), AuditError> {
    let mut f = std::fs::File::open(path).map_err(|e| AuditError::io(path, e))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    let mut n = 0u64;
    loop {
        let k = f.read(&mut buf).map_err(|e| AuditError::io(path, e))?;
        if k == 0 {
            break;
        }
        h.update(&buf[..k]);
        n += k as u64;
    }
    Ok((hex::encode(h.finalize()), n))
}

/// Every regular file under `dir` but the manifest and its signature, relative, sorted.
pub(crate) fn list_files(dir: &Path) -> Result<Vec<String>, AuditError> {
    let mut out = Vec::new();
    let mut stack = vec![PathBuf::new()];
    while let Some(rel) = stack.pop() {
        let here = dir.join(&rel);
        let rd = std::fs::read_dir(&here).map_err(|e| AuditError::io(&here, e))?;
        for entry in rd {
            let entry = entry.map_err(|e| AuditError::io(&here, e))?;
            let name = rel.join(entry.file_name());
            let kind = entry.file_type().map_err(|e| AuditError::io(&here, e))?;
            if kind.is_dir() {
                stack.push(name);
            } else {
                let s = name.to_string_lossy().replace('\\', "/");
                if s != MANIFEST && s != SIGNATURE {
                    out.push(s);
                }
            }
        }
    }
    out.sort();
    Ok(out)
}

impl InputEntry {
    /// Every file under `dir` (its manifest too), hashed as inputs of `role`, sorted by
    /// path: a directory a report was made from.
    pub fn all_in(role: &str, dir: &Path) -> Result<Vec<Self>, AuditError> {
        let mut files = Vec::new();
        let mut stack = vec![dir.to_path_buf()];
        while let Some(d) = stack.pop() {
            let reading = |source| AuditError::Step {
                context: format!("reading {}", d.display()),
                source,
            };
            for e in std::fs::read_dir(&d).map_err(reading)? {
                let p = e.map_err(|e| AuditError::io(&d, e))?.path();
                if p.is_dir() {
                    stack.push(p);
                } else {
                    files.push(p);
                }
            }
        }
        files.sort();
        files.iter().map(|p| Self::of(role, p, "")).collect()
    }

    /// Hashes `path` as an input of `role`.
    pub fn of(role: &str, path: &Path, note: &str) -> Result<Self, AuditError> {
        let (sha256, bytes) = hash_file(path)?;
        // Absolute, so that the manifest can be checked from anywhere on the machine.
        let path = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
        Ok(InputEntry {
            role: role.to_string(),
            path: path.display().to_string(),
            sha256,
            bytes,
            note: note.to_string(),
        })
    }
}

impl Manifest {
    /// Describes `dir` as it is now.
    pub fn of_dir(
        dir: &Path,
        kind: &str,
        tool: Tool,
        inputs: Vec<InputEntry>,
    ) -> Result<Self, AuditError> {
        let outputs = list_files(dir)?
            .into_iter()
            .map(|rel| {
                let (sha256, bytes) = hash_file(&dir.join(&rel))?;
                Ok(FileEntry {
                    path: rel,
                    sha256,
                    bytes,
                })
            })
            .collect::<Result<_, AuditError>>()?;
        Ok(Manifest {
            format: FORMAT.into(),
            kind: kind.into(),
            tool,
            outputs,
            inputs,
            public_key: None,
        })
    }

    /// Writes `dir/manifest.json` and, with a key, `dir/manifest.sig`; returns their paths.
    pub fn write(
        mut self,
        dir: &Path,
        key: Option<&SigningKey>,
    ) -> Result<Vec<PathBuf>, AuditError> {
        self.public_key = key.map(|k| hex::encode(k.verifying_key().as_bytes()));
        let path = dir.join(MANIFEST);
        let mut bytes = serde_json::to_vec_pretty(&self).map_err(|e| AuditError::Manifest {
            path: path.clone(),
            message: e.to_string(),
        })?;
        bytes.push(b'\n');
        let mut written = vec![path.clone()];
        let sig_path = dir.join(SIGNATURE);
        match key {
            Some(k) => {
                let sig = k.sign(&bytes);
                let line = format!("ed25519 {}\n", hex::encode(sig.to_bytes()));
                write_atomic(&sig_path, line.as_bytes(), true)?;
                written.push(sig_path);
            }
            None => match std::fs::remove_file(&sig_path) {
                // A stale signature of an earlier manifest must not stay beside this one.
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(AuditError::io(&sig_path, e)),
            },
        }
        write_atomic(&path, &bytes, true)?;
        Ok(written)
    }

    /// Reads `dir/manifest.json`, returning it with its exact bytes (what the signature covers).
    pub fn read(dir: &Path) -> Result<(Self, Vec<u8>), AuditError> {
        let path = dir.join(MANIFEST);
        let bytes = std::fs::read(&path).map_err(|e| AuditError::Manifest {
            path: path.clone(),
            message: format!("cannot read the manifest ({e}); was this directory written by sitecap metrics, compare or report?"),
        })?;
        let m: Manifest = serde_json::from_slice(&bytes).map_err(|e| AuditError::Manifest {
            path: path.clone(),
            message: format!("not a sitecap manifest: {e}"),
        })?;
        if m.format != FORMAT {
            return Err(AuditError::Manifest {
                path,
                message: format!("format {:?} is not {FORMAT:?}", m.format),
            });
        }
        Ok((m, bytes))
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_current_tool_is_this_executable() {
        let tool = super::Tool::current("9.9.9", "c0ffee");
        let exe = std::env::current_exe().unwrap();
        assert_eq!(tool.binary_sha256, super::hash_file(&exe).unwrap().0);
        assert_eq!(tool.sitecap_version, "9.9.9");
        assert_eq!(tool.command, std::env::args().collect::<Vec<_>>().join(" "));
    }

    #[test]
    fn every_file_of_a_directory_is_an_input_by_path() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("metrics");
        std::fs::create_dir_all(dir.join("run-1")).unwrap();
        for (name, text) in [("run-1/summary.parquet", "a"), (super::MANIFEST, "{}")] {
            std::fs::write(dir.join(name), text).unwrap();
        }
        let all = super::InputEntry::all_in("metrics", &dir).unwrap();
        let names: Vec<&str> = all
            .iter()
            .map(|e| e.path.rsplit(['/', '\\']).next().unwrap_or_default())
            .collect();
        assert_eq!(
            names,
            [super::MANIFEST, "summary.parquet"],
            "sorted by path"
        );
        assert!(all.iter().all(|e| e.role == "metrics" && e.note.is_empty()));
        assert_eq!(
            all[1].sha256,
            super::hash_file(&dir.join("run-1/summary.parquet"))
                .unwrap()
                .0
        );
        let missing = super::InputEntry::all_in("metrics", &tmp.path().join("none"));
        assert!(missing.unwrap_err().to_string().starts_with("reading "));
    }
}
