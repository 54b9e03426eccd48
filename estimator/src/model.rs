//! A model directory, as `handful train` writes it and every consumer
//! (evaluate, the live estimator, re-estimation) loads it:
//!
//! - `card.json`: the [`ModelCard`]: object kind, the fitted force lines,
//!   the volume bound's constants, the closing model's normalisation and
//!   calibration, the training settings, the data manifest (files with
//!   size, SHA-256 and trials; the split) and the metrics on the test split;
//! - `ensemble.json` and six safetensors files: the paper's ensemble;
//! - `closing.json`: ours (boosted trees);
//! - `losses.png`, `report.md` and `confusion-*.png` for a person.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use handful_core::msg::{CountEstimate, Method, ObjectKind, COUNT_CLASSES};

use crate::closing::{closing_inputs, ClosingCard, ClosingModel};
use crate::ensemble::{regression_distribution, Ensemble, ModelError};
use crate::evaluate::{Row, TrialEstimates};
use crate::force::ForceRegression;
use crate::infer::FrozenEnsemble;
use crate::samples::{DataFile, Sample};
use crate::volume::VolumeBound;
use crate::{class_of, finite_inputs, point_estimate, Estimator, TrialInput};
use std::borrow::Borrow;

pub const MODEL_FORMAT: &str = "handful-model";
pub const MODEL_VERSION: u32 = 1;
/// Our estimator's trees.
pub const CLOSING_FILE: &str = "closing.json";

/// Training settings as the card records them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainingInfo {
    /// The command that trained it.
    pub command: String,
    pub epochs: usize,
    pub autoencoder_epochs: usize,
    pub batch: usize,
    pub learning_rate: f64,
    pub dropout: f32,
    pub seed: u64,
    /// Shares of train and validation; the rest is test.
    pub split: [f64; 2],
    /// The model fine-tuned from (transfer learning), if any.
    pub from: Option<String>,
    pub trials: SplitCounts,
    pub label_histogram: [u64; COUNT_CLASSES],
    pub wall_seconds: f64,
    /// Wall time of each part, s.
    pub part_seconds: Vec<(String, f64)>,
    /// Whether each network's weights are from its best epoch on the
    /// validation split (`best_epochs`) rather than its last.
    #[serde(default)]
    pub keep_best: bool,
    /// The epoch each network of the ensemble scored best on the
    /// validation split: the RMSE of its class for the classifiers, MSE for
    /// the regressor and the autoencoders (absent from older cards).
    #[serde(default)]
    pub best_epochs: Vec<(String, usize)>,
    /// The piles of the train and validation splits (what a held-out
    /// evaluation must not share; absent from older cards, whose data
    /// named no piles).
    #[serde(default)]
    pub piles: Vec<String>,
}

impl TrainingInfo {
    /// One line on the networks' best epochs on the validation split and
    /// which weights were kept; None when none were scored.
    pub fn best_epochs_line(&self) -> Option<String> {
        if self.best_epochs.is_empty() {
            return None;
        }
        let epochs: Vec<String> = self
            .best_epochs
            .iter()
            .map(|(part, epoch)| format!("{part} {epoch}"))
            .collect();
        let kept = if self.keep_best {
            "their weights kept"
        } else {
            "the last epoch's weights kept (--keep-best keeps these)"
        };
        Some(format!(
            "best epochs on the validation split: {}; {kept}",
            epochs.join(", ")
        ))
    }
}

#[cfg(test)]
mod training_info_tests {
    use super::*;

