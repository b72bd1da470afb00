//! `sitecap ingest`: camera recordings into one session file.

use anyhow::Result;
use ingest::site::LoadedSite;
use ingest::{IngestOptions, InputSpec};
use schemas::writer::LayerOptions;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

/// Archive video files or folders of JPEG/PNG frames as one session MCAP file.
///
/// Each INPUT is one camera: a video file (H.264/H.265 kept as recorded; anything else OpenCV
/// opens, such as AVI, re-encoded as JPEG) or a
/// folder of frames (natural sort order; times from the folder's timestamps.txt, --timestamps
/// or --fps). Inputs take the site file's cameras in order, or name one as CAMERA=PATH.
/// The session file is named by its sha256 (the session id) and is never overwritten; the
/// last line of stdout is its path.
#[derive(clap::Args)]
pub struct Args {
    /// Site file (TOML): site, cameras, reference objects, classes. See examples/site.toml.
    #[arg(long, value_name = "SITE.toml")]
    site: PathBuf,
    /// Directory the session file is written into (created if missing).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Frame rate for image folders without timestamps; for videos it overrides the container's timing.
    #[arg(long)]
    fps: Option<f64>,
    /// Timestamps file for a single image folder: `SECONDS` or `NAME SECONDS` per line.
    #[arg(long, value_name = "FILE")]
    timestamps: Option<PathBuf>,
    /// Session start as RFC 3339 (e.g. 2026-05-04T08:00:00Z); overrides [session] start.
    #[arg(long)]
    start: Option<String>,
    /// zstd level for chunk compression; negative levels are zstd's fast modes (JPEG frames
    /// hardly compress, so the default favours speed).
    #[arg(long, default_value_t = schemas::writer::FRAMES_ZSTD_LEVEL, allow_negative_numbers = true)]
    zstd_level: i32,
    /// One camera per chunk, so a one-camera replay read in place fetches only its chunks.
    #[arg(long)]
    chunk_per_camera: bool,
    /// If the identical session is already archived, succeed and print its path.
    #[arg(long)]
    skip_existing: bool,
    /// Print the result as JSON (the last line of stdout is still the session path).
    #[arg(long)]
    json: bool,
    /// What happens to a video's bitstream: `auto` keeps H.264/H.265 (MP4/MOV, Matroska/WebM,
    /// MPEG-TS) on /cam/<camera>/video and MJPEG frames byte for byte, and re-encodes anything
    /// else as JPEG; `passthrough` refuses a codec it cannot keep; `reencode` re-encodes all.
    #[arg(long, value_enum, default_value_t = VideoArg::Auto)]
    video: VideoArg,
    /// Inputs: PATH or CAMERA=PATH.
    #[arg(required = true, value_name = "INPUT")]
    inputs: Vec<InputSpec>,
    /// Also push the session into this store (local directory or s3://; docs/archive.md).
    #[arg(long, value_name = "URI")]
    archive: Option<String>,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum VideoArg {
    Auto,
    Passthrough,
    Reencode,
}

impl From<VideoArg> for ingest::VideoPolicy {
    fn from(v: VideoArg) -> Self {
        match v {
            VideoArg::Auto => ingest::VideoPolicy::Auto,
            VideoArg::Passthrough => ingest::VideoPolicy::Passthrough,
            VideoArg::Reencode => ingest::VideoPolicy::Reencode,
        }
    }
}

pub fn run(a: Args) -> Result<ExitCode> {
    let mut sink = archive::output::Sink::open(a.archive.as_deref())?;
    let site = LoadedSite::load(&a.site)?;
    let opts = IngestOptions {
        site,
        out_dir: a.out,
        inputs: a.inputs,
        fps: a.fps,
        timestamps: a.timestamps,
        start: a.start,
        progress: std::io::stderr().is_terminal(),
        layer: LayerOptions {
            zstd_level: a.zstd_level,
            chunk_per_camera: a.chunk_per_camera,
            ..LayerOptions::for_frames()
        },
        existing_ok: a.skip_existing,
        video: a.video.into(),
    };
    let started = std::time::Instant::now();
    let r = ingest::ingest(&opts)?;
    if a.json {
        println!("{}", serde_json::to_string(&r)?);
    } else {
        eprintln!("{}", r.summary(started.elapsed().as_secs_f64()));
    }
    sink.push(&[&r.path])?;
    println!("{}", r.path.display());
    Ok(ExitCode::SUCCESS)
}
