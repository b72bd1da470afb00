//! Exact ground truth of a frame: boxes from the same projected parts the renderer draws,
//! the true homography and reference corners, every worker–machine distance, relations,
//! poses, and the true roadmap level of each pair (with the true future for phase 1).

use crate::camera::CameraPose;
use crate::geometry::{self, flatten};
use crate::render::{self, Dust};
use crate::scenario::{ClassSpec, LoadedScenario};
use crate::world::{State, World};
use schemas::hazard::{self, PairFacts};
use schemas::proto::{self, rectification::Status, Box2D, FrameRef, Point2, Point3};

/// Prediction horizon and step for the phase-1 look-ahead (seed defaults).
pub const HORIZON_S: f64 = 5.28;
pub const STEP_S: f64 = 0.66;

/// One frame's ground truth, every message of the annotation layer.
pub struct FrameTruth {
    pub objects: proto::FrameObjects,
    pub rectification: Option<proto::Rectification>,
    pub proximities: proto::FrameProximities,
    pub relations: proto::FrameRelations,
    pub poses: proto::FramePoses,
    pub verdicts: proto::FrameVerdicts,
}

pub struct TruthContext<'a> {
    pub scenario: &'a LoadedScenario,
    pub classes: &'a [ClassSpec],
    pub world: &'a World,
    pub width: u32,
    pub height: u32,
    pub seed: u64,
}

fn class_of<'a>(classes: &'a [ClassSpec], name: &str) -> Option<(usize, &'a ClassSpec)> {
    classes.iter().enumerate().find(|(_, c)| c.name == name)
}

/// The image box of a set of 3D points, clipped to the image; None if not visible.
fn image_box(pose: &CameraPose, points: &[[f64; 3]], w: f64, h: f64) -> Option<(Box2D, f64)> {
    let mut px = Vec::with_capacity(points.len());
    for p in points {
        px.push(pose.project(*p)?);
    }
    let (mut x0, mut y0, mut x1, mut y1) = (
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    );
    for (u, v) in px {
        x0 = x0.min(u);
        y0 = y0.min(v);
        x1 = x1.max(u);
        y1 = y1.max(v);
    }
    let full = (x1 - x0) * (y1 - y0);
    let (cx0, cy0, cx1, cy1) = (x0.max(0.0), y0.max(0.0), x1.min(w), y1.min(h));
    if cx1 - cx0 < 2.0 || cy1 - cy0 < 2.0 {
        return None;
    }
    let visible = (cx1 - cx0) * (cy1 - cy0) / full.max(1e-9);
    Some((
        Box2D {
            x: cx0,
            y: cy0,
            width: cx1 - cx0,
            height: cy1 - cy0,
        },
        visible,
    ))
}

fn frame_ref(camera: &str, ts: u64, index: u32) -> FrameRef {
    FrameRef {
        camera: camera.to_string(),
        timestamp_ns: ts,
        frame_index: index,
    }
}

