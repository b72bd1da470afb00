//! `sitecap archive`: the content-addressed store, its catalog, lineage and remote reads.
//! The `archive` crate does the work; this parses, prints tables and JSON.

use anyhow::{bail, Context, Result};
use archive::catalog::{Lineage, RunQuery, SessionFilter};
use archive::layout::Kind;
use archive::remote::{ChunkCache, Fetched, McapIndex, RangeSource, StoreObject};
use archive::{Catalog, Store};
use std::path::PathBuf;
use std::process::ExitCode;

/// Archive sessions, annotation layers, runs and metrics/compare/report directories in a
/// content-addressed store (a local directory or s3://BUCKET/PREFIX), and query it.
///
/// Objects are named by their sha256, verified on the way up and on the way down, visible
/// only when complete, and never rewritten. The catalog (SQLite, on this machine) is an
/// index of what the stored files say; `reindex` rebuilds it from the store alone.
/// S3 settings come from the usual AWS variables (AWS_ENDPOINT_URL, AWS_REGION,
/// AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY) and ~/.aws/{credentials,config}.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: Sub,
}

#[derive(clap::Subcommand)]
enum Sub {
    /// Create a store at URI (a local directory, or s3://BUCKET/PREFIX in a bucket that exists).
    Init { uri: String },
    /// Push files (sessions, annotation layers, runs) and directories (metrics, compare, report).
    Push {
        #[command(flatten)]
        at: At,
        #[arg(required = true)]
        paths: Vec<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Pull objects (sha256, a prefix of 8+ digits, or a run id) into DIR, checking their hash.
    Pull {
        #[command(flatten)]
        at: At,
        #[arg(required = true)]
        ids: Vec<String>,
        #[arg(long)]
        to: PathBuf,
    },
    /// List sessions.
    Ls {
        #[command(flatten)]
        at: At,
        #[command(flatten)]
        filter: LsFilter,
        #[arg(long)]
        json: bool,
    },
    /// Find runs (by model, pipeline or session), a session's annotation layers, or the reports covering a run.
    Find {
        #[command(flatten)]
        at: At,
        /// Runs that used this model: NAME@VERSION or NAME.
        #[arg(long)]
        model: Option<String>,
        /// Runs of this pipeline (sha256 or a prefix).
        #[arg(long)]
        pipeline: Option<String>,
        /// Runs of this session (id or a prefix).
        #[arg(long)]
        session: Option<String>,
        /// The annotation layers of this session.
        #[arg(long, value_name = "SESSION")]
        annotations: Option<String>,
        /// The reports whose inputs reach this run (file sha256 or run id).
        #[arg(long, value_name = "RUN")]
        covers: Option<String>,
        #[arg(long)]
        json: bool,
    },
    /// Lineage of an object both ways: what it was made from, and what was made from it.
    Show {
        #[command(flatten)]
        at: At,
        id: String,
        #[arg(long)]
        json: bool,
    },
    /// Check every object: sizes, manifests, signatures and missing inputs; --deep re-hashes all bytes.
    Verify {
        #[command(flatten)]
        at: At,
        #[arg(long)]
        deep: bool,
        #[arg(long)]
        json: bool,
    },
    /// Rebuild the catalog from the store alone.
    Reindex {
        #[command(flatten)]
        at: At,
    },
    /// Read the messages of some topics of a stored MCAP object in place: only the chunks
    /// that hold them (through the on-disk chunk cache), bytes fetched reported.
    Read {
        #[command(flatten)]
        at: At,
        id: String,
        /// A topic to read (repeat; all topics when none).
        #[arg(long = "topic")]
        topics: Vec<String>,
        #[arg(long)]
        json: bool,
    },
    /// Inspect a stored MCAP object in place: one suffix read of its summary, bytes fetched reported.
    Inspect {
        #[command(flatten)]
        at: At,
        id: String,
        #[arg(long)]
        json: bool,
    },
}

/// Which store, and which catalog of it.
#[derive(clap::Args, Clone)]
struct At {
    /// The store: a local directory or s3://BUCKET/PREFIX.
    #[arg(long, env = "SITECAP_ARCHIVE")]
    archive: String,
    /// The catalog file (default: SITECAP_CATALOG, else one per store under ~/.cache/sitecap/catalogs).
    #[arg(long)]
    catalog: Option<PathBuf>,
    /// Query the catalog as it is, without listing the store for objects others pushed.
    #[arg(long)]
    offline: bool,
}

#[derive(clap::Args, Clone, Default)]
struct LsFilter {
    /// Site id or name.
    #[arg(long)]
    site: Option<String>,
    /// Sessions with this camera.
    #[arg(long)]
    camera: Option<String>,
    /// Sessions with a camera of this kind (uav, cctv, cobot, ...).
    #[arg(long)]
    kind: Option<String>,
    /// Sessions that end at or after this time (RFC 3339 UTC, e.g. 2026-05-01T08:00:00Z, or Unix ns).
    #[arg(long)]
    from: Option<String>,
    /// Sessions that start at or before this time.
    #[arg(long)]
    to: Option<String>,
    /// At least this long, in seconds.
    #[arg(long)]
    min_duration: Option<f64>,
    /// At most this long, in seconds.
    #[arg(long)]
    max_duration: Option<f64>,
}

impl At {
    fn open(&self) -> Result<(Store, Catalog)> {
        let store = Store::open(&self.archive)?;
        let path = self
            .catalog
            .clone()
            .unwrap_or_else(|| Catalog::default_path(&store));
        let mut catalog = Catalog::open(&path)?;
        if !self.offline {
            catalog.sync(&store)?;
        }
        Ok((store, catalog))
    }
}

pub fn run(a: Args) -> Result<ExitCode> {
    match a.command {
        Sub::Init { uri } => {
            let store = Store::init(&uri)?;
            println!("{}", store.uri());
            Ok(ExitCode::SUCCESS)
        }
        Sub::Push { at, paths, json } => push(&at, &paths, json),
        Sub::Pull { at, ids, to } => pull(&at, &ids, &to),
        Sub::Ls { at, filter, json } => ls(&at, &filter, json),
        Sub::Find {
            at,
            model,
            pipeline,
            session,
            annotations,
            covers,
            json,
        } => {
            let (_, catalog) = at.open()?;
            if let Some(s) = annotations {
                return print_rows(&catalog.annotations_of(&s)?, json, |r| {
                    format!(
                        "{}  {}  {}  session {}",
                        r.sha256, r.name, r.source_format, r.session_id
                    )
                });
            }
            if let Some(r) = covers {
                return print_rows(&catalog.reports_covering(&r)?, json, |d| {
                    format!(
                        "{}  {}  {}",
                        d.sha256,
                        d.kind,
                        if d.signed { "signed" } else { "unsigned" }
                    )
                });
            }
            if model.is_none() && pipeline.is_none() && session.is_none() {
                bail!(
                    "say what to find: --model, --pipeline, --session, --annotations or --covers"
                );
            }
            let q = RunQuery {
                model,
                pipeline,
                session,
            };
            print_rows(&timed("find", || catalog.runs(&q))?, json, |r| {
                format!(
                    "{}  run {}  session {}  pipeline {}  {}",
                    r.sha256,
                    r.run_id,
                    short(&r.session_id),
                    short(&r.pipeline_sha256),
                    r.models.join(" ")
                )
            })
        }
        Sub::Show { at, id, json } => {
            let (_, catalog) = at.open()?;
            let lineage = timed("show", || catalog.lineage(&id))?;
            if json {
                println!("{}", serde_json::to_string_pretty(&lineage)?);
            } else {
                print!("{}", render_lineage(&lineage));
            }
            Ok(ExitCode::SUCCESS)
        }
        Sub::Verify { at, deep, json } => verify(&at, deep, json),
        Sub::Reindex { at } => {
            let (store, mut catalog) = At {
                offline: true,
                ..at
            }
            .open()?;
            let synced = catalog.reindex(&store)?;
            println!(
                "{}: {} objects indexed from {}",
                catalog.path().display(),
                synced.added,
                store.uri()
            );
            Ok(ExitCode::SUCCESS)
        }
        Sub::Inspect { at, id, json } => inspect(&at, &id, json),
        Sub::Read {
            at,
            id,
            topics,
            json,
        } => read(&at, &id, &topics, json),
    }
}

/// What `archive read` read.
#[derive(serde::Serialize)]
struct ReadReport {
    sha256: String,
    topics: Vec<String>,
    messages: u64,
    message_bytes: u64,
    streamed: bool,
    fetched: Fetched,
}

fn read(at: &At, id: &str, topics: &[String], json: bool) -> Result<ExitCode> {
    let (store, catalog) = at.open()?;
    let (kind, sha) = catalog.resolve(id)?;
    let object = StoreObject::open(&store, kind, &sha, ChunkCache::from_env())?;
    let wanted: Vec<&str> = topics.iter().map(String::as_str).collect();
    let (mut messages, mut message_bytes) = (0u64, 0u64);
    let mut count = |_: &str, _: &mcap::records::MessageHeader, data: &[u8]| {
        messages += 1;
        message_bytes += data.len() as u64;
        Ok(true)
    };
    let index = McapIndex::open(&object)?;
    match &index {
        Some(index) => index.messages(&object, &wanted, &mut count)?,
        None => archive::remote::stream_messages(&object, &wanted, &mut count)?,
    }
    let report = ReadReport {
        sha256: sha,
        topics: topics.to_vec(),
        messages,
        message_bytes,
        streamed: index.is_none(),
        fetched: object.fetched(),
    };
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!(
            "{} messages ({} bytes)\n{}",
            report.messages,
            report.message_bytes,
            fetched_line(&report.fetched)
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn push(at: &At, paths: &[PathBuf], json: bool) -> Result<ExitCode> {
    let (store, mut catalog) = At {
        offline: true,
        ..at.clone()
    }
    .open()?;
    let mut all = Vec::new();
    for path in paths {
        let pushed = store.push(path)?;
        for p in &pushed {
            if let Some(d) = &p.described {
                catalog.add(&p.sha256, p.bytes, d)?;
            }
        }
        all.extend(pushed);
    }
    if json {
        println!("{}", serde_json::to_string_pretty(&all)?);
    } else {
        for p in all.iter().filter(|p| p.kind != Kind::Blob) {
            let what = if p.existed {
                "already in the store"
            } else {
                "pushed"
            };
            println!(
                "{}  {}  {}  {} ({} bytes)",
                p.sha256,
                p.kind.as_str(),
                what,
                p.path.display(),
                p.bytes
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn pull(at: &At, ids: &[String], to: &std::path::Path) -> Result<ExitCode> {
    let (store, catalog) = at.open()?;
    for id in ids {
        let (kind, sha) = catalog.resolve(id)?;
        let dest = match kind {
            Kind::Dir => to.join(format!("{}-{}", dir_kind(&catalog, &sha)?, short(&sha))),
            _ => to.join(format!("{sha}.mcap")),
        };
        if kind == Kind::Dir {
            store.pull_dir(&sha, &dest)?;
        } else {
            store.pull_file(kind, &sha, &dest)?;
        }
        println!("{}", dest.display());
    }
    Ok(ExitCode::SUCCESS)
}

fn dir_kind(catalog: &Catalog, sha: &str) -> Result<String> {
    Ok(catalog.lineage(sha)?.kind)
}

fn ls(at: &At, f: &LsFilter, json: bool) -> Result<ExitCode> {
    let (_, catalog) = at.open()?;
    let filter = SessionFilter {
        site: f.site.clone(),
        camera: f.camera.clone(),
        kind: f.kind.clone(),
        from_ns: f.from.as_deref().map(parse_time).transpose()?,
        to_ns: f.to.as_deref().map(parse_time).transpose()?,
        min_duration_s: f.min_duration,
        max_duration_s: f.max_duration,
    };
    let rows = timed("ls", || catalog.sessions(&filter))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "{:<64}  {:<12}  {:<20}  {:>9}  {:<16}  {:>12}",
        "session", "site", "start (UTC)", "duration", "cameras", "bytes"
    );
    for r in &rows {
        println!(
            "{:<64}  {:<12}  {:<20}  {:>8.1}s  {:<16}  {:>12}",
            r.id,
            r.site_id,
            format_time(r.start_ns),
            r.duration_s,
            r.cameras.join(","),
            r.bytes
        );
    }
    println!("{} session(s)", rows.len());
    Ok(ExitCode::SUCCESS)
}

fn verify(at: &At, deep: bool, json: bool) -> Result<ExitCode> {
    let (store, mut catalog) = at.open()?;
    let checked = archive::check::verify(&store, &mut catalog, deep)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&checked)?);
    } else {
        for p in &checked.problems {
            println!("problem: {p}");
        }
        for m in &checked.missing_inputs {
            println!("missing: {m}");
        }
        println!(
            "{}: {} objects, {} directory files, {} signatures checked{}; {} problem(s), {} missing input(s)",
            store.uri(),
            checked.objects,
            checked.files,
            checked.signatures,
            if deep { format!(", {} bytes re-hashed", checked.bytes_hashed) } else { String::new() },
            checked.problems.len(),
            checked.missing_inputs.len()
        );
    }
    Ok(if checked.ok() {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

/// What `inspect` of a stored object says: read from its summary in place.
#[derive(serde::Serialize)]
struct RemoteReport {
    store: String,
    key: String,
    sha256: String,
    file_bytes: u64,
    has_summary: bool,
    layer: Option<String>,
    message_count: u64,
    start_ns: u64,
    end_ns: u64,
    chunk_count: usize,
    topics: Vec<RemoteTopic>,
    metadata: Vec<String>,
    attachments: Vec<String>,
    fetched: Fetched,
}

#[derive(serde::Serialize)]
struct RemoteTopic {
    topic: String,
    schema: String,
    encoding: String,
    message_count: u64,
}

fn inspect(at: &At, id: &str, json: bool) -> Result<ExitCode> {
    let (store, catalog) = at.open()?;
    let (kind, sha) = catalog.resolve(id)?;
    if kind == Kind::Dir {
        bail!("{id} is a directory; `sitecap archive show {id}` gives its lineage");
    }
    let object = StoreObject::open(&store, kind, &sha, ChunkCache::from_env())?;
    let report = remote_report(&store, &object, &sha)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", render_remote(&report));
    }
    Ok(ExitCode::SUCCESS)
}

fn remote_report(store: &Store, object: &StoreObject<'_>, sha: &str) -> Result<RemoteReport> {
    let Some(index) = McapIndex::open(object)? else {
        eprintln!("{}: no summary; inspecting it means reading all of it: pull it and run `sitecap inspect`", object.name());
        bail!("{}: no summary to read in place", object.name());
    };
    let s = &index.summary;
    let counts = s
        .stats
        .as_ref()
        .map(|st| st.channel_message_counts.clone())
        .unwrap_or_default();
    let mut topics: Vec<RemoteTopic> = s
        .channels
        .values()
        .map(|c| RemoteTopic {
            topic: c.topic.clone(),
            schema: c
                .schema
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default(),
            encoding: c.message_encoding.clone(),
            message_count: counts.get(&c.id).copied().unwrap_or(0),
        })
        .collect();
    topics.sort_by(|a, b| a.topic.cmp(&b.topic));
    let layer = index
        .metadata(object, schemas::layer::LAYER_RECORD)?
        .into_iter()
        .find_map(|m| m.get("layer").cloned());
    Ok(RemoteReport {
        store: store.uri(),
        key: archive::layout::key(kind_of(&layer), sha),
        sha256: sha.to_string(),
        file_bytes: index.size,
        has_summary: true,
        layer,
        message_count: s.stats.as_ref().map(|st| st.message_count).unwrap_or(0),
        start_ns: s
            .stats
            .as_ref()
            .map(|st| st.message_start_time)
            .unwrap_or(0),
        end_ns: s.stats.as_ref().map(|st| st.message_end_time).unwrap_or(0),
        chunk_count: s.chunk_indexes.len(),
        topics,
        metadata: s.metadata_indexes.iter().map(|m| m.name.clone()).collect(),
        attachments: s
            .attachment_indexes
            .iter()
            .map(|a| format!("{} ({}, {} bytes)", a.name, a.media_type, a.data_size))
            .collect(),
        fetched: object.fetched(),
    })
}

fn kind_of(layer: &Option<String>) -> Kind {
    match layer.as_deref() {
        Some("annotations") => Kind::Annotations,
        Some("run") => Kind::Run,
        _ => Kind::Session,
    }
}

fn render_remote(r: &RemoteReport) -> String {
    let mut out = format!(
        "{} {}\n  layer {}  sha256 {}\n  {} bytes, {} messages, {} chunks, {} .. {} ({:.1} s)\n  topics:\n",
        r.store,
        r.key,
        r.layer.as_deref().unwrap_or("foreign"),
        r.sha256,
        r.file_bytes,
        r.message_count,
        r.chunk_count,
        format_time(r.start_ns),
        format_time(r.end_ns),
        r.end_ns.saturating_sub(r.start_ns) as f64 / 1e9
    );
    for t in &r.topics {
        out.push_str(&format!(
            "    {:<32} {:<32} {:<10} {:>8}\n",
            t.topic, t.schema, t.encoding, t.message_count
        ));
    }
    if !r.metadata.is_empty() {
        out.push_str(&format!("  metadata: {}\n", r.metadata.join(", ")));
    }
    if !r.attachments.is_empty() {
        out.push_str(&format!("  attachments: {}\n", r.attachments.join(", ")));
    }
    out.push_str(&fetched_line(&r.fetched));
    out
}

/// The bytes-fetched line every remote read prints.
pub fn fetched_line(f: &Fetched) -> String {
    let pct = if f.object_bytes == 0 {
        0.0
    } else {
        100.0 * f.bytes as f64 / f.object_bytes as f64
    };
    format!(
        "  fetched {} of {} bytes ({pct:.3}%) in {} requests, {} cache hits\n",
        f.bytes, f.object_bytes, f.requests, f.cache_hits
    )
}

fn render_lineage(l: &Lineage) -> String {
    let mut out = format!("{} {} {}\n", l.kind, l.sha256, l.note);
    let mut section = |title: &str, nodes: &[archive::catalog::LineageNode]| {
        out.push_str(&format!("{title}:\n"));
        if nodes.is_empty() {
            out.push_str("  (none)\n");
        }
        for n in nodes {
            out.push_str(&format!(
                "{}{:<12} {}  {}{}\n",
                "  ".repeat(n.depth),
                n.kind,
                n.sha256,
                if n.in_store {
                    "in store"
                } else {
                    "NOT in store"
                },
                if n.note.is_empty() {
                    String::new()
                } else {
                    format!("  {}", n.note)
                }
            ));
        }
    };
    section("made from", &l.inputs);
    section("used by", &l.dependents);
    out
}

/// Runs a catalog query; with `SITECAP_ARCHIVE_TIMING=1`, says on stderr how long it took
/// (bench/archive reads it: the query alone, without the process's start).
fn timed<T>(
    what: &str,
    query: impl FnOnce() -> archive::catalog::CatalogResult<T>,
) -> archive::catalog::CatalogResult<T> {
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

fn print_rows<T: serde::Serialize>(
    rows: &[T],
    json: bool,
    line: impl Fn(&T) -> String,
) -> Result<ExitCode> {
    if json {
        println!("{}", serde_json::to_string_pretty(rows)?);
    } else {
        for r in rows {
            println!("{}", line(r));
        }
        println!("{} found", rows.len());
    }
    Ok(ExitCode::SUCCESS)
}

fn short(sha: &str) -> &str {
    &sha[..sha.len().min(12)]
}

/// Unix ns, or an RFC 3339 UTC time `YYYY-MM-DD[THH:MM[:SS]]Z`.
fn parse_time(s: &str) -> Result<u64> {
    if let Ok(ns) = s.parse::<u64>() {
        return Ok(ns);
    }
    let bad = || format!("{s}: not a time; write 2026-05-01T08:00:00Z or Unix nanoseconds");
    let t = s.trim_end_matches('Z');
    let (date, time) = t.split_once('T').unwrap_or((t, "00:00:00"));
    let d: Vec<i64> = date
        .split('-')
        .map(|p| p.parse())
        .collect::<Result<_, _>>()
        .with_context(bad)?;
    let h: Vec<i64> = time
        .split(':')
        .map(|p| p.parse())
        .collect::<Result<_, _>>()
        .with_context(bad)?;
    let (&[y, m, day], [hh, mm, rest @ ..]) = (d.as_slice(), h.as_slice()) else {
        bail!(bad());
    };
    let ss = rest.first().copied().unwrap_or(0);
    let secs = days_from_civil(y, m, day) * 86_400 + hh * 3600 + mm * 60 + ss;
    u64::try_from(secs)
        .map(|s| s * 1_000_000_000)
        .map_err(|_| anyhow::anyhow!(bad()))
}

/// Days since 1970-01-01 of a proleptic Gregorian date (Howard Hinnant's algorithm).
fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// `YYYY-MM-DDTHH:MM:SSZ` of Unix ns.
fn format_time(ns: u64) -> String {
    let secs = (ns / 1_000_000_000) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_round_trip() {
        let ns = parse_time("2026-05-01T08:30:15Z").unwrap();
        assert_eq!(format_time(ns), "2026-05-01T08:30:15Z");
        assert_eq!(parse_time("1970-01-02").unwrap(), 86_400 * 1_000_000_000);
        assert!(parse_time("yesterday").is_err());
    }
}
