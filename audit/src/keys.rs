//! ed25519 key files: one line each, a tag and 32 bytes in hex. The secret file is created
//! readable by its owner only and never overwritten.

use crate::{write_atomic, AuditError};
use ed25519_dalek::{SigningKey, VerifyingKey};
use std::path::{Path, PathBuf};

const SECRET_TAG: &str = "sitecap-ed25519-secret";
const PUBLIC_TAG: &str = "sitecap-ed25519-public";

/// The two files `keygen` wrote.
#[derive(Debug, Clone)]
pub struct KeyPair {
    pub secret: PathBuf,
    pub public: PathBuf,
    /// The public key, hex.
    pub public_hex: String,
}

impl KeyPair {
    /// What `sitecap keygen` says of the pair it made.
    pub fn summary(&self) -> String {
        format!(
            "secret key {} (keep it private), public key {} ({})",
            self.secret.display(),
            self.public.display(),
            self.public_hex
        )
    }
}

/// Makes a new key pair: `path` (secret) and `path.pub` (public), creating the folder.
pub fn keygen(path: &Path) -> Result<KeyPair, AuditError> {
    if let Some(dir) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| AuditError::Step {
            context: format!("creating {}", dir.display()),
            source,
        })?;
    }
    let public_path = PathBuf::from(format!("{}.pub", path.display()));
    for p in [path, public_path.as_path()] {
        if p.exists() {
            return Err(AuditError::Key {
                path: p.to_path_buf(),
                message: "already exists; keys are never overwritten (choose another name)".into(),
            });
        }
    }
    let mut seed = [0u8; 32];
    getrandom::fill(&mut seed).map_err(|e| AuditError::Key {
        path: path.to_path_buf(),
        message: format!("no randomness from the operating system: {e}"),
    })?;
    let key = SigningKey::from_bytes(&seed);
    let public_hex = hex::encode(key.verifying_key().as_bytes());
    write_atomic(
        path,
        format!("{SECRET_TAG} {}\n", hex::encode(seed)).as_bytes(),
        false,
    )?;
    set_mode(path, 0o600)?;
    write_atomic(
        &public_path,
        format!("{PUBLIC_TAG} {public_hex}\n").as_bytes(),
        false,
    )?;
    set_mode(&public_path, 0o644)?;
    Ok(KeyPair {
        secret: path.to_path_buf(),
        public: public_path,
        public_hex,
    })
}

/// Owner-only for the secret key; world-readable for the public one (auditors need it).
#[cfg(unix)]
fn set_mode(path: &Path, mode: u32) -> Result<(), AuditError> {
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode))
        .map_err(|e| AuditError::io(path, e))
}

#[cfg(not(unix))]
fn set_mode(_: &Path, _: u32) -> Result<(), AuditError> {
    Ok(())
}

fn read_key(path: &Path, tag: &str) -> Result<[u8; 32], AuditError> {
    let bad = |message: String| AuditError::Key {
        path: path.to_path_buf(),
        message,
    };
    let text = std::fs::read_to_string(path).map_err(|e| AuditError::io(path, e))?;
    let (found, value) = text
        .trim()
        .split_once(' ')
        .ok_or_else(|| bad(format!("not a sitecap key file (expected `{tag} <hex>`)")))?;
    if found != tag {
        let hint = if found == SECRET_TAG || found == PUBLIC_TAG {
            format!("this is a `{found}` file, but a `{tag}` one is needed here")
        } else {
            format!("not a sitecap key file (expected `{tag} <hex>`)")
        };
        return Err(bad(hint));
    }
    let bytes = hex::decode(value.trim()).map_err(|e| bad(format!("bad hex: {e}")))?;
    <[u8; 32]>::try_from(bytes.as_slice())
        .map_err(|_| bad(format!("the key has {} bytes, not 32", bytes.len())))
}

/// Reads a secret key file written by `keygen`.
pub fn load_secret(path: &Path) -> Result<SigningKey, AuditError> {
    Ok(SigningKey::from_bytes(&read_key(path, SECRET_TAG)?))
}

/// Reads a public key file written by `keygen`.
pub fn load_public(path: &Path) -> Result<VerifyingKey, AuditError> {
    VerifyingKey::from_bytes(&read_key(path, PUBLIC_TAG)?).map_err(|e| AuditError::Key {
        path: path.to_path_buf(),
        message: format!("not a valid ed25519 public key: {e}"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_round_trip_and_are_never_overwritten() {
        let dir = tempfile::tempdir().expect("tmp");
        let p = dir.path().join("auditor");
        let pair = keygen(&p).expect("keygen");
        let secret = load_secret(&pair.secret).expect("secret");
        let public = load_public(&pair.public).expect("public");
        assert_eq!(secret.verifying_key(), public);
        assert_eq!(hex::encode(public.as_bytes()), pair.public_hex);
        let again = keygen(&p).expect_err("exists");
        assert!(again.to_string().contains("never overwritten"), "{again}");
        let swapped = load_public(&pair.secret).expect_err("a secret is not a public key");
        assert!(
            swapped.to_string().contains("sitecap-ed25519-public"),
            "{swapped}"
        );
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&p).expect("meta").permissions().mode();
            assert_eq!(mode & 0o777, 0o600);
        }
    }
}
