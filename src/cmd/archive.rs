//! `sitecap archive`: the content-addressed store, its catalog, lineage and remote reads.
//! The `archive` crate does the work (`archive::ops`) and renders its text; this parses and prints.

use super::emit;
use anyhow::Result;
use archive::ops::{FindQuery, SessionQuery, StoreArgs as At};
use archive::{render, Store};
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
        filter: SessionQuery,
        #[arg(long)]
        json: bool,
    },
    /// Find runs (by model, pipeline or session), a session's annotation layers, or the reports covering a run.
    Find {
        #[command(flatten)]
        at: At,
        #[command(flatten)]
        query: FindQuery,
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

pub fn run(a: Args) -> Result<ExitCode> {
    match a.command {
        Sub::Init { uri } => println!("{}", Store::init(&uri)?.uri()),
        Sub::Push { at, paths, json } => emit(
            json,
            at.open(false)?.push(&paths)?.as_slice(),
            render::pushed,
        )?,
        Sub::Pull { at, ids, to } => {
            let archive = at.open(true)?;
            for id in &ids {
                println!("{}", archive.pull(id, &to)?.display());
            }
        }
        Sub::Ls { at, filter, json } => emit(
            json,
            at.open(true)?.sessions(&filter)?.as_slice(),
            render::sessions,
        )?,
        Sub::Find { at, query, json } => emit(json, &at.open(true)?.find(&query)?, render::found)?,
        Sub::Show { at, id, json } => emit(json, &at.open(true)?.lineage(&id)?, render::lineage)?,
        Sub::Verify { at, deep, json } => {
            let mut archive = at.open(true)?;
            let checked = archive.verify(deep)?;
            let uri = archive.store.uri();
            emit(json, &checked, |c| render::checked(&uri, c, deep))?;
            if !checked.ok() {
                return Ok(ExitCode::FAILURE);
            }
        }
        Sub::Reindex { at } => {
            let mut archive = at.open(false)?;
            let synced = archive.reindex()?;
            print!("{}", render::reindexed(&archive, &synced));
        }
        Sub::Inspect { at, id, json } => emit(json, &at.open(true)?.inspect(&id)?, render::remote)?,
        Sub::Read {
            at,
            id,
            topics,
            json,
        } => emit(json, &at.open(true)?.read(&id, &topics)?, render::read)?,
    }
    Ok(ExitCode::SUCCESS)
}
