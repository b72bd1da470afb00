//! Signed manifests for what auditors receive. A metrics, compare or report directory gets a
//! `manifest.json` listing the sha256 of every file in it and of every input it was made
//! from (sessions, annotations, runs, models, configuration, the sitecap binary), and with a
//! key a `manifest.sig`: an ed25519 signature over the manifest's exact bytes. Verifying
//! checks the signature against the auditor's public key, then every file: a changed byte, a
//! missing or an extra file, or an input that changed since, is reported by name. Such a
//! directory is written whole or not at all ([`write_signed_dir`]).

mod keys;
mod manifest;
mod signed_dir;
mod verify;

pub use ed25519_dalek::{SigningKey, VerifyingKey};
pub use keys::{keygen, load_public, load_secret, KeyPair};
pub use manifest::{hash_file, FileEntry, InputEntry, Manifest, Tool, MANIFEST, SIGNATURE};
pub use signed_dir::{check_out_dir, write_signed_dir, DirManifest};
pub use verify::{verify_dir, Verified};

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum AuditError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Key { path: PathBuf, message: String },
    #[error("{path}: {message}")]
    Manifest { path: PathBuf, message: String },
    #[error("{dir} does not verify:\n  {}", problems.join("\n  "))]
    Failed { dir: PathBuf, problems: Vec<String> },
    /// An output directory that already holds something: outputs are never overwritten
    /// (the hint names the option every command writing such a directory takes).
    #[error("{dir} already exists and is not empty; sitecap never overwrites an output directory: choose a new --out")]
    NotEmpty { dir: PathBuf },
    /// A step of writing a directory (creating, replacing, renaming) that failed.
    #[error("{context}")]
    Step {
        context: String,
        source: std::io::Error,
    },
}

impl AuditError {
    fn io(path: &Path, source: std::io::Error) -> Self {
        AuditError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// Writes `bytes` to `path` through a temporary file in the same directory, so a reader
/// never sees half a file under the final name.
fn write_atomic(path: &Path, bytes: &[u8], overwrite: bool) -> Result<(), AuditError> {
    use std::io::Write;
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut tmp = tempfile::NamedTempFile::new_in(dir).map_err(|e| AuditError::io(dir, e))?;
    tmp.write_all(bytes)
        .and_then(|()| tmp.as_file().sync_all())
        .map_err(|e| AuditError::io(path, e))?;
    let done = if overwrite {
        tmp.persist(path).map(|_| ())
    } else {
        tmp.persist_noclobber(path).map(|_| ())
    };
    done.map_err(|e| AuditError::io(path, e.error))
}
