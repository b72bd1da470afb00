//! Verifying a signed directory against the auditor's public key.

use crate::manifest::{hash_file, list_files, Manifest, SIGNATURE};
use crate::AuditError;
use ed25519_dalek::{Signature, Verifier, VerifyingKey};
use std::collections::BTreeSet;
use std::path::Path;

/// What a successful verification checked.
#[derive(Debug, Clone)]
pub struct Verified {
    pub kind: String,
    pub outputs: usize,
    /// Inputs found at their recorded paths and unchanged.
    pub inputs_checked: usize,
    /// Inputs no longer at their recorded paths (moved or archived elsewhere): their hashes
    /// are in the signed manifest, but could not be compared here.
    pub inputs_absent: Vec<String>,
}

impl Verified {
    /// What `sitecap verify-report` says of `dir` when it verifies.
    ///
    /// ```
    /// let v = audit::Verified {
    ///     kind: "metrics".into(),
    ///     outputs: 3,
    ///     inputs_checked: 2,
    ///     inputs_absent: vec!["/old/run.mcap".into()],
    /// };
    /// assert_eq!(
    ///     v.summary(std::path::Path::new("out")),
    ///     "out: signature valid; 3 files of the metrics directory unchanged; 2 inputs \
    ///      unchanged; 1 inputs not at their recorded paths (not compared): /old/run.mcap"
    /// );
    /// ```
    pub fn summary(&self, dir: &Path) -> String {
        let absent = if self.inputs_absent.is_empty() {
            String::new()
        } else {
            format!(
                "; {} inputs not at their recorded paths (not compared): {}",
                self.inputs_absent.len(),
                self.inputs_absent.join(", ")
            )
        };
        format!(
            "{}: signature valid; {} files of the {} directory unchanged; {} inputs unchanged{absent}",
            dir.display(),
            self.outputs,
            self.kind,
            self.inputs_checked
        )
    }
}

/// Checks `dir`'s signature with `key`, then every file of the directory and every input.
pub fn verify_dir(dir: &Path, key: &VerifyingKey) -> Result<Verified, AuditError> {
    let (m, bytes) = Manifest::read(dir)?;
    check_signature(dir, key, &bytes)?;
    let mut problems = Vec::new();
    let listed: BTreeSet<&str> = m.outputs.iter().map(|f| f.path.as_str()).collect();
    for f in &m.outputs {
        let p = dir.join(&f.path);
        if !p.is_file() {
            problems.push(format!("missing file {} (the manifest lists it)", f.path));
            continue;
        }
        let (sha, n) = hash_file(&p)?;
        if sha != f.sha256 || n != f.bytes {
            problems.push(format!(
                "changed file {}: sha256 {sha} ({n} bytes), the manifest says {} ({} bytes)",
                f.path, f.sha256, f.bytes
            ));
        }
    }
    for extra in list_files(dir)?
        .iter()
        .filter(|p| !listed.contains(p.as_str()))
    {
        problems.push(format!("extra file {extra} (not in the manifest)"));
    }
    let (mut inputs_checked, mut inputs_absent) = (0, Vec::new());
    for i in &m.inputs {
        let p = Path::new(&i.path);
        if !p.is_file() {
            inputs_absent.push(i.path.clone());
            continue;
        }
        let (sha, _) = hash_file(p)?;
        if sha != i.sha256 {
            problems.push(format!(
                "input {} ({}) changed since: sha256 {sha}, the manifest says {}",
                i.path, i.role, i.sha256
            ));
        } else {
            inputs_checked += 1;
        }
    }
    if !problems.is_empty() {
        return Err(AuditError::Failed {
            dir: dir.to_path_buf(),
            problems,
        });
    }
    Ok(Verified {
        kind: m.kind,
        outputs: m.outputs.len(),
        inputs_checked,
        inputs_absent,
    })
}

