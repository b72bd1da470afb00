//! The archive: where sitecap keeps sessions, annotation layers, runs and signed
//! metrics/compare/report directories for years, on a local directory or any
//! S3-compatible object store, through the `object_store` crate.
//!
//! - [`Store`]: the content-addressed store. Every object is named by its sha256 (a
//!   session's id is its sha256), is verified while it is uploaded and again when it
//!   arrives, becomes visible only when complete, and is never rewritten.
//! - [`Catalog`]: an SQLite index of a store, built only from what the stored files say
//!   (their `sitecap` metadata record, `/session/info`, `/gt/info`, `/run/info`, and the
//!   directories' manifests); [`Catalog::reindex`] rebuilds it from the store alone.
//! - [`remote`]: MCAP read in place by range requests: one suffix read for the footer and
//!   summary, then only the chunks a reader needs, with the bytes fetched counted and the
//!   chunks cached on disk.
//! - [`ops`]: each `sitecap archive` subcommand as a call on an opened [`ops::Archive`]
//!   with a typed result ([`inplace`] for the reads in place); [`render`] is their text.
//!
//! ```no_run
//! let store = archive::Store::init("s3://site-archive/sitecap")?;
//! for pushed in store.push(std::path::Path::new("out/demo/metrics"))? {
//!     println!("{} {}", pushed.sha256, if pushed.existed { "(already there)" } else { "" });
//! }
//! # Ok::<(), archive::ArchiveError>(())
//! ```

pub mod catalog;
pub mod check;
pub mod describe;
mod error;
pub mod inplace;
pub mod input;
pub mod layout;
pub mod ops;
pub mod output;
pub mod remote;
pub mod render;
mod s3_parts;
pub mod store;
pub mod uri;
pub mod utc;

pub use catalog::Catalog;
pub use error::ArchiveError;
pub use store::{Pushed, Store};
pub use uri::StoreUri;
