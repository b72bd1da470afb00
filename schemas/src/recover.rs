//! `sitecap recover`: saves what a crashed writer left. Every record that was complete
//! before the damage — schemas, channels, metadata, attachments, and every message of every
//! complete chunk (or outside chunks) — is copied into a new, valid MCAP file. The broken
//! file is only read, never changed.

use crate::reader::{self, Flow, ScanError};
use mcap::records::Record;
use mcap::WriteOptions;
use serde::Serialize;
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::{self, BufWriter};
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[derive(Debug, Serialize)]
pub struct RecoverReport {
    pub input: String,
    pub output: String,
    pub messages_kept: u64,
    pub chunks_kept: u64,
    pub attachments_kept: u64,
    pub metadata_kept: u64,
    /// Bytes of the input that were read as complete records.
    pub bytes_kept: u64,
    /// Bytes from the first damaged record to the end of the input.
    pub bytes_lost: u64,
    /// What stopped the scan, if anything (None: the input was already complete).
    pub damage: Option<String>,
}

impl RecoverReport {
    /// What `sitecap recover` says on stderr: the damage, and what was kept and lost.
    pub fn summary(&self) -> String {
        let damage = match &self.damage {
            Some(d) => format!("damage {d}"),
            None => "the input was complete; copied as is".into(),
        };
        format!(
            "{damage}\nkept {} messages from {} complete chunks, {} attachments, {} metadata records ({} bytes); lost the last {} bytes",
            self.messages_kept,
            self.chunks_kept,
            self.attachments_kept,
            self.metadata_kept,
            self.bytes_kept,
            self.bytes_lost
        )
    }
}

#[derive(Debug, thiserror::Error)]
pub enum RecoverError {
    #[error("cannot open {path}: {source}")]
    Open { path: PathBuf, source: io::Error },
    #[error("{path} already exists; choose another --out (recover never overwrites)")]
    Exists { path: PathBuf },
    #[error("cannot write {path}: {source}")]
    Write { path: PathBuf, source: io::Error },
    #[error("MCAP error writing {path}: {source}")]
    Mcap {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("{path}: nothing can be recovered: {error}")]
    Unreadable { path: PathBuf, error: ScanError },
}

struct Copier<'w> {
    w: &'w mut mcap::Writer<BufWriter<File>>,
    schemas: BTreeMap<u16, Arc<mcap::Schema<'static>>>,
    channels: BTreeMap<u16, Arc<mcap::Channel<'static>>>,
    report: RecoverReport,
    /// Offset of the last chunk seen, so a chunk that then fails to open is not counted.
    last_chunk: Option<u64>,
}

impl Copier<'_> {
    fn visit(&mut self, pos: reader::RecordPos, rec: &Record<'_>) -> Result<(), mcap::McapError> {
        if pos.in_summary {
            return Ok(());
        }
        match rec {
            Record::Schema { header, data } => {
                self.schemas.entry(header.id).or_insert_with(|| {
                    Arc::new(mcap::Schema {
                        id: header.id,
                        name: header.name.clone(),
                        encoding: header.encoding.clone(),
                        data: Cow::Owned(data.to_vec()),
                    })
                });
            }
            Record::Channel(c) => {
                let schema = self.schemas.get(&c.schema_id).cloned();
                self.channels.entry(c.id).or_insert_with(|| {
                    Arc::new(mcap::Channel {
                        id: c.id,
                        topic: c.topic.clone(),
                        schema,
                        message_encoding: c.message_encoding.clone(),
                        metadata: c.metadata.clone(),
                    })
                });
            }
            Record::Message { header, data } => {
                self.write_message(header, data)?;
            }
            Record::Chunk { .. } => {
                self.report.chunks_kept += 1;
                self.last_chunk = Some(pos.offset);
            }
            Record::Attachment { header, data, .. } => {
                self.w.attach(&mcap::Attachment {
                    log_time: header.log_time,
                    create_time: header.create_time,
                    name: header.name.clone(),
                    media_type: header.media_type.clone(),
                    data: Cow::Borrowed(data),
                })?;
                self.report.attachments_kept += 1;
            }
            Record::Metadata(m) => {
                self.w.write_metadata(m)?;
                self.report.metadata_kept += 1;
            }
            _ => {}
        }
        Ok(())
    }

    fn write_message(
        &mut self,
        header: &mcap::records::MessageHeader,
        data: &[u8],
    ) -> Result<(), mcap::McapError> {
        let Some(channel) = self.channels.get(&header.channel_id).cloned() else {
            // A message whose channel record was lost cannot be described; it is counted
            // as lost rather than written without a topic.
            return Ok(());
        };
        // The reader hands over a chunk's messages only once the whole chunk has been read
        // and checked, so everything written here comes from a complete chunk.
        self.w.write(&mcap::Message {
            channel,
            sequence: header.sequence,
            log_time: header.log_time,
            publish_time: header.publish_time,
            data: Cow::Borrowed(data),
        })?;
        self.report.messages_kept += 1;
        Ok(())
    }
}

