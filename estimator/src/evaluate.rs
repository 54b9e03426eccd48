//! `handful evaluate`: every method of a model over labelled trials, the
//! paper's tables (RMSE per true class and overall, accuracy, the volume
//! bound's violations), confusion matrices, a Markdown report.
//!
//! The point each method is scored by: the class for the classifiers
//! (naive, encoder, ensemble: the paper's "prediction"), the real-valued
//! output for the regressions (force, encoder-regression), the whole
//! number that fits for the volume bound, and the calibrated expectation
//! for ours (closing) and for `ensemble_mean` (the ensemble's P, averaged:
//! shown so the gain of ours over the paper's ensemble is not only the
//! choice of point). Invalid estimates are counted, not scored.

use std::collections::BTreeMap;

use serde::Serialize;
use serde_json::{json, Value};

use handful_core::msg::{CountEstimate, COUNT_CLASSES};

use crate::class_of;

/// The methods in table order, as named in the JSON and the report.
pub const METHODS: [&str; 9] = [
    "force_before",
    "force_after",
    "volume",
    "naive",
    "encoder",
    "encoder_regression",
    "ensemble",
    "ensemble_mean",
    "closing",
];

/// Each method's estimate of one trial, and its label.
#[derive(Clone, Debug)]
pub struct TrialEstimates {
    pub trial_id: u64,
    pub label: u32,
    /// By method name (METHODS); a method that could not run is absent.
    pub estimates: BTreeMap<&'static str, CountEstimate>,
}