    #[test]
    fn the_best_epochs_line_names_each_part_and_what_was_kept() {
        let mut t: TrainingInfo = serde_json::from_value(serde_json::json!({
            "command": "", "epochs": 3, "autoencoder_epochs": 3, "batch": 500,
            "learning_rate": 0.001, "dropout": 0.5, "seed": 1, "split": [0.6, 0.2],
            "from": null, "trials": {"train": 1, "validation": 1, "test": 1},
            "label_histogram": [1, 1, 1, 0, 0], "wall_seconds": 1.0, "part_seconds": []
        }))
        .expect("a card from before best epochs were kept still reads");
        assert_eq!((t.keep_best, t.best_epochs_line()), (false, None));
        t.best_epochs = vec![("naive".into(), 2), ("encoder".into(), 0)];
        assert_eq!(
            t.best_epochs_line().unwrap(),
            "best epochs on the validation split: naive 2, encoder 0; \
             the last epoch's weights kept (--keep-best keeps these)"
        );
        t.keep_best = true;
        assert!(t
            .best_epochs_line()
            .unwrap()
            .ends_with("; their weights kept"));
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SplitCounts {
    pub train: usize,
    pub validation: usize,
    pub test: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelCard {
    pub format: String,
    pub version: u32,
    pub name: String,
    pub object_kind: ObjectKind,
    pub classes: Vec<String>,
    /// Ball diameter or cube edge the volume bound assumes, m.
    pub object_size: f64,
    pub force_before: ForceRegression,
    pub force_after: Option<ForceRegression>,
    pub closing: ClosingCard,
    pub training: TrainingInfo,
    pub data: Vec<DataFile>,
    /// `handful evaluate --json` on the test split, at training time.
    pub metrics: serde_json::Value,
}

/// Every method of one trained model.
pub struct Model {
    pub dir: PathBuf,
    /// `<name>@<8 hex>`: the name and the start of the SHA-256 of the
    /// files it was loaded from (card, weights, trees), so estimates and
    /// re-estimation channels say exactly which model made them.
    pub version: String,
    pub card: ModelCard,
    pub force_before: ForceRegression,
    pub force_after: Option<ForceRegression>,
    pub volume: VolumeBound,
    pub ensemble: Ensemble,
    /// The ensemble's inference, frame by frame ([`crate::infer`]).
    pub infer: FrozenEnsemble,
    pub closing: ClosingModel,
}

/// `<name>@<8 hex>` of the model files in `dir` (module docs).
fn version_of(dir: &Path, name: &str) -> Result<String, ModelError> {
    use sha2::{Digest, Sha256};
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| bad(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let n = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            n == "card.json"
                || n == "ensemble.json"
                || n == CLOSING_FILE
                || n.ends_with(".safetensors")
        })
        .collect();
    files.sort();
    let mut h = Sha256::new();
    for f in &files {
        h.update(
            f.file_name()
                .and_then(|n| n.to_str())
                .unwrap_or("")
                .as_bytes(),
        );
        h.update(std::fs::read(f).map_err(|e| bad(f, e))?);
    }
    let hex: String = h.finalize()[..4]
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    // Estimates hold 32 bytes: the name gives way, the hash stays.
    let name = &name[..name.len().min(32 - 9)];
    Ok(format!("{name}@{hex}"))
}

fn bad(path: &Path, why: impl ToString) -> ModelError {
    ModelError::Bad {
        path: path.display().to_string(),
        why: why.to_string(),
    }
}

impl Model {
    /// Loads `dir`, refusing a model for another object kind, of another
    /// format or a newer version, or with missing or corrupt files (the
    /// error names which).
    pub fn load(dir: &Path, kind: ObjectKind) -> Result<Model, ModelError> {
        let card_path = dir.join("card.json");
        let text = std::fs::read_to_string(&card_path).map_err(|e| bad(&card_path, e))?;
        let head: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| bad(&card_path, e))?;
        let (format, version) = (head["format"].as_str(), head["version"].as_u64());
        if format != Some(MODEL_FORMAT) || version.is_none_or(|v| v > MODEL_VERSION as u64) {
            return Err(bad(
                &card_path,
                format!(
                    "format {} v{} is not {MODEL_FORMAT} v{MODEL_VERSION} or older",
                    format.unwrap_or("?"),
                    version.map_or("?".into(), |v| v.to_string())
                ),
            ));
        }
        let card: ModelCard = serde_json::from_value(head).map_err(|e| bad(&card_path, e))?;
        if card.object_kind != kind {
            return Err(ModelError::WrongKind {
                path: dir.display().to_string(),
                found: card.object_kind,
                wanted: kind,
            });
        }
        let (ensemble, _) = Ensemble::load(dir, kind)?;
        let closing_path = dir.join(CLOSING_FILE);
        if !closing_path.exists() {
            return Err(bad(&closing_path, "missing"));
        }
        let closing = ClosingModel::load(&closing_path, card.closing.clone())
            .map_err(|e| bad(&closing_path, e))?;
        let volume = VolumeBound::new(kind, kind.volume_of(card.object_size));
        let infer = FrozenEnsemble::new(&ensemble).map_err(|e| bad(dir, e))?;
        Ok(Model {
            infer,
            version: version_of(dir, &card.name)?,
            dir: dir.to_path_buf(),
            force_before: card.force_before.clone(),
            force_after: card.force_after.clone(),
            volume,
            ensemble,
            closing,
            card,
        })
    }

    /// Loads `dir` for the object kind its card names.
    pub fn open(dir: &Path) -> Result<Model, ModelError> {
        let card_path = dir.join("card.json");
        let text = std::fs::read_to_string(&card_path).map_err(|e| bad(&card_path, e))?;
        let head: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| bad(&card_path, e))?;
        let kind = serde_json::from_value(head["object_kind"].clone())
            .map_err(|e| bad(&card_path, format!("object_kind: {e}")))?;
        Model::load(dir, kind)
    }

