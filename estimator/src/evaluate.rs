//! `handful evaluate`: every method of a model over labelled trials, the
//! paper's tables (RMSE per true class and overall, accuracy, the volume
//! bound's violations), each with a 95 % interval by the bootstrap over
//! piles, calibration scores of the methods that publish probabilities,
//! confusion matrices, a Markdown report.
//!
//! The point each method is scored by: the class for the classifiers
//! (naive, encoder, ensemble: the paper's "prediction"), the real-valued
//! output for the regressions (force, encoder-regression), the whole
//! number that fits for the volume bound, and the calibrated expectation
//! for ours (closing) and for `ensemble_mean` (the ensemble's P, averaged:
//! shown so the gain of ours over the paper's ensemble is not only the
//! choice of point). Accuracy is of the class each method publishes (its
//! `count`: the likeliest class of a distribution, the rounded value of a
//! regression). Invalid estimates are counted, not scored.
//!
//! Intervals: trials of one pile share its arrangement of objects, so they
//! are not independent draws; the bootstrap resamples whole piles
//! ([`BOOTSTRAP_RESAMPLES`] times, percentile intervals, a fixed seed so
//! that the same data give the same intervals).

use std::collections::BTreeMap;

use serde::Serialize;
use serde_json::{json, Value};

use handful_core::msg::{CountEstimate, Method, COUNT_CLASSES};

use crate::class_of;

/// A row of the tables: a [`Method`] scored at one point (module docs).
/// A published method's row carries the method's name; the force
/// regression has a row before the lift and one after, the ensemble one
/// for its class and one for its expectation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Row {
    ForceBefore,
    ForceAfter,
    Volume,
    Naive,
    Encoder,
    EncoderRegression,
    Ensemble,
    EnsembleMean,
    Closing,
}

impl Row {
    /// In table order.
    pub const ALL: [Row; 9] = [
        Row::ForceBefore,
        Row::ForceAfter,
        Row::Volume,
        Row::Naive,
        Row::Encoder,
        Row::EncoderRegression,
        Row::Ensemble,
        Row::EnsembleMean,
        Row::Closing,
    ];

    /// The name in the JSON, the report and the model's estimates.
    pub const fn name(self) -> &'static str {
        match self {
            Row::ForceBefore => "force_before",
            Row::ForceAfter => "force_after",
            Row::EnsembleMean => "ensemble_mean",
            _ => self.method().name(),
        }
    }

    /// The method whose estimate the row scores.
    pub const fn method(self) -> Method {
        match self {
            Row::ForceBefore | Row::ForceAfter => Method::Force,
            Row::Volume => Method::Volume,
            Row::Naive => Method::Naive,
            Row::Encoder => Method::Encoder,
            Row::EncoderRegression => Method::EncoderRegression,
            Row::Ensemble | Row::EnsembleMean => Method::Ensemble,
            Row::Closing => Method::Closing,
        }
    }

    /// Scored by its class (the classifiers: the paper's "prediction"),
    /// not its expectation.
    pub const fn by_class(self) -> bool {
        matches!(self, Row::Naive | Row::Encoder | Row::Ensemble)
    }

    /// The row named `name`.
    pub fn by_name(name: &str) -> Option<Row> {
        Row::ALL.into_iter().find(|r| r.name() == name)
    }
}

/// The rows in table order, by name, as the JSON and the report list them.
pub const METHODS: [&str; 9] = {
    let mut names = [""; 9];
    let mut i = 0;
    while i < Row::ALL.len() {
        names[i] = Row::ALL[i].name();
        i += 1;
    }
    names
};

/// The [`METHODS`] rows a published method's estimate is scored under
/// (the force regression publishes its before-lift line; the ensemble is
/// scored by its class and by its expectation).
pub fn scored_as(m: Method) -> &'static [Row] {
    match m {
        Method::Force => &[Row::ForceBefore],
        Method::Volume => &[Row::Volume],
        Method::Naive => &[Row::Naive],
        Method::Encoder => &[Row::Encoder],
        Method::EncoderRegression => &[Row::EncoderRegression],
        Method::Ensemble => &[Row::Ensemble, Row::EnsembleMean],
        Method::Closing => &[Row::Closing],
    }
}

