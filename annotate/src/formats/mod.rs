//! Importers, one module per format. Each parses its files, maps every record onto a frame
//! of the session (or onto a time, for trajectory-only layers), and reports every problem
//! with its file and line rather than stopping at the first.

pub mod coco;
pub mod cvat;
pub mod ethucy;
pub mod mot;
pub mod pose3d;
pub mod relations;
pub mod yolo;

use crate::session_frames::{CameraFrames, SessionFrames};
use crate::{AnnotateError, Annotations, Problem};
use schemas::proto::{Box2D, DetectedObject, Point2, Point3};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The formats `annotate import` reads.
pub const FORMATS: &[&str] = &[
    "coco",
    "yolo",
    "mot",
    "ethucy",
    "cvat",
    "relations",
    "pose3d",
];

/// What every importer needs besides its files.
pub struct ImportContext<'a> {
    pub session: Option<&'a SessionFrames>,
    pub camera: Option<&'a CameraFrames>,
    /// Camera name for trajectory-only layers.
    pub camera_name: String,
    /// Source class name -> site class name.
    pub class_map: BTreeMap<String, String>,
    /// Image-to-world homography (row-major), to fill in world positions.
    pub homography: Option<[f64; 9]>,
    /// Frame rate of the frame numbers, for trajectory-only layers.
    pub fps: f64,
    /// Class given to records that name none (ETH/UCY pedestrians, MOT without a class column).
    pub default_class: String,
}

/// A resolved frame: camera, timestamp, index.
pub type FrameKey = (String, u64, u32);

impl ImportContext<'_> {
    /// The frame at a zero-based index (of the session, or of the frame rate without one).
    pub fn frame_at(&self, index: i64) -> Result<FrameKey, String> {
        match self.camera {
            Some(c) => c
                .by_index(index)
                .map(|f| (c.name.clone(), f.timestamp_ns, f.index))
                .ok_or_else(|| {
                    format!(
                        "frame {index} is beyond the session's {} frames of camera {}",
                        c.frames.len(),
                        c.name
                    )
                }),
            None => {
                if index < 0 {
                    return Err(format!("frame {index} is negative"));
                }
                Ok((
                    self.camera_name.clone(),
                    (index as f64 / self.fps * 1e9).round() as u64,
                    index as u32,
                ))
            }
        }
    }

    pub fn frame_named(&self, name: &str) -> Result<FrameKey, String> {
        let c = self
            .camera
            .ok_or("a session is needed to map file names onto frames (--session)")?;
        c.by_file_name(name)
            .map(|f| (c.name.clone(), f.timestamp_ns, f.index))
            .ok_or_else(|| format!("no frame of camera {} is named {name:?}", c.name))
    }

    pub fn image_size(&self) -> Option<(f64, f64)> {
        self.camera.map(|c| (c.width as f64, c.height as f64))
    }

    /// The site class a source class maps to, and its id; an error names unknown classes.
    pub fn class(&self, source: &str) -> Result<(String, u32), String> {
        let name = self
            .class_map
            .get(source)
            .cloned()
            .unwrap_or_else(|| source.to_string());
        match self.session {
            Some(s) => s
                .classes
                .iter()
                .position(|c| *c == name)
                .map(|i| (name.clone(), i as u32))
                .ok_or_else(|| format!("class {source:?} is not a class of the session's site ({}); map it with --classes MAP.toml", s.classes.join(", "))),
            None => Ok((name, 0)),
        }
    }

    /// An object from a pixel box, checked: finite, non-negative size, inside the session.
    pub fn object_from_box(
        &self,
        b: [f64; 4],
        class: &str,
        track: i64,
        ignore: bool,
    ) -> Result<DetectedObject, String> {
        let [x, y, w, h] = b;
        if !b.iter().all(|v| v.is_finite()) {
            return Err(format!("box {b:?} is not finite"));
        }
        if w < 0.0 || h < 0.0 {
            return Err(format!("box {b:?} has a negative size"));
        }
        let track = u32::try_from(track)
            .map_err(|_| format!("track id {track} must be a non-negative integer"))?;
        let (class_name, class_id) = self.class(class)?;
        let ground = (x + w / 2.0, y + h);
        let world = self.homography.map(|hm| map(&hm, ground.0, ground.1));
        Ok(DetectedObject {
            r#box: Some(Box2D {
                x,
                y,
                width: w,
                height: h,
            }),
            class_name,
            class_id,
            score: 1.0,
            track_id: track,
            ground_point: Some(Point2 {
                x: ground.0,
                y: ground.1,
            }),
            world_position: world.map(|(x, y)| Point3 { x, y, z: 0.0 }),
            has_world_position: world.is_some(),
            ignore,
        })
    }
}

