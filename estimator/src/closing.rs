//! Our estimator (beyond the paper): what the hand felt on its way into
//! the pile and while closing, with the wrist wrench and the volume bound,
//! into gradient-boosted trees (crate::gbdt): a regressor for the expected
//! count and a softmax model for calibrated class probabilities.
//!
//! Why these inputs: the paper's 106 values are one moment. How the
//! fingers got there says more: a finger that met resistance early and
//! stalled wide open holds objects against the pile, one that swept shut
//! touched nothing; tactile load that builds while closing is an object
//! caught, load already there during the descent is the pile. And why a
//! mean: RMSE is minimised by the expected count, not by the likeliest
//! class; so the count comes from a regressor trained on the true class
//! frequencies (no oversampling), and the probabilities from a softmax
//! model scaled by a temperature fitted on held-out data.
//!
//! [`ClosingTrace`] takes hand states one at a time, the same way live
//! (issue 7) and offline, so both give the same features bit for bit.

use serde::{Deserialize, Serialize};

use handful_core::msg::{ArmState, HandState, COUNT_CLASSES};

use crate::ensemble::raw_inputs;
use crate::gbdt::{Gbdt, GbdtConfig, Loss};

/// Time segments the closing phase is resampled into.
pub const SEGMENTS: usize = 8;
/// Per segment: the four pads' tactile sums and the six finger joints.
const PER_SEGMENT: usize = 4 + 6;
/// Closing-phase features: segments, each pad's peak sum, the duration.
pub const CLOSING_FEATURES: usize = SEGMENTS * PER_SEGMENT + 4 + 1;
/// All inputs: the 106 raw ones, the wrist wrench (6), the wrist height,
/// the volume bound, and the closing-phase features.
pub const CLOSING_INPUTS: usize = 106 + 6 + 1 + 1 + CLOSING_FEATURES;

/// The hand states of one trial from the approach to the `closed` event,
/// reduced to what the features need (10 numbers per state), with their
/// stamps (in order: a state stamped before the last one kept drops the
/// later ones).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ClosingTrace {
    frames: Vec<[f32; PER_SEGMENT]>,
    stamps: Vec<u64>,
}

fn pad_sums(h: &HandState) -> [f64; 4] {
    let t = &h.tactile;
    [&t.palm, &t.f1, &t.f2, &t.f3].map(|p| p.iter().sum::<f64>())
}

impl ClosingTrace {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a hand state. One stamped before states already here means
    /// those are of a later time than this trial's closing (a recording's
    /// trials need not be in time order: a collection stores them pile by
    /// pile), so they are dropped; a live source's stamps only grow.
    pub fn push(&mut self, h: &HandState) {
        self.keep_until(h.stamp_ns);
        let s = pad_sums(h);
        let mut f = [0.0f32; PER_SEGMENT];
        for k in 0..4 {
            f[k] = s[k] as f32;
        }
        for k in 0..6 {
            f[4 + k] = h.joints[1 + k] as f32;
        }
        self.frames.push(f);
        self.stamps.push(h.stamp_ns);
    }

    /// Drops the frames stamped after `stamp_ns` (pushed in stamp order):
    /// a hand state can arrive before an event stamped earlier than it.
    pub fn keep_until(&mut self, stamp_ns: u64) {
        while self.stamps.last().is_some_and(|s| *s > stamp_ns) {
            self.stamps.pop();
            self.frames.pop();
        }
    }

    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// The fixed-length features: frame `i` of `n` falls in segment
    /// `i * SEGMENTS / n`; each segment holds the mean of its frames (an
    /// empty one, in a trace shorter than SEGMENTS, repeats the frame
    /// before it). All zero for an empty trace.
    pub fn features(&self) -> [f32; CLOSING_FEATURES] {
        let mut out = [0.0f32; CLOSING_FEATURES];
        let n = self.frames.len();
        if n == 0 {
            return out;
        }
        for seg in 0..SEGMENTS {
            let (a, b) = (
                seg * n / SEGMENTS,
                ((seg + 1) * n / SEGMENTS).max(seg * n / SEGMENTS + 1),
            );
            let (a, b) = (a.min(n - 1), b.min(n));
            let k = (b - a) as f32;
            for j in 0..PER_SEGMENT {
                out[seg * PER_SEGMENT + j] =
                    self.frames[a..b].iter().map(|f| f[j]).sum::<f32>() / k;
            }
        }
        for p in 0..4 {
            out[SEGMENTS * PER_SEGMENT + p] = self.frames.iter().map(|f| f[p]).fold(0.0, f32::max);
        }
        let (first, last) = (self.stamps[0], self.stamps[n - 1]);
        out[CLOSING_FEATURES - 1] = (last - first) as f32 * 1e-9;
        out
    }
}

