//! An output directory written whole or not at all. Its files are written into a temporary
//! sibling `.<name>.partial-<pid>`, the manifest of every file and input is added (signed
//! when a key is given), and the sibling is renamed to the final name. A directory that
//! already holds anything is refused: outputs are never overwritten. On any failure the
//! sibling is removed and nothing appears under the final name.

use crate::{AuditError, InputEntry, Manifest, SigningKey, Tool};
use std::path::{Path, PathBuf};

/// What the manifest of a signed directory records beside the directory's own files.
pub struct DirManifest<'a> {
    /// "metrics", "compare", "report", ...
    pub kind: &'a str,
    /// Signs the manifest when given.
    pub key: Option<&'a SigningKey>,
    /// The program that writes the directory.
    pub tool: Tool,
    /// What the directory was made from.
    pub inputs: Vec<InputEntry>,
}

/// Refuses `out` when it exists and holds anything; an absent or empty directory is fine.
///
/// ```
/// let tmp = tempfile::tempdir().unwrap();
/// assert!(audit::check_out_dir(&tmp.path().join("new")).is_ok());
/// std::fs::write(tmp.path().join("old"), b"x").unwrap();
/// assert!(matches!(
///     audit::check_out_dir(tmp.path()),
///     Err(audit::AuditError::NotEmpty { .. })
/// ));
/// ```
pub fn check_out_dir(out: &Path) -> Result<(), AuditError> {
    if !out.exists() {
        return Ok(());
    }
    let mut entries = std::fs::read_dir(out).map_err(|source| AuditError::Step {
        context: format!("{} exists but cannot be read", out.display()),
        source,
    })?;
    match entries.next() {
        None => Ok(()),
        Some(_) => Err(AuditError::NotEmpty {
            dir: out.to_path_buf(),
        }),
    }
}

/// Writes `out` whole: `fill` writes the directory's files into a temporary sibling, the
/// manifest (signed with `manifest.key`) is added, and the sibling is renamed to `out`. An
/// existing empty `out` is replaced; a non-empty one is refused before `fill` runs. On any
/// error, `fill`'s own included, the sibling is removed and `out` is left as it was; the
/// error is `fill`'s as it returned it, or an [`AuditError`] converted into `E`.
///
/// ```
/// let tmp = tempfile::tempdir().unwrap();
/// let out = tmp.path().join("metrics");
/// let manifest = audit::DirManifest {
///     kind: "metrics",
///     key: None,
///     tool: audit::Tool::default(),
///     inputs: Vec::new(),
/// };
/// audit::write_signed_dir(&out, manifest, |dir| {
///     std::fs::write(dir.join("summary.txt"), b"42\n").map_err(|e| audit::AuditError::Io {
///         path: dir.join("summary.txt"),
///         source: e,
///     })
/// })
/// .unwrap();
/// assert!(out.join("summary.txt").is_file() && out.join(audit::MANIFEST).is_file());
/// ```
pub fn write_signed_dir<E: From<AuditError>>(
    out: &Path,
    manifest: DirManifest<'_>,
    fill: impl FnOnce(&Path) -> Result<(), E>,
) -> Result<(), E> {
    check_out_dir(out)?;
    let tmp = fresh_sibling(out)?;
    let done = fill(&tmp).and_then(|()| {
        Manifest::of_dir(&tmp, manifest.kind, manifest.tool, manifest.inputs)?
            .write(&tmp, manifest.key)?;
        move_into_place(&tmp, out).map_err(E::from)
    });
    if done.is_err() {
        // Best effort: the error that stopped the write is the one worth reporting.
        let _ = std::fs::remove_dir_all(&tmp);
    }
    done
}

