//! Mergeable metric states: per-frame, per-session or per-machine partial results that
//! reduce exactly to the single-pass result.

use crate::Result;

pub trait Mergeable: Sized {
    /// Folds `other` into `self`. Fails when the two were built with different parameters
    /// or hold the same key (the same image, frame or pair) twice.
    fn merge(&mut self, other: Self) -> Result<()>;
}

/// Merges a list of states (e.g. one per session) into one.
pub fn merge_all<S: Mergeable + Default>(states: impl IntoIterator<Item = S>) -> Result<S> {
    let mut acc = S::default();
    for s in states {
        acc.merge(s)?;
    }
    Ok(acc)
}

/// Serde helper for maps with tuple keys (which JSON cannot use as object keys): the map is
/// written as a list of `[key, value]` pairs, in key order, and read back from one.
pub mod pairs {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};
    use std::collections::BTreeMap;

    pub fn serialize<K: Serialize, V: Serialize, S: Serializer>(
        map: &BTreeMap<K, V>,
        s: S,
    ) -> std::result::Result<S::Ok, S::Error> {
        s.collect_seq(map.iter())
    }

    pub fn deserialize<'de, K, V, D>(d: D) -> std::result::Result<BTreeMap<K, V>, D::Error>
    where
        K: Deserialize<'de> + Ord,
        V: Deserialize<'de>,
        D: Deserializer<'de>,
    {
        Ok(Vec::<(K, V)>::deserialize(d)?.into_iter().collect())
    }
}
