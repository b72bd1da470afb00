//! One module per subcommand.

pub mod annotate;
pub mod doctor;
pub mod ingest;
pub mod inspect;
pub mod metrics;
pub mod metrics_layers;
pub mod recover;
pub mod replay;
pub mod simulate;