impl TruthContext<'_> {
    pub fn frame(
        &self,
        camera: &str,
        ts: u64,
        index: u32,
        t: f64,
        pose: &CameraPose,
        states: &[State],
    ) -> FrameTruth {
        let fr = frame_ref(camera, ts, index);
        let dust = render::dust_at(
            &self.scenario.scenario.effects,
            self.width,
            self.height,
            t,
            self.seed,
        );
        FrameTruth {
            objects: self.objects(&fr, pose, states, dust),
            rectification: self.rectification(&fr, pose),
            proximities: self.proximities(&fr, states),
            relations: self.relations(&fr, t, states),
            poses: self.poses(&fr, pose, states),
            verdicts: self.verdicts(&fr, t, states),
        }
    }

    fn objects(
        &self,
        fr: &FrameRef,
        pose: &CameraPose,
        states: &[State],
        dust: Option<Dust>,
    ) -> proto::FrameObjects {
        let (w, h) = (self.width as f64, self.height as f64);
        let mut objects = Vec::new();
        let footing = self
            .scenario
            .scenario
            .reference
            .as_ref()
            .map(|r| r.get_ref());
        if let Some(r) = footing {
            let corners = render::footing_corners(r);
            let pts: Vec<[f64; 3]> = corners.iter().map(|c| [c[0], c[1], 0.0]).collect();
            if let (Some((b, visible)), Some((id, _))) = (
                image_box(pose, &pts, w, h),
                class_of(self.classes, "footing"),
            ) {
                let seen = Seen {
                    b,
                    class: "footing",
                    class_id: id as u32,
                    track: 0,
                    pos: r.center_m,
                    visible,
                };
                objects.push(self.object(seen, pose, dust));
            }
        }
        for s in states {
            let pts: Vec<[f64; 3]> = render::parts(s)
                .iter()
                .flat_map(|p| p.extent_points())
                .collect();
            let Some((b, visible)) = image_box(pose, &pts, w, h) else {
                continue;
            };
            let Some((id, _)) = class_of(self.classes, &s.class) else {
                continue;
            };
            let seen = Seen {
                b,
                class: &s.class,
                class_id: id as u32,
                track: s.id,
                pos: s.position,
                visible,
            };
            objects.push(self.object(seen, pose, dust));
        }
        proto::FrameObjects {
            frame: Some(fr.clone()),
            objects,
        }
    }

    fn object(
        &self,
        seen: Seen<'_>,
        pose: &CameraPose,
        dust: Option<Dust>,
    ) -> proto::DetectedObject {
        let Seen {
            b,
            class,
            class_id,
            track,
            pos,
            visible,
        } = seen;
        let ground = pose
            .project([pos[0], pos[1], 0.0])
            .unwrap_or((f64::NAN, f64::NAN));
        // Mostly outside the image or hidden by dust: metrics may ignore it.
        let dusty = dust
            .map(|d| d.covers(b.x, b.y, b.width, b.height))
            .unwrap_or(0.0);
        proto::DetectedObject {
            r#box: Some(b),
            class_name: class.to_string(),
            class_id,
            score: 1.0,
            track_id: track,
            ground_point: Some(Point2 {
                x: ground.0,
                y: ground.1,
            }),
            world_position: Some(Point3 {
                x: pos[0],
                y: pos[1],
                z: 0.0,
            }),
            has_world_position: true,
            ignore: visible < 0.5 || dusty > 0.5,
        }
    }

    fn rectification(&self, fr: &FrameRef, pose: &CameraPose) -> Option<proto::Rectification> {
        let hi = pose.image_to_ground()?;
        let mut r = proto::Rectification {
            frame: Some(fr.clone()),
            status: Status::Ok as i32,
            image_to_ground: Some(proto::Homography { h: flatten(&hi) }),
            ..Default::default()
        };
        match self
            .scenario
            .scenario
            .reference
            .as_ref()
            .map(|r| r.get_ref())
        {
            Some(refo) => {
                r.reference_object = "footing".into();
                r.corners = render::footing_corners(refo)
                    .iter()
                    .filter_map(|c| pose.project([c[0], c[1], 0.0]))
                    .map(|(x, y)| Point2 { x, y })
                    .collect();
                let g = pose.ground_to_image();
                let (u, v) = geometry::map_point(&g, refo.center_m[0], refo.center_m[1]);
                r.metres_per_pixel = local_scale(&hi, u, v);
            }
            None => {
                r.status = Status::NoReference as i32;
                r.reason = "the scenario has no reference object".into();
                r.metres_per_pixel =
                    local_scale(&hi, self.width as f64 / 2.0, self.height as f64 / 2.0);
            }
        }
        Some(r)
    }

    fn pairs<'s>(&self, states: &'s [State]) -> Vec<(&'s State, &'s State, f64)> {
        let mut v = Vec::new();
        for w in states.iter().filter(|s| s.kind == "worker") {
            for m in states
                .iter()
                .filter(|s| s.kind == "machine" || s.kind == "robot")
            {
                let radius = class_of(self.classes, &m.class)
                    .map(|(_, c)| c.action_radius_m)
                    .unwrap_or(0.0);
                v.push((
                    w,
                    m,
                    radius + self.scenario.scenario.scenario.hazard_buffer_m,
                ));
            }
        }
        v
    }

    fn proximities(&self, fr: &FrameRef, states: &[State]) -> proto::FrameProximities {
        let pairs = self
            .pairs(states)
            .into_iter()
            .map(|(w, m, zone)| {
                let d = dist(w.position, m.position);
                proto::Proximity {
                    worker_track_id: w.id,
                    machine_track_id: m.id,
                    machine_class: m.class.clone(),
                    distance_m: d,
                    zone_radius_m: zone,
                    inside_zone: d <= zone,
                }
            })
            .collect();
        proto::FrameProximities {
            frame: Some(fr.clone()),
            pairs,
        }
    }

    fn relation_at(&self, t: f64, worker: u32, machine: u32) -> Option<&str> {
        self.scenario
            .scenario
            .relations
            .iter()
            .map(|r| r.get_ref())
            .find(|r| {
                t >= r.from_s
                    && t < r.to_s
                    && ((r.subject == worker && r.object == machine)
                        || (r.subject == machine && r.object == worker))
            })
            .map(|r| r.relation.as_str())
    }

    fn relations(&self, fr: &FrameRef, t: f64, states: &[State]) -> proto::FrameRelations {
        let classes: Vec<String> = ["guiding", "adjusting", "filling", "not-co-working"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let relations = self
            .pairs(states)
            .into_iter()
            .map(|(w, m, _)| {
                let rel = self.relation_at(t, w.id, m.id).unwrap_or("not-co-working");
                proto::Relation {
                    subject_track_id: w.id,
                    object_track_id: m.id,
                    relation: rel.to_string(),
                    p_coworking: if rel == "not-co-working" { 0.0 } else { 1.0 },
                    scores: classes
                        .iter()
                        .map(|c| if c == rel { 1.0 } else { 0.0 })
                        .collect(),
                    relation_classes: classes.clone(),
                }
            })
            .collect();
        proto::FrameRelations {
            frame: Some(fr.clone()),
            relations,
        }
    }

    fn poses(&self, fr: &FrameRef, pose: &CameraPose, states: &[State]) -> proto::FramePoses {
        let poses = states
            .iter()
            .filter_map(|s| {
                let j = s.joints.as_ref()?;
                let e = self.world.entities.iter().find(|e| e.spec.id == s.id)?;
                Some(proto::Pose {
                    track_id: s.id,
                    keypoints_2d: j
                        .iter()
                        .map(|p| {
                            pose.project(*p)
                                .map(|(x, y)| Point2 { x, y })
                                .unwrap_or(Point2 {
                                    x: f64::NAN,
                                    y: f64::NAN,
                                })
                        })
                        .collect(),
                    keypoint_scores: vec![1.0; 17],
                    joints_3d: j
                        .iter()
                        .map(|p| pose.to_camera(*p))
                        .map(|c| Point3 {
                            x: c[0],
                            y: c[1],
                            z: c[2],
                        })
                        .collect(),
                    action: if e.spec.action.is_empty() {
                        if s.speed > 0.0 {
                            "walk".into()
                        } else {
                            "stand".into()
                        }
                    } else {
                        e.spec.action.clone()
                    },
                })
            })
            .collect();
        proto::FramePoses {
            frame: Some(fr.clone()),
            poses,
        }
    }

    /// True verdicts: phase 1 with the true future positions over the horizon.
    fn verdicts(&self, fr: &FrameRef, t: f64, states: &[State]) -> proto::FrameVerdicts {
        let steps = (HORIZON_S / STEP_S).round() as usize;
        let futures: Vec<Vec<State>> = (1..=steps)
            .map(|k| self.world.at(t + k as f64 * STEP_S))
            .collect();
        let verdicts = self
            .pairs(states)
            .into_iter()
            .map(|(w, m, zone)| {
                let d = dist(w.position, m.position);
                let mut min_future: Option<f64> = None;
                let mut entry: Option<f64> = None;
                for (k, fut) in futures.iter().enumerate() {
                    let (Some(fw), Some(fm)) = (
                        fut.iter().find(|s| s.id == w.id),
                        fut.iter().find(|s| s.id == m.id),
                    ) else {
                        continue;
                    };
                    let fd = dist(fw.position, fm.position);
                    min_future = Some(min_future.map_or(fd, |v: f64| v.min(fd)));
                    if entry.is_none() && fd <= zone {
                        entry = Some((k + 1) as f64 * STEP_S);
                    }
                }
                let rel = self.relation_at(t, w.id, m.id);
                let force = force_check(w, m);
                hazard::decide(&PairFacts {
                    worker_track_id: w.id,
                    machine_track_id: m.id,
                    machine_class: m.class.clone(),
                    distance_m: d,
                    zone_radius_m: zone,
                    predicted_min_distance_m: min_future,
                    time_to_entry_s: entry,
                    p_coworking: Some(if rel.is_some() { 1.0 } else { 0.0 }),
                    force,
                    force_unknown: String::new(),
                })
            })
            .collect();
        proto::FrameVerdicts {
            frame: Some(fr.clone()),
            verdicts,
        }
    }
}

