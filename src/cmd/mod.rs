//! One module per subcommand.

pub mod annotate;
pub mod archive;
pub mod compare;
pub mod doctor;
pub mod export_video;
pub mod ingest;
pub mod inspect;
pub mod metrics;
pub mod models;
pub mod recover;
pub mod replay;
pub mod report;
pub mod signing;
pub mod simulate;
pub mod verify;