fn check_signature(dir: &Path, key: &VerifyingKey, manifest: &[u8]) -> Result<(), AuditError> {
    let path = dir.join(SIGNATURE);
    let failed = |problem: String| AuditError::Failed {
        dir: dir.to_path_buf(),
        problems: vec![problem],
    };
    let text = std::fs::read_to_string(&path).map_err(|e| {
        failed(format!(
            "no signature {} ({e}): the directory was written without --sign-key",
            path.display()
        ))
    })?;
    let hexsig = text
        .trim()
        .strip_prefix("ed25519 ")
        .ok_or_else(|| failed(format!("{} is not an `ed25519 <hex>` line", path.display())))?;
    let bytes = hex::decode(hexsig)
        .ok()
        .and_then(|b| <[u8; 64]>::try_from(b.as_slice()).ok())
        .ok_or_else(|| failed(format!("{} holds no 64-byte signature", path.display())))?;
    key.verify(manifest, &Signature::from_bytes(&bytes))
        .map_err(|_| {
            failed(format!(
                "the signature does not verify with public key {}: a wrong key, or the manifest was altered",
                hex::encode(key.as_bytes())
            ))
        })
}

#[cfg(test)]
mod tests {
    use crate::{keygen, load_public, load_secret, InputEntry, Manifest, Tool};
    use std::path::Path;

    fn signed_dir(root: &Path) -> (std::path::PathBuf, std::path::PathBuf) {
        let dir = root.join("metrics");
        std::fs::create_dir_all(dir.join("run1")).expect("mkdir");
        std::fs::write(dir.join("run1/summary.parquet"), b"PAR1 numbers PAR1").expect("write");
        std::fs::write(dir.join("notes.txt"), b"hello").expect("write");
        let input = root.join("session.mcap");
        std::fs::write(&input, b"session bytes").expect("write");
        let pair = keygen(&root.join("key")).expect("keygen");
        let key = load_secret(&pair.secret).expect("secret");
        let inputs = vec![InputEntry::of("session", &input, "").expect("hash")];
        Manifest::of_dir(&dir, "metrics", Tool::default(), inputs)
            .expect("manifest")
            .write(&dir, Some(&key))
            .expect("write");
        (dir, pair.public)
    }

    fn problems(dir: &Path, public: &Path) -> String {
        let key = load_public(public).expect("public");
        super::verify_dir(dir, &key)
            .expect_err("must not verify")
            .to_string()
    }

    #[test]
    fn an_untouched_directory_verifies() {
        let tmp = tempfile::tempdir().expect("tmp");
        let (dir, public) = signed_dir(tmp.path());
        let v = super::verify_dir(&dir, &load_public(&public).expect("key")).expect("verifies");
        assert_eq!((v.outputs, v.inputs_checked), (2, 1));
    }

    #[test]
    fn a_changed_byte_a_missing_or_extra_file_and_a_changed_input_are_named() {
        let tmp = tempfile::tempdir().expect("tmp");
        let (dir, public) = signed_dir(tmp.path());
        std::fs::write(dir.join("run1/summary.parquet"), b"PAR1 numberz PAR1").expect("write");
        let e = problems(&dir, &public);
        assert!(e.contains("changed file run1/summary.parquet"), "{e}");
        std::fs::remove_file(dir.join("notes.txt")).expect("rm");
        std::fs::write(dir.join("run1/extra.parquet"), b"x").expect("write");
        std::fs::write(tmp.path().join("session.mcap"), b"other bytes").expect("write");
        let e = problems(&dir, &public);
        assert!(e.contains("missing file notes.txt"), "{e}");
        assert!(e.contains("extra file run1/extra.parquet"), "{e}");
        assert!(e.contains("session.mcap (session) changed since"), "{e}");
    }

    #[test]
    fn a_wrong_key_or_an_edited_manifest_fails_the_signature() {
        let tmp = tempfile::tempdir().expect("tmp");
        let (dir, _) = signed_dir(tmp.path());
        let other = keygen(&tmp.path().join("other")).expect("keygen");
        let e = problems(&dir, &other.public);
        assert!(e.contains("does not verify with public key"), "{e}");
        let (dir2, public) = signed_dir(&tmp.path().join("b"));
        let m = dir2.join("manifest.json");
        let text = std::fs::read_to_string(&m).expect("read");
        std::fs::write(&m, text.replacen("\"bytes\": 5", "\"bytes\": 6", 1)).expect("write");
        assert!(problems(&dir2, &public).contains("the manifest was altered"));
        std::fs::remove_file(dir2.join("manifest.sig")).expect("rm");
        assert!(problems(&dir2, &public).contains("written without --sign-key"));
    }
}
