//! Localization and proximity: each object's ground contact point (the bottom centre of its
//! box) through the frame's image-to-ground homography to metres, and every worker–machine
//! distance with its hazard zone (the machine class's action radius plus the site's buffer).
//! Phase 1's verdict on those pairs is `schemas::hazard::decide_phase1`.

use schemas::geometry::{self, H3};
use schemas::proto::Proximity;

/// The ground contact pixel of a box (x, y, w, h): its bottom centre.
pub fn ground_contact(b: &[f64; 4]) -> (f64, f64) {
    (b[0] + b[2] / 2.0, b[1] + b[3])
}

/// A pixel mapped to ground metres, or None where the homography sends it to infinity (a
/// point on or beyond the horizon).
pub fn to_ground(h: &H3, (u, v): (f64, f64)) -> Option<(f64, f64)> {
    geometry::map_point(h, u, v)
}

/// What proximity needs of a localized object.
#[derive(Debug, Clone)]
pub struct Placed {
    pub track_id: u32,
    pub class_name: String,
    /// "worker", "machine", "robot", "reference" or "other" (from the site's classes).
    pub kind: String,
    pub action_radius_m: f64,
    pub position: (f64, f64),
}

/// Every worker–machine (or robot) pair, in (worker, machine) id order.
pub fn proximities(objects: &[Placed], buffer_m: f64) -> Vec<Proximity> {
    let mut out = Vec::new();
    for w in objects.iter().filter(|o| o.kind == "worker") {
        for m in objects
            .iter()
            .filter(|o| o.kind == "machine" || o.kind == "robot")
        {
            let d = ((w.position.0 - m.position.0).powi(2) + (w.position.1 - m.position.1).powi(2))
                .sqrt();
            let zone = m.action_radius_m + buffer_m;
            out.push(Proximity {
                worker_track_id: w.track_id,
                machine_track_id: m.track_id,
                machine_class: m.class_name.clone(),
                distance_m: d,
                zone_radius_m: zone,
                inside_zone: d <= zone,
            });
        }
    }
    out.sort_by_key(|p| (p.worker_track_id, p.machine_track_id));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn placed(id: u32, kind: &str, radius: f64, x: f64) -> Placed {
        Placed {
            track_id: id,
            class_name: kind.to_string(),
            kind: kind.to_string(),
            action_radius_m: radius,
            position: (x, 0.0),
        }
    }

    #[test]
    fn ground_points_go_through_the_homography() {
        let scale: H3 = [0.1, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 1.0];
        assert_eq!(ground_contact(&[10.0, 20.0, 4.0, 8.0]), (12.0, 28.0));
        assert_eq!(
            to_ground(&scale, (12.0, 28.0)),
            Some((1.2000000000000002, 2.8000000000000003))
        );
        let horizon: H3 = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, -10.0];
        assert_eq!(to_ground(&horizon, (5.0, 10.0)), None);
    }

    #[test]
    fn zones_are_the_action_radius_plus_the_buffer() {
        // Excavator 12.1 m + 1 m buffer: a worker 10 m away is inside, one 20 m away is safe.
        let objs = [
            placed(1, "worker", 2.0, 10.0),
            placed(2, "worker", 2.0, 20.0),
            placed(9, "machine", 12.1, 0.0),
            placed(5, "reference", 0.0, 3.0),
        ];
        let p = proximities(&objs, 1.0);
        assert_eq!(p.len(), 2, "the reference object is not a machine");
        assert!(p[0].inside_zone && !p[1].inside_zone);
        assert!((p[0].zone_radius_m - 13.1).abs() < 1e-12);
    }
}
