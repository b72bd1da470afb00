//! The catalog: an SQLite index of a store, built only from what the stored files say
//! (see [`crate::describe`]). The store is the truth: [`Catalog::sync`] indexes whatever
//! the store holds that the catalog has not seen (other processes and machines push to
//! the same store), and [`Catalog::reindex`] rebuilds the whole index from the store
//! alone, with the same answers.
//!
//! Schema (every hash is a sha256 in hex):
//!
//! | table | columns |
//! |---|---|
//! | `objects` | `sha`, `kind` (session, annotations, run, dir), `bytes` |
//! | `sessions` | `id`, `site_id`, `site_name`, `start_ns`, `end_ns`, `duration_s`, `message_count` |
//! | `cameras` | `session_id`, `camera`, `kind` (the camera's kind: uav, cctv, cobot, ...) |
//! | `annotations` | `sha`, `session_id`, `name`, `source_format` |
//! | `runs` | `sha` (of the run file), `run_id`, `session_id`, `pipeline_sha256` |
//! | `models` | `run_sha`, `stage`, `name`, `version`, `sha256` |
//! | `dirs` | `sha` (of the manifest), `kind` (metrics, compare, report), `signed` |
//! | `outputs` | `dir_sha`, `path`, `sha256`, `bytes` |
//! | `edges` | `child`, `parent`, `role`, `note`: `child` was made from `parent` |
//!
//! Lineage walks `edges`: a run's parents are its session, pipeline, models and input
//! layers; an annotation layer's its session; a directory's the inputs its manifest lists
//! (a report's include the manifests of its metrics and compare directories, whose sha256
//! is their id).

