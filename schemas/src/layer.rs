//! The three layers of the data model and how a file says which one it is: an MCAP
//! metadata record named [`LAYER_RECORD`] whose `layer` key is one of [`Layer`]'s names.

use std::collections::BTreeMap;

/// Name of the metadata record that marks a sitecap file.
pub const LAYER_RECORD: &str = "sitecap";
/// Version of the file conventions; bumped only for additive changes that readers may check.
pub const FORMAT_VERSION: &str = "1";

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Layer {
    Session,
    Annotations,
    Run,
    /// A valid MCAP file that sitecap did not write.
    Foreign,
}

impl Layer {
    pub fn as_str(self) -> &'static str {
        match self {
            Layer::Session => "session",
            Layer::Annotations => "annotations",
            Layer::Run => "run",
            Layer::Foreign => "foreign",
        }
    }

    pub fn parse(s: &str) -> Option<Layer> {
        match s {
            "session" => Some(Layer::Session),
            "annotations" => Some(Layer::Annotations),
            "run" => Some(Layer::Run),
            _ => None,
        }
    }
}

/// The entries of a layer record: layer, format version and sitecap version, plus the
/// layer's own keys (`session_id` for derived layers, for instance).
pub fn layer_record(layer: Layer, extra: &[(&str, String)]) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    m.insert("layer".into(), layer.as_str().into());
    m.insert("format_version".into(), FORMAT_VERSION.into());
    m.insert("sitecap_version".into(), crate::SITECAP_VERSION.into());
    for (k, v) in extra {
        m.insert((*k).into(), v.clone());
    }
    m
}