/// Applies a row-major homography to a point.
pub fn map(h: &[f64; 9], x: f64, y: f64) -> (f64, f64) {
    let w = h[6] * x + h[7] * y + h[8];
    (
        (h[0] * x + h[1] * y + h[2]) / w,
        (h[3] * x + h[4] * y + h[5]) / w,
    )
}

/// Reads a homography file: 9 numbers, whitespace or comma separated (ETH's H.txt form).
pub fn read_homography(path: &Path) -> Result<[f64; 9], AnnotateError> {
    let text = std::fs::read_to_string(path).map_err(|source| AnnotateError::Read {
        path: path.display().to_string(),
        source,
    })?;
    let v: Vec<f64> = text
        .split(|c: char| c.is_whitespace() || c == ',')
        .filter(|t| !t.is_empty())
        .map(|t| t.parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| {
            AnnotateError::Usage(format!(
                "{}: a homography file holds 9 numbers (3 rows of 3)",
                path.display()
            ))
        })?;
    <[f64; 9]>::try_from(v.as_slice()).map_err(|_| {
        AnnotateError::Usage(format!(
            "{}: has {} numbers; a homography has 9",
            path.display(),
            v.len()
        ))
    })
}

/// Reads a class mapping file: `[classes]` with `"source name" = "site class"` entries.
pub fn read_class_map(path: &Path) -> Result<BTreeMap<String, String>, AnnotateError> {
    #[derive(serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct MapFile {
        classes: BTreeMap<String, String>,
    }
    let text = std::fs::read_to_string(path).map_err(|source| AnnotateError::Read {
        path: path.display().to_string(),
        source,
    })?;
    toml::from_str::<MapFile>(&text)
        .map(|m| m.classes)
        .map_err(|e| {
            AnnotateError::Usage(format!(
                "class map {}: {}",
                path.display(),
                e.to_string().trim_end()
            ))
        })
}

/// Reads a text input, recording a problem when it cannot be read.
pub fn read_text(path: &Path, problems: &mut Vec<Problem>) -> Option<String> {
    match std::fs::read_to_string(path) {
        Ok(t) => Some(t),
        Err(e) => {
            problems.push(Problem {
                file: path.display().to_string(),
                line: None,
                message: format!("cannot read: {e}"),
            });
            None
        }
    }
}

/// Runs `record` (with the 1-based line number) on every line of a text file that is not
/// blank, a `#` comment, or (with `header`) a first line starting with it; each failure
/// becomes a problem at file:line.
pub fn each_line(
    file: &Path,
    header: Option<&str>,
    problems: &mut Vec<Problem>,
    mut record: impl FnMut(usize, &str) -> Result<(), String>,
) {
    let Some(text) = read_text(file, problems) else {
        return;
    };
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty()
            || line.starts_with('#')
            || (i == 0 && header.is_some_and(|h| line.starts_with(h)))
        {
            continue;
        }
        if let Err(m) = record(i + 1, line) {
            problems.push(at(file, i + 1, m));
        }
    }
}

/// Imports `files` in `format` into `out`; all problems are collected and returned together.
pub fn import(
    format: &str,
    ctx: &ImportContext<'_>,
    files: &[PathBuf],
    out: &mut Annotations,
) -> Result<(), AnnotateError> {
    let mut problems = Vec::new();
    match format {
        "coco" => files
            .iter()
            .for_each(|f| coco::import(ctx, f, out, &mut problems)),
        "yolo" => yolo::import(ctx, files, out, &mut problems),
        "mot" => files
            .iter()
            .for_each(|f| mot::import(ctx, f, out, &mut problems)),
        "ethucy" => files
            .iter()
            .for_each(|f| ethucy::import(ctx, f, out, &mut problems)),
        "cvat" => files
            .iter()
            .for_each(|f| cvat::import(ctx, f, out, &mut problems)),
        "relations" => files
            .iter()
            .for_each(|f| relations::import(ctx, f, out, &mut problems)),
        "pose3d" => files
            .iter()
            .for_each(|f| pose3d::import(ctx, f, out, &mut problems)),
        other => {
            return Err(AnnotateError::Usage(format!(
                "unknown format {other:?}; one of {}",
                FORMATS.join(", ")
            )))
        }
    }
    if problems.is_empty() {
        Ok(())
    } else {
        Err(AnnotateError::Problems(problems))
    }
}

/// A problem at `file:line`.
pub fn at(file: &Path, line: usize, message: impl Into<String>) -> Problem {
    Problem {
        file: file.display().to_string(),
        line: Some(line),
        message: message.into(),
    }
}