/// Copies every complete record of `input` into a new MCAP file at `output`.
pub fn recover(input: &Path, output: &Path) -> Result<RecoverReport, RecoverError> {
    let src = File::open(input).map_err(|source| RecoverError::Open {
        path: input.to_path_buf(),
        source,
    })?;
    let total = src.metadata().map(|m| m.len()).unwrap_or(0);
    if output.exists() {
        return Err(RecoverError::Exists {
            path: output.to_path_buf(),
        });
    }
    let tmp = output.with_extension("mcap.partial");
    let out = File::create(&tmp).map_err(|source| RecoverError::Write {
        path: tmp.clone(),
        source,
    })?;
    let result = copy_records(src, out, input, output, total);
    match result {
        Ok(report) => {
            let res = fs::hard_link(&tmp, output);
            let _ = fs::remove_file(&tmp);
            match res {
                Ok(()) => Ok(report),
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists => Err(RecoverError::Exists {
                    path: output.to_path_buf(),
                }),
                Err(source) => Err(RecoverError::Write {
                    path: output.to_path_buf(),
                    source,
                }),
            }
        }
        Err(e) => {
            let _ = fs::remove_file(&tmp);
            Err(e)
        }
    }
}

fn copy_records(
    src: File,
    out: File,
    input: &Path,
    output: &Path,
    total: u64,
) -> Result<RecoverReport, RecoverError> {
    let mcap_err = |source| RecoverError::Mcap {
        path: output.to_path_buf(),
        source,
    };
    let mut w = WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .library(format!("sitecap {} (recover)", crate::SITECAP_VERSION))
        .create(BufWriter::new(out))
        .map_err(mcap_err)?;
    let mut c = Copier {
        w: &mut w,
        schemas: BTreeMap::new(),
        channels: BTreeMap::new(),
        last_chunk: None,
        report: RecoverReport {
            input: input.display().to_string(),
            output: output.display().to_string(),
            messages_kept: 0,
            chunks_kept: 0,
            attachments_kept: 0,
            metadata_kept: 0,
            bytes_kept: 0,
            bytes_lost: 0,
            damage: None,
        },
    };
    let end = reader::scan(src, |pos, rec| c.visit(pos, rec).map(|_| Flow::Continue))
        .map_err(mcap_err)?;
    let last_chunk = c.last_chunk;
    let mut report = c.report;
    match end {
        Ok(e) => report.bytes_kept = e.bytes,
        Err(err) => {
            if err.offset < 8 && !err.is_truncation() {
                return Err(RecoverError::Unreadable {
                    path: input.to_path_buf(),
                    error: err,
                });
            }
            if last_chunk == Some(err.offset) && err.record == "Chunk" {
                report.chunks_kept -= 1;
            }
            report.bytes_kept = err.offset;
            report.bytes_lost = total.saturating_sub(err.offset);
            report.damage = Some(err.to_string());
        }
    }
    w.finish().map_err(mcap_err)?;
    let file = w
        .into_inner()
        .into_inner()
        .map_err(|e| RecoverError::Write {
            path: output.to_path_buf(),
            source: e.into_error(),
        })?;
    file.sync_all().map_err(|source| RecoverError::Write {
        path: output.to_path_buf(),
        source,
    })?;
    Ok(report)
}
