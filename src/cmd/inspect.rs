//! `sitecap inspect`: what a file is and what it holds.

use anyhow::Result;
use std::path::PathBuf;
use std::process::ExitCode;

/// Describe an MCAP file: its layer, session id, topics (schema, encoding, count, time
/// range, rate), chunks and compression, attachments and metadata.
///
/// Reads any valid MCAP file in one streaming pass, with or without summary or indexes.
/// A damaged file gives an error naming the byte offset and the record that is wrong.
#[derive(clap::Args)]
pub struct Args {
    /// The MCAP file.
    file: PathBuf,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> Result<ExitCode> {
    let report = schemas::inspect::inspect(&archive::input::local(&a.file)?)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", schemas::inspect::render_text(&report));
    }
    Ok(ExitCode::SUCCESS)
}
