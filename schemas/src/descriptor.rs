//! Protobuf schemas for MCAP: each channel's schema is the FileDescriptorSet of the file
//! that defines its message plus that file's imports, which is what Foxglove and the
//! `mcap-protobuf-support` decoder expect.

use prost::Message;
use prost_types::{FileDescriptorProto, FileDescriptorSet};
use std::collections::HashSet;

static DESCRIPTOR_BYTES: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/sitecap_descriptor.bin"));

#[derive(Debug, thiserror::Error)]
pub enum DescriptorError {
    #[error("no protobuf message named {0} in sitecap's schemas")]
    UnknownMessage(String),
    #[error("sitecap's compiled descriptor set is corrupt: {0}")]
    Corrupt(#[from] prost::DecodeError),
}

/// A message type that has a schema in sitecap's descriptor set.
pub trait NamedMessage: Message + Default {
    /// Fully qualified protobuf name, e.g. `sitecap.FrameObjects`.
    const FULL_NAME: &'static str;
}

macro_rules! named {
    ($($t:ident),* $(,)?) => {
        $(impl NamedMessage for crate::proto::$t {
            const FULL_NAME: &'static str = concat!("sitecap.", stringify!($t));
        })*
    };
}

named!(
    SessionInfo,
    SessionSources,
    RobotState,
    FrameObjects,
    Rectification,
    FrameProximities,
    FrameTrajectories,
    FrameRelations,
    FramePoses,
    FrameKeypoints,
    FrameVerdicts,
    AnnotationInfo,
    RunInfo,
    FrameFailure,
    RecordingGap,
);

fn all_files() -> Result<Vec<FileDescriptorProto>, DescriptorError> {
    Ok(FileDescriptorSet::decode(DESCRIPTOR_BYTES)?.file)
}

/// Encoded FileDescriptorSet holding the file that defines `full_name` and its imports,
/// dependencies first.
pub fn schema_for(full_name: &str) -> Result<Vec<u8>, DescriptorError> {
    let files = all_files()?;
    let (package, message) = full_name
        .rsplit_once('.')
        .ok_or_else(|| DescriptorError::UnknownMessage(full_name.into()))?;
    let home = files
        .iter()
        .find(|f| f.package() == package && f.message_type.iter().any(|m| m.name() == message))
        .ok_or_else(|| DescriptorError::UnknownMessage(full_name.into()))?;
    let mut ordered = Vec::new();
    let mut seen = HashSet::new();
    push_with_deps(home, &files, &mut seen, &mut ordered);
    Ok(FileDescriptorSet { file: ordered }.encode_to_vec())
}

fn push_with_deps(
    file: &FileDescriptorProto,
    all: &[FileDescriptorProto],
    seen: &mut HashSet<String>,
    out: &mut Vec<FileDescriptorProto>,
) {
    if !seen.insert(file.name().to_string()) {
        return;
    }
    for dep in &file.dependency {
        if let Some(d) = all.iter().find(|f| f.name() == dep) {
            push_with_deps(d, all, seen, out);
        }
    }
    out.push(file.clone());
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::proto;

    #[test]
    fn schema_holds_the_message_and_its_imports() {
        let bytes = schema_for(proto::FrameObjects::FULL_NAME).expect("schema");
        let set = FileDescriptorSet::decode(bytes.as_slice()).expect("decodes");
        let names: Vec<&str> = set.file.iter().map(|f| f.name()).collect();
        assert_eq!(names, vec!["sitecap/common.proto", "sitecap/objects.proto"]);
    }

    #[test]
    fn every_named_message_has_a_schema() {
        for name in [
            proto::SessionInfo::FULL_NAME,
            proto::RunInfo::FULL_NAME,
            proto::FrameVerdicts::FULL_NAME,
            proto::FramePoses::FULL_NAME,
        ] {
            assert!(schema_for(name).is_ok(), "{name}");
        }
        assert!(matches!(
            schema_for("sitecap.Nope"),
            Err(DescriptorError::UnknownMessage(_))
        ));
    }
}
