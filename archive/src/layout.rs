//! The store's layout: where each kind of object lives under the store's prefix.
//!
//! | key | what |
//! |---|---|
//! | `sitecap-store.json` | the store's marker (`{"format":"sitecap-store/1"}`), written by `init` |
//! | `sessions/<id>.mcap` | a session, by its id (the sha256 of the file) |
//! | `annotations/<sha256>.mcap` | an annotation layer |
//! | `runs/<sha256>.mcap` | a run file |
//! | `dirs/<sha256>/manifest.json` | a metrics, compare or report directory, by its manifest's sha256; written last, it is the directory's commit point |
//! | `dirs/<sha256>/manifest.sig` | the directory's signature, when it was signed |
//! | `blobs/<sha256>` | each file of a directory, by its own sha256 (shared between directories) |
//! | `staging/<random>` | large uploads in flight, never read; copied to their final key only when their hash checks |

/// The store's marker object.
pub const MARKER: &str = "sitecap-store.json";
/// The marker's content.
pub const MARKER_FORMAT: &str = "sitecap-store/1";

/// What a stored object is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    Session,
    Annotations,
    Run,
    /// A metrics, compare or report directory (its manifest).
    Dir,
    /// A file of a directory.
    Blob,
}

impl Kind {
    pub fn as_str(self) -> &'static str {
        match self {
            Kind::Session => "session",
            Kind::Annotations => "annotations",
            Kind::Run => "run",
            Kind::Dir => "dir",
            Kind::Blob => "blob",
        }
    }

    pub fn parse(s: &str) -> Option<Kind> {
        [
            Kind::Session,
            Kind::Annotations,
            Kind::Run,
            Kind::Dir,
            Kind::Blob,
        ]
        .into_iter()
        .find(|k| k.as_str() == s)
    }

    /// The kinds a reader lists to see every top-level object.
    pub const LISTED: [Kind; 4] = [Kind::Session, Kind::Annotations, Kind::Run, Kind::Dir];

    /// The prefix (relative to the store's) under which objects of this kind live.
    pub fn dir(self) -> &'static str {
        match self {
            Kind::Session => "sessions",
            Kind::Annotations => "annotations",
            Kind::Run => "runs",
            Kind::Dir => "dirs",
            Kind::Blob => "blobs",
        }
    }
}

/// The key (relative to the store's prefix) of an object of `kind` with hash `sha`.
pub fn key(kind: Kind, sha: &str) -> String {
    match kind {
        Kind::Session | Kind::Annotations | Kind::Run => format!("{}/{sha}.mcap", kind.dir()),
        Kind::Dir => format!("dirs/{sha}/manifest.json"),
        Kind::Blob => format!("blobs/{sha}"),
    }
}

/// The signature's key of a directory.
pub fn signature_key(sha: &str) -> String {
    format!("dirs/{sha}/manifest.sig")
}

/// The kind and hash an object key names, if it is one of the layout's final keys.
pub fn parse_key(key: &str) -> Option<(Kind, String)> {
    let (dir, rest) = key.split_once('/')?;
    let kind = Kind::LISTED
        .into_iter()
        .chain([Kind::Blob])
        .find(|k| k.dir() == dir)?;
    let sha = match kind {
        Kind::Dir => rest.strip_suffix("/manifest.json")?,
        Kind::Blob => rest,
        _ => rest.strip_suffix(".mcap")?,
    };
    is_sha256(sha).then(|| (kind, sha.to_string()))
}

/// Whether `s` is 64 lowercase hex digits.
pub fn is_sha256(s: &str) -> bool {
    s.len() == 64
        && s.bytes()
            .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_round_trip() {
        let sha = "ab".repeat(32);
        for kind in [
            Kind::Session,
            Kind::Annotations,
            Kind::Run,
            Kind::Dir,
            Kind::Blob,
        ] {
            assert_eq!(parse_key(&key(kind, &sha)), Some((kind, sha.clone())));
        }
        assert_eq!(parse_key("staging/x"), None);
        assert_eq!(parse_key(&signature_key(&sha)), None);
        assert_eq!(parse_key("sessions/abc.mcap"), None);
    }
}
