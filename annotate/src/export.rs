//! `annotate export`: a session's frames and annotations for labelling tools, as COCO json,
//! YOLO labels or CVAT XML, with the frames themselves under `images/` (bytes as archived).

use crate::session_frames::{CameraFrames, SessionFrames};
use crate::{AnnotateError, Annotations};
use prost::Message;
use schemas::foxglove_types::CompressedImage;
use schemas::proto::DetectedObject;
use schemas::reader::{self, Flow, Item};
use serde_json::json;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

pub const FORMATS: &[&str] = &["coco", "yolo", "cvat"];

#[derive(Debug, serde::Serialize)]
pub struct ExportSummary {
    pub dir: PathBuf,
    pub images: usize,
    pub objects: usize,
}

impl ExportSummary {
    /// What `sitecap annotate export` says of it on stderr.
    pub fn summary(&self) -> String {
        format!("exported {} images and {} boxes", self.images, self.objects)
    }
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> AnnotateError + '_ {
    move |source| AnnotateError::Read {
        path: path.display().to_string(),
        source,
    }
}

/// Export a session's frames and annotations for labelling tools (COCO, YOLO or CVAT).
#[derive(Debug, Clone, clap::Args)]
pub struct ExportRequest {
    #[arg(long, value_name = "S.mcap")]
    pub session: PathBuf,
    /// coco, yolo or cvat.
    #[arg(long)]
    pub format: String,
    /// Annotation layer whose boxes to export (e.g. a run's detections as pre-annotations).
    #[arg(long, value_name = "LAYER.mcap")]
    pub from: Option<PathBuf>,
    #[arg(long)]
    pub camera: Option<String>,
    /// New, empty directory for images/ and the annotation file.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
}

/// Reads the session and the layer (which must belong to it) and exports them; an error of
/// the export itself names the directory ([`AnnotateError::Export`]).
///
/// ```no_run
/// use annotate::export::{run, ExportRequest};
/// let summary = run(&ExportRequest {
///     session: "s.mcap".into(),
///     format: "coco".into(),
///     from: Some("s.gt.mcap".into()),
///     camera: None,
///     out: "export".into(),
/// })?;
/// println!("{} images, {} boxes", summary.images, summary.objects);
/// # Ok::<(), annotate::AnnotateError>(())
/// ```
pub fn run(req: &ExportRequest) -> Result<ExportSummary, AnnotateError> {
    let session = SessionFrames::read(&req.session)?;
    let camera = session.camera(req.camera.as_deref())?;
    let annotations = match &req.from {
        Some(p) => layer_of(p, &session, &req.session)?,
        None => Annotations::default(),
    };
    export(
        &req.session,
        &session,
        camera,
        &annotations,
        &req.format,
        &req.out,
    )
    .map_err(|source| AnnotateError::Export {
        dir: req.out.display().to_string(),
        source: Box::new(source),
    })
}

/// The layer at `path`, refused when it names a session other than `session`.
fn layer_of(
    path: &Path,
    session: &SessionFrames,
    session_path: &Path,
) -> Result<Annotations, AnnotateError> {
    let layer = Annotations::read(path)?;
    if !layer.session_id.is_empty() && layer.session_id != session.session_id {
        return Err(AnnotateError::Session(format!(
            "{} belongs to session {}, not {} ({})",
            path.display(),
            layer.session_id,
            session.session_id,
            session_path.display()
        )));
    }
    Ok(layer)
}

/// Exports camera `camera` of `session` with `annotations` (possibly empty) into `dir`.
pub fn export(
    session_path: &Path,
    frames: &SessionFrames,
    camera: &CameraFrames,
    annotations: &Annotations,
    format: &str,
    dir: &Path,
) -> Result<ExportSummary, AnnotateError> {
    if !FORMATS.contains(&format) {
        return Err(AnnotateError::Usage(format!(
            "unknown export format {format:?}; one of {}",
            FORMATS.join(", ")
        )));
    }
    if dir.exists()
        && std::fs::read_dir(dir)
            .map(|mut d| d.next().is_some())
            .unwrap_or(true)
    {
        return Err(AnnotateError::Usage(format!(
            "{} is not empty; export into a new directory (nothing is overwritten)",
            dir.display()
        )));
    }
    let images = write_images(session_path, camera, &dir.join("images"))?;
    let per_frame: Vec<&[DetectedObject]> = camera
        .frames
        .iter()
        .map(|f| {
            annotations
                .frames
                .get(&(camera.name.clone(), f.timestamp_ns))
                .map(|a| a.objects.as_slice())
                .unwrap_or(&[])
        })
        .collect();
    let objects: usize = per_frame.iter().map(|o| o.len()).sum();
    match format {
        "coco" => write_coco(frames, camera, &per_frame, &dir.join("annotations.json"))?,
        "yolo" => write_yolo(frames, camera, &per_frame, dir)?,
        _ => write_cvat(camera, &per_frame, &dir.join("annotations.xml"))?,
    }
    Ok(ExportSummary {
        dir: dir.to_path_buf(),
        images,
        objects,
    })
}

