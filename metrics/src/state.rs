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