/// Phase 3 from the true pose and the robot arm's true tool speed.
fn force_check(worker: &State, machine: &State) -> Option<hazard::ForceCheck> {
    let (joints, arm) = (worker.joints.as_ref()?, machine.arm.as_ref()?);
    let tool = arm.points[2];
    let (region, _) = hazard::nearest_region(joints, tool);
    let r = hazard::region(region)?;
    Some(hazard::transient_contact(
        r,
        arm.tool_speed,
        arm.moving_mass_kg,
        arm.payload_kg,
    ))
}

pub fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Ground metres per image pixel around (u, v): the square root of the homography's local area scale.
fn local_scale(h: &geometry::Mat3, u: f64, v: f64) -> f64 {
    let p = geometry::map_point(h, u, v);
    let px = geometry::map_point(h, u + 1.0, v);
    let py = geometry::map_point(h, u, v + 1.0);
    let (ax, ay) = (px.0 - p.0, px.1 - p.1);
    let (bx, by) = (py.0 - p.0, py.1 - p.1);
    (ax * by - ay * bx).abs().sqrt()
}

/// What the camera sees of one entity in a frame: its box, class, track and where it
/// stands, and how much of it is in view.
struct Seen<'a> {
    b: Box2D,
    class: &'a str,
    class_id: u32,
    track: u32,
    pos: [f64; 2],
    visible: f64,
}
