//! `sitecap archive verify`: every object still is what its name says.
//!
//! Without `deep`: each object is there with the size the catalog indexed, each
//! directory's manifest hashes to its name and lists files the store has, each signed
//! manifest's signature holds against the key it names, and every input the catalog knows
//! of (sessions, annotation layers, runs, metrics and compare directories) is in the
//! store. With `deep`: every object and every directory file is also re-hashed.

use crate::catalog::Catalog;
use crate::layout::{self, Kind};
use crate::store::Store;
use crate::ArchiveError;
use ed25519_dalek::{Signature, Verifier, VerifyingKey};
use std::collections::BTreeSet;

/// What a verify found.
#[derive(Debug, Default, Clone, serde::Serialize)]
pub struct Checked {
    pub objects: usize,
    pub files: usize,
    pub signatures: usize,
    pub bytes_hashed: u64,
    /// Each problem names the object's key and what is wrong.
    pub problems: Vec<String>,
    /// Inputs the catalog names that the store does not hold.
    pub missing_inputs: Vec<String>,
}

impl Checked {
    pub fn ok(&self) -> bool {
        self.problems.is_empty() && self.missing_inputs.is_empty()
    }
}

/// Checks the store against itself and the catalog (synced first).
pub fn verify(store: &Store, catalog: &mut Catalog, deep: bool) -> Result<Checked, ArchiveError> {
    let mut c = Checked::default();
    let mut present = BTreeSet::new();
    for kind in Kind::LISTED {
        for listed in store.list(kind)? {
            c.objects += 1;
            present.insert(listed.sha256.clone());
            let key = layout::key(kind, &listed.sha256);
            if kind == Kind::Dir {
                check_dir(store, &listed.sha256, deep, &mut c)?;
            } else if deep {
                let (actual, n) = store.hash_object(&key)?;
                c.bytes_hashed += n;
                if actual != listed.sha256 {
                    c.problems.push(format!(
                        "{key}: changed in the store: its bytes hash to {actual}"
                    ));
                }
            }
        }
    }
    for (role, sha, from) in catalog.stored_inputs()? {
        if !present.contains(&sha) {
            c.missing_inputs.push(format!(
                "{role} {sha} (an input of {from}) is not in the store"
            ));
        }
    }
    Ok(c)
}

fn check_dir(store: &Store, sha: &str, deep: bool, c: &mut Checked) -> Result<(), ArchiveError> {
    let key = layout::key(Kind::Dir, sha);
    let (manifest, bytes) = match store.manifest(sha) {
        Ok(m) => m,
        Err(e) => {
            c.problems.push(e.to_string());
            return Ok(());
        }
    };
    for entry in &manifest.outputs {
        c.files += 1;
        let blob = layout::key(Kind::Blob, &entry.sha256);
        match store.size(&blob)? {
            None => c.problems.push(format!(
                "{key}: lists {} ({blob}), which the store does not have",
                entry.path
            )),
            Some(n) if n != entry.bytes => c.problems.push(format!(
                "{blob} ({} of {key}): {n} bytes, the manifest says {}",
                entry.path, entry.bytes
            )),
            Some(_) if deep => {
                let (actual, n) = store.hash_object(&blob)?;
                c.bytes_hashed += n;
                if actual != entry.sha256 {
                    c.problems.push(format!(
                        "{blob} ({} of {key}): changed in the store: its bytes hash to {actual}",
                        entry.path
                    ));
                }
            }
            Some(_) => {}
        }
    }
    if let Some(sig) = store.signature(sha)? {
        c.signatures += 1;
        if let Err(why) = signature_holds(&manifest, &bytes, &sig) {
            c.problems
                .push(format!("{}: {why}", layout::signature_key(sha)));
        }
    }
    Ok(())
}

/// Whether `sig` (an `ed25519 <hex>` line) signs `bytes` with the manifest's own key.
fn signature_holds(manifest: &audit::Manifest, bytes: &[u8], sig: &[u8]) -> Result<(), String> {
    let key_hex = manifest
        .public_key
        .as_deref()
        .ok_or("a signature beside a manifest that names no public key")?;
    let key: [u8; 32] = hex::decode(key_hex)
        .ok()
        .and_then(|k| k.try_into().ok())
        .ok_or("the manifest's public key is not 32 bytes of hex")?;
    let key =
        VerifyingKey::from_bytes(&key).map_err(|e| format!("the manifest's public key: {e}"))?;
    let text = std::str::from_utf8(sig).map_err(|_| "not text")?;
    let sig_hex = text
        .trim()
        .strip_prefix("ed25519 ")
        .ok_or("not an `ed25519 <hex>` line")?;
    let sig: [u8; 64] = hex::decode(sig_hex)
        .ok()
        .and_then(|s| s.try_into().ok())
        .ok_or("the signature is not 64 bytes of hex")?;
    key.verify(bytes, &Signature::from_bytes(&sig))
        .map_err(|_| "the signature does not hold for the manifest's bytes".to_string())
}
