//! `--archive URI` on `ingest`, `replay`, `metrics`, `compare` and `report`: their outputs
//! go into a store as well as to `--out`.
//!
//! The store is opened (its marker read, so the endpoint, the bucket and the credentials
//! are checked) before the command does any work, so a store that is unreachable or
//! refuses the credentials stops the command before it writes anything, locally or in the
//! store. The outputs are written locally as ever (each command's own atomic write: a
//! session named by its hash, a run file, a directory through a hidden partial directory
//! renamed when whole), then pushed with [`Store::push`]: verified while uploading, and
//! visible in the store only when complete (put-if-absent, or a staging upload copied to
//! its final key; a directory's manifest last). The pushed objects go into this machine's
//! catalog as `sitecap archive push` puts them.

use crate::{ArchiveError, Catalog, Pushed, Store};
use std::path::Path;

/// Where a command's outputs go besides `--out`: nowhere, or a store.
pub struct Sink {
    target: Option<(Store, Catalog)>,
}

impl Sink {
    /// Opens the store `uri` names (None: a sink that pushes nothing), failing now when it
    /// cannot be reached or read.
    pub fn open(uri: Option<&str>) -> Result<Sink, ArchiveError> {
        let Some(uri) = uri else {
            return Ok(Sink { target: None });
        };
        let store = Store::open(uri).map_err(|e| {
            ArchiveError::Other(format!("--archive {uri}: {e}; nothing was written"))
        })?;
        let catalog = Catalog::open(&Catalog::default_path(&store))?;
        Ok(Sink {
            target: Some((store, catalog)),
        })
    }

    /// Pushes each output (a file or a directory), saying on stderr what went where.
    pub fn push<P: AsRef<Path>>(&mut self, outputs: &[P]) -> Result<Vec<Pushed>, ArchiveError> {
        let Some((store, catalog)) = &mut self.target else {
            return Ok(Vec::new());
        };
        let mut all = Vec::new();
        for out in outputs {
            let out = out.as_ref();
            let pushed = store.push(out).map_err(|e| {
                ArchiveError::Other(format!(
                    "{e}; {} is written, but not in the store: push it with \
                     `sitecap archive push --archive {} {}`",
                    out.display(),
                    store.uri(),
                    out.display()
                ))
            })?;
            for p in &pushed {
                if let Some(d) = &p.described {
                    catalog.add(&p.sha256, p.bytes, d)?;
                }
            }
            for p in pushed
                .iter()
                .filter(|p| p.kind != crate::layout::Kind::Blob)
            {
                eprintln!(
                    "{} {} {}: {} ({} bytes)",
                    if p.existed { "already in" } else { "pushed to" },
                    store.uri(),
                    p.key,
                    p.path.display(),
                    p.bytes
                );
            }
            all.extend(pushed);
        }
        Ok(all)
    }
}
