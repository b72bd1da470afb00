//! `archive read` and `archive inspect`: a stored MCAP object read in place, by range
//! requests through the chunk cache, with the bytes fetched counted.

use crate::layout::{self, Kind};
use crate::ops::Archive;
use crate::remote::{self, ChunkCache, Fetched, McapIndex, RangeSource, StoreObject};
use crate::ArchiveError;

/// What `archive read` read.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ReadReport {
    pub sha256: String,
    pub topics: Vec<String>,
    pub messages: u64,
    pub message_bytes: u64,
    /// Read front to back, the object having no summary to seek by.
    pub streamed: bool,
    pub fetched: Fetched,
}

/// What `archive inspect` of a stored object says: read from its summary in place.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RemoteReport {
    pub store: String,
    pub key: String,
    pub sha256: String,
    pub file_bytes: u64,
    pub has_summary: bool,
    pub layer: Option<String>,
    pub message_count: u64,
    pub start_ns: u64,
    pub end_ns: u64,
    pub chunk_count: usize,
    pub topics: Vec<RemoteTopic>,
    pub metadata: Vec<String>,
    pub attachments: Vec<String>,
    pub fetched: Fetched,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct RemoteTopic {
    pub topic: String,
    pub schema: String,
    pub encoding: String,
    pub message_count: u64,
}

impl Archive {
    /// Counts the messages on `topics` (all when empty) of the object `id` names, reading
    /// only the chunks that hold them (or all of it, front to back, without a summary).
    pub fn read(&self, id: &str, topics: &[String]) -> Result<ReadReport, ArchiveError> {
        let (kind, sha) = self.catalog.resolve(id)?;
        let object = StoreObject::open(&self.store, kind, &sha, ChunkCache::from_env())?;
        let wanted: Vec<&str> = topics.iter().map(String::as_str).collect();
        let (mut messages, mut message_bytes) = (0u64, 0u64);
        let mut count = |_: &str, _: &mcap::records::MessageHeader, data: &[u8]| {
            messages += 1;
            message_bytes += data.len() as u64;
            Ok(true)
        };
        let index = McapIndex::open(&object)?;
        match &index {
            Some(index) => index.messages(&object, &wanted, &mut count)?,
            None => remote::stream_messages(&object, &wanted, &mut count)?,
        }
        Ok(ReadReport {
            sha256: sha,
            topics: topics.to_vec(),
            messages,
            message_bytes,
            streamed: index.is_none(),
            fetched: object.fetched(),
        })
    }

    /// The object `id` names, described from its summary alone (one suffix read).
    pub fn inspect(&self, id: &str) -> Result<RemoteReport, ArchiveError> {
        let (kind, sha) = self.catalog.resolve(id)?;
        if kind == Kind::Dir {
            return Err(ArchiveError::Other(format!(
                "{id} is a directory; `sitecap archive show {id}` gives its lineage"
            )));
        }
        let object = StoreObject::open(&self.store, kind, &sha, ChunkCache::from_env())?;
        let Some(index) = McapIndex::open(&object)? else {
            eprintln!(
                "{}: no summary; inspecting it means reading all of it: pull it and run `sitecap inspect`",
                object.name()
            );
            return Err(ArchiveError::Other(format!(
                "{}: no summary to read in place",
                object.name()
            )));
        };
        let layer = index
            .metadata(&object, schemas::layer::LAYER_RECORD)?
            .into_iter()
            .find_map(|m| m.get("layer").cloned());
        Ok(describe_summary(
            self.store.uri(),
            &index,
            &object,
            &sha,
            layer,
        ))
    }
}

fn describe_summary(
    store: String,
    index: &McapIndex,
    object: &StoreObject<'_>,
    sha: &str,
    layer: Option<String>,
) -> RemoteReport {
    let s = &index.summary;
    let stats = s.stats.as_ref();
    RemoteReport {
        store,
        key: layout::key(kind_of(layer.as_deref()), sha),
        sha256: sha.to_string(),
        file_bytes: index.size,
        has_summary: true,
        layer,
        message_count: stats.map(|st| st.message_count).unwrap_or(0),
        start_ns: stats.map(|st| st.message_start_time).unwrap_or(0),
        end_ns: stats.map(|st| st.message_end_time).unwrap_or(0),
        chunk_count: s.chunk_indexes.len(),
        topics: topics(s),
        metadata: s.metadata_indexes.iter().map(|m| m.name.clone()).collect(),
        attachments: s
            .attachment_indexes
            .iter()
            .map(|a| format!("{} ({}, {} bytes)", a.name, a.media_type, a.data_size))
            .collect(),
        fetched: object.fetched(),
    }
}

/// Every channel's topic, schema, encoding and message count, by topic.
fn topics(s: &mcap::Summary) -> Vec<RemoteTopic> {
    let counts = s
        .stats
        .as_ref()
        .map(|st| st.channel_message_counts.clone())
        .unwrap_or_default();
    let mut topics: Vec<RemoteTopic> = s
        .channels
        .values()
        .map(|c| RemoteTopic {
            topic: c.topic.clone(),
            schema: c
                .schema
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default(),
            encoding: c.message_encoding.clone(),
            message_count: counts.get(&c.id).copied().unwrap_or(0),
        })
        .collect();
    topics.sort_by(|a, b| a.topic.cmp(&b.topic));
    topics
}

/// The kind a layer record names; a file without one is read as a session.
fn kind_of(layer: Option<&str>) -> Kind {
    match layer {
        Some("annotations") => Kind::Annotations,
        Some("run") => Kind::Run,
        _ => Kind::Session,
    }
}
