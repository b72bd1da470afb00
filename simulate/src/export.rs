//! `--export-yolo DIR`: the rendered frames and their boxes as a YOLO training set
//! (images/ and labels/ with a train/val split and data.yaml), for training the reference
//! detectors on exactly known ground truth.

use crate::scenario::ClassSpec;
use schemas::proto::FrameObjects;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Every fifth frame goes to validation: a fixed split, so training is reproducible.
pub fn is_val(frame: u64) -> bool {
    frame % 5 == 4
}

pub struct YoloExport {
    dir: PathBuf,
    stem: String,
    width: f64,
    height: f64,
}

#[derive(Debug, serde::Serialize)]
pub struct ExportSummary {
    pub dir: PathBuf,
    pub train_images: usize,
    pub val_images: usize,
}

impl YoloExport {
    pub fn create(
        dir: &Path,
        scenario: &str,
        seed: u64,
        _classes: &[ClassSpec],
    ) -> Result<Self, String> {
        for split in ["train", "val"] {
            for kind in ["images", "labels"] {
                let d = dir.join(kind).join(split);
                std::fs::create_dir_all(&d).map_err(|e| {
                    format!(
                        "--export-yolo {}: cannot create {}: {e}",
                        dir.display(),
                        d.display()
                    )
                })?;
            }
        }
        Ok(YoloExport {
            dir: dir.to_path_buf(),
            stem: format!("{scenario}-s{seed}"),
            width: 0.0,
            height: 0.0,
        })
    }

    /// Writes one frame and its label file (class cx cy w h, normalized); objects marked
    /// `ignore` (mostly hidden) are left out.
    pub fn write(&mut self, frame: u64, jpeg: &[u8], objects: &FrameObjects) -> Result<(), String> {
        if self.width == 0.0 {
            let (_, w, h) =
                ingest::image_header::sniff(jpeg).ok_or("rendered frame is not a JPEG")?;
            self.width = w as f64;
            self.height = h as f64;
        }
        let split = if is_val(frame) { "val" } else { "train" };
        let name = format!("{}-{frame:06}", self.stem);
        let img = self
            .dir
            .join("images")
            .join(split)
            .join(format!("{name}.jpg"));
        if img.exists() {
            return Err(format!(
                "{} already exists; export into an empty directory",
                img.display()
            ));
        }
        std::fs::write(&img, jpeg).map_err(|e| format!("cannot write {}: {e}", img.display()))?;
        let mut labels = String::new();
        for o in objects.objects.iter().filter(|o| !o.ignore) {
            let Some(b) = &o.r#box else { continue };
            let _ = writeln!(
                labels,
                "{} {:.6} {:.6} {:.6} {:.6}",
                o.class_id,
                (b.x + b.width / 2.0) / self.width,
                (b.y + b.height / 2.0) / self.height,
                b.width / self.width,
                b.height / self.height
            );
        }
        let lbl = self
            .dir
            .join("labels")
            .join(split)
            .join(format!("{name}.txt"));
        std::fs::write(&lbl, labels).map_err(|e| format!("cannot write {}: {e}", lbl.display()))
    }
}

/// Writes data.yaml (Ultralytics' dataset format) and counts the images.
pub fn finish(dir: &Path, classes: &[ClassSpec]) -> Result<ExportSummary, String> {
    let mut yaml = format!("# Written by sitecap simulate --export-yolo\npath: {}\ntrain: images/train\nval: images/val\nnames:\n", dir.display());
    for (i, c) in classes.iter().enumerate() {
        let _ = writeln!(yaml, "  {i}: {}", c.name);
    }
    std::fs::write(dir.join("data.yaml"), yaml)
        .map_err(|e| format!("cannot write {}/data.yaml: {e}", dir.display()))?;
    let count = |split: &str| {
        std::fs::read_dir(dir.join("images").join(split))
            .map(|d| d.count())
            .unwrap_or(0)
    };
    Ok(ExportSummary {
        dir: dir.to_path_buf(),
        train_images: count("train"),
        val_images: count("val"),
    })
}