/// Rows of methods that publish a distribution over the classes, scored
/// for calibration (the Brier score and the expected calibration error).
pub const PROBABILISTIC: [&str; 4] = [
    Row::Naive.name(),
    Row::Encoder.name(),
    Row::Ensemble.name(),
    Row::Closing.name(),
];

/// Resamples of the bootstrap over piles.
pub const BOOTSTRAP_RESAMPLES: usize = 2000;

/// Each method's estimate of one trial, and its label.
#[derive(Clone, Debug)]
pub struct TrialEstimates {
    pub trial_id: u64,
    /// What the bootstrap resamples by: the trial's pile where its log
    /// names one, else the trial itself (robot and id).
    pub group: String,
    pub label: u32,
    /// By method name (METHODS); a method that could not run is absent.
    pub estimates: BTreeMap<&'static str, CountEstimate>,
}

/// The value a method is scored by (module docs).
pub fn point(method: &str, e: &CountEstimate) -> f64 {
    if Row::by_name(method).is_some_and(Row::by_class) {
        e.count as f64
    } else {
        e.expected
    }
}

/// One method's scores.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MethodScores {
    pub n: usize,
    pub invalid: usize,
    /// Classes 0, 1, 2, 3, >= 4; None where a class did not occur.
    pub rmse_by_class: [Option<f64>; COUNT_CLASSES],
    pub rmse: Option<f64>,
    pub accuracy: Option<f64>,
    /// Share of trials whose true count exceeds the estimate (the volume
    /// bound's incorrect upper bounds).
    pub exceeded: Option<f64>,
    /// confusion[true class][estimated class].
    pub confusion: [[u32; COUNT_CLASSES]; COUNT_CLASSES],
    /// Mean squared distance of the probabilities from the true class's
    /// indicator (0 best, 2 worst), for [`PROBABILISTIC`] methods.
    pub brier: Option<f64>,
    /// Expected calibration error of the likeliest class's probability
    /// (10 equal bins), for [`PROBABILISTIC`] methods.
    pub ece: Option<f64>,
    /// 95 % intervals by the bootstrap over piles.
    pub ci95: Intervals,
}

/// 95 % intervals of one method's scores; None where a score is.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Intervals {
    pub rmse_by_class: [Option<[f64; 2]>; COUNT_CLASSES],
    pub rmse: Option<[f64; 2]>,
    pub accuracy: Option<[f64; 2]>,
    pub brier: Option<[f64; 2]>,
    pub ece: Option<[f64; 2]>,
}

/// One scored trial: the true count, the point scored, the class
/// published, the probabilities (for calibration), and its pile.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scored {
    pub truth: u32,
    pub point: f64,
    pub class: usize,
    pub probs: Option<[f64; COUNT_CLASSES]>,
}

/// The scores of a set of trials, without intervals.
#[derive(Clone, Copy, Debug, Default)]
struct Sums {
    class: [(f64, usize); COUNT_CLASSES],
    total: f64,
    right: usize,
    over: usize,
    brier: f64,
    n: usize,
    /// Per confidence bin: trials, right ones, summed confidence.
    bins: [(usize, usize, f64); ECE_BINS],
}

const ECE_BINS: usize = 10;

impl Sums {
    fn add(&mut self, r: &Scored) {
        let e2 = (r.point - r.truth as f64).powi(2);
        let c = class_of(r.truth as f64);
        self.class[c].0 += e2;
        self.class[c].1 += 1;
        self.total += e2;
        self.right += (r.class == c) as usize;
        self.over += (r.truth as f64 > r.point + 1e-9) as usize;
        self.n += 1;
        if let Some(p) = r.probs {
            self.brier += (0..COUNT_CLASSES)
                .map(|k| (p[k] - (k == c) as u8 as f64).powi(2))
                .sum::<f64>();
            let conf = p[r.class.min(COUNT_CLASSES - 1)];
            let b = ((conf * ECE_BINS as f64) as usize).min(ECE_BINS - 1);
            self.bins[b].0 += 1;
            self.bins[b].1 += (r.class == c) as usize;
            self.bins[b].2 += conf;
        }
    }

