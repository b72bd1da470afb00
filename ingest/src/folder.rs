//! A folder of JPEG/PNG frames as one camera's stream: natural sort order (frame2 before
//! frame10), frame times from a timestamps file or a fixed rate, files kept byte for byte.

use crate::{framing, image_header, BufferPool, Frame, FrameSource, IngestError};
use sha2::{Digest, Sha256};
use std::fmt::Write as _;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Name of the timestamps file looked for inside a frame folder.
pub const TIMESTAMPS_FILE: &str = "timestamps.txt";

/// A frame file read and checked.
struct ReadFrame {
    data: Vec<u8>,
    format: &'static str,
    width: u32,
    height: u32,
    digest: String,
}

pub struct FolderSource {
    camera: String,
    dir: PathBuf,
    files: Vec<PathBuf>,
    times_ns: Vec<u64>,
    next: usize,
    manifest: String,
    bytes: u64,
    pool: Arc<BufferPool>,
}

fn input_err(path: &Path, message: impl Into<String>) -> IngestError {
    IngestError::Input {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// Orders names as people do: digit runs compare by value.
pub fn natural_cmp(a: &str, b: &str) -> std::cmp::Ordering {
    fn chunks(s: &str) -> Vec<(bool, &str)> {
        let mut out = Vec::new();
        let mut start = 0;
        let bytes = s.as_bytes();
        for i in 1..=bytes.len() {
            if i == bytes.len() || bytes[i].is_ascii_digit() != bytes[start].is_ascii_digit() {
                out.push((bytes[start].is_ascii_digit(), &s[start..i]));
                start = i;
            }
        }
        out
    }
    let (ca, cb) = (chunks(a), chunks(b));
    for ((da, sa), (db, sb)) in ca.iter().zip(cb.iter()) {
        let ord = if *da && *db {
            let (ta, tb) = (sa.trim_start_matches('0'), sb.trim_start_matches('0'));
            ta.len().cmp(&tb.len()).then_with(|| ta.cmp(tb))
        } else {
            sa.cmp(sb)
        };
        if ord.is_ne() {
            return ord;
        }
    }
    ca.len().cmp(&cb.len()).then_with(|| a.cmp(b))
}

fn is_frame_file(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .map(|e| {
            matches!(
                e.to_ascii_lowercase().as_str(),
                "jpg" | "jpeg" | "png" | "webp"
            )
        })
        .unwrap_or(false)
}

impl FolderSource {
    /// Lists the folder's frames and assigns their times: from `timestamps` (or the folder's
    /// own timestamps.txt) when present, else from `fps`.
    pub fn open(
        camera: &str,
        dir: &Path,
        timestamps: Option<&Path>,
        fps: Option<f64>,
    ) -> Result<Self, IngestError> {
        let entries = std::fs::read_dir(dir)
            .map_err(|e| input_err(dir, format!("cannot read folder: {e}")))?;
        let mut files = Vec::new();
        for e in entries {
            let e = e.map_err(|e| input_err(dir, format!("cannot list folder: {e}")))?;
            let p = e.path();
            if p.is_file() && is_frame_file(&p) {
                files.push(p);
            }
        }
        if files.is_empty() {
            return Err(input_err(
                dir,
                "the folder holds no .jpg, .jpeg, .png or .webp frames",
            ));
        }
        files.sort_by(|a, b| natural_cmp(&file_name(a), &file_name(b)));
        let own = dir.join(TIMESTAMPS_FILE);
        let ts_path = timestamps
            .map(Path::to_path_buf)
            .or_else(|| own.is_file().then_some(own));
        let times_ns = match (ts_path, fps) {
            (Some(p), _) => read_timestamps(&p, &files)?,
            (None, Some(fps)) => fixed_rate(fps, files.len()).map_err(|m| input_err(dir, m))?,
            (None, None) => {
                return Err(input_err(
                    dir,
                    format!("frame times are needed: put a {TIMESTAMPS_FILE} in the folder, pass --timestamps FILE, or pass --fps N"),
                ))
            }
        };
        Ok(FolderSource {
            camera: camera.to_string(),
            dir: dir.to_path_buf(),
            files,
            times_ns,
            next: 0,
            manifest: String::new(),
            bytes: 0,
            pool: Arc::default(),
        })
    }
}

/// Reads one frame file (after room for its message framing), checks its header and hashes it.
fn read_frame(path: &Path, pool: &BufferPool) -> Result<ReadFrame, IngestError> {
    let mut data = pool.take();
    data.resize(framing::HEAD_ROOM, 0);
    std::fs::File::open(path)
        .and_then(|mut f| f.read_to_end(&mut data))
        .map_err(|e| input_err(path, format!("cannot read frame: {e}")))?;
    let image = &data[framing::HEAD_ROOM..];
    let (format, width, height) = image_header::sniff(image).ok_or_else(|| IngestError::Frame {
        path: path.to_path_buf(),
        message: "not a valid JPEG, PNG or WebP image (header unreadable)".into(),
    })?;
    let digest = hex::encode(Sha256::digest(image));
    Ok(ReadFrame {
        data,
        format,
        width,
        height,
        digest,
    })
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Frame times at a constant rate.
pub fn fixed_rate(fps: f64, n: usize) -> Result<Vec<u64>, String> {
    if !(fps.is_finite() && fps > 0.0 && fps <= 10_000.0) {
        return Err(format!("--fps {fps} must be a number in (0, 10000]"));
    }
    Ok((0..n)
        .map(|i| (i as f64 * 1e9 / fps).round() as u64)
        .collect())
}

/// Parses a timestamps file: one line per frame, either `SECONDS` (frames in sorted order)
/// or `NAME SECONDS` (by file name). Blank lines and `#` comments are ignored.
pub fn read_timestamps(path: &Path, files: &[PathBuf]) -> Result<Vec<u64>, IngestError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| input_err(path, format!("cannot read timestamps: {e}")))?;
    let mut by_order = Vec::new();
    let mut by_name = std::collections::HashMap::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let fields: Vec<&str> = line
            .split(|c: char| c == ',' || c.is_whitespace())
            .filter(|f| !f.is_empty())
            .collect();
        let bad = |why: &str| input_err(path, format!("line {}: {why}: {line:?}", i + 1));
        let secs_text = *fields.last().ok_or_else(|| bad("empty"))?;
        let secs: f64 = secs_text
            .parse()
            .map_err(|_| bad("expected `SECONDS` or `NAME SECONDS`"))?;
        if !(secs.is_finite() && secs >= 0.0) {
            return Err(bad("time must be a finite number of seconds >= 0"));
        }
        let ns = (secs * 1e9).round() as u64;
        match fields.len() {
            1 => by_order.push((i + 1, ns)),
            2 => {
                by_name.insert(fields[0].to_string(), (i + 1, ns));
            }
            _ => return Err(bad("expected `SECONDS` or `NAME SECONDS`")),
        }
    }
    if !by_order.is_empty() && !by_name.is_empty() {
        return Err(input_err(
            path,
            "mixes `SECONDS` lines with `NAME SECONDS` lines; use one form",
        ));
    }
    let times: Vec<(usize, u64)> = if by_name.is_empty() {
        if by_order.len() != files.len() {
            return Err(input_err(
                path,
                format!(
                    "has {} times for {} frames; give one per frame",
                    by_order.len(),
                    files.len()
                ),
            ));
        }
        by_order
    } else {
        let mut v = Vec::with_capacity(files.len());
        for f in files {
            let name = file_name(f);
            let t = by_name
                .get(&name)
                .ok_or_else(|| input_err(path, format!("has no time for frame {name}")))?;
            v.push(*t);
        }
        v
    };
    for w in times.windows(2) {
        if w[1].1 <= w[0].1 {
            return Err(input_err(
                path,
                format!(
                    "line {}: frame times must increase (this one is not after line {})",
                    w[1].0, w[0].0
                ),
            ));
        }
    }
    Ok(times.into_iter().map(|(_, t)| t).collect())
}

