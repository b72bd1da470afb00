//! The annotation layer: ground truth that refers to a session id. Importers for COCO,
//! YOLO, MOT, ETH/UCY, CVAT, relations and poses arrive with the annotation issue; what is
//! here now is the layer's identity, which `inspect` and later `metrics` rely on.

use schemas::layer::{layer_record, Layer};
use std::collections::BTreeMap;

/// The metadata entries that mark an annotation layer for `session_id`.
pub fn layer_entries(session_id: &str, name: &str) -> BTreeMap<String, String> {
    layer_record(
        Layer::Annotations,
        &[
            ("session_id", session_id.to_string()),
            ("name", name.to_string()),
        ],
    )
}

#[cfg(test)]
mod tests {
    #[test]
    fn annotation_layer_names_its_session() {
        let m = super::layer_entries("abc", "gt");
        assert_eq!(m.get("layer").map(String::as_str), Some("annotations"));
        assert_eq!(m.get("session_id").map(String::as_str), Some("abc"));
    }
}
