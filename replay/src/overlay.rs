//! What a reviewer sees in Foxglove: an image overlay per frame (boxes coloured by the worst
//! verdict their object takes part in, class, track id and score, the reference object's
//! anchor corners, each machine's hazard zone drawn on the ground through the inverse
//! homography) and a ground-plane scene (positions and zones in metres).

use crate::frame::FrameOutput;
use schemas::foxglove_types::{
    self as fg, points_annotation, Color, ImageAnnotations, PointsAnnotation, SceneEntity,
    SceneUpdate, TextAnnotation, Timestamp,
};
use schemas::geometry::{invert_towards, map_in_front};
use schemas::proto::{self, HazardLevel};
use std::collections::BTreeMap;

/// Points on a drawn zone circle.
const CIRCLE_POINTS: usize = 48;

fn timestamp(ns: u64) -> Timestamp {
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

fn rgba(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

/// Safe green, cautious amber, hazardous red; grey where no verdict concerns the object.
fn level_colour(level: Option<HazardLevel>) -> Color {
    match level {
        Some(HazardLevel::Safe) => rgba(0.1, 0.8, 0.2, 1.0),
        Some(HazardLevel::Cautious) => rgba(1.0, 0.65, 0.0, 1.0),
        Some(HazardLevel::Hazardous) => rgba(0.95, 0.1, 0.1, 1.0),
        _ => rgba(0.6, 0.6, 0.6, 1.0),
    }
}

/// The worst verdict level each track takes part in this frame.
fn worst_levels(out: &FrameOutput) -> BTreeMap<u32, HazardLevel> {
    let mut worst: BTreeMap<u32, HazardLevel> = BTreeMap::new();
    for v in &out.verdicts.verdicts {
        let level = HazardLevel::try_from(v.level).unwrap_or(HazardLevel::Unspecified);
        for id in [v.worker_track_id, v.machine_track_id] {
            let e = worst.entry(id).or_insert(level);
            if (level as i32) > (*e as i32) {
                *e = level;
            }
        }
    }
    worst
}

fn polygon(points: Vec<fg::Point2>, colour: Color, thickness: f64, ts: u64) -> PointsAnnotation {
    PointsAnnotation {
        timestamp: Some(timestamp(ts)),
        r#type: points_annotation::Type::LineLoop as i32,
        points,
        outline_color: Some(colour),
        thickness,
        ..Default::default()
    }
}

/// The frame's image overlay.
pub fn image_annotations(ts: u64, out: &FrameOutput) -> ImageAnnotations {
    let worst = worst_levels(out);
    let mut a = ImageAnnotations::default();
    for o in &out.objects.objects {
        let Some(b) = &o.r#box else { continue };
        let colour = if o.class_name == out.rectification.reference_object {
            rgba(0.2, 0.6, 1.0, 1.0)
        } else {
            level_colour(worst.get(&o.track_id).copied())
        };
        let corners = [
            (b.x, b.y),
            (b.x + b.width, b.y),
            (b.x + b.width, b.y + b.height),
            (b.x, b.y + b.height),
        ];
        let points = corners.iter().map(|&(x, y)| fg::Point2 { x, y }).collect();
        a.points.push(polygon(points, colour, 2.0, ts));
        a.texts.push(TextAnnotation {
            timestamp: Some(timestamp(ts)),
            position: Some(fg::Point2 {
                x: b.x,
                y: (b.y - 4.0).max(0.0),
            }),
            text: format!("{} #{} {:.2}", o.class_name, o.track_id, o.score),
            font_size: 14.0,
            text_color: Some(rgba(1.0, 1.0, 1.0, 1.0)),
            background_color: Some(colour),
            ..Default::default()
        });
    }
    let anchors: Vec<fg::Point2> = out
        .rectification
        .corners
        .iter()
        .map(|p| fg::Point2 { x: p.x, y: p.y })
        .collect();
    if anchors.len() == 4 {
        a.points
            .push(polygon(anchors, rgba(1.0, 0.9, 0.0, 1.0), 2.0, ts));
    }
    // Any object's contact point shows the ground; the image's bottom edge is a fallback.
    let ground_pixel = out
        .objects
        .objects
        .iter()
        .find_map(|o| o.ground_point.as_ref().map(|p| (p.x, p.y)))
        .unwrap_or((0.0, 1e4));
    if let Some(to_image) = out
        .homography
        .as_ref()
        .and_then(|h| invert_towards(h, ground_pixel))
    {
        for (centre, radius, level) in zones(out, &worst) {
            let ring: Vec<fg::Point2> = circle(centre, radius)
                .filter_map(|(x, y)| map_in_front(&to_image, x, y))
                .map(|(x, y)| fg::Point2 { x, y })
                .collect();
            if ring.len() >= 3 {
                a.points.push(polygon(ring, level_colour(level), 1.5, ts));
            }
        }
    }
    if let Some(k) = &out.keypoints {
        keypoints(&mut a, k, ts);
    }
    if !out.failure.is_empty() {
        a.texts.push(TextAnnotation {
            timestamp: Some(timestamp(ts)),
            position: Some(fg::Point2 { x: 8.0, y: 24.0 }),
            text: format!("frame failed: {}", out.failure),
            font_size: 18.0,
            text_color: Some(rgba(1.0, 1.0, 1.0, 1.0)),
            background_color: Some(rgba(0.95, 0.1, 0.1, 1.0)),
            ..Default::default()
        });
    }
    a
}

/// Each worker's visible keypoints as points (green; amber where the worker's keypoints
/// are not usable, with the reason beside its box).
fn keypoints(a: &mut ImageAnnotations, k: &proto::FrameKeypoints, ts: u64) {
    for w in &k.workers {
        let usable = w.reason.is_empty();
        let colour = if usable {
            rgba(0.1, 0.9, 0.3, 1.0)
        } else {
            rgba(1.0, 0.7, 0.0, 1.0)
        };
        let points: Vec<fg::Point2> = w
            .keypoints
            .iter()
            .zip(&w.scores)
            .filter(|(_, s)| **s >= 0.5)
            .map(|(p, _)| fg::Point2 { x: p.x, y: p.y })
            .collect();
        if !points.is_empty() {
            a.points.push(PointsAnnotation {
                timestamp: Some(timestamp(ts)),
                r#type: points_annotation::Type::Points as i32,
                points,
                outline_color: Some(colour),
                thickness: 4.0,
                ..Default::default()
            });
        }
        if let (false, Some(b)) = (usable, &w.r#box) {
            a.texts.push(TextAnnotation {
                timestamp: Some(timestamp(ts)),
                position: Some(fg::Point2 {
                    x: b.x,
                    y: b.y + b.height + 14.0,
                }),
                text: w.reason.clone(),
                font_size: 12.0,
                text_color: Some(rgba(0.0, 0.0, 0.0, 1.0)),
                background_color: Some(colour),
                ..Default::default()
            });
        }
    }
}

/// Each machine's hazard zone: its ground position, the zone radius, its worst level.
fn zones(
    out: &FrameOutput,
    worst: &BTreeMap<u32, HazardLevel>,
) -> Vec<((f64, f64), f64, Option<HazardLevel>)> {
    let mut radius: BTreeMap<u32, f64> = BTreeMap::new();
    for p in &out.proximities.pairs {
        radius.insert(p.machine_track_id, p.zone_radius_m);
    }
    out.objects
        .objects
        .iter()
        .filter_map(|o| {
            let r = radius.get(&o.track_id)?;
            let w = o.world_position.as_ref()?;
            Some(((w.x, w.y), *r, worst.get(&o.track_id).copied()))
        })
        .collect()
}

fn circle((cx, cy): (f64, f64), r: f64) -> impl Iterator<Item = (f64, f64)> {
    (0..CIRCLE_POINTS).map(move |i| {
        let a = i as f64 * std::f64::consts::TAU / CIRCLE_POINTS as f64;
        (cx + r * a.cos(), cy + r * a.sin())
    })
}

/// The frame's ground-plane scene: a cylinder per localized object, a ring per hazard zone.
pub fn scene_update(camera: &str, ts: u64, out: &FrameOutput) -> SceneUpdate {
    let worst = worst_levels(out);
    let mut e = SceneEntity {
        timestamp: Some(timestamp(ts)),
        frame_id: format!("ground/{camera}"),
        id: format!("{camera}/objects"),
        ..Default::default()
    };
    for o in &out.objects.objects {
        let Some(w) = &o.world_position else { continue };
        let colour = level_colour(worst.get(&o.track_id).copied());
        e.cylinders.push(fg::CylinderPrimitive {
            pose: Some(pose(w.x, w.y, 0.9)),
            size: Some(fg::Vector3 {
                x: 0.6,
                y: 0.6,
                z: 1.8,
            }),
            bottom_scale: 1.0,
            top_scale: 1.0,
            color: Some(colour),
        });
        e.texts.push(fg::TextPrimitive {
            pose: Some(pose(w.x, w.y, 2.2)),
            billboard: true,
            font_size: 14.0,
            scale_invariant: true,
            color: Some(colour),
            text: format!("{} #{}", o.class_name, o.track_id),
        });
    }
    for (centre, radius, level) in zones(out, &worst) {
        e.lines.push(fg::LinePrimitive {
            r#type: fg::line_primitive::Type::LineLoop as i32,
            pose: Some(pose(0.0, 0.0, 0.02)),
            thickness: 3.0,
            scale_invariant: true,
            points: circle(centre, radius)
                .map(|(x, y)| fg::Point3 { x, y, z: 0.0 })
                .collect(),
            color: Some(level_colour(level)),
            ..Default::default()
        });
    }
    SceneUpdate {
        entities: vec![e],
        ..Default::default()
    }
}

fn pose(x: f64, y: f64, z: f64) -> fg::Pose {
    fg::Pose {
        position: Some(fg::Vector3 { x, y, z }),
        orientation: Some(fg::Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }),
    }
}
