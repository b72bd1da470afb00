//! Accuracy metrics over run and annotation layers (design: "Metrics and reports").
//!
//! Every metric family accumulates a *state* that can be merged with another state of the
//! same family ([`state::Mergeable`]); evaluating a merged state gives exactly the number a
//! single pass over all the inputs gives, whatever the split. Sums use [`sum::ExactSum`]
//! (correctly rounded, order independent), and detection states keep per-detection match
//! flags, so "exactly" means bit for bit, not within a tolerance.
//!
//! Every state also serializes with serde (maps keyed by tuples as lists of pairs, see
//! [`state::pairs`]), so that a state can travel: the `scoring` crate's per-session states
//! are built from these and encode them with exact floats.

pub mod compare;
pub mod detection;
pub mod error;
pub mod geometry;
pub mod keypoints;
pub mod localization;
pub mod pose;
pub mod proximity;
pub mod relation;
pub mod report;
pub mod state;
pub mod sum;
pub mod trajectory;
pub mod verdict;

pub use error::{Error, Result};
pub use geometry::{iou, iou_with, AreaConvention};
pub use state::Mergeable;