/// The temporary sibling `.<name>.partial-<pid>` of `out`, created empty (a leftover of an
/// earlier crash of this same process id is removed first).
fn fresh_sibling(out: &Path) -> Result<PathBuf, AuditError> {
    let parent = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).map_err(|source| AuditError::Step {
        context: format!("creating {}", parent.display()),
        source,
    })?;
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    let tmp = parent.join(format!(".{name}.partial-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir(&tmp).map_err(|source| AuditError::Step {
        context: format!("creating {}", tmp.display()),
        source,
    })?;
    Ok(tmp)
}

/// Renames the finished sibling to `out`, replacing an empty `out` the user made for us.
fn move_into_place(tmp: &Path, out: &Path) -> Result<(), AuditError> {
    if out.exists() {
        // Checked empty before anything was written; remove_dir refuses it otherwise.
        std::fs::remove_dir(out).map_err(|source| AuditError::Step {
            context: format!("replacing {}", out.display()),
            source,
        })?;
    }
    std::fs::rename(tmp, out).map_err(|source| AuditError::Step {
        context: format!("moving {} to {}", tmp.display(), out.display()),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn manifest(key: Option<&SigningKey>) -> DirManifest<'_> {
        DirManifest {
            kind: "metrics",
            key,
            tool: Tool::default(),
            inputs: Vec::new(),
        }
    }

    fn write_file(dir: &Path, name: &str) -> Result<(), AuditError> {
        std::fs::write(dir.join(name), name).map_err(|e| AuditError::io(&dir.join(name), e))
    }

    /// Names in `dir`, sorted.
    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_non_empty_directory_is_refused_and_left_alone() {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("out");
        std::fs::create_dir(&out).unwrap();
        std::fs::write(out.join("keep.txt"), b"mine").unwrap();
        let mut filled = false;
        let r = write_signed_dir(&out, manifest(None), |d| {
            filled = true;
            write_file(d, "a.txt")
        });
        assert!(matches!(r, Err(AuditError::NotEmpty { .. })), "{r:?}");
        assert!(!filled, "nothing is written into a refused directory");
        assert_eq!(names(&out), ["keep.txt"]);
        assert_eq!(names(tmp.path()), ["out"], "no partial sibling is left");
    }

    #[test]
    fn a_failing_fill_leaves_nothing_under_the_final_name() {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("out");
        let r: Result<(), AuditError> = write_signed_dir(&out, manifest(None), |d| {
            write_file(d, "a.txt")?;
            Err(AuditError::Manifest {
                path: d.to_path_buf(),
                message: "the fill failed".into(),
            })
        });
        assert!(r.unwrap_err().to_string().contains("the fill failed"));
        assert!(!out.exists());
        assert!(
            names(tmp.path()).is_empty(),
            "the partial sibling is removed"
        );
    }

    #[test]
    fn an_empty_directory_is_replaced_by_the_signed_one() {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("out");
        std::fs::create_dir(&out).unwrap();
        let key = SigningKey::from_bytes(&[7; 32]);
        write_signed_dir(&out, manifest(Some(&key)), |d| write_file(d, "a.txt")).unwrap();
        assert_eq!(names(&out), ["a.txt", crate::MANIFEST, crate::SIGNATURE]);
        assert_eq!(names(tmp.path()), ["out"]);
        let v = crate::verify_dir(&out, &key.verifying_key()).unwrap();
        assert_eq!((v.kind.as_str(), v.outputs), ("metrics", 1));
        // Another key does not verify the signed manifest.
        let other = SigningKey::from_bytes(&[8; 32]).verifying_key();
        assert!(crate::verify_dir(&out, &other).is_err());
    }

    #[test]
    fn a_changed_file_fails_verification_of_the_written_directory() {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("nested/out");
        let key = SigningKey::from_bytes(&[9; 32]);
        write_signed_dir(&out, manifest(Some(&key)), |d| write_file(d, "a.txt")).unwrap();
        std::fs::write(out.join("a.txt"), b"changed").unwrap();
        let e = crate::verify_dir(&out, &key.verifying_key()).unwrap_err();
        assert!(e.to_string().contains("changed file a.txt"), "{e}");
    }
}