/// Every input of the closing model for one trial.
pub fn closing_inputs(
    hand: &HandState,
    arm: &ArmState,
    volume_bound: f64,
    closing: &[f32; CLOSING_FEATURES],
) -> Vec<f32> {
    let mut v = raw_inputs(hand);
    v.extend(arm.wrench.iter().map(|x| *x as f32));
    v.push(arm.tcp_pose[2] as f32);
    // The bound spans orders of magnitude when the hand is open.
    v.push((volume_bound.max(0.0) + 1.0).ln() as f32);
    v.extend_from_slice(closing);
    v
}

/// The name of each of the [`CLOSING_INPUTS`], in order.
pub fn input_names() -> Vec<String> {
    let mut n = handful_recorder::dataset::observation_names();
    n.push("wrist_z".into());
    n.push("ln1p_volume_bound".into());
    for seg in 0..SEGMENTS {
        for pad in ["palm", "f1", "f2", "f3"] {
            n.push(format!("closing{seg}_{pad}_sum"));
        }
        for j in [
            "f1_inner", "f1_outer", "f2_inner", "f2_outer", "f3_inner", "f3_outer",
        ] {
            n.push(format!("closing{seg}_{j}"));
        }
    }
    for pad in ["palm", "f1", "f2", "f3"] {
        n.push(format!("closing_{pad}_peak"));
    }
    n.push("closing_seconds".into());
    n
}

/// What a saved closing model says about itself (the trees are in
/// `closing.json` beside the card).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClosingCard {
    pub inputs: usize,
    pub config: GbdtConfig,
    /// Boosting rounds kept (early stopping on the validation split) of
    /// the count regressor and of the class model.
    pub rounds: [usize; 2],
    /// Softmax temperature of the class model, fitted on the validation
    /// split.
    pub temperature: f32,
}

/// Ours: a boosted regressor for the expected count (what RMSE rewards)
/// and a boosted softmax for the class probabilities, over the same
/// [`CLOSING_INPUTS`].
pub struct ClosingModel {
    pub count: Gbdt,
    pub classes: Gbdt,
    pub card: ClosingCard,
}

/// The saved form: both models.
#[derive(Serialize, Deserialize)]
struct ClosingFile {
    count: Gbdt,
    classes: Gbdt,
}

/// The distribution of one row of class scores at `temperature`.
fn calibrated(scores: &[f64], temperature: f32) -> [f32; COUNT_CLASSES] {
    let t = temperature as f64;
    let m = scores.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let e: Vec<f64> = scores.iter().map(|s| ((s - m) / t).exp()).collect();
    let z: f64 = e.iter().sum();
    std::array::from_fn(|k| (e[k] / z) as f32)
}

/// The temperature minimising the negative log-likelihood of `labels`
/// (classes) under `logits`, by golden-section search on log T.
pub fn fit_temperature(logits: &[Vec<f32>], labels: &[u32]) -> f32 {
    if logits.is_empty() {
        return 1.0;
    }
    let nll = |log_t: f64| -> f64 {
        let t = log_t.exp() as f32;
        logits
            .iter()
            .zip(labels)
            .map(|(l, &c)| {
                let m = l.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let z: f32 = l.iter().map(|v| ((v - m) / t).exp()).sum();
                -(((l[c as usize] - m) / t) as f64 - (z as f64).ln())
            })
            .sum()
    };
    let (mut a, mut b) = ((0.05f64).ln(), (20.0f64).ln());
    let g = (5f64.sqrt() - 1.0) / 2.0;
    for _ in 0..60 {
        let (c, d) = (b - g * (b - a), a + g * (b - a));
        if nll(c) < nll(d) {
            b = d;
        } else {
            a = c;
        }
    }
    ((a + b) / 2.0).exp() as f32
}

