//! `sitecap annotate`: ground truth in and out, and its validation.

use annotate::export::ExportRequest;
use annotate::import::{ImportRequest, Source};
use annotate::validate::ValidateRequest;
use anyhow::Result;
use std::path::PathBuf;
use std::process::ExitCode;

/// Import, export and validate ground truth (the annotation layer).
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Subcommand)]
enum Command {
    Import(ImportArgs),
    Export(ExportArgs),
    Validate(ValidateArgs),
}

/// Map annotation files onto a session's frames and write an annotation layer.
///
/// How records find their frame: coco, yolo and cvat (images) by file name (the frame's
/// name in its source folder, or frame_<index> for video frames); mot by frame number
/// (1-based); ethucy, relations, pose3d and cvat tracks by frame index. mot and ethucy need no
/// session: without one they give a trajectory-only layer timed at --fps. Every problem is
/// reported as file:line, and then nothing is written.
#[derive(clap::Args)]
struct ImportArgs {
    /// The session the annotations belong to (optional for mot and ethucy).
    #[arg(long, value_name = "S.mcap")]
    session: Option<PathBuf>,
    /// coco, yolo, mot, ethucy, cvat, relations or pose3d.
    #[arg(long)]
    format: String,
    /// Camera of the session (needed when it has several); names a trajectory-only layer's camera.
    #[arg(long)]
    camera: Option<String>,
    /// Class mapping (TOML): `[classes]` with `"source name" = "site class"` lines.
    #[arg(long, value_name = "MAP.toml")]
    classes: Option<PathBuf>,
    /// Image-to-world homography (9 numbers, ETH's H.txt form): fills in world positions;
    /// for ethucy it maps pixel positions to metres.
    #[arg(long, value_name = "H.txt")]
    homography: Option<PathBuf>,
    /// Frame rate of frame numbers for trajectory-only layers (ETH/UCY video: 25).
    #[arg(long, default_value_t = 25.0)]
    fps: f64,
    /// Class of records that name none (ETH/UCY, MOT without a class column).
    #[arg(long, default_value = "worker")]
    default_class: String,
    /// Name of the layer (default: the first file's name).
    #[arg(long)]
    name: Option<String>,
    /// The annotation layer to write (never overwritten).
    #[arg(long, value_name = "GT.mcap")]
    out: PathBuf,
    #[arg(required = true, value_name = "FILE")]
    files: Vec<PathBuf>,
}

/// Export a session's frames and annotations for labelling tools (COCO, YOLO or CVAT).
#[derive(clap::Args)]
struct ExportArgs {
    #[arg(long, value_name = "S.mcap")]
    session: PathBuf,
    /// coco, yolo or cvat.
    #[arg(long)]
    format: String,
    /// Annotation layer whose boxes to export (e.g. a run's detections as pre-annotations).
    #[arg(long, value_name = "LAYER.mcap")]
    from: Option<PathBuf>,
    #[arg(long)]
    camera: Option<String>,
    /// New, empty directory for images/ and the annotation file.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

/// Check annotations against a session: a layer (GT.mcap), or source files with --format.
#[derive(clap::Args)]
struct ValidateArgs {
    #[arg(long, value_name = "S.mcap")]
    session: PathBuf,
    /// Validate source files of this format instead of an annotation layer.
    #[arg(long)]
    format: Option<String>,
    #[arg(long)]
    camera: Option<String>,
    #[arg(long, value_name = "MAP.toml")]
    classes: Option<PathBuf>,
    #[arg(required = true, value_name = "FILE")]
    files: Vec<PathBuf>,
}

pub fn run(a: Args) -> Result<ExitCode> {
    match a.command {
        Command::Import(a) => import(a),
        Command::Export(a) => export(a),
        Command::Validate(a) => validate(a),
    }
}

fn import(a: ImportArgs) -> Result<ExitCode> {
    let source = Source {
        format: a.format,
        camera: a.camera,
        classes: a.classes,
        homography: a.homography,
        fps: a.fps,
        default_class: a.default_class,
        files: a.files,
    };
    let req = ImportRequest {
        session: a.session,
        source,
        name: a.name,
        out: a.out,
    };
    let r = annotate::import::run(&req)?;
    eprintln!(
        "imported {} objects on {} frames from {} file(s)",
        r.objects, r.frames, r.files
    );
    println!("{}", r.path.display());
    Ok(ExitCode::SUCCESS)
}

fn export(a: ExportArgs) -> Result<ExitCode> {
    let req = ExportRequest {
        session: a.session,
        format: a.format,
        from: a.from,
        camera: a.camera,
        out: a.out,
    };
    let summary = annotate::export::run(&req)?;
    eprintln!(
        "exported {} images and {} boxes",
        summary.images, summary.objects
    );
    println!("{}", summary.dir.display());
    Ok(ExitCode::SUCCESS)
}

fn validate(a: ValidateArgs) -> Result<ExitCode> {
    let req = ValidateRequest {
        session: a.session,
        format: a.format,
        camera: a.camera,
        classes: a.classes,
        files: a.files,
    };
    let problems = annotate::validate::run(&req)?;
    if problems.is_empty() {
        println!("ok: no problems found");
        return Ok(ExitCode::SUCCESS);
    }
    for p in &problems {
        println!("{p}");
    }
    eprintln!("{} problem(s)", problems.len());
    Ok(ExitCode::FAILURE)
}
