//! What each `sitecap archive` subcommand does, as a call on an opened [`Archive`] with a
//! typed, serializable result: the program parses its arguments into these queries and
//! prints the results (as JSON, or through the `render` module).

use crate::catalog::{AnnotationRow, CatalogResult, DirRow, Lineage, RunQuery, RunRow};
use crate::catalog::{SessionFilter, SessionRow, Synced};
use crate::check::{self, Checked};
use crate::layout::Kind;
use crate::store::Pushed;
use crate::utc::parse_time;
use crate::{ArchiveError, Catalog, Store};
use std::path::{Path, PathBuf};

/// A store and its catalog, opened together.
pub struct Archive {
    pub store: Store,
    pub catalog: Catalog,
}

/// Which store, and which catalog of it: the options every `sitecap archive` command takes,
/// whose help their comments are.
#[derive(clap::Args, Clone, Debug)]
pub struct StoreArgs {
    /// The store: a local directory or s3://BUCKET/PREFIX.
    #[arg(long, env = "SITECAP_ARCHIVE")]
    pub archive: String,
    /// The catalog file (default: SITECAP_CATALOG, else one per store under ~/.cache/sitecap/catalogs).
    #[arg(long)]
    pub catalog: Option<PathBuf>,
    /// Query the catalog as it is, without listing the store for objects others pushed.
    #[arg(long)]
    pub offline: bool,
}

impl StoreArgs {
    /// The store and its catalog, synced with the store when `sync` and not --offline
    /// (push and reindex change the catalog themselves).
    pub fn open(&self, sync: bool) -> Result<Archive, ArchiveError> {
        Archive::open(
            &self.archive,
            self.catalog.as_deref(),
            sync && !self.offline,
        )
    }
}

/// Sessions to list, as the command line gives them (times as RFC 3339 UTC or Unix ns);
/// its fields are options of `sitecap archive ls`, whose help their comments are.
#[derive(Debug, Default, Clone, clap::Args)]
pub struct SessionQuery {
    /// Site id or name.
    #[arg(long)]
    pub site: Option<String>,
    /// Sessions with this camera.
    #[arg(long)]
    pub camera: Option<String>,
    /// Sessions with a camera of this kind (uav, cctv, cobot, ...).
    #[arg(long)]
    pub kind: Option<String>,
    /// Sessions that end at or after this time (RFC 3339 UTC, e.g. 2026-05-01T08:00:00Z, or Unix ns).
    #[arg(long)]
    pub from: Option<String>,
    /// Sessions that start at or before this time.
    #[arg(long)]
    pub to: Option<String>,
    /// At least this long, in seconds.
    #[arg(long = "min-duration", value_name = "MIN_DURATION")]
    pub min_duration_s: Option<f64>,
    /// At most this long, in seconds.
    #[arg(long = "max-duration", value_name = "MAX_DURATION")]
    pub max_duration_s: Option<f64>,
}

impl SessionQuery {
    /// The catalog's filter, the times parsed.
    pub fn filter(&self) -> Result<SessionFilter, ArchiveError> {
        Ok(SessionFilter {
            site: self.site.clone(),
            camera: self.camera.clone(),
            kind: self.kind.clone(),
            from_ns: self.from.as_deref().map(parse_time).transpose()?,
            to_ns: self.to.as_deref().map(parse_time).transpose()?,
            min_duration_s: self.min_duration_s,
            max_duration_s: self.max_duration_s,
        })
    }
}

/// What to find: a session's annotation layers, the reports covering a run, or else the
/// runs every given field matches (the options of `sitecap archive find`).
#[derive(Debug, Default, Clone, clap::Args)]
pub struct FindQuery {
    /// Runs that used this model: NAME@VERSION or NAME.
    #[arg(long)]
    pub model: Option<String>,
    /// Runs of this pipeline (sha256 or a prefix).
    #[arg(long)]
    pub pipeline: Option<String>,
    /// Runs of this session (id or a prefix).
    #[arg(long)]
    pub session: Option<String>,
    /// The annotation layers of this session.
    #[arg(long, value_name = "SESSION")]
    pub annotations: Option<String>,
    /// The reports whose inputs reach this run (file sha256 or run id).
    #[arg(long, value_name = "RUN")]
    pub covers: Option<String>,
}

