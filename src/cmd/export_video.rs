//! `sitecap export-video`: a camera's archived bitstream back into an MP4 file.

use anyhow::Result;
use std::path::PathBuf;
use std::process::ExitCode;

/// Remux a camera's archived H.264/H.265 stream into MP4, without re-encoding.
///
/// The MP4 holds the camera's own bitstream, bit for bit, with its presentation times:
/// what an auditor gets. Written through a hidden partial file; an existing FILE is never
/// replaced. The last line of stdout is the MP4's path.
#[derive(clap::Args)]
pub struct Args {
    /// The session file.
    session: PathBuf,
    /// The camera whose video is exported.
    #[arg(long)]
    camera: String,
    /// The MP4 file to write.
    #[arg(long, value_name = "FILE.mp4")]
    out: PathBuf,
    /// Print the result as JSON (the last line of stdout is still the MP4's path).
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> Result<ExitCode> {
    let done =
        ingest::export::export_video(&archive::input::local(&a.session)?, &a.camera, &a.out)?;
    if a.json {
        println!("{}", serde_json::to_string(&done)?);
    } else {
        eprintln!(
            "exported {} {} frames of camera {} into {}",
            done.frames,
            done.codec,
            done.camera,
            done.path.display()
        );
    }
    println!("{}", done.path.display());
    Ok(ExitCode::SUCCESS)
}
