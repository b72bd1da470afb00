//! What the command line names: each camera (`CAMERA=rtsp://…` or `CAMERA=file.mp4`) and the
//! segment limit (`--segment 10m|2GB`).

use std::path::PathBuf;
use std::time::Duration;

/// Where a camera's units come from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Origin {
    /// An RTSP URL, read over TCP; credentials in the URL are taken out of it and sent as
    /// RTSP authentication, never recorded.
    Rtsp(url::Url),
    /// A video file played at its own frame rate (a stand-in camera for demos and tests).
    File(PathBuf),
}

/// One `CAMERA=SOURCE` argument.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CameraSpec {
    pub camera: String,
    pub origin: Origin,
}

impl CameraSpec {
    /// The source as recorded in the segment: the URL without its credentials, or the path.
    pub fn public_source(&self) -> String {
        match &self.origin {
            Origin::Rtsp(u) => {
                let mut u = u.clone();
                let _ = u.set_username("");
                let _ = u.set_password(None);
                u.to_string()
            }
            Origin::File(p) => p.display().to_string(),
        }
    }
}

impl std::str::FromStr for CameraSpec {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (camera, source) = s.split_once('=').ok_or_else(|| {
            format!("{s:?}: write CAMERA=rtsp://HOST/PATH or CAMERA=FILE (one per camera)")
        })?;
        if !schemas::topics::is_valid_camera_name(camera) {
            return Err(format!(
                "{s:?}: {camera:?} is not a camera name (letters, digits, '-' and '_')"
            ));
        }
        let origin = if source.starts_with("rtsp://") || source.starts_with("rtsps://") {
            Origin::Rtsp(url::Url::parse(source).map_err(|e| format!("{s:?}: bad URL: {e}"))?)
        } else if let Some(path) = source.strip_prefix("file://") {
            Origin::File(PathBuf::from(path))
        } else if source.contains("://") {
            return Err(format!(
                "{s:?}: only rtsp:// URLs and video files (a path or file://) are recorded"
            ));
        } else {
            Origin::File(PathBuf::from(source))
        };
        Ok(CameraSpec {
            camera: camera.to_string(),
            origin,
        })
    }
}

/// When a segment is due to close (`--segment`): after a span of wall time, or once its
/// units reach a size. Either way the cut itself happens on keyframes (docs/recording.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SegmentLimit {
    Duration(Duration),
    Bytes(u64),
}

impl std::fmt::Display for SegmentLimit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SegmentLimit::Duration(d) => write!(f, "{}s", d.as_secs_f64()),
            SegmentLimit::Bytes(b) => write!(f, "{b}B"),
        }
    }
}

impl std::str::FromStr for SegmentLimit {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let t = s.trim();
        let split = t
            .find(|c: char| !(c.is_ascii_digit() || c == '.'))
            .unwrap_or(t.len());
        let (num, unit) = t.split_at(split);
        let n: f64 = num
            .parse()
            .map_err(|_| format!("--segment {s:?}: write e.g. 10m, 90s, 1h, 500MB or 2GB"))?;
        let secs = |k: f64| Ok(SegmentLimit::Duration(Duration::from_secs_f64(n * k)));
        let bytes = |k: f64| Ok(SegmentLimit::Bytes((n * k) as u64));
        let limit: Result<SegmentLimit, String> = match unit.to_ascii_lowercase().as_str() {
            "s" => secs(1.0),
            "m" | "min" => secs(60.0),
            "h" => secs(3600.0),
            "kb" => bytes(1e3),
            "mb" => bytes(1e6),
            "gb" => bytes(1e9),
            "kib" => bytes(1024.0),
            "mib" => bytes(1024.0 * 1024.0),
            "gib" => bytes(1024.0 * 1024.0 * 1024.0),
            _ => Err(format!(
                "--segment {s:?}: unknown unit {unit:?} (s, m, h, KB, MB, GB, KiB, MiB, GiB)"
            )),
        };
        match limit? {
            SegmentLimit::Duration(d) if d < Duration::from_millis(500) => Err(format!(
                "--segment {s:?}: at least 0.5 s (a segment holds at least a keyframe of each camera)"
            )),
            SegmentLimit::Bytes(b) if b < 64 * 1024 => {
                Err(format!("--segment {s:?}: at least 64KB"))
            }
            l => Ok(l),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_parse_with_units() {
        let d = |s: &str| s.parse::<SegmentLimit>().expect(s);
        assert_eq!(d("10m"), SegmentLimit::Duration(Duration::from_secs(600)));
        assert_eq!(d("3s"), SegmentLimit::Duration(Duration::from_secs(3)));
        assert_eq!(d("2GB"), SegmentLimit::Bytes(2_000_000_000));
        assert_eq!(d("1.5MiB"), SegmentLimit::Bytes(1_572_864));
        assert!("10".parse::<SegmentLimit>().is_err());
        assert!("0.1s".parse::<SegmentLimit>().is_err());
        assert!("5parsecs".parse::<SegmentLimit>().is_err());
    }

    #[test]
    fn cameras_parse_and_hide_credentials() {
        let c: CameraSpec = "gate=rtsp://user:secret@10.0.0.5:554/stream1"
            .parse()
            .unwrap();
        assert_eq!(c.camera, "gate");
        assert_eq!(c.public_source(), "rtsp://10.0.0.5:554/stream1");
        let f: CameraSpec = "yard=file:///data/a.mp4".parse().unwrap();
        assert_eq!(f.origin, Origin::File(PathBuf::from("/data/a.mp4")));
        assert!("noequals".parse::<CameraSpec>().is_err());
        assert!("bad name=x.mp4".parse::<CameraSpec>().is_err());
        assert!("c=http://x/y".parse::<CameraSpec>().is_err());
    }
}