impl FrameSource for FolderSource {
    fn camera(&self) -> &str {
        &self.camera
    }

    fn len_hint(&self) -> Option<u64> {
        Some(self.files.len() as u64)
    }

    fn next_frame(&mut self) -> Option<Result<Frame, IngestError>> {
        let path = self.files.get(self.next)?.clone();
        let offset_ns = self.times_ns[self.next];
        self.next += 1;
        let f = match read_frame(&path, &self.pool) {
            Ok(f) => f,
            Err(e) => return Some(Err(e)),
        };
        let _ = writeln!(self.manifest, "{}  {}", f.digest, file_name(&path));
        self.bytes += (f.data.len() - framing::HEAD_ROOM) as u64;
        Some(Ok(Frame {
            offset_ns,
            data: f.data,
            image_at: framing::HEAD_ROOM,
            format: f.format,
            width: f.width,
            height: f.height,
            origin: path.display().to_string(),
            telemetry: Vec::new(),
        }))
    }

    fn source_file(&self) -> schemas::proto::SourceFile {
        schemas::proto::SourceFile {
            camera: self.camera.clone(),
            path: self.dir.display().to_string(),
            kind: "image-folder".into(),
            sha256: hex::encode(Sha256::digest(self.manifest.as_bytes())),
            bytes: self.bytes,
            frames: self.next as u32,
        }
    }

