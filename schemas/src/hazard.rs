//! The hazard roadmap's rules (DESIGN.md, seed Figure 1.5), shared by everything that
//! decides a level: the simulator's ground truth and replay's verdict stage. A pipeline with
//! proximity alone is judged by [`decide_phase1`]; one with prediction, relation or pose by
//! [`decide_with`].
//!
//! Phase 1, proximity: outside the machine's zone (action radius + buffer) is safe, unless the
//! worker is predicted to enter it within the horizon (then cautious). Phase 2, relation:
//! inside the zone and not co-working is hazardous. Phase 3, pose and force: co-working
//! beside a robot whose moving part could strike the nearest body region faster than
//! ISO/TS 15066 permits is hazardous; otherwise cautious.

use crate::proto::{HazardLevel, Verdict};
use serde::Deserialize;
use std::sync::OnceLock;

/// One body region of ISO/TS 15066 Annex A.
#[derive(Debug, Clone, Deserialize)]
pub struct BodyRegion {
    pub name: String,
    pub quasi_static_force_n: f64,
    pub spring_constant_n_per_mm: f64,
    pub effective_mass_kg: f64,
}

#[derive(Deserialize)]
struct Table {
    region: Vec<BodyRegion>,
}

/// The body-region table, from `data/iso_ts_15066_body_regions.toml` (which cites its source).
pub fn body_regions() -> &'static [BodyRegion] {
    static T: OnceLock<Vec<BodyRegion>> = OnceLock::new();
    T.get_or_init(|| {
        toml::from_str::<Table>(include_str!("../data/iso_ts_15066_body_regions.toml"))
            .map(|t| t.region)
            .unwrap_or_default()
    })
}

pub fn region(name: &str) -> Option<&'static BodyRegion> {
    body_regions().iter().find(|r| r.name == name)
}

/// Outcome of the transient-contact check for one body region.
#[derive(Debug, Clone, PartialEq)]
pub struct ForceCheck {
    pub region: String,
    /// Force the moving part would exert at its current speed, N.
    pub force_n: f64,
    /// Permissible transient force, N (twice the quasi-static limit).
    pub limit_n: f64,
    /// Highest permissible speed for this region, m/s.
    pub v_max_m_s: f64,
}

/// ISO/TS 15066 Annex A transient contact: reduced mass mu = (1/m_H + 1/m_R)^-1 with
/// m_R = half the robot's moving mass plus payload; F = v sqrt(mu k); v_max = F_T / sqrt(mu k).
pub fn transient_contact(
    region: &BodyRegion,
    speed_m_s: f64,
    moving_mass_kg: f64,
    payload_kg: f64,
) -> ForceCheck {
    let m_r = moving_mass_kg / 2.0 + payload_kg;
    let mu = 1.0 / (1.0 / region.effective_mass_kg + 1.0 / m_r);
    let k = region.spring_constant_n_per_mm * 1000.0;
    let limit_n = 2.0 * region.quasi_static_force_n;
    let root = (mu * k).sqrt();
    ForceCheck {
        region: region.name.clone(),
        force_n: speed_m_s * root,
        limit_n,
        v_max_m_s: limit_n / root,
    }
}

/// Human3.6M joint segments and the body region each one stands for.
const SEGMENTS: [(usize, usize, &str); 15] = [
    (9, 10, "skull/forehead"),
    (8, 9, "neck"),
    (8, 11, "back/shoulders"),
    (8, 14, "back/shoulders"),
    (7, 8, "chest"),
    (0, 7, "abdomen"),
    (1, 4, "pelvis"),
    (11, 12, "upper arm/elbow"),
    (14, 15, "upper arm/elbow"),
    (12, 13, "lower arm/wrist"),
    (15, 16, "lower arm/wrist"),
    (1, 2, "thigh/knee"),
    (4, 5, "thigh/knee"),
    (2, 3, "lower leg"),
    (5, 6, "lower leg"),
];

