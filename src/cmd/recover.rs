//! `sitecap recover`: save what a crashed writer left.

use anyhow::Result;
use std::path::PathBuf;
use std::process::ExitCode;

/// Copy every complete record of a truncated or damaged MCAP file into a new, valid one.
///
/// Keeps schemas, channels, metadata, attachments and every message of every complete
/// chunk, and says how much was kept and what was lost. The broken file is not modified.
#[derive(clap::Args)]
pub struct Args {
    /// The damaged file (e.g. the .partial file an interrupted ingest left).
    broken: PathBuf,
    /// Where to write the recovered file (must not exist).
    #[arg(long, value_name = "FIXED.mcap")]
    out: PathBuf,
    /// Print the result as JSON.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> Result<ExitCode> {
    let r = schemas::recover::recover(&a.broken, &a.out)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        eprintln!("{}", r.summary());
        println!("{}", r.output);
    }
    Ok(ExitCode::SUCCESS)
}