    fn manifest(&self) -> Option<&str> {
        Some(&self.manifest)
    }

    fn buffers(&self) -> Option<Arc<BufferPool>> {
        Some(self.pool.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn natural_order() {
        let mut v = vec!["f10.jpg", "f2.jpg", "f1.jpg", "f02.jpg", "a.jpg"];
        v.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(v, vec!["a.jpg", "f1.jpg", "f02.jpg", "f2.jpg", "f10.jpg"]);
    }

    #[test]
    fn timestamps_by_order_and_by_name() {
        let dir = tempfile::tempdir().expect("tmp");
        let files: Vec<PathBuf> = ["a.jpg", "b.jpg"]
            .iter()
            .map(|n| dir.path().join(n))
            .collect();
        let p = dir.path().join("t.txt");
        std::fs::write(&p, "# t\n0.0\n0.5\n").expect("write");
        assert_eq!(
            read_timestamps(&p, &files).expect("ok"),
            vec![0, 500_000_000]
        );
        std::fs::write(&p, "b.jpg 1.0\na.jpg 0.25\n").expect("write");
        assert_eq!(
            read_timestamps(&p, &files).expect("ok"),
            vec![250_000_000, 1_000_000_000]
        );
        std::fs::write(&p, "0.5\n0.5\n").expect("write");
        let msg = read_timestamps(&p, &files)
            .expect_err("not increasing")
            .to_string();
        assert!(msg.contains("line 2"), "{msg}");
        std::fs::write(&p, "0.0\nzero\n").expect("write");
        let msg = read_timestamps(&p, &files)
            .expect_err("bad number")
            .to_string();
        assert!(msg.contains("t.txt") && msg.contains("line 2"), "{msg}");
        std::fs::write(&p, "0.0\n").expect("write");
        assert!(read_timestamps(&p, &files).is_err());
    }

    #[test]
    fn fixed_rate_rejects_nonsense() {
        assert_eq!(
            fixed_rate(10.0, 3).expect("ok"),
            vec![0, 100_000_000, 200_000_000]
        );
        assert!(fixed_rate(0.0, 3).is_err());
        assert!(fixed_rate(f64::NAN, 3).is_err());
    }
}