fn write_images(session: &Path, camera: &CameraFrames, dir: &Path) -> Result<usize, AnnotateError> {
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let topic = schemas::topics::camera_image(&camera.name);
    let file = std::fs::File::open(session).map_err(io_err(session))?;
    let mut i = 0usize;
    let mut failure: Option<AnnotateError> = None;
    let _ = reader::scan_topics(file, |_, item| {
        let Item::Message { topic: t, data, .. } = item else {
            return Ok(Flow::Continue);
        };
        if t != topic {
            return Ok(Flow::Continue);
        }
        let Ok(img) = CompressedImage::decode(data) else {
            return Ok(Flow::Continue);
        };
        if let Some(f) = camera.frames.get(i) {
            let mut name = camera.export_name(f);
            if f.file_name.is_empty() && img.format == "png" {
                name = name.replace(".jpg", ".png");
            }
            let p = dir.join(name);
            if let Err(e) = std::fs::write(&p, &img.data) {
                failure = Some(io_err(&p)(e));
                return Ok::<_, ()>(Flow::Stop);
            }
        }
        i += 1;
        Ok(Flow::Continue)
    });
    match failure {
        Some(e) => Err(e),
        None => Ok(i),
    }
}

fn write_coco(
    frames: &SessionFrames,
    camera: &CameraFrames,
    per_frame: &[&[DetectedObject]],
    path: &Path,
) -> Result<(), AnnotateError> {
    let mut images = Vec::new();
    let mut anns = Vec::new();
    for (i, f) in camera.frames.iter().enumerate() {
        images.push(json!({"id": i + 1, "file_name": camera.export_name(f), "width": camera.width, "height": camera.height}));
        for o in per_frame[i] {
            let Some(b) = &o.r#box else { continue };
            anns.push(json!({
                "id": anns.len() + 1,
                "image_id": i + 1,
                "category_id": o.class_id + 1,
                "bbox": [b.x, b.y, b.width, b.height],
                "area": b.width * b.height,
                "iscrowd": 0,
                "ignore": u8::from(o.ignore),
                "track_id": o.track_id,
            }));
        }
    }
    let categories: Vec<_> = frames
        .classes
        .iter()
        .enumerate()
        .map(|(i, c)| json!({"id": i + 1, "name": c}))
        .collect();
    let doc = json!({"info": {"description": format!("sitecap export of session {}", frames.session_id)}, "images": images, "annotations": anns, "categories": categories});
    let text =
        serde_json::to_string_pretty(&doc).map_err(|e| AnnotateError::Usage(e.to_string()))?;
    std::fs::write(path, text).map_err(io_err(path))
}

fn write_yolo(
    frames: &SessionFrames,
    camera: &CameraFrames,
    per_frame: &[&[DetectedObject]],
    dir: &Path,
) -> Result<(), AnnotateError> {
    let labels = dir.join("labels");
    std::fs::create_dir_all(&labels).map_err(io_err(&labels))?;
    let (w, h) = (camera.width as f64, camera.height as f64);
    for (i, f) in camera.frames.iter().enumerate() {
        let mut text = String::new();
        for o in per_frame[i] {
            let Some(b) = &o.r#box else { continue };
            let _ = writeln!(
                text,
                "{} {} {} {} {}",
                o.class_id,
                (b.x + b.width / 2.0) / w,
                (b.y + b.height / 2.0) / h,
                b.width / w,
                b.height / h
            );
        }
        let name = camera.export_name(f);
        let stem = name.rsplit_once('.').map(|(s, _)| s).unwrap_or(&name);
        let p = labels.join(format!("{stem}.txt"));
        std::fs::write(&p, text).map_err(io_err(&p))?;
    }
    let mut yaml = String::from("# sitecap export\ntrain: images\nval: images\nnames:\n");
    for (i, c) in frames.classes.iter().enumerate() {
        let _ = writeln!(yaml, "  {i}: {c}");
    }
    let p = dir.join("data.yaml");
    std::fs::write(&p, yaml).map_err(io_err(&p))
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('"', "&quot;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

fn write_cvat(
    camera: &CameraFrames,
    per_frame: &[&[DetectedObject]],
    path: &Path,
) -> Result<(), AnnotateError> {
    let mut x = String::from(
        "<?xml version=\"1.0\" encoding=\"utf-8\"?>\n<annotations>\n  <version>1.1</version>\n",
    );
    for (i, f) in camera.frames.iter().enumerate() {
        let _ = writeln!(
            x,
            "  <image id=\"{i}\" name=\"{}\" width=\"{}\" height=\"{}\">",
            xml_escape(&camera.export_name(f)),
            camera.width,
            camera.height
        );
        for o in per_frame[i] {
            let Some(b) = &o.r#box else { continue };
            let _ = writeln!(
                x,
                "    <box label=\"{}\" xtl=\"{}\" ytl=\"{}\" xbr=\"{}\" ybr=\"{}\" occluded=\"0\"></box>",
                xml_escape(&o.class_name),
                b.x,
                b.y,
                b.x + b.width,
                b.y + b.height
            );
        }
        x.push_str("  </image>\n");
    }
    x.push_str("</annotations>\n");
    std::fs::write(path, x).map_err(io_err(path))
}