/// What a find found; serializes as the bare list of rows.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(untagged)]
pub enum Found {
    Annotations(Vec<AnnotationRow>),
    Reports(Vec<DirRow>),
    Runs(Vec<RunRow>),
}

impl Archive {
    /// Opens the store at `uri` and its catalog (`catalog`, else the store's default one);
    /// with `sync`, first indexes what others pushed since.
    pub fn open(uri: &str, catalog: Option<&Path>, sync: bool) -> Result<Archive, ArchiveError> {
        let store = Store::open(uri)?;
        let path = catalog.map_or_else(|| Catalog::default_path(&store), Path::to_path_buf);
        let mut catalog = Catalog::open(&path)?;
        if sync {
            catalog.sync(&store)?;
        }
        Ok(Archive { store, catalog })
    }

    /// Pushes files and directories, indexing each object pushed.
    pub fn push(&mut self, paths: &[PathBuf]) -> Result<Vec<Pushed>, ArchiveError> {
        let mut all = Vec::new();
        for path in paths {
            let pushed = self.store.push(path)?;
            for p in &pushed {
                if let Some(d) = &p.described {
                    self.catalog.add(&p.sha256, p.bytes, d)?;
                }
            }
            all.extend(pushed);
        }
        Ok(all)
    }

    /// Pulls the object `id` names into `to` (`<sha256>.mcap`, or `<kind>-<short sha>/` of
    /// a directory), its hash checked; returns where it went.
    pub fn pull(&self, id: &str, to: &Path) -> Result<PathBuf, ArchiveError> {
        let (kind, sha) = self.catalog.resolve(id)?;
        if kind == Kind::Dir {
            let kind = self.catalog.lineage(&sha)?.kind;
            let dest = to.join(format!("{kind}-{}", short(&sha)));
            self.store.pull_dir(&sha, &dest)?;
            return Ok(dest);
        }
        let dest = to.join(format!("{sha}.mcap"));
        self.store.pull_file(kind, &sha, &dest)?;
        Ok(dest)
    }

    pub fn sessions(&self, q: &SessionQuery) -> Result<Vec<SessionRow>, ArchiveError> {
        let filter = q.filter()?;
        timed("ls", || self.catalog.sessions(&filter))
    }

    pub fn find(&self, q: &FindQuery) -> Result<Found, ArchiveError> {
        if let Some(s) = &q.annotations {
            return Ok(Found::Annotations(self.catalog.annotations_of(s)?));
        }
        if let Some(r) = &q.covers {
            return Ok(Found::Reports(self.catalog.reports_covering(r)?));
        }
        if q.model.is_none() && q.pipeline.is_none() && q.session.is_none() {
            return Err(ArchiveError::Other(
                "say what to find: --model, --pipeline, --session, --annotations or --covers"
                    .into(),
            ));
        }
        let runs = RunQuery {
            model: q.model.clone(),
            pipeline: q.pipeline.clone(),
            session: q.session.clone(),
        };
        Ok(Found::Runs(timed("find", || self.catalog.runs(&runs))?))
    }

    pub fn lineage(&self, id: &str) -> Result<Lineage, ArchiveError> {
        timed("show", || self.catalog.lineage(id))
    }

    /// See [`check::verify`].
    pub fn verify(&mut self, deep: bool) -> Result<Checked, ArchiveError> {
        check::verify(&self.store, &mut self.catalog, deep)
    }

    pub fn reindex(&mut self) -> Result<Synced, ArchiveError> {
        self.catalog.reindex(&self.store)
    }
}

/// The first 12 digits of a hash, as tables and directory names show it.
pub fn short(sha: &str) -> &str {
    &sha[..sha.len().min(12)]
}

/// Runs a catalog query; with `SITECAP_ARCHIVE_TIMING=1`, says on stderr how long it took
/// (bench/archive reads it: the query alone, without the process's start).
fn timed<T>(what: &str, query: impl FnOnce() -> CatalogResult<T>) -> CatalogResult<T> {
    let start = std::time::Instant::now();
    let result = query();
    if std::env::var_os("SITECAP_ARCHIVE_TIMING").is_some() {
        eprintln!(
            "catalog {what}: {:.2} ms",
            start.elapsed().as_secs_f64() * 1000.0
        );
    }
    result
}
