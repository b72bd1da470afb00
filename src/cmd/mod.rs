//! One module per subcommand.

pub mod annotate;
pub mod compare;
pub mod doctor;
pub mod export_video;
pub mod ingest;
pub mod inspect;
pub mod metrics;
pub mod metrics_layers;
pub mod pose_layers;
pub mod prediction;
pub mod recover;
pub mod replay;
pub mod report;
pub mod signing;
pub mod simulate;
pub mod verify;
