//! Exact floating-point summation (Shewchuk's partials, as in Python's `math.fsum`).
//!
//! A plain running `f64` sum depends on the order of the additions, so a metric summed over
//! two halves and merged would differ in the last bits from one pass. The partials here hold
//! the exact sum of everything added; [`ExactSum::value`] rounds it once, correctly, so the
//! result is the same for every order and every split.

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ExactSum {
    partials: Vec<f64>,
}

impl ExactSum {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a finite value (callers validate; an infinity would poison the partials).
    pub fn add(&mut self, mut x: f64) {
        let mut kept = 0;
        for j in 0..self.partials.len() {
            let mut y = self.partials[j];
            if x.abs() < y.abs() {
                std::mem::swap(&mut x, &mut y);
            }
            let hi = x + y;
            let lo = y - (hi - x);
            if lo != 0.0 {
                self.partials[kept] = lo;
                kept += 1;
            }
            x = hi;
        }
        self.partials.truncate(kept);
        self.partials.push(x);
    }

    pub fn merge(&mut self, other: &ExactSum) {
        for &p in &other.partials {
            self.add(p);
        }
    }

    /// The correctly rounded sum.
    pub fn value(&self) -> f64 {
        let p = &self.partials;
        let Some(&last) = p.last() else {
            return 0.0;
        };
        let mut n = p.len() - 1;
        let mut hi = last;
        let mut lo = 0.0;
        while n > 0 {
            n -= 1;
            let x = hi;
            let y = p[n];
            hi = x + y;
            lo = y - (hi - x);
            if lo != 0.0 {
                break;
            }
        }
        // Round half to even across the partials that were not folded in.
        if n > 0 && ((lo < 0.0 && p[n - 1] < 0.0) || (lo > 0.0 && p[n - 1] > 0.0)) {
            let y = lo * 2.0;
            let x = hi + y;
            if y == x - hi {
                hi = x;
            }
        }
        hi
    }
}

/// An exact sum with a count: the state of every "mean of something" metric.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Mean {
    pub sum: ExactSum,
    pub count: u64,
}

impl Mean {
    pub fn add(&mut self, x: f64) {
        self.sum.add(x);
        self.count += 1;
    }

    pub fn merge(&mut self, other: &Mean) {
        self.sum.merge(&other.sum);
        self.count += other.count;
    }

    /// The mean, or None when nothing was added.
    pub fn value(&self) -> Option<f64> {
        (self.count > 0).then(|| self.sum.value() / self.count as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_sum_is_order_independent() {
        let xs = [1e16, 1.0, -1e16, 3.5e-3, 1e-20, 7.25, -2.5e10, 2.5e10];
        let mut fwd = ExactSum::new();
        xs.iter().for_each(|&x| fwd.add(x));
        let mut rev = ExactSum::new();
        xs.iter().rev().for_each(|&x| rev.add(x));
        // The exact value is 8.2535 + 1e-20, which rounds to the f64 nearest 8.2535.
        assert_eq!(fwd.value(), rev.value());
        assert_eq!(fwd.value(), 1.0 + 3.5e-3 + 7.25);
        let naive: f64 = xs.iter().sum();
        assert_ne!(naive, fwd.value(), "the naive sum loses the 1.0");
    }

    #[test]
    fn merged_sum_equals_one_pass() {
        let xs: Vec<f64> = (0..1000)
            .map(|i| ((i * 7919) % 1013) as f64 * 0.1)
            .collect();
        let mut one = ExactSum::new();
        xs.iter().for_each(|&x| one.add(x));
        let (a, b) = xs.split_at(377);
        let mut sa = ExactSum::new();
        a.iter().for_each(|&x| sa.add(x));
        let mut sb = ExactSum::new();
        b.iter().for_each(|&x| sb.add(x));
        sb.merge(&sa);
        assert_eq!(one.value(), sb.value());
    }
}
