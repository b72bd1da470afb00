//! The inputs of the top-level commands (`inspect`, `replay`, `metrics`, `verify`,
//! `export-video`): a local path, an object in a store, or a store id.
//!
//! | form | what |
//! |---|---|
//! | `PATH` that exists | the local file, as it is |
//! | `s3://BUCKET/PREFIX/sessions/<sha256>.mcap` (also `annotations/`, `runs/`), `file:///STORE/...` | that object of the store at `s3://BUCKET/PREFIX` |
//! | `s3://BUCKET/PREFIX/ID`, `file:///STORE/ID` | the object `ID` names in that store (a sha256, a prefix of 8+ digits, a run id), through its catalog |
//! | `ID` (no such file) | the same, in the store `SITECAP_ARCHIVE` names |
//!
//! These commands read their inputs whole (a replay decodes every frame, `inspect` counts
//! and sizes every message, a metrics run joins every frame), through libraries that take
//! a file. So a stored object is fetched once, whole and verified (its bytes must hash to
//! its name), into the object cache beside the chunk cache (`SITECAP_CACHE_DIR/objects`,
//! bounded by `SITECAP_CACHE_BYTES` with the chunks), and the command reads that file; a
//! later command on the same object fetches nothing. What was fetched is said on stderr.
//! Reads that need only part of an object are `archive inspect` and `archive read`
//! ([`crate::remote`]).

use crate::layout::{self, Kind};
use crate::remote::ChunkCache;
use crate::store::{hash_path, Store};
use crate::{ArchiveError, Catalog};
use std::path::{Path, PathBuf};

/// Where an input argument points.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Named {
    /// A local file (or a path that does not exist and is no id: the command says so).
    Local(PathBuf),
    /// An object of a store: the store's URI, and the object's key or an id for its catalog.
    Stored { store: String, object: Object },
}

/// How an argument names a stored object.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Object {
    Key(Kind, String),
    Id(String),
}

/// What fetching an input did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Fetched {
    pub store: String,
    pub key: String,
    pub path: PathBuf,
    /// Bytes fetched from the store (0 when the object cache had it).
    pub bytes: u64,
    pub object_bytes: u64,
    pub cached: bool,
}

/// An id as a user types it: a sha256, a run id (both hex), or a prefix of 8 digits or more.
fn looks_like_id(s: &str) -> bool {
    s.len() >= 8 && s.bytes().all(|b| b.is_ascii_hexdigit())
}

/// Parses an input argument (see the module's table).
pub fn name(arg: &Path) -> Result<Named, ArchiveError> {
    let text = arg.to_string_lossy();
    let is_uri = text.starts_with("s3://") || text.starts_with("file://");
    if !is_uri {
        if arg.exists() || !looks_like_id(&text) {
            return Ok(Named::Local(arg.to_path_buf()));
        }
        let store = std::env::var("SITECAP_ARCHIVE").map_err(|_| {
            ArchiveError::Other(format!(
                "{text}: no such file; to name a stored object by its id, set SITECAP_ARCHIVE \
                 to the store (or write STORE_URI/{text})"
            ))
        })?;
        return Ok(Named::Stored {
            store,
            object: Object::Id(text.into_owned()),
        });
    }
    let trimmed = text.trim_end_matches('/');
    let (head, last) = trimmed.rsplit_once('/').unwrap_or(("", trimmed));
    let bad = |m: &str| ArchiveError::Uri {
        uri: text.to_string(),
        message: m.into(),
    };
    // `.../<kind dir>/<sha256>.mcap`: a key of the layout under the store's prefix.
    if let Some((store, dir)) = head.rsplit_once('/') {
        if let Some((kind, sha)) = layout::parse_key(&format!("{dir}/{last}")) {
            if matches!(kind, Kind::Dir | Kind::Blob) {
                return Err(bad(
                    "names a directory's file; pull the directory with `sitecap archive pull`",
                ));
            }
            return Ok(Named::Stored {
                store: store.to_string(),
                object: Object::Key(kind, sha),
            });
        }
    }
    if head.ends_with(':') || head.ends_with("s3:/") || !looks_like_id(last) {
        return Err(bad(
            "names no stored object; write STORE_URI/sessions/<sha256>.mcap or STORE_URI/ID",
        ));
    }
    Ok(Named::Stored {
        store: head.to_string(),
        object: Object::Id(last.to_string()),
    })
}

/// The local file a command reads for `arg`: the path itself, or the stored object fetched
/// (verified) into the object cache. Says on stderr what it fetched.
pub fn local(arg: &Path) -> Result<PathBuf, ArchiveError> {
    match name(arg)? {
        Named::Local(p) => Ok(p),
        Named::Stored { store, object } => {
            let f = fetch(&store, &object)?;
            eprintln!("{}", fetched_line(&f));
            Ok(f.path)
        }
    }
}

/// [`local`] of each argument.
pub fn local_all(args: &[PathBuf]) -> Result<Vec<PathBuf>, ArchiveError> {
    args.iter().map(|a| local(a)).collect()
}

/// [`local`] of an optional argument.
pub fn local_opt(arg: Option<PathBuf>) -> Result<Option<PathBuf>, ArchiveError> {
    arg.map(|a| local(&a)).transpose()
}

