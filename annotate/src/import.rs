//! `annotate import` as a library: source files of one format mapped onto a session's frames
//! (or, for mot and ethucy without a session, a trajectory-only layer) and written as an
//! annotation layer, never over an existing file. [`collect`] is the mapping alone, which
//! source validation reuses without writing anything.

use crate::formats::{self, ImportContext};
use crate::session_frames::SessionFrames;
use crate::{AnnotateError, Annotations};
use std::path::PathBuf;

/// What to read, and how: the format, the files and what maps their records. (Its
/// fields are options of `sitecap annotate import`, whose help their comments are.)
#[derive(Debug, Clone, clap::Args)]
pub struct Source {
    /// coco, yolo, mot, ethucy, cvat, relations or pose3d.
    #[arg(long)]
    pub format: String,
    /// Camera of the session (needed when it has several); names a trajectory-only layer's camera.
    #[arg(long)]
    pub camera: Option<String>,
    /// Class mapping (TOML): `[classes]` with `"source name" = "site class"` lines.
    #[arg(long, value_name = "MAP.toml")]
    pub classes: Option<PathBuf>,
    /// Image-to-world homography (9 numbers, ETH's H.txt form): fills in world positions;
    /// for ethucy it maps pixel positions to metres.
    #[arg(long, value_name = "H.txt")]
    pub homography: Option<PathBuf>,
    /// Frame rate of frame numbers for trajectory-only layers (ETH/UCY video: 25).
    #[arg(long, default_value_t = 25.0)]
    pub fps: f64,
    /// Class of records that name none (ETH/UCY, MOT without a class column).
    #[arg(long, default_value = "worker")]
    pub default_class: String,
    #[arg(required = true, value_name = "FILE")]
    pub files: Vec<PathBuf>,
}

/// Map annotation files onto a session's frames and write an annotation layer.
///
/// How records find their frame: coco, yolo and cvat (images) by file name (the frame's
/// name in its source folder, or frame_<index> for video frames); mot by frame number
/// (1-based); ethucy, relations, pose3d and cvat tracks by frame index. mot and ethucy need no
/// session: without one they give a trajectory-only layer timed at --fps. Every problem is
/// reported as file:line, and then nothing is written.
#[derive(Debug, Clone, clap::Args)]
pub struct ImportRequest {
    /// The session the annotations belong to (optional for mot and ethucy).
    #[arg(long, value_name = "S.mcap")]
    pub session: Option<PathBuf>,
    #[command(flatten)]
    pub source: Source,
    /// Name of the layer (default: the first file's name).
    #[arg(long)]
    pub name: Option<String>,
    /// The annotation layer to write (never overwritten).
    #[arg(long, value_name = "GT.mcap")]
    pub out: PathBuf,
}

/// What an import wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Imported {
    /// The layer file written.
    pub path: PathBuf,
    pub objects: usize,
    pub frames: usize,
    /// How many source files were read.
    pub files: usize,
}

impl Imported {
    /// What `sitecap annotate import` says of it on stderr.
    pub fn summary(&self) -> String {
        format!(
            "imported {} objects on {} frames from {} file(s)",
            self.objects, self.frames, self.files
        )
    }
}

/// Imports `req.source` and writes the layer to `req.out`; every problem in the sources is
/// returned together as [`AnnotateError::Problems`], and then nothing is written.
///
/// ```no_run
/// use annotate::import::{run, ImportRequest, Source};
/// let req = ImportRequest {
///     session: None,
///     source: Source {
///         format: "mot".into(),
///         camera: None,
///         classes: None,
///         homography: None,
///         fps: 25.0,
///         default_class: "worker".into(),
///         files: vec!["gt.txt".into()],
///     },
///     name: None,
///     out: "gt.mcap".into(),
/// };
/// let imported = run(&req)?;
/// println!("{} objects in {}", imported.objects, imported.path.display());
/// # Ok::<(), annotate::AnnotateError>(())
/// ```
pub fn run(req: &ImportRequest) -> Result<Imported, AnnotateError> {
    if req.out.exists() {
        return Err(AnnotateError::Usage(format!(
            "{} already exists; annotation layers are never overwritten",
            req.out.display()
        )));
    }
    let session = req
        .session
        .as_deref()
        .map(SessionFrames::read)
        .transpose()?;
    let mut out = new_layer(req, session.as_ref());
    collect(&req.source, session.as_ref(), &mut out)?;
    let path = out.write(&req.out)?;
    Ok(Imported {
        path,
        objects: out.object_count(),
        frames: out.frames.len(),
        files: req.source.files.len(),
    })
}

/// An empty layer that records its session, name and sources (paths and sha256).
fn new_layer(req: &ImportRequest, session: Option<&SessionFrames>) -> Annotations {
    let files = &req.source.files;
    Annotations {
        session_id: session.map(|s| s.session_id.clone()).unwrap_or_default(),
        name: req.name.clone().unwrap_or_else(|| default_name(files)),
        source_format: req.source.format.clone(),
        source_files: files.iter().map(|f| f.display().to_string()).collect(),
        source_sha256: hash_inputs(files),
        ..Default::default()
    }
}

