//! The paper's evaluation tables: RMSE per true class (0, 1, 2, 3, >= 4)
//! and overall, accuracy, and for an upper bound the share of trials whose
//! true count exceeds it.

use serde::Serialize;

use handful_core::msg::COUNT_CLASSES;

use crate::class_of;

/// RMSE by true class and overall; `None` where a class did not occur.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Scores {
    pub n: usize,
    /// Classes 0, 1, 2, 3, >= 4.
    pub rmse_by_class: [Option<f64>; COUNT_CLASSES],
    pub rmse: Option<f64>,
    /// Share of trials whose estimated class is the true class.
    pub accuracy: Option<f64>,
    /// Share of trials whose true count exceeds the estimate (for bounds).
    pub exceeded: Option<f64>,
}

/// Scores `(true count, estimated count)` pairs; errors use the counts as
/// they are (a true 6 against an estimate of 4 is an error of 2).
pub fn score(pairs: &[(u32, f64)]) -> Scores {
    let mut sums = [(0.0, 0usize); COUNT_CLASSES];
    let (mut total, mut right, mut over) = (0.0, 0usize, 0usize);
    for &(truth, est) in pairs {
        let e2 = (est - truth as f64).powi(2);
        let c = class_of(truth as f64);
        sums[c].0 += e2;
        sums[c].1 += 1;
        total += e2;
        right += (class_of(est) == c) as usize;
        over += (truth as f64 > est + 1e-9) as usize;
    }
    let n = pairs.len();
    let share = |k: usize| (n > 0).then(|| k as f64 / n as f64);
    Scores {
        n,
        rmse_by_class: sums.map(|(s, k)| (k > 0).then(|| (s / k as f64).sqrt())),
        rmse: (n > 0).then(|| (total / n as f64).sqrt()),
        accuracy: share(right),
        exceeded: share(over),
    }
}
