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
pub mod topics;
pub mod writer;

/// Generated prost types of package `sitecap`.
pub mod proto {
    #![allow(clippy::all, missing_docs)]
    include!(concat!(env!("OUT_DIR"), "/sitecap.rs"));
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