/// The first file's stem (empty without files).
fn default_name(files: &[PathBuf]) -> String {
    files
        .first()
        .and_then(|f| f.file_stem())
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// The sha256 of every file; empty for one that cannot be read (its import reports why).
fn hash_inputs(files: &[PathBuf]) -> Vec<String> {
    files
        .iter()
        .map(|f| schemas::writer::sha256_file(f).unwrap_or_default())
        .collect()
}

/// Maps `src`'s records onto `session`'s frames into `out`, checking the format, that formats
/// that need a session have one, and the frame rate first.
pub fn collect(
    src: &Source,
    session: Option<&SessionFrames>,
    out: &mut Annotations,
) -> Result<(), AnnotateError> {
    let format = src.format.as_str();
    check_source(src, session.is_some())?;
    let ctx = ImportContext {
        session,
        camera: session
            .map(|s| s.camera(src.camera.as_deref()))
            .transpose()?,
        camera_name: src.camera.as_deref().unwrap_or("traj").to_string(),
        class_map: src
            .classes
            .as_deref()
            .map(formats::read_class_map)
            .transpose()?
            .unwrap_or_default(),
        homography: src
            .homography
            .as_deref()
            .map(formats::read_homography)
            .transpose()?,
        fps: src.fps,
        default_class: src.default_class.clone(),
    };
    formats::import(format, &ctx, &src.files, out)
}

/// The checks that need no file read: a known format, a session where the format maps onto
/// frames, a positive frame rate.
fn check_source(src: &Source, has_session: bool) -> Result<(), AnnotateError> {
    let format = src.format.as_str();
    if !formats::FORMATS.contains(&format) {
        return Err(AnnotateError::Usage(format!(
            "unknown format {format:?}; one of {}",
            formats::FORMATS.join(", ")
        )));
    }
    if !has_session && !matches!(format, "mot" | "ethucy") {
        return Err(AnnotateError::Usage(format!(
            "--format {format} maps onto a session's frames: give --session S.mcap"
        )));
    }
    if !(src.fps.is_finite() && src.fps > 0.0) {
        return Err(AnnotateError::Usage("--fps must be > 0".into()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mot(files: Vec<PathBuf>) -> Source {
        Source {
            format: "mot".into(),
            camera: None,
            classes: None,
            homography: None,
            fps: 25.0,
            default_class: "worker".into(),
            files,
        }
    }

    fn request(source: Source, out: PathBuf) -> ImportRequest {
        ImportRequest {
            session: None,
            source,
            name: None,
            out,
        }
    }

    #[test]
    fn a_trajectory_layer_is_written_and_counted() {
        let tmp = tempfile::tempdir().unwrap();
        let gt = tmp.path().join("seq.txt");
        std::fs::write(&gt, "1,1,10,20,30,40\n1,2,50,20,30,40\n2,1,12,20,30,40\n").unwrap();
        let out = tmp.path().join("gt.mcap");
        let imported = run(&request(mot(vec![gt.clone()]), out.clone())).unwrap();
        assert_eq!(
            (imported.objects, imported.frames, imported.files),
            (3, 2, 1)
        );
        let layer = Annotations::read(&imported.path).unwrap();
        assert_eq!(layer.name, "seq");
        assert_eq!(layer.source_format, "mot");
        assert_eq!(
            layer.source_sha256,
            vec![schemas::writer::sha256_file(&gt).unwrap()]
        );
    }

    #[test]
    fn an_existing_layer_is_never_overwritten() {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("gt.mcap");
        std::fs::write(&out, "keep").unwrap();
        let e = run(&request(mot(vec![out.clone()]), out.clone())).unwrap_err();
        assert!(e.to_string().contains("never overwritten"), "{e}");
        assert_eq!(std::fs::read_to_string(&out).unwrap(), "keep");
    }

    #[test]
    fn problems_are_all_reported_and_nothing_is_written() {
        let tmp = tempfile::tempdir().unwrap();
        let gt = tmp.path().join("bad.txt");
        std::fs::write(&gt, "x,1,10,20,30,40\n1,1,10\n").unwrap();
        let out = tmp.path().join("gt.mcap");
        match run(&request(mot(vec![gt]), out.clone())) {
            Err(AnnotateError::Problems(p)) => assert_eq!(p.len(), 2, "{p:?}"),
            other => panic!("expected problems, got {other:?}"),
        }
        assert!(!out.exists());
    }

    #[test]
    fn sources_are_checked_before_any_file_is_read() {
        let mut src = mot(vec![]);
        src.format = "nope".into();
        assert!(check_source(&src, true).is_err());
        src.format = "coco".into();
        let e = check_source(&src, false).unwrap_err();
        assert!(e.to_string().contains("give --session"), "{e}");
        src.format = "ethucy".into();
        assert!(check_source(&src, false).is_ok());
        src.fps = 0.0;
        assert!(check_source(&src, false).is_err());
    }

    #[test]
    fn the_layer_is_named_after_the_first_file() {
        assert_eq!(default_name(&["a/b.txt".into(), "c.txt".into()]), "b");
        assert_eq!(default_name(&[]), "");
    }
}