    fn merge(&mut self, o: &Sums) {
        for k in 0..COUNT_CLASSES {
            self.class[k].0 += o.class[k].0;
            self.class[k].1 += o.class[k].1;
        }
        self.total += o.total;
        self.right += o.right;
        self.over += o.over;
        self.brier += o.brier;
        self.n += o.n;
        for b in 0..ECE_BINS {
            self.bins[b].0 += o.bins[b].0;
            self.bins[b].1 += o.bins[b].1;
            self.bins[b].2 += o.bins[b].2;
        }
    }

    fn rmse_by_class(&self) -> [Option<f64>; COUNT_CLASSES] {
        self.class
            .map(|(s, k)| (k > 0).then(|| (s / k as f64).sqrt()))
    }

    fn share(&self, k: usize) -> Option<f64> {
        (self.n > 0).then(|| k as f64 / self.n as f64)
    }

    fn rmse(&self) -> Option<f64> {
        (self.n > 0).then(|| (self.total / self.n as f64).sqrt())
    }

    fn brier(&self, probabilistic: bool) -> Option<f64> {
        (probabilistic && self.n > 0).then(|| self.brier / self.n as f64)
    }

    fn ece(&self, probabilistic: bool) -> Option<f64> {
        (probabilistic && self.n > 0).then(|| {
            self.bins
                .iter()
                .filter(|b| b.0 > 0)
                .map(|&(_, right, conf)| (right as f64 - conf).abs())
                .sum::<f64>()
                / self.n as f64
        })
    }
}

/// The 2.5th and 97.5th percentiles of `v` (None when empty).
fn percentile_interval(mut v: Vec<f64>) -> Option<[f64; 2]> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    Some([at(0.025), at(0.975)])
}

/// Scores trials grouped by pile (`groups[g]` the trials of pile `g`);
/// `invalid` estimates were not scored. The intervals come from
/// [`BOOTSTRAP_RESAMPLES`] resamples of the piles with replacement (seeded:
/// the same groups give the same intervals). Errors use the counts as they
/// are (a true 6 against an estimate of 4 is an error of 2).
pub fn score_groups(groups: &[Vec<Scored>], invalid: usize) -> MethodScores {
    use rand::{Rng, SeedableRng};
    let per: Vec<Sums> = groups
        .iter()
        .map(|g| {
            let mut s = Sums::default();
            g.iter().for_each(|r| s.add(r));
            s
        })
        .collect();
    let mut all = Sums::default();
    per.iter().for_each(|s| all.merge(s));
    let probabilistic = groups.iter().flatten().any(|r| r.probs.is_some());
    let mut confusion = [[0u32; COUNT_CLASSES]; COUNT_CLASSES];
    for r in groups.iter().flatten() {
        confusion[class_of(r.truth as f64)][r.class.min(COUNT_CLASSES - 1)] += 1;
    }
    // The bootstrap over piles.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x6861_6e64_6675_6c21);
    let mut class_v: [Vec<f64>; COUNT_CLASSES] = Default::default();
    let (mut rmse_v, mut acc_v, mut brier_v, mut ece_v) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    if !per.is_empty() && all.n > 0 {
        for _ in 0..BOOTSTRAP_RESAMPLES {
            let mut s = Sums::default();
            for _ in 0..per.len() {
                s.merge(&per[rng.random_range(0..per.len())]);
            }
            for (k, v) in s.rmse_by_class().into_iter().enumerate() {
                class_v[k].extend(v);
            }
            rmse_v.extend(s.rmse());
            acc_v.extend(s.share(s.right));
            brier_v.extend(s.brier(probabilistic));
            ece_v.extend(s.ece(probabilistic));
        }
    }
    MethodScores {
        n: all.n,
        invalid,
        rmse_by_class: all.rmse_by_class(),
        rmse: all.rmse(),
        accuracy: all.share(all.right),
        exceeded: all.share(all.over),
        confusion,
        brier: all.brier(probabilistic),
        ece: all.ece(probabilistic),
        ci95: Intervals {
            rmse_by_class: class_v.map(percentile_interval),
            rmse: percentile_interval(rmse_v),
            accuracy: percentile_interval(acc_v),
            brier: percentile_interval(brier_v),
            ece: percentile_interval(ece_v),
        },
    }
}

