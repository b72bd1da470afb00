//! The scenario file (TOML): a scene in metres, one camera and its motion, entities on
//! scripted paths, relation episodes and image effects. `docs/scenarios.md` documents it.
//! Every semantic error names the file and the line of the table it concerns.

use serde::Deserialize;
use std::path::{Path, PathBuf};
use toml::Spanned;

/// Scenarios shipped with sitecap, by name.
pub const SHIPPED: &[(&str, &str)] = &[
    ("lab", include_str!("../scenarios/lab.toml")),
    ("patterns", include_str!("../scenarios/patterns.toml")),
    ("busy-site", include_str!("../scenarios/busy-site.toml")),
    ("cobot", include_str!("../scenarios/cobot.toml")),
    (
        "approach-uav",
        include_str!("../scenarios/approach-uav.toml"),
    ),
    (
        "approach-cctv",
        include_str!("../scenarios/approach-cctv.toml"),
    ),
];

#[derive(Debug, thiserror::Error)]
#[error("scenario {file}{}: {message}", line.map(|l| format!(" line {l}")).unwrap_or_default())]
pub struct ScenarioError {
    pub file: String,
    pub line: Option<usize>,
    pub message: String,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub scenario: Meta,
    pub ground: Ground,
    pub reference: Option<Spanned<Reference>>,
    pub camera: Spanned<CameraSpec>,
    #[serde(default)]
    pub effects: Effects,
    #[serde(default)]
    pub classes: Vec<ClassSpec>,
    pub entities: Vec<Spanned<EntitySpec>>,
    #[serde(default)]
    pub relations: Vec<Spanned<RelationSpec>>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Meta {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub duration_s: f64,
    #[serde(default = "default_fps")]
    pub fps: f64,
    #[serde(default = "default_width")]
    pub width: u32,
    #[serde(default = "default_height")]
    pub height: u32,
    #[serde(default = "default_buffer")]
    pub hazard_buffer_m: f64,
    /// Session start; simulated sessions default to a fixed date so they are reproducible.
    pub start: Option<toml::value::Datetime>,
}

fn default_fps() -> f64 {
    10.0
}
fn default_width() -> u32 {
    1280
}
fn default_height() -> u32 {
    720
}
fn default_buffer() -> f64 {
    1.0
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ground {
    /// xmin, ymin, xmax, ymax in metres.
    pub extent_m: [f64; 4],
    /// "gravel" or "checkerboard".
    #[serde(default = "default_texture")]
    pub texture: String,
    /// Width of the 8x8 checkerboard, whose corner is at the origin.
    #[serde(default = "default_board")]
    pub checker_size_m: f64,
    /// Number of tyre tracks drawn across the ground.
    #[serde(default)]
    pub tyre_tracks: u32,
}

fn default_texture() -> String {
    "gravel".into()
}
fn default_board() -> f64 {
    25.0
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Reference {
    pub center_m: [f64; 2],
    #[serde(default)]
    pub yaw_deg: f64,
    #[serde(default = "default_footing")]
    pub width_m: f64,
    /// Probability per frame that sand covers the footing's edges (seed §2.8).
    #[serde(default)]
    pub soiled: f64,
    /// Grey level it is drawn in (0-255); unset, the pale grey of concrete. The `lab`
    /// scenario's reference is a square of its checkerboard, drawn in the board's white.
    #[serde(default)]
    pub shade: Option<f64>,
}

fn default_footing() -> f64 {
    2.89
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    #[serde(default = "default_camera")]
    pub name: String,
    /// "uav", "cctv" or "cobot"; only "uav" drifts and yaws.
    pub kind: String,
    #[serde(default = "default_hfov")]
    pub hfov_deg: f64,
    pub position_m: [f64; 3],
    /// Heading of the optical axis on the ground, degrees counter-clockwise from +x.
    #[serde(default)]
    pub yaw_deg: f64,
    /// Angle of the optical axis from straight down (nadir), degrees.
    #[serde(default)]
    pub tilt_deg: f64,
    #[serde(default)]
    pub drift_m_s: [f64; 3],
    #[serde(default)]
    pub yaw_rate_deg_s: f64,
    /// Amplitude of the seeded jitter of position (m) and angles (deg).
    #[serde(default)]
    pub wobble_m: f64,
    #[serde(default)]
    pub wobble_deg: f64,
}

fn default_camera() -> String {
    "cam1".into()
}
fn default_hfov() -> f64 {
    70.0
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Effects {
    #[serde(default = "default_blur")]
    pub blur_sigma: f64,
    #[serde(default = "default_noise")]
    pub noise_sigma: f64,
    /// Amplitude of the slow brightness change, as a fraction.
    #[serde(default = "default_illum")]
    pub illumination: f64,
    /// Probability of a dust cloud occluding part of the view, per 2-second window.
    #[serde(default)]
    pub occlusion: f64,
    #[serde(default = "default_quality")]
    pub jpeg_quality: u8,
}

fn default_blur() -> f64 {
    0.7
}
fn default_noise() -> f64 {
    3.0
}
fn default_illum() -> f64 {
    0.1
}
fn default_quality() -> u8 {
    90
}

impl Default for Effects {
    fn default() -> Self {
        Effects {
            blur_sigma: default_blur(),
            noise_sigma: default_noise(),
            illumination: default_illum(),
            occlusion: 0.0,
            jpeg_quality: default_quality(),
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassSpec {
    pub name: String,
    pub kind: String,
    #[serde(default)]
    pub action_radius_m: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EntitySpec {
    pub id: u32,
    pub class: String,
    /// Waypoints in metres; one point for an entity that stays put.
    pub path_m: Vec<[f64; 2]>,
    #[serde(default)]
    pub speed_m_s: f64,
    /// Time the entity appears and sets off.
    #[serde(default)]
    pub start_s: f64,
    /// Time the entity disappears (default: the end of the scenario).
    pub end_s: Option<f64>,
    /// Pauses as (waypoint index, seconds).
    #[serde(default)]
    pub pauses: Vec<(usize, f64)>,
    /// Heading in degrees for an entity that stays put.
    #[serde(default)]
    pub heading_deg: f64,
    /// Workers: "walk", "stand", "bend", "reach", "lift" or "mocap:<clip>".
    #[serde(default)]
    pub action: String,
    /// Excavators: slewing rate of the arm, degrees per second (it swings back and forth).
    #[serde(default)]
    pub slew_deg_s: f64,
    /// Robot arms: the arm's moving mass and payload (kg) and its tool speed (m/s).
    pub arm: Option<ArmSpec>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmSpec {
    pub moving_mass_kg: f64,
    #[serde(default)]
    pub payload_kg: f64,
    /// Length of the two links, metres.
    pub links_m: [f64; 2],
    /// Height of the shoulder above the ground, metres.
    pub base_height_m: f64,
    /// Angular speed of the sweep, degrees per second.
    pub sweep_deg_s: f64,
    /// Half-width of the sweep around the heading, degrees.
    pub sweep_half_deg: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RelationSpec {
    pub subject: u32,
    pub object: u32,
    /// "guiding", "adjusting" or "filling".
    pub relation: String,
    pub from_s: f64,
    pub to_s: f64,
}

/// Fastest plausible speed per kind of entity, m/s: beyond it a path is a typo.
fn max_speed(kind: &str) -> f64 {
    match kind {
        "worker" => 3.0,
        "robot" => 3.0,
        _ => 15.0,
    }
}

/// The seed's classes (DESIGN.md defaults), used unless the scenario lists its own.
pub fn default_classes() -> Vec<ClassSpec> {
    let c = |name: &str, kind: &str, r: f64| ClassSpec {
        name: name.into(),
        kind: kind.into(),
        action_radius_m: r,
    };
    vec![
        c("worker", "worker", 2.0),
        c("excavator", "machine", 12.1),
        c("wheel loader", "machine", 5.8),
        c("truck", "machine", 5.8),
        c("robot", "robot", 1.5),
        c("footing", "reference", 0.0),
    ]
}

pub const RELATIONS: &[&str] = &["guiding", "adjusting", "filling"];

/// A loaded scenario and where it came from.
#[derive(Debug, Clone)]
pub struct LoadedScenario {
    pub origin: String,
    pub text: String,
    pub scenario: Scenario,
}

/// One line per shipped scenario: name, duration, frame rate, size and description
/// (`sitecap simulate --list`).
pub fn shipped_list() -> Result<String, ScenarioError> {
    let mut out = String::new();
    for (name, text) in SHIPPED {
        let s = LoadedScenario::parse(name, text.to_string())?;
        let m = &s.scenario.scenario;
        out.push_str(&format!(
            "{name:<10} {:>6.1} s  {:>3} fps  {}x{}  {}\n",
            m.duration_s, m.fps, m.width, m.height, m.description
        ));
    }
    Ok(out)
}

impl LoadedScenario {
    /// A shipped scenario by name, or a TOML file by path.
    pub fn load(name_or_path: &str) -> Result<Self, ScenarioError> {
        if let Some((name, text)) = SHIPPED.iter().find(|(n, _)| *n == name_or_path) {
            return Self::parse(&format!("{name} (shipped)"), text.to_string());
        }
        let path = PathBuf::from(name_or_path);
        let text = std::fs::read_to_string(&path).map_err(|e| ScenarioError {
            file: name_or_path.into(),
            line: None,
            message: format!(
                "cannot read: {e} (shipped scenarios: {})",
                SHIPPED
                    .iter()
                    .map(|(n, _)| *n)
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        })?;
        Self::parse(&display(&path), text)
    }

    pub fn parse(origin: &str, text: String) -> Result<Self, ScenarioError> {
        let scenario: Scenario = toml::from_str(&text).map_err(|e| ScenarioError {
            file: origin.into(),
            line: e.span().map(|s| line_of(&text, s.start)),
            message: e.message().to_string(),
        })?;
        let loaded = LoadedScenario {
            origin: origin.into(),
            text,
            scenario,
        };
        loaded.validate()?;
        Ok(loaded)
    }

    pub fn classes(&self) -> Vec<ClassSpec> {
        if self.scenario.classes.is_empty() {
            default_classes()
        } else {
            self.scenario.classes.clone()
        }
    }

    fn err(&self, span: Option<std::ops::Range<usize>>, message: String) -> ScenarioError {
        ScenarioError {
            file: self.origin.clone(),
            line: span.map(|s| line_of(&self.text, s.start)),
            message,
        }
    }

    fn validate(&self) -> Result<(), ScenarioError> {
        let s = &self.scenario;
        let m = &s.scenario;
        if !(m.duration_s > 0.0 && m.duration_s <= 3600.0) {
            return Err(self.err(None, "[scenario] duration_s must be in (0, 3600]".into()));
        }
        if !(m.fps > 0.0 && m.fps <= 120.0) {
            return Err(self.err(None, "[scenario] fps must be in (0, 120]".into()));
        }
        if !(16..=7680).contains(&m.width) || !(16..=4320).contains(&m.height) {
            return Err(self.err(
                None,
                "[scenario] width and height must be 16-7680 x 16-4320".into(),
            ));
        }
        let [x0, y0, x1, y1] = s.ground.extent_m;
        if !(x1 > x0 && y1 > y0 && (x1 - x0) <= 2000.0 && (y1 - y0) <= 2000.0) {
            return Err(self.err(
                None,
                "[ground] extent_m must be [xmin, ymin, xmax, ymax] with max > min, at most 2 km"
                    .into(),
            ));
        }
        if !matches!(s.ground.texture.as_str(), "gravel" | "checkerboard") {
            return Err(self.err(
                None,
                format!(
                    "[ground] texture {:?} is not gravel or checkerboard",
                    s.ground.texture
                ),
            ));
        }
        let on_ground = |p: [f64; 2]| p[0] >= x0 && p[0] <= x1 && p[1] >= y0 && p[1] <= y1;
        if let Some(r) = &s.reference {
            if !on_ground(r.get_ref().center_m)
                || r.get_ref().width_m <= 0.0
                || !(0.0..=1.0).contains(&r.get_ref().soiled)
                || r.get_ref()
                    .shade
                    .is_some_and(|v| !(0.0..=255.0).contains(&v))
            {
                return Err(self.err(Some(r.span()), "[reference] must lie on the ground plane with width_m > 0, soiled in [0, 1] and shade in [0, 255]".into()));
            }
        }
        let cam = s.camera.get_ref();
        if !matches!(cam.kind.as_str(), "uav" | "cctv" | "cobot")
            || !schemas::topics::is_valid_camera_name(&cam.name)
        {
            return Err(self.err(
                Some(s.camera.span()),
                "[camera] kind must be uav, cctv or cobot, and name letters, digits, '-' or '_'"
                    .into(),
            ));
        }
        if !(cam.hfov_deg > 5.0 && cam.hfov_deg < 150.0) || cam.position_m[2] <= 0.0 {
            return Err(self.err(Some(s.camera.span()), "[camera] needs hfov_deg in (5, 150) and a height position_m[2] > 0 above the ground".into()));
        }
        let classes = self.classes();
        let mut ids = std::collections::BTreeSet::new();
        for e in &s.entities {
            let span = Some(e.span());
            let e = e.get_ref();
            let Some(class) = classes.iter().find(|c| c.name == e.class) else {
                return Err(self.err(
                    span,
                    format!(
                        "entity {} has class {:?}, which is not among the classes ({})",
                        e.id,
                        e.class,
                        classes
                            .iter()
                            .map(|c| c.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                ));
            };
            if e.id == 0 || !ids.insert(e.id) {
                return Err(self.err(
                    span,
                    format!(
                        "entity id {} must be unique and > 0 (ids become track ids)",
                        e.id
                    ),
                ));
            }
            if e.path_m.is_empty() {
                return Err(self.err(
                    span,
                    format!("entity {} needs at least one point in path_m", e.id),
                ));
            }
            if let Some(p) = e.path_m.iter().find(|p| !on_ground(**p)) {
                return Err(self.err(
                    span,
                    format!(
                        "entity {} has a waypoint {p:?} off the ground plane {:?}",
                        e.id, s.ground.extent_m
                    ),
                ));
            }
            if e.path_m.len() > 1 && !(e.speed_m_s > 0.0 && e.speed_m_s <= max_speed(&class.kind)) {
                return Err(self.err(
                    span,
                    format!(
                        "entity {} ({}) moves at {} m/s; it must be in (0, {}] m/s",
                        e.id,
                        e.class,
                        e.speed_m_s,
                        max_speed(&class.kind)
                    ),
                ));
            }
            if let Some((i, _)) = e
                .pauses
                .iter()
                .find(|(i, t)| *i >= e.path_m.len() || *t < 0.0)
            {
                return Err(self.err(span, format!("entity {} pauses at waypoint {i}, which it does not have (or for a negative time)", e.id)));
            }
            let action_ok = e.action.is_empty()
                || matches!(
                    e.action.as_str(),
                    "walk" | "stand" | "bend" | "reach" | "lift"
                )
                || e.action
                    .strip_prefix("mocap:")
                    .is_some_and(crate::skeleton::has_clip);
            if !action_ok {
                return Err(self.err(span, format!("entity {} action {:?} is not walk, stand, bend, reach, lift or mocap:<clip> ({})", e.id, e.action, crate::skeleton::clip_names().join(", "))));
            }
        }
        for r in &s.relations {
            let span = Some(r.span());
            let r = r.get_ref();
            if !RELATIONS.contains(&r.relation.as_str()) || r.to_s <= r.from_s {
                return Err(self.err(
                    span,
                    format!(
                        "relation {:?} must be guiding, adjusting or filling with to_s > from_s",
                        r.relation
                    ),
                ));
            }
            for id in [r.subject, r.object] {
                if !ids.contains(&id) {
                    return Err(self.err(
                        span,
                        format!("relation names entity {id}, which does not exist"),
                    ));
                }
            }
        }
        Ok(())
    }
}

fn display(p: &Path) -> String {
    p.display().to_string()
}

/// 1-based line of a byte offset.
pub fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())]
        .bytes()
        .filter(|b| *b == b'\n')
        .count()
        + 1
}