impl ClosingModel {
    /// Trains on `train` rows (inputs, count), stopping and calibrating on
    /// `validation` rows; `init` continues a source model's boosting
    /// (transfer learning). `on_round(part, round, loss)` after each round.
    pub fn train(
        train: &[(Vec<f32>, u32)],
        validation: &[(Vec<f32>, u32)],
        cfg: &GbdtConfig,
        init: Option<&ClosingModel>,
        on_round: &mut dyn FnMut(&str, usize, f64),
    ) -> Result<ClosingModel, String> {
        if train.is_empty() {
            return Err("no training trials for the closing model".into());
        }
        let x: Vec<Vec<f32>> = train.iter().map(|r| r.0.clone()).collect();
        let vx: Vec<Vec<f32>> = validation.iter().map(|r| r.0.clone()).collect();
        let top = COUNT_CLASSES as u32 - 1;
        let counts: Vec<f64> = train.iter().map(|r| r.1 as f64).collect();
        let vcounts: Vec<f64> = validation.iter().map(|r| r.1 as f64).collect();
        let classes: Vec<f64> = train.iter().map(|r| r.1.min(top) as f64).collect();
        let vclasses: Vec<f64> = validation.iter().map(|r| r.1.min(top) as f64).collect();
        // With a source model, both continuing its boosting and starting
        // afresh are fitted; the validation split picks (a source whose
        // sensors differ a lot can be a worse start than none).
        let fit = |loss: Loss,
                   y: &[f64],
                   vy: &[f64],
                   src: Option<&Gbdt>,
                   part: &str,
                   on_round: &mut dyn FnMut(&str, usize, f64)|
         -> Result<Gbdt, String> {
            let fresh = Gbdt::fit(loss, &x, y, (&vx, vy), cfg, None, &mut |r, l| {
                on_round(part, r, l)
            })?;
            let Some(src) = src else {
                return Ok(fresh);
            };
            let tuned = Gbdt::fit(loss, &x, y, (&vx, vy), cfg, Some(src), &mut |r, l| {
                on_round(part, r, l)
            })?;
            let best = |m: &Gbdt| {
                m.validation_loss
                    .iter()
                    .copied()
                    .fold(f64::INFINITY, f64::min)
            };
            Ok(if vx.is_empty() || best(&tuned) <= best(&fresh) {
                tuned
            } else {
                fresh
            })
        };
        let count = fit(
            Loss::Squared,
            &counts,
            &vcounts,
            init.map(|i| &i.count),
            "closing count",
            on_round,
        )?;
        let class_model = fit(
            Loss::Softmax(COUNT_CLASSES),
            &classes,
            &vclasses,
            init.map(|i| &i.classes),
            "closing classes",
            on_round,
        )?;
        let scores: Vec<Vec<f32>> = vx
            .iter()
            .map(|r| class_model.scores(r).iter().map(|v| *v as f32).collect())
            .collect();
        let vy: Vec<u32> = vclasses.iter().map(|c| *c as u32).collect();
        let temperature = fit_temperature(&scores, &vy);
        Ok(ClosingModel {
            card: ClosingCard {
                inputs: CLOSING_INPUTS,
                config: cfg.clone(),
                rounds: [count.trees.len(), class_model.trees.len()],
                temperature,
            },
            count,
            classes: class_model,
        })
    }

    /// Calibrated distributions and expected counts of `rows`.
    pub fn predict(&self, rows: &[Vec<f32>]) -> Vec<([f32; COUNT_CLASSES], f64)> {
        // Tree by tree over all the rows (the same bits as row by row).
        let classes = self.classes.scores_many(rows);
        let counts = self.count.predict_many(rows);
        classes
            .iter()
            .zip(counts)
            .map(|(c, n)| (calibrated(c, self.card.temperature), n[0].max(0.0)))
            .collect()
    }

    /// Training loss per round of both parts (for the loss curves).
    pub fn losses(&self) -> Vec<(String, Vec<f32>)> {
        [
            ("closing count (MSE)", &self.count),
            ("closing classes", &self.classes),
        ]
        .iter()
        .map(|(n, m)| {
            (
                n.to_string(),
                m.train_loss.iter().map(|v| *v as f32).collect(),
            )
        })
        .collect()
    }

    pub fn save(&self, path: &std::path::Path) -> Result<(), String> {
        let file = ClosingFile {
            count: self.count.clone(),
            classes: self.classes.clone(),
        };
        std::fs::write(path, serde_json::to_string(&file).expect("serialises"))
            .map_err(|e| e.to_string())
    }

    pub fn load(path: &std::path::Path, card: ClosingCard) -> Result<ClosingModel, String> {
        if card.inputs != CLOSING_INPUTS {
            return Err(format!(
                "the closing model takes {} inputs, this build {CLOSING_INPUTS}",
                card.inputs
            ));
        }
        let text = std::fs::read_to_string(path).map_err(|e| e.to_string())?;
        let f: ClosingFile = serde_json::from_str(&text).map_err(|e| e.to_string())?;
        for m in [&f.count, &f.classes] {
            if m.inputs != CLOSING_INPUTS {
                return Err(format!(
                    "a tree model takes {} inputs, expected {CLOSING_INPUTS}",
                    m.inputs
                ));
            }
        }
        Ok(ClosingModel {
            count: f.count,
            classes: f.classes,
            card,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn many_rows_tree_by_tree_give_each_rows_own_bits() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/ball");
        let model = crate::model::Model::open(&dir).unwrap();
        let c = &model.closing;
        let mut v = 0x51ed_2701_u64;
        let rows: Vec<Vec<f32>> = (0..9)
            .map(|_| {
                (0..CLOSING_INPUTS)
                    .map(|_| {
                        v ^= v << 13;
                        v ^= v >> 7;
                        v ^= v << 17;
                        (v % 4001) as f32 / 1000.0 - 2.0
                    })
                    .collect()
            })
            .collect();
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        for m in [&c.count, &c.classes] {
            let many = m.scores_many(&rows);
            let each = m.predict_many(&rows);
            for (r, row) in rows.iter().enumerate() {
                assert_eq!(bits(&many[r]), bits(&m.scores(row)));
                assert_eq!(bits(&each[r]), bits(&m.predict(row)));
            }
        }
        // And the model's batch is each row's own answer.
        let all = c.predict(&rows);
        for (row, p) in rows.iter().zip(&all) {
            assert_eq!(c.predict(std::slice::from_ref(row))[0], *p);
        }
    }
}