use crate::describe::{self, Described};
use crate::layout::Kind;
use crate::remote::StoreObject;
use crate::store::Store;
use crate::ArchiveError;
use rusqlite::{params, Connection, OptionalExtension};
use sha2::{Digest, Sha256};
use std::collections::{BTreeSet, VecDeque};
use std::path::{Path, PathBuf};

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS objects(sha TEXT PRIMARY KEY, kind TEXT NOT NULL, bytes INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS sessions(id TEXT PRIMARY KEY, site_id TEXT NOT NULL, site_name TEXT NOT NULL,
  start_ns INTEGER NOT NULL, end_ns INTEGER NOT NULL, duration_s REAL NOT NULL, message_count INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS cameras(session_id TEXT NOT NULL, camera TEXT NOT NULL, kind TEXT NOT NULL,
  PRIMARY KEY(session_id, camera));
CREATE TABLE IF NOT EXISTS annotations(sha TEXT PRIMARY KEY, session_id TEXT NOT NULL, name TEXT NOT NULL,
  source_format TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS runs(sha TEXT PRIMARY KEY, run_id TEXT NOT NULL, session_id TEXT NOT NULL,
  pipeline_sha256 TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS models(run_sha TEXT NOT NULL, stage TEXT NOT NULL, name TEXT NOT NULL,
  version TEXT NOT NULL, sha256 TEXT NOT NULL, PRIMARY KEY(run_sha, stage, name, version));
CREATE TABLE IF NOT EXISTS dirs(sha TEXT PRIMARY KEY, kind TEXT NOT NULL, signed INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS outputs(dir_sha TEXT NOT NULL, path TEXT NOT NULL, sha256 TEXT NOT NULL,
  bytes INTEGER NOT NULL, PRIMARY KEY(dir_sha, path));
CREATE TABLE IF NOT EXISTS edges(child TEXT NOT NULL, parent TEXT NOT NULL, role TEXT NOT NULL,
  note TEXT NOT NULL, PRIMARY KEY(child, parent, role));
CREATE INDEX IF NOT EXISTS edges_parent ON edges(parent);
CREATE INDEX IF NOT EXISTS runs_session ON runs(session_id);
CREATE INDEX IF NOT EXISTS runs_pipeline ON runs(pipeline_sha256);
CREATE INDEX IF NOT EXISTS annotations_session ON annotations(session_id);
CREATE INDEX IF NOT EXISTS models_name ON models(name, version);
CREATE INDEX IF NOT EXISTS sessions_site ON sessions(site_id, start_ns);
CREATE INDEX IF NOT EXISTS sessions_time ON sessions(start_ns, id);
CREATE INDEX IF NOT EXISTS cameras_all ON cameras(session_id, camera, kind);
CREATE INDEX IF NOT EXISTS objects_bytes ON objects(sha, bytes);
CREATE INDEX IF NOT EXISTS cameras_camera ON cameras(camera);
CREATE INDEX IF NOT EXISTS outputs_sha ON outputs(sha256);
";

/// The tables, in the order [`Catalog::dump`] writes them.
const TABLES: [&str; 9] = [
    "objects",
    "sessions",
    "cameras",
    "annotations",
    "runs",
    "models",
    "dirs",
    "outputs",
    "edges",
];

/// What catalog queries return.
pub type CatalogResult<T> = Result<T, ArchiveError>;

/// An open catalog.
pub struct Catalog {
    conn: Connection,
    path: PathBuf,
}

/// Which sessions `ls` lists; every set field must hold.
#[derive(Debug, Default, Clone)]
pub struct SessionFilter {
    pub site: Option<String>,
    pub camera: Option<String>,
    /// A camera kind (uav, cctv, cobot, ...).
    pub kind: Option<String>,
    /// Sessions that overlap [from_ns, to_ns].
    pub from_ns: Option<u64>,
    pub to_ns: Option<u64>,
    pub min_duration_s: Option<f64>,
    pub max_duration_s: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SessionRow {
    pub id: String,
    pub site_id: String,
    pub site_name: String,
    pub start_ns: u64,
    pub end_ns: u64,
    pub duration_s: f64,
    pub cameras: Vec<String>,
    pub camera_kinds: Vec<String>,
    pub bytes: u64,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RunRow {
    pub sha256: String,
    pub run_id: String,
    pub session_id: String,
    pub pipeline_sha256: String,
    /// `stage:name@version` of each model.
    pub models: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct AnnotationRow {
    pub sha256: String,
    pub session_id: String,
    pub name: String,
    pub source_format: String,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DirRow {
    pub sha256: String,
    pub kind: String,
    pub signed: bool,
}

/// Runs to find: every set field must hold.
#[derive(Debug, Default, Clone)]
pub struct RunQuery {
    /// `name@version` (or just `name`).
    pub model: Option<String>,
    /// A pipeline sha256 or a prefix of one.
    pub pipeline: Option<String>,
    pub session: Option<String>,
}

/// One node of a lineage: an object and how it relates to the one shown.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LineageNode {
    pub sha256: String,
    /// session, annotations, run, metrics, compare, report, model, pipeline, file, ...
    pub kind: String,
    pub role: String,
    pub note: String,
    pub in_store: bool,
    /// How many edges from the object shown.
    pub depth: usize,
}

/// What an object was made from, and what was made from it.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Lineage {
    pub sha256: String,
    pub kind: String,
    pub note: String,
    pub inputs: Vec<LineageNode>,
    pub dependents: Vec<LineageNode>,
}

/// What a sync did.
#[derive(Debug, Default, Clone, Copy, serde::Serialize)]
pub struct Synced {
    pub added: usize,
    pub known: usize,
}

impl Catalog {
    /// Opens (creating) the catalog at `path`.
    pub fn open(path: &Path) -> Result<Catalog, ArchiveError> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| ArchiveError::io(dir, e))?;
        }
        let err = |e: rusqlite::Error| ArchiveError::Catalog {
            path: path.to_path_buf(),
            message: e.to_string(),
        };
        let conn = Connection::open(path).map_err(err)?;
        // Several processes share one catalog: WAL lets readers run beside a writer, and
        // a writer waits for another instead of failing.
        conn.busy_timeout(std::time::Duration::from_secs(30))
            .map_err(err)?;
        conn.pragma_update(None, "journal_mode", "WAL")
            .map_err(err)?;
        conn.execute_batch(SCHEMA).map_err(err)?;
        Ok(Catalog {
            conn,
            path: path.to_path_buf(),
        })
    }

    /// The catalog of `store` on this machine: `SITECAP_CATALOG` if set, else a file named
    /// by the store's URI under the cache directory (`$XDG_CACHE_HOME/sitecap/catalogs`,
    /// else `~/.cache/sitecap/catalogs`).
    pub fn default_path(store: &Store) -> PathBuf {
        if let Some(p) = std::env::var_os("SITECAP_CATALOG") {
            return PathBuf::from(p);
        }
        let base = std::env::var_os("XDG_CACHE_HOME")
            .map(PathBuf::from)
            .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))
            .unwrap_or_else(std::env::temp_dir);
        let name = hex::encode(&Sha256::digest(store.uri().as_bytes())[..12]);
        base.join("sitecap/catalogs").join(format!("{name}.sqlite"))
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn err(&self, e: rusqlite::Error) -> ArchiveError {
        ArchiveError::Catalog {
            path: self.path.clone(),
            message: format!("{e}; `sitecap archive reindex` rebuilds the catalog from the store"),
        }
    }

    /// Whether the catalog knows the object.
    pub fn has(&self, sha: &str) -> Result<bool, ArchiveError> {
        self.conn
            .query_row("SELECT 1 FROM objects WHERE sha = ?1", [sha], |_| Ok(()))
            .optional()
            .map(|r| r.is_some())
            .map_err(|e| self.err(e))
    }

    /// Indexes one object from what it says; a second add of the same object changes nothing.
    pub fn add(&mut self, sha: &str, bytes: u64, d: &Described) -> Result<(), ArchiveError> {
        let path = self.path.clone();
        let err = |e: rusqlite::Error| ArchiveError::Catalog {
            path: path.clone(),
            message: e.to_string(),
        };
        let tx = self.conn.transaction().map_err(err)?;
        insert(&tx, sha, bytes, d).map_err(err)?;
        tx.commit().map_err(err)
    }

    /// Indexes every object of the store the catalog has not seen yet.
    pub fn sync(&mut self, store: &Store) -> Result<Synced, ArchiveError> {
        let mut synced = Synced::default();
        for kind in Kind::LISTED {
            for listed in store.list(kind)? {
                if self.has(&listed.sha256)? {
                    synced.known += 1;
                    continue;
                }
                let described = describe_stored(store, kind, &listed.sha256)?;
                self.add(&listed.sha256, listed.bytes, &described)?;
                synced.added += 1;
            }
        }
        Ok(synced)
    }

    /// Forgets everything and indexes the store again from its objects alone.
    pub fn reindex(&mut self, store: &Store) -> Result<Synced, ArchiveError> {
        let wipe: String = TABLES.iter().map(|t| format!("DELETE FROM {t};")).collect();
        self.conn.execute_batch(&wipe).map_err(|e| self.err(e))?;
        self.sync(store)
    }

    /// Every row of every table, sorted, one line each: two catalogs with the same dump
    /// give the same answers.
    pub fn dump(&self) -> Result<String, ArchiveError> {
        let mut out = String::new();
        for table in TABLES {
            let mut stmt = self
                .conn
                .prepare(&format!("SELECT * FROM {table}"))
                .map_err(|e| self.err(e))?;
            let n = stmt.column_count();
            let mut lines: Vec<String> = stmt
                .query_map([], |row| {
                    let cells: Vec<String> = (0..n)
                        .map(|i| match row.get_ref(i) {
                            Ok(v) => format!("{v:?}"),
                            Err(e) => e.to_string(),
                        })
                        .collect();
                    Ok(format!("{table}\t{}", cells.join("\t")))
                })
                .map_err(|e| self.err(e))?
                .collect::<Result<_, _>>()
                .map_err(|e| self.err(e))?;
            lines.sort();
            for l in lines {
                out.push_str(&l);
                out.push('\n');
            }
        }
        Ok(out)
    }

    /// Sessions that pass `f`, oldest first.
    pub fn sessions(&self, f: &SessionFilter) -> Result<Vec<SessionRow>, ArchiveError> {
        // The cameras come from one pass over their table afterwards (`with_cameras`): two
        // correlated subqueries per row made the unfiltered `ls` of 10,000 sessions 93 ms.
        let sql = "SELECT s.id, s.site_id, s.site_name, s.start_ns, s.end_ns, s.duration_s, o.bytes
            FROM sessions s JOIN objects o ON o.sha = s.id
            WHERE (?1 IS NULL OR s.site_id = ?1 OR s.site_name = ?1)
              AND (?2 IS NULL OR EXISTS (SELECT 1 FROM cameras c WHERE c.session_id = s.id AND c.camera = ?2))
              AND (?3 IS NULL OR EXISTS (SELECT 1 FROM cameras c WHERE c.session_id = s.id AND c.kind = ?3))
              AND (?4 IS NULL OR s.end_ns >= ?4)
              AND (?5 IS NULL OR s.start_ns <= ?5)
              AND (?6 IS NULL OR s.duration_s >= ?6)
              AND (?7 IS NULL OR s.duration_s <= ?7)
            ORDER BY s.start_ns, s.id";
        let mut stmt = self.conn.prepare_cached(sql).map_err(|e| self.err(e))?;
        let rows = stmt
            .query_map(
                params![
                    f.site,
                    f.camera,
                    f.kind,
                    f.from_ns.map(|v| v as i64),
                    f.to_ns.map(|v| v as i64),
                    f.min_duration_s,
                    f.max_duration_s
                ],
                |r| {
                    Ok(SessionRow {
                        id: r.get(0)?,
                        site_id: r.get(1)?,
                        site_name: r.get(2)?,
                        start_ns: r.get::<_, i64>(3)? as u64,
                        end_ns: r.get::<_, i64>(4)? as u64,
                        duration_s: r.get(5)?,
                        bytes: r.get::<_, i64>(6)? as u64,
                        cameras: Vec::new(),
                        camera_kinds: Vec::new(),
                    })
                },
            )
            .map_err(|e| self.err(e))?;
        let rows = rows.collect::<Result<_, _>>().map_err(|e| self.err(e))?;
        self.with_cameras(rows)
    }

    /// Fills in each row's cameras (sorted) and their distinct kinds (sorted): one scan
    /// of the cameras table in its primary key's order (session, camera) when the rows
    /// are many, else one indexed lookup per row.
    fn with_cameras(&self, mut rows: Vec<SessionRow>) -> Result<Vec<SessionRow>, ArchiveError> {
        let mut at: std::collections::HashMap<String, usize> = std::collections::HashMap::new();
        for (i, r) in rows.iter().enumerate() {
            at.insert(r.id.clone(), i);
        }
        let (sql, each) = if rows.len() > 256 {
            (
                "SELECT session_id, camera, kind FROM cameras ORDER BY session_id, camera",
                false,
            )
        } else {
            ("SELECT session_id, camera, kind FROM cameras WHERE session_id = ?1 ORDER BY camera", true)
        };
        let mut stmt = self.conn.prepare_cached(sql).map_err(|e| self.err(e))?;
        let mut add = |row: &rusqlite::Row<'_>| -> rusqlite::Result<()> {
            let session = row.get_ref(0)?.as_str().unwrap_or("");
            if let Some(&i) = at.get(session) {
                rows[i].cameras.push(row.get(1)?);
                rows[i].camera_kinds.push(row.get(2)?);
            }
            Ok(())
        };
        let ids: Vec<String> = if each {
            at.keys().cloned().collect()
        } else {
            vec![String::new()]
        };
        for id in &ids {
            let mut q = if each {
                stmt.query([id])
            } else {
                stmt.query([])
            }
            .map_err(|e| self.err(e))?;
            while let Some(row) = q.next().map_err(|e| self.err(e))? {
                add(row).map_err(|e| self.err(e))?;
            }
        }
        for r in &mut rows {
            r.camera_kinds.sort();
            r.camera_kinds.dedup();
        }
        Ok(rows)
    }

    /// Runs that match `q`, by run id.
    pub fn runs(&self, q: &RunQuery) -> Result<Vec<RunRow>, ArchiveError> {
        let (name, version) = match q
            .model
            .as_deref()
            .map(|m| m.split_once('@').unwrap_or((m, "")))
        {
            Some((n, v)) => (Some(n.to_string()), (!v.is_empty()).then(|| v.to_string())),
            None => (None, None),
        };
        let sql = "SELECT r.sha, r.run_id, r.session_id, r.pipeline_sha256 FROM runs r
            WHERE (?1 IS NULL OR EXISTS (SELECT 1 FROM models m WHERE m.run_sha = r.sha AND m.name = ?1
                     AND (?2 IS NULL OR m.version = ?2)))
              AND (?3 IS NULL OR r.pipeline_sha256 LIKE ?3 || '%')
              AND (?4 IS NULL OR r.session_id LIKE ?4 || '%')
            ORDER BY r.run_id, r.sha";
        let mut stmt = self.conn.prepare_cached(sql).map_err(|e| self.err(e))?;
        let rows: Vec<(String, String, String, String)> = stmt
            .query_map(params![name, version, q.pipeline, q.session], |r| {
                Ok((r.get(0)?, r.get(1)?, r.get(2)?, r.get(3)?))
            })
            .map_err(|e| self.err(e))?
            .collect::<Result<_, _>>()
            .map_err(|e| self.err(e))?;
        rows.into_iter()
            .map(|(sha, run_id, session_id, pipeline_sha256)| {
                Ok(RunRow {
                    models: self.models_of(&sha)?,
                    sha256: sha,
                    run_id,
                    session_id,
                    pipeline_sha256,
                })
            })
            .collect()
    }

    fn models_of(&self, run_sha: &str) -> Result<Vec<String>, ArchiveError> {
        let mut stmt = self
            .conn
            .prepare_cached(
                "SELECT stage, name, version FROM models WHERE run_sha = ?1 ORDER BY stage, name",
            )
            .map_err(|e| self.err(e))?;
        let rows = stmt
            .query_map([run_sha], |r| {
                Ok(format!(
                    "{}:{}@{}",
                    r.get::<_, String>(0)?,
                    r.get::<_, String>(1)?,
                    r.get::<_, String>(2)?
                ))
            })
            .map_err(|e| self.err(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.err(e))
    }

    /// The annotation layers of a session.
    pub fn annotations_of(&self, session: &str) -> Result<Vec<AnnotationRow>, ArchiveError> {
        let mut stmt = self
            .conn
            .prepare_cached(
                "SELECT sha, session_id, name, source_format FROM annotations
                 WHERE session_id LIKE ?1 || '%' ORDER BY name, sha",
            )
            .map_err(|e| self.err(e))?;
        let rows = stmt
            .query_map([session], |r| {
                Ok(AnnotationRow {
                    sha256: r.get(0)?,
                    session_id: r.get(1)?,
                    name: r.get(2)?,
                    source_format: r.get(3)?,
                })
            })
            .map_err(|e| self.err(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.err(e))
    }

    /// Reports whose inputs reach the run (sha256 of its file, or its run id), directly or
    /// through a metrics or compare directory.
    pub fn reports_covering(&self, run: &str) -> Result<Vec<DirRow>, ArchiveError> {
        let (_, sha) = self.resolve(run)?;
        let mut out = Vec::new();
        for node in self.walk(&sha, Direction::Dependents)? {
            if node.kind == "report" {
                let signed = self
                    .conn
                    .query_row(
                        "SELECT signed FROM dirs WHERE sha = ?1",
                        [&node.sha256],
                        |r| r.get::<_, bool>(0),
                    )
                    .map_err(|e| self.err(e))?;
                out.push(DirRow {
                    sha256: node.sha256,
                    kind: node.kind,
                    signed,
                });
            }
        }
        Ok(out)
    }

    /// The object a user names: a sha256, a unique prefix of one (8 digits or more), or a
    /// run id.
    pub fn resolve(&self, id: &str) -> Result<(Kind, String), ArchiveError> {
        let id = id.trim();
        let mut found: Vec<(String, String)> = self
            .conn
            .prepare_cached("SELECT 'run', sha FROM runs WHERE run_id = ?1 LIMIT 2")
            .and_then(|mut stmt| {
                stmt.query_map([id], |r| Ok((r.get(0)?, r.get(1)?)))?
                    .collect::<Result<_, _>>()
            })
            .map_err(|e| self.err(e))?;
        let hex_prefix = id.len() >= 8 && id.bytes().all(|b| b.is_ascii_hexdigit());
        if found.is_empty() && hex_prefix {
            found = self
                .conn
                .prepare_cached(
                    "SELECT kind, sha FROM objects WHERE sha >= ?1 AND sha < ?1 || 'g' LIMIT 2",
                )
                .and_then(|mut stmt| {
                    stmt.query_map([id.to_ascii_lowercase()], |r| Ok((r.get(0)?, r.get(1)?)))?
                        .collect::<Result<_, _>>()
                })
                .map_err(|e| self.err(e))?;
        }
        match found.as_slice() {
            [(kind, sha)] => Ok((Kind::parse(kind).unwrap_or(Kind::Blob), sha.clone())),
            [] => Err(ArchiveError::Other(format!(
                "{id}: no such object in the catalog (give a sha256, a prefix of 8 or more digits, or a run id; `sitecap archive ls` lists sessions)"
            ))),
            _ => Err(ArchiveError::Other(format!("{id}: names more than one object; give more digits"))),
        }
    }

    /// What `id` was made from, and what was made from it, each with its hash and whether
    /// the store holds it.
    pub fn lineage(&self, id: &str) -> Result<Lineage, ArchiveError> {
        let (_, sha) = self.resolve(id)?;
        let (kind, note) = self.kind_of(&sha)?;
        Ok(Lineage {
            inputs: self.walk(&sha, Direction::Inputs)?,
            dependents: self.walk(&sha, Direction::Dependents)?,
            sha256: sha,
            kind,
            note,
        })
    }

    /// What an object is, by what the catalog knows; `(kind, note)`.
    fn kind_of(&self, sha: &str) -> Result<(String, String), ArchiveError> {
        let one = |sql: &str| -> Result<Option<(String, String)>, ArchiveError> {
            self.conn
                .query_row(sql, [sha], |r| Ok((r.get(0)?, r.get(1)?)))
                .optional()
                .map_err(|e| self.err(e))
        };
        let found = one("SELECT 'session', site_id || ' ' || (SELECT group_concat(camera, ',') FROM cameras WHERE session_id = id) FROM sessions WHERE id = ?1")?
            .or(one("SELECT 'annotations', name || ' (' || source_format || ')' FROM annotations WHERE sha = ?1")?)
            .or(one("SELECT 'run', run_id FROM runs WHERE sha = ?1")?)
            .or(one("SELECT kind, CASE signed WHEN 1 THEN 'signed' ELSE 'unsigned' END FROM dirs WHERE sha = ?1")?)
            .or(one("SELECT 'file', path FROM outputs WHERE sha256 = ?1 LIMIT 1")?);
        Ok(found.unwrap_or_else(|| ("input".into(), String::new())))
    }

    fn walk(&self, start: &str, dir: Direction) -> Result<Vec<LineageNode>, ArchiveError> {
        let sql = match dir {
            Direction::Inputs => {
                "SELECT parent, role, note FROM edges WHERE child = ?1 ORDER BY role, parent"
            }
            Direction::Dependents => {
                "SELECT child, role, note FROM edges WHERE parent = ?1 ORDER BY role, child"
            }
        };
        let mut seen = BTreeSet::from([start.to_string()]);
        let mut queue = VecDeque::from([(start.to_string(), 0usize)]);
        let mut out = Vec::new();
        while let Some((sha, depth)) = queue.pop_front() {
            let mut stmt = self.conn.prepare_cached(sql).map_err(|e| self.err(e))?;
            let next: Vec<(String, String, String)> = stmt
                .query_map([&sha], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))
                .map_err(|e| self.err(e))?
                .collect::<Result<_, _>>()
                .map_err(|e| self.err(e))?;
            drop(stmt);
            let hidden = self.files_of_listed_dirs(&next)?;
            for (other, role, note) in next {
                if hidden.contains(&other) || !seen.insert(other.clone()) {
                    continue;
                }
                let (kind, what) = self.kind_of(&other)?;
                let kind = if kind == "input" { role.clone() } else { kind };
                out.push(LineageNode {
                    in_store: self.has(&other)? || self.is_stored_file(&other)?,
                    note: if note.is_empty() { what } else { note },
                    sha256: other.clone(),
                    kind,
                    role,
                    depth: depth + 1,
                });
                queue.push_back((other, depth + 1));
            }
        }
        Ok(out)
    }

    /// Among `edges`, the files that belong to a directory also among them: a report lists
    /// every file of its metrics directory, and the directory says it once.
    fn files_of_listed_dirs(
        &self,
        edges: &[(String, String, String)],
    ) -> Result<BTreeSet<String>, ArchiveError> {
        let mut hidden = BTreeSet::new();
        let mut stmt = self
            .conn
            .prepare_cached("SELECT sha256 FROM outputs WHERE dir_sha = ?1")
            .map_err(|e| self.err(e))?;
        for (sha, _, _) in edges {
            let files = stmt
                .query_map([sha], |r| r.get::<_, String>(0))
                .map_err(|e| self.err(e))?;
            for f in files {
                hidden.insert(f.map_err(|e| self.err(e))?);
            }
        }
        Ok(hidden)
    }

    /// (role, sha256, child) of every input that should itself be in the store: the
    /// sessions, annotation layers and runs things were made from, and the metrics and
    /// compare directories of reports (a directory's files are checked with it).
    pub fn stored_inputs(&self) -> Result<Vec<(String, String, String)>, ArchiveError> {
        let sql = "SELECT e.role, e.parent, e.child FROM edges e
            WHERE (e.role IN ('session', 'run', 'gt', 'metrics', 'compare')
                   OR (e.child IN (SELECT sha FROM runs) AND e.role NOT IN ('model', 'pipeline')))
              AND NOT EXISTS (SELECT 1 FROM outputs o WHERE o.sha256 = e.parent)
            ORDER BY e.parent, e.child";
        let mut stmt = self.conn.prepare(sql).map_err(|e| self.err(e))?;
        let rows = stmt
            .query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))
            .map_err(|e| self.err(e))?;
        rows.collect::<Result<_, _>>().map_err(|e| self.err(e))
    }

    fn is_stored_file(&self, sha: &str) -> Result<bool, ArchiveError> {
        self.conn
            .query_row(
                "SELECT 1 FROM outputs WHERE sha256 = ?1 LIMIT 1",
                [sha],
                |_| Ok(()),
            )
            .optional()
            .map(|r| r.is_some())
            .map_err(|e| self.err(e))
    }
}

#[derive(Clone, Copy)]
enum Direction {
    Inputs,
    Dependents,
}

/// Reads what a stored object says: in place for MCAP objects, the manifest for a directory.
pub fn describe_stored(store: &Store, kind: Kind, sha: &str) -> Result<Described, ArchiveError> {
    if kind == Kind::Dir {
        let (manifest, _) = store.manifest(sha)?;
        return Ok(describe::describe_manifest(&manifest));
    }
    let object = StoreObject::open(store, kind, sha, None)?;
    describe::describe_source(&object)
}

fn insert(
    tx: &rusqlite::Transaction<'_>,
    sha: &str,
    bytes: u64,
    d: &Described,
) -> rusqlite::Result<()> {
    let edge = |parent: &str, role: &str, note: &str| {
        tx.execute(
            "INSERT OR IGNORE INTO edges(child, parent, role, note) VALUES (?1, ?2, ?3, ?4)",
            params![sha, parent, role, note],
        )
    };
    let kind = d.kind.as_str();
    tx.execute(
        "INSERT OR IGNORE INTO objects(sha, kind, bytes) VALUES (?1, ?2, ?3)",
        params![sha, kind, bytes as i64],
    )?;
    if let Some(s) = &d.session {
        let duration = s.end_ns.saturating_sub(s.start_ns) as f64 / 1e9;
        tx.execute(
            "INSERT OR IGNORE INTO sessions VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
            params![
                sha,
                s.site_id,
                s.site_name,
                s.start_ns as i64,
                s.end_ns as i64,
                duration,
                s.message_count as i64
            ],
        )?;
        for (camera, ckind) in &s.cameras {
            tx.execute(
                "INSERT OR IGNORE INTO cameras VALUES (?1, ?2, ?3)",
                params![sha, camera, ckind],
            )?;
        }
    }
    if let Some(a) = &d.annotations {
        tx.execute(
            "INSERT OR IGNORE INTO annotations VALUES (?1, ?2, ?3, ?4)",
            params![sha, a.session_id, a.name, a.source_format],
        )?;
        edge(&a.session_id, "session", "")?;
    }
    if let Some(r) = &d.run {
        tx.execute(
            "INSERT OR IGNORE INTO runs VALUES (?1, ?2, ?3, ?4)",
            params![sha, r.run_id, r.session_id, r.pipeline_sha256],
        )?;
        edge(&r.session_id, "session", "")?;
        edge(&r.pipeline_sha256, "pipeline", "")?;
        for m in &r.models {
            tx.execute(
                "INSERT OR IGNORE INTO models VALUES (?1, ?2, ?3, ?4, ?5)",
                params![sha, m.stage, m.name, m.version, m.sha256],
            )?;
            edge(
                &m.sha256,
                "model",
                &format!("{}@{} ({})", m.name, m.version, m.stage),
            )?;
        }
        for (role, input) in &r.inputs {
            edge(input, role, "")?;
        }
    }
    if let Some(dir) = &d.dir {
        tx.execute(
            "INSERT OR IGNORE INTO dirs VALUES (?1, ?2, ?3)",
            params![sha, dir.kind, dir.signed],
        )?;
        for (path, file_sha, n) in &dir.outputs {
            tx.execute(
                "INSERT OR IGNORE INTO outputs VALUES (?1, ?2, ?3, ?4)",
                params![sha, path, file_sha, *n as i64],
            )?;
        }
        // An input directory's signature is not an object of its own: the directory (its
        // manifest.json, also an input) stands for it.
        for input in dir
            .inputs
            .iter()
            .filter(|i| !i.path.ends_with(audit::SIGNATURE))
        {
            edge(&input.sha256, &input.role, &input.note)?;
        }
    }
    Ok(())
}