    /// Writes `card.json` and the weights into `dir` (created).
    pub fn save(&self, dir: &Path) -> Result<(), ModelError> {
        self.ensemble.save(dir, self.card.object_kind)?;
        let closing_path = dir.join(CLOSING_FILE);
        self.closing
            .save(&closing_path)
            .map_err(|e| bad(&closing_path, e))?;
        let card_path = dir.join("card.json");
        let text = serde_json::to_string_pretty(&self.card).expect("serialises");
        std::fs::write(&card_path, text + "\n").map_err(|e| bad(&card_path, e))
    }

    /// The model's name in estimates (at most 32 bytes): its version.
    pub fn label(&self) -> String {
        self.version.clone()
    }

    /// Whether this build computes the inputs the model was trained on
    /// (the same counts; names are fixed by the code that makes them).
    pub fn check_inputs(&self) -> Result<(), ModelError> {
        let want = [
            (
                "raw",
                self.ensemble.raw_norm.mean.len(),
                crate::ensemble::RAW_INPUTS,
            ),
            (
                "closing",
                self.card.closing.inputs,
                crate::closing::CLOSING_INPUTS,
            ),
        ];
        for (what, found, wanted) in want {
            if found != wanted {
                return Err(bad(
                    &self.dir,
                    format!("its {what} inputs number {found}, this build makes {wanted}: retrain it with this build"),
                ));
            }
        }
        Ok(())
    }

    /// Every method's estimate of each sample (batched through candle).
    pub fn estimate_samples(&self, samples: &[Sample]) -> candle_core::Result<Vec<TrialEstimates>> {
        self.estimate_samples_by(samples, &crate::evaluate::METHODS)
    }

