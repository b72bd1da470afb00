//! The site file (TOML): what a site is, its cameras, its reference objects and its object
//! classes with their action radii. Unknown keys are refused, so a typo cannot silently
//! drop a safety setting. `examples/site.toml` documents every key.

use schemas::proto;
use serde::Deserialize;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum SiteError {
    #[error("cannot read site file {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("site file {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("site file {path}: {message}")]
    Invalid { path: PathBuf, message: String },
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SiteFile {
    pub site: Site,
    #[serde(default)]
    pub session: SessionDefaults,
    pub cameras: Vec<Camera>,
    #[serde(default)]
    pub reference_objects: Vec<ReferenceObject>,
    pub classes: Vec<Class>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Site {
    pub id: String,
    #[serde(default)]
    pub name: String,
    /// Extra buffer added to every action radius to form the hazard zone (seed: 1 m).
    #[serde(default = "default_buffer")]
    pub hazard_buffer_m: f64,
}

fn default_buffer() -> f64 {
    1.0
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionDefaults {
    /// Session start; `--start` overrides it, and without either the sources' mtime is used.
    pub start: Option<toml::value::Datetime>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Camera {
    pub name: String,
    /// "uav", "cctv" or "cobot".
    pub kind: String,
    /// JPEG quality for re-encoded video frames (1-100).
    #[serde(default = "default_quality")]
    pub jpeg_quality: u8,
    pub intrinsics: Option<Intrinsics>,
    /// Calibrated image-to-ground homography of a fixed camera, row-major 3x3.
    pub homography: Option<Vec<f64>>,
}

fn default_quality() -> u8 {
    90
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    #[serde(default)]
    pub distortion: Vec<f64>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReferenceObject {
    pub name: String,
    /// "square" or "rectangle".
    pub shape: String,
    pub width_m: f64,
    /// Defaults to width_m for squares.
    pub length_m: Option<f64>,
    /// The detector class that finds it.
    #[serde(default)]
    pub class: String,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Class {
    pub name: String,
    /// "worker", "machine", "robot", "reference" or "other".
    pub kind: String,
    #[serde(default)]
    pub action_radius_m: f64,
    /// A robot's moving part, for the ISO/TS 15066 force check of the pose stage.
    pub robot: Option<RobotParams>,
}

/// `robot = { moving_mass_kg, payload_kg, max_speed_m_s, tool_height_m, reach_m }` of a robot class.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotParams {
    pub moving_mass_kg: f64,
    #[serde(default)]
    pub payload_kg: f64,
    pub max_speed_m_s: f64,
    pub tool_height_m: f64,
    /// How far from the robot's ground point the tool reaches, metres (the check puts the
    /// tool at full reach towards the worker).
    #[serde(default)]
    pub reach_m: f64,
}

const CAMERA_KINDS: &[&str] = &["uav", "cctv", "cobot"];
const CLASS_KINDS: &[&str] = &["worker", "machine", "robot", "reference", "other"];
const SHAPES: &[&str] = &["square", "rectangle"];

/// A parsed, checked site file and its verbatim text.
#[derive(Debug, Clone)]
pub struct LoadedSite {
    pub path: PathBuf,
    pub text: String,
    pub site: SiteFile,
}

impl LoadedSite {
    pub fn load(path: &Path) -> Result<Self, SiteError> {
        let text = std::fs::read_to_string(path).map_err(|source| SiteError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(path, text)
    }

    pub fn parse(path: &Path, text: String) -> Result<Self, SiteError> {
        let site: SiteFile = toml::from_str(&text).map_err(|e| SiteError::Parse {
            path: path.to_path_buf(),
            message: e.to_string().trim_end().to_string(),
        })?;
        validate(&site).map_err(|message| SiteError::Invalid {
            path: path.to_path_buf(),
            message,
        })?;
        Ok(LoadedSite {
            path: path.to_path_buf(),
            text,
            site,
        })
    }

    pub fn camera(&self, name: &str) -> Option<&Camera> {
        self.site.cameras.iter().find(|c| c.name == name)
    }
}

fn one_of(what: &str, value: &str, allowed: &[&str]) -> Result<(), String> {
    if allowed.contains(&value) {
        Ok(())
    } else {
        Err(format!(
            "{what} {value:?} is not one of {}",
            allowed.join(", ")
        ))
    }
}

fn validate(s: &SiteFile) -> Result<(), String> {
    if s.site.id.trim().is_empty() {
        return Err("[site] id must not be empty".into());
    }
    if !(s.site.hazard_buffer_m.is_finite() && s.site.hazard_buffer_m >= 0.0) {
        return Err("[site] hazard_buffer_m must be a finite number >= 0".into());
    }
    if s.cameras.is_empty() {
        return Err("at least one [[cameras]] entry is needed".into());
    }
    let mut names = std::collections::BTreeSet::new();
    for c in &s.cameras {
        if !schemas::topics::is_valid_camera_name(&c.name) {
            return Err(format!(
                "camera name {:?} must be 1-64 letters, digits, '-' or '_' (it becomes a topic name)",
                c.name
            ));
        }
        if !names.insert(c.name.as_str()) {
            return Err(format!("camera {:?} is listed twice", c.name));
        }
        one_of(&format!("camera {:?} kind", c.name), &c.kind, CAMERA_KINDS)?;
        if !(1..=100).contains(&c.jpeg_quality) {
            return Err(format!("camera {:?} jpeg_quality must be 1-100", c.name));
        }
        if let Some(h) = &c.homography {
            if h.len() != 9 || h.iter().any(|v| !v.is_finite()) {
                return Err(format!(
                    "camera {:?} homography must be 9 finite numbers (row-major 3x3)",
                    c.name
                ));
            }
        }
    }
    let mut class_names = std::collections::BTreeSet::new();
    if s.classes.is_empty() {
        return Err("at least one [[classes]] entry is needed".into());
    }
    for c in &s.classes {
        if !class_names.insert(c.name.as_str()) {
            return Err(format!("class {:?} is listed twice", c.name));
        }
        one_of(&format!("class {:?} kind", c.name), &c.kind, CLASS_KINDS)?;
        if !(c.action_radius_m.is_finite() && c.action_radius_m >= 0.0) {
            return Err(format!("class {:?} action_radius_m must be >= 0", c.name));
        }
        if let Some(r) = &c.robot {
            if c.kind != "robot" {
                return Err(format!(
                    "class {:?} has robot parameters but kind {:?}; only kind \"robot\" takes them",
                    c.name, c.kind
                ));
            }
            let pos = |v: f64| v.is_finite() && v > 0.0;
            if !(pos(r.moving_mass_kg)
                && pos(r.max_speed_m_s)
                && r.payload_kg.is_finite()
                && r.payload_kg >= 0.0
                && r.tool_height_m.is_finite()
                && r.tool_height_m >= 0.0
                && r.reach_m.is_finite()
                && r.reach_m >= 0.0)
            {
                return Err(format!(
                    "class {:?} robot needs moving_mass_kg > 0, max_speed_m_s > 0, payload_kg >= 0, tool_height_m >= 0 and reach_m >= 0",
                    c.name
                ));
            }
        }
    }
    for r in &s.reference_objects {
        one_of(
            &format!("reference object {:?} shape", r.name),
            &r.shape,
            SHAPES,
        )?;
        let len = r.length_m.unwrap_or(r.width_m);
        if !(r.width_m > 0.0 && r.width_m.is_finite() && len > 0.0 && len.is_finite()) {
            return Err(format!("reference object {:?} needs width_m > 0", r.name));
        }
        if !r.class.is_empty() && !class_names.contains(r.class.as_str()) {
            return Err(format!(
                "reference object {:?} names class {:?}, which is not among [[classes]]",
                r.name, r.class
            ));
        }
    }
    Ok(())
}

/// Nanoseconds since the Unix epoch of a TOML datetime (offset applied; local times are UTC).
pub fn datetime_to_unix_ns(dt: &toml::value::Datetime) -> Result<u64, String> {
    let date = dt.date.ok_or_else(|| format!("{dt} has no date"))?;
    let time = dt.time.unwrap_or(toml::value::Time {
        hour: 0,
        minute: 0,
        second: 0,
        nanosecond: 0,
    });
    let days = days_from_civil(date.year as i64, date.month as i64, date.day as i64);
    let mut secs =
        days * 86_400 + time.hour as i64 * 3600 + time.minute as i64 * 60 + time.second as i64;
    if let Some(toml::value::Offset::Custom { minutes }) = dt.offset {
        secs -= minutes as i64 * 60;
    }
    if secs < 0 {
        return Err(format!("{dt} is before 1970"));
    }
    Ok(secs as u64 * 1_000_000_000 + time.nanosecond as u64)
}

/// Days since 1970-01-01 of a proleptic Gregorian date (Howard Hinnant's algorithm).
fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = if y >= 0 { y } else { y - 399 } / 400;
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

impl LoadedSite {
    /// The session description written into the session file.
    pub fn to_proto(
        &self,
        start_ns: u64,
        start_source: &str,
        sizes: &[(String, u32, u32)],
    ) -> proto::SessionInfo {
        let s = &self.site;
        proto::SessionInfo {
            site_id: s.site.id.clone(),
            site_name: s.site.name.clone(),
            start_time_ns: start_ns,
            start_source: start_source.to_string(),
            cameras: s
                .cameras
                .iter()
                .filter_map(|c| {
                    let (_, w, h) = sizes.iter().find(|(n, _, _)| *n == c.name)?;
                    Some(camera_proto(c, *w, *h))
                })
                .collect(),
            reference_objects: s
                .reference_objects
                .iter()
                .map(|r| proto::ReferenceObject {
                    name: r.name.clone(),
                    shape: r.shape.clone(),
                    width_m: r.width_m,
                    length_m: r.length_m.unwrap_or(r.width_m),
                    class_name: r.class.clone(),
                })
                .collect(),
            classes: s
                .classes
                .iter()
                .enumerate()
                .map(|(i, c)| proto::ObjectClass {
                    name: c.name.clone(),
                    id: i as u32,
                    kind: c.kind.clone(),
                    action_radius_m: c.action_radius_m,
                    robot: c.robot.as_ref().map(|r| proto::RobotParameters {
                        moving_mass_kg: r.moving_mass_kg,
                        payload_kg: r.payload_kg,
                        max_speed_m_s: r.max_speed_m_s,
                        tool_height_m: r.tool_height_m,
                        reach_m: r.reach_m,
                    }),
                })
                .collect(),
            hazard_buffer_m: s.site.hazard_buffer_m,
            sitecap_version: schemas::SITECAP_VERSION.to_string(),
            site_toml: self.text.clone(),
        }
    }
}

fn camera_proto(c: &Camera, width: u32, height: u32) -> proto::CameraInfo {
    let (fx, fy, cx, cy, distortion) = match &c.intrinsics {
        Some(i) => (i.fx, i.fy, i.cx, i.cy, i.distortion.clone()),
        None => (0.0, 0.0, 0.0, 0.0, Vec::new()),
    };
    proto::CameraInfo {
        name: c.name.clone(),
        kind: c.kind.clone(),
        width,
        height,
        fx,
        fy,
        cx,
        cy,
        distortion,
        homography: c.homography.clone().map(|h| proto::Homography { h }),
        topic: schemas::topics::camera_image(&c.name),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
[site]
id = "yard"
[[cameras]]
name = "cctv1"
kind = "cctv"
[[classes]]
name = "worker"
kind = "worker"
action_radius_m = 2.0
"#;

    #[test]
    fn a_minimal_site_parses_with_defaults() {
        let s = LoadedSite::parse(Path::new("s.toml"), GOOD.into()).expect("parses");
        assert_eq!(s.site.site.hazard_buffer_m, 1.0);
        assert_eq!(s.site.cameras[0].jpeg_quality, 90);
    }

    #[test]
    fn unknown_keys_are_named_with_their_line() {
        let text = GOOD.replace("kind = \"cctv\"", "kind = \"cctv\"\nfsp = 10");
        let e = LoadedSite::parse(Path::new("s.toml"), text).expect_err("unknown key");
        let msg = e.to_string();
        assert!(msg.contains("s.toml"), "{msg}");
        assert!(msg.contains("fsp"), "{msg}");
        assert!(msg.contains("line 7"), "{msg}");
    }

    #[test]
    fn missing_fields_are_named() {
        let text = GOOD.replace("id = \"yard\"", "");
        let msg = LoadedSite::parse(Path::new("s.toml"), text)
            .expect_err("no id")
            .to_string();
        assert!(msg.contains("id"), "{msg}");
    }

    #[test]
    fn bad_values_are_refused() {
        let text = GOOD.replace("kind = \"cctv\"", "kind = \"satellite\"");
        let msg = LoadedSite::parse(Path::new("s.toml"), text)
            .expect_err("kind")
            .to_string();
        assert!(msg.contains("satellite"), "{msg}");
        let text = GOOD.replace("2.0", "-1.0");
        assert!(LoadedSite::parse(Path::new("s.toml"), text).is_err());
    }

    #[test]
    fn datetimes_convert_to_unix_nanoseconds() {
        let dt: toml::value::Datetime = "2026-05-04T08:00:00Z".parse().expect("datetime");
        assert_eq!(datetime_to_unix_ns(&dt), Ok(1_777_881_600_000_000_000));
        let dt: toml::value::Datetime = "1970-01-01T01:00:00+01:00".parse().expect("datetime");
        assert_eq!(datetime_to_unix_ns(&dt), Ok(0));
    }
}