/// The value a method is scored by (module docs).
pub fn point(method: &str, e: &CountEstimate) -> f64 {
    match method {
        "naive" | "encoder" | "ensemble" => e.count as f64,
        _ => e.expected,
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
}

/// Scores `(true count, point, estimated class)` triples; errors use the
/// counts as they are (a true 6 against an estimate of 4 is an error of 2).
pub fn score_points(rows: &[(u32, f64, usize)], invalid: usize) -> MethodScores {
    let mut sums = [(0.0, 0usize); COUNT_CLASSES];
    let (mut total, mut right, mut over) = (0.0, 0usize, 0usize);
    let mut confusion = [[0u32; COUNT_CLASSES]; COUNT_CLASSES];
    for &(truth, est, class) in rows {
        let e2 = (est - truth as f64).powi(2);
        let c = class_of(truth as f64);
        sums[c].0 += e2;
        sums[c].1 += 1;
        total += e2;
        right += (class == c) as usize;
        over += (truth as f64 > est + 1e-9) as usize;
        confusion[c][class.min(COUNT_CLASSES - 1)] += 1;
    }
    let n = rows.len();
    let share = |k: usize| (n > 0).then(|| k as f64 / n as f64);
    MethodScores {
        n,
        invalid,
        rmse_by_class: sums.map(|(s, k)| (k > 0).then(|| (s / k as f64).sqrt())),
        rmse: (n > 0).then(|| (total / n as f64).sqrt()),
        accuracy: share(right),
        exceeded: share(over),
        confusion,
    }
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
    pub methods: BTreeMap<String, MethodScores>,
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
    let mut methods = BTreeMap::new();
    for m in METHODS {
        let mut rows = Vec::new();
        let mut invalid = 0;
        let mut seen = false;
        for t in trials {
            let Some(e) = t.estimates.get(m) else {
                continue;
            };
            seen = true;
            if e.valid {
                let p = point(m, e);
                rows.push((t.label, p, class_of(p)));
            } else {
                invalid += 1;
            }
        }
        if seen {
            methods.insert(m.to_string(), score_points(&rows, invalid));
        }
    }
    Ok(Evaluation {
        n: trials.len(),
        methods,
    })
}

const CLASS_KEYS: [&str; COUNT_CLASSES] = ["0", "1", "2", "3", "4+"];

impl Evaluation {
    /// The JSON shape: {"n", "methods": {name: {"rmse": {"0", ..,
    /// "4+", "overall"}, "accuracy"}}}, the volume with
    /// "upper_bound_violations"; null where a class did not occur.
    pub fn to_json(&self) -> Value {
        let mut methods = serde_json::Map::new();
        for (name, s) in &self.methods {
            let mut rmse = serde_json::Map::new();
            for (k, v) in CLASS_KEYS.iter().zip(s.rmse_by_class) {
                rmse.insert(k.to_string(), json!(v));
            }
            rmse.insert("overall".into(), json!(s.rmse));
            let mut m = json!({
                "rmse": rmse,
                "accuracy": s.accuracy,
                "n": s.n,
                "invalid": s.invalid,
                "confusion": s.confusion,
            });
            if name == "volume" {
                m["upper_bound_violations"] = json!(s.exceeded);
            }
            methods.insert(name.clone(), m);
        }
        json!({"n": self.n, "methods": methods})
    }

    /// The paper's tables as Markdown.
    pub fn markdown(&self) -> String {
        let f = |v: Option<f64>| v.map_or("n/a".to_string(), |v| format!("{v:.2}"));
        let pct = |v: Option<f64>| v.map_or("n/a".to_string(), |v| format!("{:.1} %", v * 100.0));
        let mut out = format!(
            "{} trials.\n\n| method | RMSE 0 | 1 | 2 | 3 | >= 4 | overall | accuracy | invalid |\n|---|---|---|---|---|---|---|---|---|\n",
            self.n
        );
        for m in METHODS {
            if let Some(s) = self.methods.get(m) {
                out += &format!(
                    "| {m} | {} | {} | {} | {} | {} | **{}** | {} | {} |\n",
                    f(s.rmse_by_class[0]),
                    f(s.rmse_by_class[1]),
                    f(s.rmse_by_class[2]),
                    f(s.rmse_by_class[3]),
                    f(s.rmse_by_class[4]),
                    f(s.rmse),
                    pct(s.accuracy),
                    s.invalid
                );
            }
        }
        if let Some(v) = self.methods.get("volume") {
            out += &format!(
                "\nVolume bound: the true count exceeds it in {} of trials (the paper: 0.29 %).\n",
                pct(v.exceeded)
            );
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

/// Loads the model in `model_dir` and scores it on the labelled trials of
/// `data` (those of `split`, by the model's own split fractions).
pub fn evaluate_model(
    model_dir: &std::path::Path,
    data: &[std::path::PathBuf],
    split: EvalSplit,
) -> anyhow::Result<(Evaluation, crate::model::Model)> {
    use handful_recorder::dataset::{Split, SplitFractions};
    let model = crate::model::Model::open(model_dir)?;
    let loaded = crate::samples::load_samples(data, model.card.object_kind, &mut |_, _, _| {})?;
    let [train, validation] = model.card.training.split;
    let f = SplitFractions { train, validation };
    let keep = |s: &crate::samples::Sample| match split {
        EvalSplit::All => true,
        EvalSplit::Train => s.split(f) == Split::Train,
        EvalSplit::Validation => s.split(f) == Split::Validation,
        EvalSplit::Test => s.split(f) == Split::Test,
    };
    let samples: Vec<_> = loaded.samples.into_iter().filter(keep).collect();
    let estimates = model.estimate_samples(&samples)?;
    Ok((evaluate(&estimates)?, model))
}

/// The report of an evaluation of the model in `model_dir`, into `dir`.
pub fn write_evaluation_report(
    model_dir: &std::path::Path,
    dir: &std::path::Path,
    ev: &Evaluation,
) -> anyhow::Result<()> {
    let model = crate::model::Model::open(model_dir)?;
    crate::plots::write_report(dir, &model.card.name, ev, Some(&model.card))
        .map_err(|e| anyhow::anyhow!("writing the report to {}: {e}", dir.display()))
}