fn segment_distance(p: [f64; 3], a: [f64; 3], b: [f64; 3]) -> f64 {
    let ab = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let ap = [p[0] - a[0], p[1] - a[1], p[2] - a[2]];
    let len2 = ab.iter().map(|v| v * v).sum::<f64>();
    let t = if len2 > 0.0 {
        (ab.iter().zip(&ap).map(|(x, y)| x * y).sum::<f64>() / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let q = [a[0] + t * ab[0], a[1] + t * ab[1], a[2] + t * ab[2]];
    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
}

/// The body region nearest to `point`, and its distance (metres), from 17 joints.
pub fn nearest_region(joints: &[[f64; 3]; 17], point: [f64; 3]) -> (&'static str, f64) {
    let mut best = ("pelvis", f64::INFINITY);
    for (a, b, name) in SEGMENTS {
        let d = segment_distance(point, joints[a], joints[b]);
        if d < best.1 {
            best = (name, d);
        }
    }
    // The hands are their own region: 10 cm on from the wrist along the forearm.
    for (elbow, wrist) in [(12, 13), (15, 16)] {
        let (e, w) = (joints[elbow], joints[wrist]);
        let dir = [w[0] - e[0], w[1] - e[1], w[2] - e[2]];
        let len = dir.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-9);
        let tip = [
            w[0] + 0.1 * dir[0] / len,
            w[1] + 0.1 * dir[1] / len,
            w[2] + 0.1 * dir[2] / len,
        ];
        let d = segment_distance(point, w, tip);
        if d < best.1 {
            best = ("hand/finger", d);
        }
    }
    best
}

/// What a verdict is decided from.
#[derive(Debug, Clone, Default)]
pub struct PairFacts {
    pub worker_track_id: u32,
    pub machine_track_id: u32,
    pub machine_class: String,
    pub distance_m: f64,
    pub zone_radius_m: f64,
    /// Minimum predicted distance over the horizon and seconds until the zone is entered
    /// (None: no prediction, or never entered).
    pub predicted_min_distance_m: Option<f64>,
    pub time_to_entry_s: Option<f64>,
    /// Probability that the pair is co-working (None: unknown).
    pub p_coworking: Option<f64>,
    /// Phase 3: the force check, when the robot's parameters and the worker's pose are known.
    pub force: Option<ForceCheck>,
    /// Why `force` is unknown, for the verdict's reason (empty: the general reason).
    pub force_unknown: String,
}

/// Co-working threshold on p(co-working).
pub const COWORKING_THRESHOLD: f64 = 0.5;

/// The roadmap's verdict for one pair, at the default co-working threshold.
pub fn decide(f: &PairFacts) -> Verdict {
    decide_with(f, COWORKING_THRESHOLD)
}

/// What every verdict of a pair says whatever its phase: the pair, its distance and zone,
/// and -1 for each prediction, relation or force input it was not given.
fn verdict_of(f: &PairFacts) -> Verdict {
    Verdict {
        worker_track_id: f.worker_track_id,
        machine_track_id: f.machine_track_id,
        machine_class: f.machine_class.clone(),
        distance_m: f.distance_m,
        zone_radius_m: f.zone_radius_m,
        predicted_min_distance_m: f.predicted_min_distance_m.unwrap_or(-1.0),
        time_to_entry_s: f.time_to_entry_s.unwrap_or(-1.0),
        p_coworking: f.p_coworking.unwrap_or(-1.0),
        ..Default::default()
    }
}

/// Phase 1 alone, for a pipeline with no predict, relate or pose stage: inside the zone
/// (distance at most the zone radius) is cautious, outside is safe, and the reason gives the
/// distance to the machine.
///
/// ```
/// use schemas::hazard::{decide_phase1, PairFacts};
/// use schemas::proto::HazardLevel;
/// let f = PairFacts { machine_class: "excavator".into(), distance_m: 3.0, zone_radius_m: 13.1, ..Default::default() };
/// let v = decide_phase1(&f);
/// assert_eq!((v.level, v.phase), (HazardLevel::Cautious as i32, 1));
/// assert_eq!(v.reason, "3.00 m from the excavator, inside its 13.1 m zone");
/// ```
pub fn decide_phase1(f: &PairFacts) -> Verdict {
    let (level, side) = if f.distance_m <= f.zone_radius_m {
        (HazardLevel::Cautious, "inside")
    } else {
        (HazardLevel::Safe, "outside")
    };
    Verdict {
        level: level as i32,
        phase: 1,
        reason: format!(
            "{:.2} m from the {}, {side} its {:.1} m zone",
            f.distance_m, f.machine_class, f.zone_radius_m
        ),
        ..verdict_of(f)
    }
}

/// The roadmap's verdict for one pair: co-working when p(co-working) >= `coworking`.
pub fn decide_with(f: &PairFacts, coworking: f64) -> Verdict {
    let mut v = verdict_of(f);
    let set = |v: &mut Verdict, level: HazardLevel, phase: u32, reason: String| {
        v.level = level as i32;
        v.phase = phase;
        v.reason = reason;
    };
    if f.distance_m > f.zone_radius_m {
        match f.time_to_entry_s {
            Some(t) => set(
                &mut v,
                HazardLevel::Cautious,
                1,
                format!(
                    "outside the {:.1} m zone, predicted to enter in {t:.2} s",
                    f.zone_radius_m
                ),
            ),
            None => set(
                &mut v,
                HazardLevel::Safe,
                1,
                format!("outside the {:.1} m zone", f.zone_radius_m),
            ),
        }
        return v;
    }
    match f.p_coworking {
        None => {
            set(
                &mut v,
                HazardLevel::Cautious,
                2,
                "inside the zone; relation unknown".into(),
            );
            return v;
        }
        Some(p) if p < coworking => {
            set(
                &mut v,
                HazardLevel::Hazardous,
                2,
                format!(
                    "inside the {:.1} m zone and not co-working (p = {p:.2})",
                    f.zone_radius_m
                ),
            );
            return v;
        }
        Some(_) => {}
    }
    match &f.force {
        None => {
            let why = if f.force_unknown.is_empty() {
                "no robot parameters or pose"
            } else {
                f.force_unknown.as_str()
            };
            set(
                &mut v,
                HazardLevel::Cautious,
                3,
                format!("co-working inside the zone; contact force unknown ({why})"),
            )
        }
        Some(c) => {
            v.body_region = c.region.clone();
            v.force_n = c.force_n;
            v.force_limit_n = c.limit_n;
            if c.force_n > c.limit_n {
                set(&mut v, HazardLevel::Hazardous, 3, format!("co-working, but a strike on the {} would exert {:.0} N > {:.0} N permitted", c.region, c.force_n, c.limit_n));
            } else {
                set(
                    &mut v,
                    HazardLevel::Cautious,
                    3,
                    format!(
                        "co-working; a strike on the {} would exert {:.0} N <= {:.0} N permitted",
                        c.region, c.force_n, c.limit_n
                    ),
                );
            }
        }
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_holds_the_design_examples() {
        let back = region("back/shoulders").expect("back");
        assert_eq!(
            (
                back.quasi_static_force_n,
                back.spring_constant_n_per_mm,
                back.effective_mass_kg
            ),
            (210.0, 35.0, 40.0)
        );
        let skull = region("skull/forehead").expect("skull");
        assert_eq!(
            (
                skull.quasi_static_force_n,
                skull.spring_constant_n_per_mm,
                skull.effective_mass_kg
            ),
            (130.0, 150.0, 4.4)
        );
        assert_eq!(body_regions().len(), 12);
    }

    #[test]
    fn transient_speed_limit_follows_annex_a() {
        // Back, 20 kg moving mass, no payload: m_R = 10, mu = 8, k = 35000 N/m.
        let c = transient_contact(region("back/shoulders").expect("back"), 1.0, 20.0, 0.0);
        let mu: f64 = 1.0 / (1.0 / 40.0 + 1.0 / 10.0);
        assert!((mu - 8.0).abs() < 1e-12);
        assert!((c.v_max_m_s - 420.0 / (8.0f64 * 35_000.0).sqrt()).abs() < 1e-12);
        assert!((c.force_n - (8.0f64 * 35_000.0).sqrt()).abs() < 1e-9);
        assert_eq!(c.limit_n, 420.0);
    }

    fn facts(distance: f64) -> PairFacts {
        PairFacts {
            distance_m: distance,
            zone_radius_m: 6.8,
            ..Default::default()
        }
    }

    #[test]
    fn the_three_phases() {
        assert_eq!(decide(&facts(10.0)).level, HazardLevel::Safe as i32);
        let mut f = facts(10.0);
        f.time_to_entry_s = Some(2.0);
        assert_eq!(
            (decide(&f).level, decide(&f).phase),
            (HazardLevel::Cautious as i32, 1)
        );
        let mut f = facts(3.0);
        f.p_coworking = Some(0.1);
        assert_eq!(
            (decide(&f).level, decide(&f).phase),
            (HazardLevel::Hazardous as i32, 2)
        );
        f.p_coworking = Some(0.9);
        assert_eq!(
            (decide(&f).level, decide(&f).phase),
            (HazardLevel::Cautious as i32, 3)
        );
        f.force = Some(ForceCheck {
            region: "chest".into(),
            force_n: 400.0,
            limit_n: 280.0,
            v_max_m_s: 0.5,
        });
        let v = decide(&f);
        assert_eq!(
            (v.level, v.phase, v.body_region.as_str()),
            (HazardLevel::Hazardous as i32, 3, "chest")
        );
    }

    #[test]
    fn phase_one_alone_names_the_distance_and_the_side() {
        let mut f = facts(6.8);
        f.machine_class = "excavator".into();
        let v = decide_phase1(&f);
        assert_eq!((v.level, v.phase), (HazardLevel::Cautious as i32, 1));
        assert_eq!(v.reason, "6.80 m from the excavator, inside its 6.8 m zone");
        assert_eq!((v.predicted_min_distance_m, v.p_coworking), (-1.0, -1.0));
        f.distance_m = 20.0;
        let v = decide_phase1(&f);
        assert_eq!(v.level, HazardLevel::Safe as i32);
        assert_eq!(
            v.reason,
            "20.00 m from the excavator, outside its 6.8 m zone"
        );
    }

    #[test]
    fn nearest_region_of_a_standing_body() {
        let mut j = [[0.0; 3]; 17];
        let heights = [
            0.95, 0.95, 0.5, 0.08, 0.95, 0.5, 0.08, 1.2, 1.45, 1.55, 1.72, 1.41, 1.13, 0.88, 1.41,
            1.13, 0.88,
        ];
        for (k, h) in heights.iter().enumerate() {
            let y = match k {
                1..=3 => -0.13,
                4..=6 => 0.13,
                11..=13 => 0.18,
                14..=16 => -0.18,
                _ => 0.0,
            };
            j[k] = [0.0, y, *h];
        }
        assert_eq!(nearest_region(&j, [0.3, 0.0, 1.7]).0, "skull/forehead");
        assert_eq!(nearest_region(&j, [0.3, -0.13, 0.3]).0, "lower leg");
        assert_eq!(nearest_region(&j, [0.0, 0.2, 0.84]).0, "hand/finger");
    }
}
