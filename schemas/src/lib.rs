//! The base every sitecap crate stands on: the protobuf domain messages (generated from
//! `proto/`), every topic name, the layer markers, and the MCAP helpers that write layers
//! atomically and read any valid MCAP file as a stream.

pub mod descriptor;
pub mod geometry;
pub mod hazard;
pub mod inspect;
pub mod layer;
pub mod reader;
pub mod recover;
pub mod rng;
mod sink;
pub mod skeleton;
pub mod topics;
pub mod writer;

pub use sink::create_file;

/// Generated prost types of package `sitecap`.
pub mod proto {
    #![allow(clippy::all, missing_docs)]
    include!(concat!(env!("OUT_DIR"), "/sitecap.rs"));
}

impl proto::DetectedObject {
    /// An object of `class` with track id `track_id`, box `[x, y, w, h]` (pixels) and
    /// `score`, nothing else set.
    ///
    /// ```
    /// let o = schemas::proto::DetectedObject::boxed("worker", 3, [1.0, 2.0, 3.0, 4.0], 0.5);
    /// assert_eq!(o.r#box.map(|b| b.height), Some(4.0));
    /// ```
    pub fn boxed(class: &str, track_id: u32, [x, y, width, height]: [f64; 4], score: f64) -> Self {
        proto::DetectedObject {
            class_name: class.into(),
            track_id,
            score,
            r#box: Some(proto::Box2D {
                x,
                y,
                width,
                height,
            }),
            ..Default::default()
        }
    }
}

/// Foxglove's well-known schemas, re-exported so that every crate uses the same types.
pub mod foxglove_types {
    pub use foxglove::schemas::{
        line_primitive, points_annotation, CameraCalibration, Color, CompressedImage,
        CompressedVideo, CylinderPrimitive, ImageAnnotations, LinePrimitive, Point2, Point3,
        PointsAnnotation, Pose, Quaternion, SceneEntity, SceneUpdate, TextAnnotation,
        TextPrimitive, Timestamp, Vector3,
    };
    pub use foxglove::Encode;
}

/// sitecap's version, recorded in every file it writes.
pub const SITECAP_VERSION: &str = env!("CARGO_PKG_VERSION");