    /// [`Model::estimate_samples`] computing only `methods` (names as
    /// there; the others are absent from the result).
    pub fn estimate_samples_by<S: Borrow<Sample>>(
        &self,
        samples: &[S],
        methods: &[&str],
    ) -> candle_core::Result<Vec<TrialEstimates>> {
        let want = |m: &str| methods.contains(&m);
        let samples: Vec<&Sample> = samples.iter().map(|s| s.borrow()).collect();
        let inputs: Vec<TrialInput> = samples.iter().map(|s| s.before_input()).collect();
        let hands: Vec<_> = samples.iter().map(|s| s.before.0).collect();
        let ok: Vec<bool> = inputs.iter().map(finite_inputs).collect();
        let ensemble_parts = [
            Row::Naive,
            Row::Encoder,
            Row::EncoderRegression,
            Row::Ensemble,
            Row::EnsembleMean,
        ]
        .map(Row::name);
        let probs = if ensemble_parts.iter().any(|m| want(m)) {
            self.infer.predict_parts(&hands)
        } else {
            Vec::new()
        };
        // The volume bound of each sample, once for both methods that use
        // it (a convex hull per frame).
        let bounds: Vec<f64> = if want(Row::Closing.name()) {
            inputs
                .iter()
                .map(|i| self.volume.bound(&i.hand.joints))
                .collect()
        } else {
            Vec::new()
        };
        let closing = if want(Row::Closing.name()) {
            let closing_rows: Vec<Vec<f32>> = samples
                .iter()
                .zip(&inputs)
                .zip(&bounds)
                .map(|((s, i), b)| closing_inputs(&i.hand, &i.arm, *b, &s.closing))
                .collect();
            self.closing.predict(&closing_rows)
        } else {
            Vec::new()
        };
        let name = self.label();
        Ok(samples
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let input = &inputs[i];
                let mut est = std::collections::BTreeMap::new();
                if want(Row::ForceBefore.name()) {
                    est.insert(Row::ForceBefore.name(), self.force_before.estimate(input));
                }
                if let (true, Some(f), Some(after)) = (
                    want(Row::ForceAfter.name()),
                    &self.force_after,
                    s.after_input(),
                ) {
                    est.insert(Row::ForceAfter.name(), f.estimate(&after));
                }
                if want(Row::Volume.name()) {
                    let e = match bounds.get(i) {
                        Some(b) => self.volume.estimate_from(input, || *b),
                        None => self.volume.estimate(input),
                    };
                    est.insert(Row::Volume.name(), e);
                }
                if let Some(p) = probs.get(i) {
                    let valid = ok[i] && p.all_finite();
                    let dist = |m: Method, probs: [f32; COUNT_CLASSES]| {
                        distribution_estimate(m, &name, input, probs, valid)
                    };
                    est.insert(Row::Naive.name(), dist(Method::Naive, p.naive));
                    est.insert(Row::Encoder.name(), dist(Method::Encoder, p.encoder));
                    let mut r = dist(
                        Method::EncoderRegression,
                        regression_distribution(p.regression),
                    );
                    if valid {
                        r.expected = p.regression.max(0.0) as f64;
                        r.count = class_of(r.expected) as u32;
                    }
                    est.insert(Row::EncoderRegression.name(), r);
                    let ens = dist(Method::Ensemble, p.ensemble());
                    est.insert(Row::Ensemble.name(), ens);
                    est.insert(Row::EnsembleMean.name(), ens);
                    est.retain(|m, _| want(m));
                }
                if let Some(&(cp, mean)) = closing.get(i) {
                    let valid_c = ok[i] && cp.iter().all(|v| v.is_finite());
                    let mut c = distribution_estimate(Method::Closing, &name, input, cp, valid_c);
                    if valid_c {
                        c.expected = mean;
                    }
                    est.insert(Row::Closing.name(), c);
                }
                TrialEstimates {
                    trial_id: s.trial_id,
                    group: s.group(),
                    label: s.label,
                    estimates: est,
                }
            })
            .collect())
    }
}

/// A CountEstimate from a distribution: count = the likeliest class,
/// expected = the distribution's mean (class 4 counted as 4).
pub fn distribution_estimate(
    method: Method,
    model: &str,
    input: &TrialInput,
    probs: [f32; COUNT_CLASSES],
    valid: bool,
) -> CountEstimate {
    let mut e = point_estimate(method, model, input, 0.0, valid);
    if valid {
        e.probs = probs.map(|p| p as f64);
        let (arg, _) = probs
            .iter()
            .enumerate()
            .fold(
                (0, f32::NEG_INFINITY),
                |b, (k, p)| if *p > b.1 { (k, *p) } else { b },
            );
        e.count = arg as u32;
        e.expected = probs
            .iter()
            .enumerate()
            .map(|(k, p)| k as f64 * *p as f64)
            .sum();
    }
    e
}