/// Scores `(true count, point, estimated class)` triples, each its own
/// pile.
pub fn score_points(rows: &[(u32, f64, usize)], invalid: usize) -> MethodScores {
    let groups: Vec<Vec<Scored>> = rows
        .iter()
        .map(|&(truth, point, class)| {
            vec![Scored {
                truth,
                point,
                class,
                probs: None,
            }]
        })
        .collect();
    score_groups(&groups, invalid)
}

/// Scores `(true count, point)` pairs, each point's class by rounding.
pub fn score(pairs: &[(u32, f64)]) -> MethodScores {
    let rows: Vec<(u32, f64, usize)> = pairs.iter().map(|&(t, p)| (t, p, class_of(p))).collect();
    score_points(&rows, 0)
}

/// All methods' scores over a set of trials.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Evaluation {
    pub n: usize,
    /// Piles the trials came from (the bootstrap's groups).
    pub piles: usize,
    pub methods: BTreeMap<String, MethodScores>,
    /// The data scored: every file with its size, SHA-256, trials and
    /// seeds (empty when the trials came from elsewhere).
    pub data: Vec<crate::samples::DataFile>,
    /// Damage in those files the reader worked around (each problem with
    /// its file): the trials scored are the readable ones.
    pub problems: Vec<String>,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EvalError {
    #[error("the data hold no labelled trials to evaluate on")]
    NoTrials,
}

pub fn evaluate(trials: &[TrialEstimates]) -> Result<Evaluation, EvalError> {
    if trials.is_empty() {
        return Err(EvalError::NoTrials);
    }
    // Piles in the order they first appear.
    let mut pile_index: BTreeMap<&str, usize> = BTreeMap::new();
    for t in trials {
        let next = pile_index.len();
        pile_index.entry(t.group.as_str()).or_insert(next);
    }
    let mut methods = BTreeMap::new();
    for m in METHODS {
        let mut groups: Vec<Vec<Scored>> = vec![Vec::new(); pile_index.len()];
        let mut invalid = 0;
        let mut seen = false;
        let probabilistic = PROBABILISTIC.contains(&m);
        for t in trials {
            let Some(e) = t.estimates.get(m) else {
                continue;
            };
            seen = true;
            if e.valid {
                groups[pile_index[t.group.as_str()]].push(Scored {
                    truth: t.label,
                    point: point(m, e),
                    class: e.count as usize,
                    probs: probabilistic.then_some(e.probs),
                });
            } else {
                invalid += 1;
            }
        }
        if seen {
            groups.retain(|g| !g.is_empty());
            methods.insert(m.to_string(), score_groups(&groups, invalid));
        }
    }
    Ok(Evaluation {
        n: trials.len(),
        piles: pile_index.len(),
        methods,
        data: Vec::new(),
        problems: Vec::new(),
    })
}

const CLASS_KEYS: [&str; COUNT_CLASSES] = ["0", "1", "2", "3", "4+"];

fn interval_json(v: Option<[f64; 2]>) -> Value {
    json!(v)
}

impl Evaluation {
    /// The JSON form: {"n", "piles", "data", ["problems",] "methods": {name: {"rmse":
    /// {"0", .., "4+", "overall"}, "rmse_ci95": {the same keys: [lo, hi]},
    /// "accuracy", "accuracy_ci95", "n", "invalid", "confusion"}}}, the
    /// probabilistic methods with "brier", "brier_ci95", "ece",
    /// "ece_ci95", the volume with "upper_bound_violations"; null where a
    /// class did not occur.
    pub fn to_json(&self) -> Value {
        let mut methods = serde_json::Map::new();
        for (name, s) in &self.methods {
            let (mut rmse, mut rmse_ci) = (serde_json::Map::new(), serde_json::Map::new());
            for (k, key) in CLASS_KEYS.iter().enumerate() {
                rmse.insert(key.to_string(), json!(s.rmse_by_class[k]));
                rmse_ci.insert(key.to_string(), interval_json(s.ci95.rmse_by_class[k]));
            }
            rmse.insert("overall".into(), json!(s.rmse));
            rmse_ci.insert("overall".into(), interval_json(s.ci95.rmse));
            let mut m = json!({
                "rmse": rmse,
                "rmse_ci95": rmse_ci,
                "accuracy": s.accuracy,
                "accuracy_ci95": interval_json(s.ci95.accuracy),
                "n": s.n,
                "invalid": s.invalid,
                "confusion": s.confusion,
            });
            if PROBABILISTIC.contains(&name.as_str()) {
                m["brier"] = json!(s.brier);
                m["brier_ci95"] = interval_json(s.ci95.brier);
                m["ece"] = json!(s.ece);
                m["ece_ci95"] = interval_json(s.ci95.ece);
            }
            if name == Row::Volume.name() {
                m["upper_bound_violations"] = json!(s.exceeded);
            }
            methods.insert(name.clone(), m);
        }
        let mut out =
            json!({"n": self.n, "piles": self.piles, "data": self.data, "methods": methods});
        if !self.problems.is_empty() {
            out["problems"] = json!(self.problems);
        }
        out
    }

