//! The replay engine: deterministic pipelines over archived sessions. This first part is
//! the ONNX Runtime binding every model runner shares: finding the runtime library the
//! set-up step placed in the checkout, with an error that names the fix when it is absent.

pub mod annotations;
pub mod detect;
pub mod engine;
pub mod localize;
pub mod onnx_model;
pub mod onnx_runtime;
mod overlay;
pub mod pipeline;
pub mod pose;
pub mod predict;
pub mod rectify;
pub mod registry;
pub mod relate;
mod stages;
pub mod track;
pub mod trajectory_model;
pub mod verify;
