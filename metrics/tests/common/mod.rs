//! Helpers for the metrics crate's tests: fixture paths, JSON, a seeded PRNG.
#![allow(dead_code)]

use std::path::PathBuf;

pub fn fixture(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures")
        .join(rel)
}

/// `../shared/reference/<rel>`. Panics when it is absent: tests that need it are marked
/// `#[ignore = "needs ../shared/reference"]` (reported as ignored where the data is
/// missing, run by `make test` with `--include-ignored` where it is present).
pub fn shared_reference(rel: &str) -> PathBuf {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/reference")
        .join(rel);
    assert!(
        p.exists(),
        "{} is absent: this test needs the shared reference data beside the checkout (../shared/reference); without it, run the tests without --include-ignored",
        p.display()
    );
    p
}

pub fn json(rel: &str) -> serde_json::Value {
    let p = fixture(rel);
    serde_json::from_str(&std::fs::read_to_string(&p).expect("fixture")).expect("fixture json")
}

pub fn close(got: f64, want: f64, tol: f64, what: &str) {
    assert!(
        (got - want).abs() <= tol,
        "{what}: got {got:.17}, reference {want:.17}"
    );
}

/// splitmix64: a tiny seeded generator, enough for random splits.
pub struct Rng(schemas::rng::SplitMix64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(schemas::rng::SplitMix64(seed))
    }
    pub fn next(&mut self) -> u64 {
        self.0.next_u64()
    }
    pub fn below(&mut self, n: usize) -> usize {
        self.0.below(n)
    }
    pub fn uniform(&mut self) -> f64 {
        self.0.uniform()
    }
    pub fn shuffle<T>(&mut self, v: &mut [T]) {
        for i in (1..v.len()).rev() {
            v.swap(i, self.below(i + 1));
        }
    }
}