/// The line a fetch prints.
pub fn fetched_line(f: &Fetched) -> String {
    if f.cached {
        format!(
            "{} {}: in the object cache ({}), fetched 0 of {} bytes",
            f.store,
            f.key,
            f.path.display(),
            f.object_bytes
        )
    } else {
        format!(
            "{} {}: fetched {} of {} bytes (whole, verified) into {}",
            f.store,
            f.key,
            f.bytes,
            f.object_bytes,
            f.path.display()
        )
    }
}

/// The object cache's directory and size bound (the chunk cache's, with `objects/`).
fn object_cache() -> Result<(PathBuf, u64), ArchiveError> {
    let chunks = ChunkCache::from_env().ok_or_else(|| {
        ArchiveError::Other(
            "no cache directory for fetched objects: set SITECAP_CACHE_DIR (or HOME)".into(),
        )
    })?;
    Ok((chunks.dir().join("objects"), chunks.limit()))
}

/// The store an input names, and the kind and sha256 of the MCAP object in it (an id
/// resolved through the store's catalog).
pub fn resolve(store_uri: &str, object: &Object) -> Result<(Store, Kind, String), ArchiveError> {
    let store = Store::open(store_uri)?;
    let (kind, sha) = match object {
        Object::Key(kind, sha) => (*kind, sha.clone()),
        Object::Id(id) => {
            let mut catalog = Catalog::open(&Catalog::default_path(&store))?;
            catalog.sync(&store)?;
            catalog.resolve(id)?
        }
    };
    if matches!(kind, Kind::Dir | Kind::Blob) {
        return Err(ArchiveError::Object {
            store: store.uri(),
            key: layout::key(kind, &sha),
            message: "is a directory, not an MCAP file; pull it with `sitecap archive pull`".into(),
        });
    }
    Ok((store, kind, sha))
}

/// Fetches a stored object whole into the object cache (or finds it there, re-hashed).
pub fn fetch(store_uri: &str, object: &Object) -> Result<Fetched, ArchiveError> {
    let (store, kind, sha) = resolve(store_uri, object)?;
    let key = layout::key(kind, &sha);
    let (dir, limit) = object_cache()?;
    let path = dir.join(format!("{sha}.mcap"));
    let object_bytes = store.size(&key)?.ok_or_else(|| ArchiveError::Object {
        store: store.uri(),
        key: key.clone(),
        message: "no such object in the store".into(),
    })?;
    let mut f = Fetched {
        store: store.uri(),
        key,
        path: path.clone(),
        bytes: 0,
        object_bytes,
        cached: true,
    };
    // A cached copy is used only when it still hashes to its name.
    if path.exists() {
        match hash_path(&path) {
            Ok((h, _)) if h == sha => {
                touch(&path);
                return Ok(f);
            }
            _ => {
                let _ = std::fs::remove_file(&path);
            }
        }
    }
    store.pull_file(kind, &sha, &path)?;
    f.bytes = object_bytes;
    f.cached = false;
    evict(&dir, limit, &path);
    Ok(f)
}

fn touch(path: &Path) {
    let _ = std::fs::File::options()
        .append(true)
        .open(path)
        .and_then(|f| f.set_modified(std::time::SystemTime::now()));
}

/// Removes the least recently used objects until the cache fits `limit`, never `keep`.
fn evict(dir: &Path, limit: u64, keep: &Path) {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return;
    };
    let mut entries: Vec<(std::time::SystemTime, u64, PathBuf)> = rd
        .filter_map(|e| {
            let e = e.ok()?;
            let m = e.metadata().ok()?;
            let name = e.file_name();
            let ours = name.to_string_lossy().ends_with(".mcap");
            (m.is_file() && ours).then(|| Some((m.modified().ok()?, m.len(), e.path())))?
        })
        .collect();
    let mut total: u64 = entries.iter().map(|e| e.1).sum();
    entries.sort();
    for (_, len, path) in entries {
        if total <= limit {
            break;
        }
        if path != keep && std::fs::remove_file(&path).is_ok() {
            total -= len;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse() {
        let sha = "ab".repeat(32);
        assert_eq!(
            name(Path::new(&format!("s3://b/p/q/sessions/{sha}.mcap"))).unwrap(),
            Named::Stored {
                store: "s3://b/p/q".into(),
                object: Object::Key(Kind::Session, sha.clone())
            }
        );
        assert_eq!(
            name(Path::new("s3://b/p/abcdef0123")).unwrap(),
            Named::Stored {
                store: "s3://b/p".into(),
                object: Object::Id("abcdef0123".into())
            }
        );
        assert_eq!(
            name(Path::new("file:///srv/a/runs/x")).ok(),
            None,
            "not a key, not an id"
        );
        assert!(name(Path::new("s3://bucket")).is_err());
        assert_eq!(
            name(Path::new("no/such/file.mcap")).unwrap(),
            Named::Local(PathBuf::from("no/such/file.mcap"))
        );
        assert!(name(Path::new(&format!("s3://b/dirs/{sha}/manifest.json"))).is_err());
    }
}
