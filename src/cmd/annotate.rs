//! `sitecap annotate`: ground truth in and out, and its validation.

use annotate::formats::{self, ImportContext};
use annotate::session_frames::SessionFrames;
use annotate::{AnnotateError, Annotations};
use anyhow::{bail, Context, Result};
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

fn load_session(p: &Option<PathBuf>) -> Result<Option<SessionFrames>> {
    p.as_ref()
        .map(|p| SessionFrames::read(p).map_err(anyhow::Error::from))
        .transpose()
}

fn hash_inputs(files: &[PathBuf]) -> Vec<String> {
    files
        .iter()
        .map(|f| schemas::writer::sha256_file(f).unwrap_or_default())
        .collect()
}

/// What to read, and how, for import and for source validation.
struct Source<'a> {
    format: &'a str,
    camera: Option<&'a str>,
    classes: &'a Option<PathBuf>,
    homography: &'a Option<PathBuf>,
    fps: f64,
    default_class: &'a str,
    files: &'a [PathBuf],
}

fn collect(
    src: &Source<'_>,
    session: Option<&SessionFrames>,
    out: &mut Annotations,
) -> Result<(), AnnotateError> {
    let Source {
        format,
        camera,
        classes,
        homography,
        fps,
        default_class,
        files,
    } = *src;
    if !formats::FORMATS.contains(&format) {
        return Err(AnnotateError::Usage(format!(
            "unknown format {format:?}; one of {}",
            formats::FORMATS.join(", ")
        )));
    }
    if session.is_none() && !matches!(format, "mot" | "ethucy") {
        return Err(AnnotateError::Usage(format!(
            "--format {format} maps onto a session's frames: give --session S.mcap"
        )));
    }
    if !(fps.is_finite() && fps > 0.0) {
        return Err(AnnotateError::Usage("--fps must be > 0".into()));
    }
    let cam = session.map(|s| s.camera(camera)).transpose()?;
    let ctx = ImportContext {
        session,
        camera: cam,
        camera_name: camera.unwrap_or("traj").to_string(),
        class_map: classes
            .as_ref()
            .map(|p| formats::read_class_map(p))
            .transpose()?
            .unwrap_or_default(),
        homography: homography
            .as_ref()
            .map(|p| formats::read_homography(p))
            .transpose()?,
        fps,
        default_class: default_class.to_string(),
    };
    formats::import(format, &ctx, files, out)
}

fn import(a: ImportArgs) -> Result<ExitCode> {
    if a.out.exists() {
        bail!(
            "{} already exists; annotation layers are never overwritten",
            a.out.display()
        );
    }
    let session = load_session(&a.session)?;
    let mut out = Annotations {
        session_id: session
            .as_ref()
            .map(|s| s.session_id.clone())
            .unwrap_or_default(),
        name: a.name.clone().unwrap_or_else(|| {
            a.files[0]
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default()
        }),
        source_format: a.format.clone(),
        source_files: a.files.iter().map(|f| f.display().to_string()).collect(),
        source_sha256: hash_inputs(&a.files),
        ..Default::default()
    };
    let src = Source {
        format: &a.format,
        camera: a.camera.as_deref(),
        classes: &a.classes,
        homography: &a.homography,
        fps: a.fps,
        default_class: &a.default_class,
        files: &a.files,
    };
    collect(&src, session.as_ref(), &mut out)?;
    let path = out.write(&a.out)?;
    eprintln!(
        "imported {} objects on {} frames from {} file(s)",
        out.object_count(),
        out.frames.len(),
        a.files.len()
    );
    println!("{}", path.display());
    Ok(ExitCode::SUCCESS)
}

fn export(a: ExportArgs) -> Result<ExitCode> {
    let session = SessionFrames::read(&a.session)?;
    let camera = session.camera(a.camera.as_deref())?;
    let annotations = match &a.from {
        Some(p) => {
            let ann = Annotations::read(p)?;
            if !ann.session_id.is_empty() && ann.session_id != session.session_id {
                bail!(
                    "{} belongs to session {}, not {} ({})",
                    p.display(),
                    ann.session_id,
                    session.session_id,
                    a.session.display()
                );
            }
            ann
        }
        None => Annotations::default(),
    };
    let summary = annotate::export::export(
        &a.session,
        &session,
        camera,
        &annotations,
        &a.format,
        &a.out,
    )
    .with_context(|| format!("exporting to {}", a.out.display()))?;
    eprintln!(
        "exported {} images and {} boxes",
        summary.images, summary.objects
    );
    println!("{}", summary.dir.display());
    Ok(ExitCode::SUCCESS)
}

fn validate(a: ValidateArgs) -> Result<ExitCode> {
    let session = SessionFrames::read(&a.session)?;
    let problems = match &a.format {
        Some(f) => {
            let mut scratch = Annotations::default();
            let src = Source {
                format: f,
                camera: a.camera.as_deref(),
                classes: &a.classes,
                homography: &None,
                fps: 25.0,
                default_class: "worker",
                files: &a.files,
            };
            match collect(&src, Some(&session), &mut scratch) {
                Ok(()) => Vec::new(),
                Err(AnnotateError::Problems(p)) => p,
                Err(e) => return Err(e.into()),
            }
        }
        None => {
            let mut all = Vec::new();
            for f in &a.files {
                let layer = Annotations::read(f)?;
                all.extend(annotate::validate::check_layer(
                    &f.display().to_string(),
                    &layer,
                    &session,
                ));
            }
            all
        }
    };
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