    /// The paper's tables as Markdown, with the intervals, the
    /// calibration of the probabilistic methods and the data scored.
    pub fn markdown(&self) -> String {
        let f = |v: Option<f64>| v.map_or("n/a".to_string(), |v| format!("{v:.2}"));
        let pct = |v: Option<f64>| v.map_or("n/a".to_string(), |v| format!("{:.1} %", v * 100.0));
        let ci =
            |v: Option<[f64; 2]>| v.map_or(String::new(), |[a, b]| format!(" [{a:.2}, {b:.2}]"));
        let ci_pct = |v: Option<[f64; 2]>| {
            v.map_or(String::new(), |[a, b]| {
                format!(" [{:.1}, {:.1}]", a * 100.0, b * 100.0)
            })
        };
        let mut out = format!(
            "{} trials from {} piles; 95 % intervals in brackets (bootstrap over piles).\n\n\
             | method | RMSE 0 | 1 | 2 | 3 | >= 4 | overall | accuracy | invalid |\n|---|---|---|---|---|---|---|---|---|\n",
            self.n, self.piles
        );
        for m in METHODS {
            if let Some(s) = self.methods.get(m) {
                out += &format!(
                    "| {m} | {}{} | {}{} | {}{} | {}{} | {}{} | **{}**{} | {}{} | {} |\n",
                    f(s.rmse_by_class[0]),
                    ci(s.ci95.rmse_by_class[0]),
                    f(s.rmse_by_class[1]),
                    ci(s.ci95.rmse_by_class[1]),
                    f(s.rmse_by_class[2]),
                    ci(s.ci95.rmse_by_class[2]),
                    f(s.rmse_by_class[3]),
                    ci(s.ci95.rmse_by_class[3]),
                    f(s.rmse_by_class[4]),
                    ci(s.ci95.rmse_by_class[4]),
                    f(s.rmse),
                    ci(s.ci95.rmse),
                    pct(s.accuracy),
                    ci_pct(s.ci95.accuracy),
                    s.invalid
                );
            }
        }
        if let Some(v) = self.methods.get(Row::Volume.name()) {
            out += &format!(
                "\nVolume bound: the true count exceeds it in {} of trials (the paper: 0.29 %).\n",
                pct(v.exceeded)
            );
        }
        let calibrated: Vec<&str> = PROBABILISTIC
            .into_iter()
            .filter(|m| self.methods.contains_key(*m))
            .collect();
        if !calibrated.is_empty() {
            out += "\n| calibration | Brier score | expected calibration error |\n|---|---|---|\n";
            for m in calibrated {
                let s = &self.methods[m];
                out += &format!(
                    "| {m} | {}{} | {}{} |\n",
                    f(s.brier),
                    ci(s.ci95.brier),
                    f(s.ece),
                    ci(s.ci95.ece)
                );
            }
        }
        if !self.problems.is_empty() {
            out += "\nDamage in the data (only the readable trials are scored):\n\n";
            for p in &self.problems {
                out += &format!("- {p}\n");
            }
        }
        if !self.data.is_empty() {
            out += "\nData scored:\n\n| file | trials | seeds | SHA-256 |\n|---|---|---|---|\n";
            for d in &self.data {
                let seeds: Vec<String> = d.seeds.iter().map(u64::to_string).collect();
                out += &format!(
                    "| {} | {} | {} | `{}` |\n",
                    d.path,
                    d.trials,
                    seeds.join(", "),
                    d.sha256
                );
            }
        }
        out
    }
}

/// Which trials `handful evaluate` scores.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum EvalSplit {
    All,
    Train,
    Validation,
    Test,
}
