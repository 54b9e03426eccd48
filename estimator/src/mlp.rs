//! The paper's classifier body in candle: FC 256-128-64 with ReLU and
//! dropout 0.5, then the output layer (5 classes, or 1 for regression);
//! trained with Adam (lr 0.001, batch 500), cross-entropy and class-weight
//! oversampling. Initialisation and dropout draw from a seeded stream, so
//! training is reproducible (candle's own CPU generator cannot be seeded).
//! Given a validation split, training scores every epoch on it and can
//! keep the weights of the epoch that scored best ([`BestWeights`]).

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{linear, Linear, Module, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The hidden widths of the paper's classifiers.
pub const HIDDEN: [usize; 3] = [256, 128, 64];

pub struct Mlp {
    layers: Vec<Linear>,
    pub dropout: f32,
}

impl Mlp {
    pub fn new(
        vb: VarBuilder,
        inputs: usize,
        outputs: usize,
        dropout: f32,
    ) -> candle_core::Result<Self> {
        let mut dims = vec![inputs];
        dims.extend(HIDDEN);
        dims.push(outputs);
        let layers = dims
            .windows(2)
            .enumerate()
            .map(|(i, w)| linear(w[0], w[1], vb.pp(format!("fc{i}"))))
            .collect::<candle_core::Result<_>>()?;
        Ok(Mlp { layers, dropout })
    }

    /// Logits (or the regression output). `masks` supplies dropout in
    /// training; None at inference.
    /// The layers, input side first (ReLU between them).
    pub fn layers(&self) -> &[Linear] {
        &self.layers
    }

    pub fn forward(
        &self,
        x: &Tensor,
        mut masks: Option<&mut DropoutMasks>,
    ) -> candle_core::Result<Tensor> {
        let mut h = x.clone();
        let last = self.layers.len() - 1;
        for (i, l) in self.layers.iter().enumerate() {
            h = l.forward(&h)?;
            if i < last {
                h = h.relu()?;
                if let Some(m) = masks.as_deref_mut() {
                    h = m.apply(&h, self.dropout)?;
                }
            }
        }
        Ok(h)
    }
}

/// Seeded dropout masks.
pub struct DropoutMasks {
    rng: ChaCha8Rng,
}

impl DropoutMasks {
    pub fn new(seed: u64) -> Self {
        DropoutMasks {
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x0d40_5eed),
        }
    }

    pub fn apply(&mut self, h: &Tensor, p: f32) -> candle_core::Result<Tensor> {
        if p <= 0.0 {
            return Ok(h.clone());
        }
        let keep = 1.0 - p;
        let n = h.elem_count();
        let scale = 1.0 / keep;
        // A unit is kept when its random byte is below keep x 256: one
        // draw of the stream serves eight units (exact for keep a multiple
        // of 1/256, as the paper's 0.5; otherwise a 32-bit draw each).
        let bytes = keep * 256.0;
        let mask: Vec<f32> = if bytes.fract() == 0.0 {
            let below = bytes as u32;
            let mut mask = Vec::with_capacity(n);
            while mask.len() < n {
                let draw = self.rng.next_u64().to_le_bytes();
                let take = (n - mask.len()).min(8);
                mask.extend(draw[..take].iter().map(|b| {
                    if u32::from(*b) < below {
                        scale
                    } else {
                        0.0
                    }
                }));
            }
            mask
        } else {
            (0..n)
                .map(|_| {
                    if self.rng.random::<f32>() < keep {
                        scale
                    } else {
                        0.0
                    }
                })
                .collect()
        };
        h * Tensor::from_vec(mask, h.shape(), h.device())?
    }
}

/// Re-initialises every variable (in name order) from `seed`: weights and
/// biases uniform in +-1/sqrt(fan in), like candle's default but
/// reproducible.
pub fn seed_vars(varmap: &VarMap, seed: u64) -> candle_core::Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let data = varmap.data().lock().expect("var map lock");
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        let var: &Var = &data[name];
        let dims = var.dims().to_vec();
        // Linear weights are (out, in); biases (out): fan in is the last
        // weight dimension.
        // Convolution kernels (out, in, 3, 3) or transposed (in, out, 3, 3):
        // the fan in is dims 1..; biases: their length.
        let fan_in = match dims.len() {
            2 => dims[1],
            4 => dims[1] * dims[2] * dims[3],
            _ => dims[0].max(1),
        };
        let bound = 1.0 / (fan_in as f32).sqrt();
        let values: Vec<f32> = (0..var.elem_count())
            .map(|_| rng.random_range(-bound..bound))
            .collect();
        var.set(&Tensor::from_vec(values, dims.as_slice(), var.device())?)?;
    }
    Ok(())
}

/// The paper's optimiser: Adam (candle's AdamW without weight decay).
pub fn adam(varmap: &VarMap, learning_rate: f64) -> candle_core::Result<candle_nn::AdamW> {
    candle_nn::AdamW::new(
        varmap.all_vars(),
        ParamsAdamW {
            lr: learning_rate,
            weight_decay: 0.0,
            ..ParamsAdamW::default()
        },
    )
}

/// Training settings, the paper's by default (but fewer epochs).
#[derive(Clone, Debug)]
pub struct TrainConfig {
    pub epochs: usize,
    pub batch: usize,
    pub learning_rate: f64,
    pub dropout: f32,
    /// Draw each epoch's samples with weights inverse to their class's
    /// frequency (the paper's oversampling).
    pub oversample: bool,
    pub seed: u64,
    /// Keep the weights of the epoch that scored best on the validation
    /// split, not the last epoch's (the paper's).
    pub keep_best: bool,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            epochs: 3000,
            batch: 500,
            learning_rate: 1e-3,
            dropout: 0.5,
            oversample: true,
            seed: 1,
            keep_best: false,
        }
    }
}

/// A trained classifier and its loss per epoch.
pub struct Trained {
    pub varmap: VarMap,
    pub model: Mlp,
    pub losses: Vec<f32>,
    /// The validation split's score after each epoch (empty without one).
    pub validation: Vec<f32>,
    /// The epoch that scored best on the validation split (None without
    /// one); its weights are the ones kept with `keep_best`.
    pub best_epoch: Option<usize>,
}

/// Each epoch's validation score, and the weights of the best so far.
///
/// 3000 epochs of the paper's networks on a few thousand trials fit the
/// training split far past what generalises: the classifiers' training
/// loss keeps falling long after the RMSE of their class on the
/// validation split has flattened, and the regressor's validation MSE is
/// lowest early (epoch 38 on the cubes, 271 on the balls; `losses.png`
/// shows both). The paper holds out a validation split without saying
/// what for; with `keep_best` the model kept is the one that scored best
/// there (as a Keras checkpoint saving the best only), otherwise the last
/// epoch's, and the best epoch is still reported.
pub struct BestWeights {
    keep: bool,
    score: f32,
    epoch: Option<usize>,
    vars: Vec<(String, Tensor)>,
    scores: Vec<f32>,
}

impl BestWeights {
    /// Tracks the scores; copies the best epoch's weights when `keep`.
    pub fn new(keep: bool) -> Self {
        BestWeights {
            keep,
            score: f32::INFINITY,
            epoch: None,
            vars: Vec::new(),
            scores: Vec::new(),
        }
    }

    /// Records epoch `epoch`'s validation score (lower is better), copying
    /// the weights when kept and it is the best so far (a score that is
    /// not finite never is).
    pub fn offer(&mut self, epoch: usize, score: f32, varmap: &VarMap) -> candle_core::Result<()> {
        self.scores.push(score);
        if !(score.is_finite() && score < self.score) {
            return Ok(());
        }
        if self.keep {
            let data = varmap.data().lock().expect("var map lock");
            // A deep copy: the optimiser updates the variables in place.
            self.vars = data
                .iter()
                .map(|(n, v)| Ok((n.clone(), v.as_tensor().copy()?)))
                .collect::<candle_core::Result<_>>()?;
        }
        self.score = score;
        self.epoch = Some(epoch);
        Ok(())
    }

    /// Puts the best epoch's weights back into `varmap` when kept; returns
    /// the validation scores and the best epoch (None if no epoch was
    /// offered or none scored a finite value: the weights are then left as
    /// they are).
    pub fn restore(self, varmap: &VarMap) -> candle_core::Result<(Vec<f32>, Option<usize>)> {
        if self.keep && self.epoch.is_some() {
            let data = varmap.data().lock().expect("var map lock");
            for (name, t) in &self.vars {
                data[name].set(t)?;
            }
        }
        Ok((self.scores, self.epoch))
    }
}

/// Rows and their targets held out of training, to score each epoch on.
pub struct Validation<'a, X> {
    pub x: &'a [X],
    pub y: &'a [u32],
}

// By hand: derived, they would ask for X: Copy.
impl<X> Clone for Validation<'_, X> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<X> Copy for Validation<'_, X> {}

impl<X> Validation<'_, X> {
    /// None when there is nothing to validate on.
    pub fn nonempty(self) -> Option<Self> {
        (!self.x.is_empty() && self.x.len() == self.y.len()).then_some(self)
    }
}

/// RMSE of each row's likeliest class (of `logits`, rows x classes)
/// against its true class.
///
/// A classifier's epoch is picked by what it is judged by, the RMSE of its
/// class: its cross-entropy on the validation split, at the classes' own
/// frequencies, judges a classifier trained with oversampling by its
/// prior, and is lowest within the first few dozen epochs, long before it
/// has learnt the classes (seen on the cube data: the naive classifier
/// kept at epoch 40 scored RMSE 0.97 against 0.66 at the end).
pub fn class_rmse(logits: &Tensor, truth: &[f32]) -> candle_core::Result<f32> {
    let picked = logits.argmax(1)?.to_vec1::<u32>()?;
    let se: f32 = picked
        .iter()
        .zip(truth)
        .map(|(p, t)| (*p as f32 - t).powi(2))
        .sum();
    Ok((se / truth.len().max(1) as f32).sqrt())
}

/// Stacks rows (at least one) into one (rows, width) tensor.
pub(crate) fn stack_rows(x: &[Vec<f32>]) -> candle_core::Result<Tensor> {
    let flat: Vec<f32> = x.iter().flat_map(|r| r.iter().copied()).collect();
    Tensor::from_vec(flat, (x.len(), x[0].len()), &Device::Cpu)
}

/// Trains a classifier over `classes` classes on rows `x` (each `inputs`
/// long, already normalised) and labels `y` (class indices).
pub fn train_classifier(
    x: &[Vec<f32>],
    y: &[u32],
    classes: usize,
    cfg: &TrainConfig,
) -> candle_core::Result<Trained> {
    train_classifier_from(x, y, classes, cfg, None, None, &mut |_, _| {})
}

/// Copies every variable of `from` into the same-named one of `to`
/// (fine-tuning starts from the source model's weights); a variable
/// missing from `from` or of another shape is an error.
pub fn copy_vars(from: &VarMap, to: &VarMap) -> candle_core::Result<()> {
    let src = from.data().lock().expect("var map lock");
    let dst = to.data().lock().expect("var map lock");
    for (name, var) in dst.iter() {
        let Some(s) = src.get(name) else {
            candle_core::bail!("the source model has no variable {name}");
        };
        if s.dims() != var.dims() {
            candle_core::bail!(
                "variable {name} is {:?} in the source model, {:?} here",
                s.dims(),
                var.dims()
            );
        }
        var.set(s.as_tensor())?;
    }
    Ok(())
}

/// [`train_classifier`] starting from `init`'s weights when given, scoring
/// each epoch on `val` when given by the RMSE of its likeliest classes
/// ([`class_rmse`]; the best epoch's weights kept with `cfg.keep_best`),
/// calling `on_epoch(epoch, mean loss)` after each epoch.
pub fn train_classifier_from(
    x: &[Vec<f32>],
    y: &[u32],
    classes: usize,
    cfg: &TrainConfig,
    init: Option<&VarMap>,
    val: Option<Validation<Vec<f32>>>,
    on_epoch: &mut dyn FnMut(usize, f32),
) -> candle_core::Result<Trained> {
    if x.is_empty() || x.len() != y.len() {
        candle_core::bail!(
            "need as many labels as rows, and at least one ({} rows, {} labels)",
            x.len(),
            y.len()
        );
    }
    let inputs = x[0].len();
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
    let model = Mlp::new(vb, inputs, classes, cfg.dropout)?;
    seed_vars(&varmap, cfg.seed)?;
    if let Some(init) = init {
        copy_vars(init, &varmap)?;
    }
    let mut opt = adam(&varmap, cfg.learning_rate)?;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed.wrapping_add(1));
    let mut masks = DropoutMasks::new(cfg.seed);
    // Sampling weights: inverse class frequency.
    let mut freq = vec![0usize; classes];
    for &c in y {
        freq[c as usize] += 1;
    }
    let weights: Vec<f64> = y
        .iter()
        .map(|&c| {
            if cfg.oversample {
                1.0 / freq[c as usize] as f64
            } else {
                1.0
            }
        })
        .collect();
    let total: f64 = weights.iter().sum();
    let mut cumulative = Vec::with_capacity(weights.len());
    let mut acc = 0.0;
    for w in &weights {
        acc += w / total;
        cumulative.push(acc);
    }
    let val = match val.and_then(Validation::nonempty) {
        Some(v) => Some((
            stack_rows(v.x)?,
            v.y.iter().map(|c| *c as f32).collect::<Vec<_>>(),
        )),
        None => None,
    };
    let mut best = BestWeights::new(cfg.keep_best);
    let mut losses = Vec::with_capacity(cfg.epochs);
    for epoch in 0..cfg.epochs {
        let order: Vec<usize> = (0..x.len())
            .map(|_| {
                let u: f64 = rng.random();
                cumulative.partition_point(|c| *c < u).min(x.len() - 1)
            })
            .collect();
        let mut epoch_loss = 0.0;
        let mut batches = 0;
        for chunk in order.chunks(cfg.batch.max(1)) {
            let flat: Vec<f32> = chunk.iter().flat_map(|&i| x[i].iter().copied()).collect();
            let xb = Tensor::from_vec(flat, (chunk.len(), inputs), &dev)?;
            let yb = Tensor::from_vec(
                chunk.iter().map(|&i| y[i]).collect::<Vec<u32>>(),
                chunk.len(),
                &dev,
            )?;
            let logits = model.forward(&xb, Some(&mut masks))?;
            let loss = candle_nn::loss::cross_entropy(&logits, &yb)?;
            opt.backward_step(&loss)?;
            epoch_loss += loss.to_scalar::<f32>()?;
            batches += 1;
        }
        losses.push(epoch_loss / batches as f32);
        if let Some((vx, vy)) = &val {
            best.offer(epoch, class_rmse(&model.forward(vx, None)?, vy)?, &varmap)?;
        }
        on_epoch(epoch, epoch_loss / batches as f32);
    }
    let (validation, best_epoch) = best.restore(&varmap)?;
    Ok(Trained {
        varmap,
        model,
        losses,
        validation,
        best_epoch,
    })
}

/// The raw outputs (logits) for rows `x`.
pub fn predict_logits(model: &Mlp, x: &[Vec<f32>]) -> candle_core::Result<Vec<Vec<f32>>> {
    if x.is_empty() {
        return Ok(Vec::new());
    }
    model.forward(&stack_rows(x)?, None)?.to_vec2::<f32>()
}

/// Class probabilities for rows `x`.
pub fn predict(model: &Mlp, x: &[Vec<f32>]) -> candle_core::Result<Vec<Vec<f32>>> {
    if x.is_empty() {
        return Ok(Vec::new());
    }
    let probs = candle_nn::ops::softmax_last_dim(&model.forward(&stack_rows(x)?, None)?)?;
    probs.to_vec2::<f32>()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each unit is kept (scaled by 1 / keep) or dropped, about `keep` of
    /// them kept, the same masks from the same seed: by bytes for the
    /// paper's 0.5, by 32-bit draws otherwise.
    #[test]
    fn dropout_keeps_its_share_scaled_and_repeats_from_a_seed() {
        let h = Tensor::ones((500, 37), DType::F32, &Device::Cpu).unwrap();
        for p in [0.5f32, 0.3] {
            let keep = 1.0 - p;
            let masked = |seed| {
                DropoutMasks::new(seed)
                    .apply(&h, p)
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap()
            };
            let m = masked(3);
            assert!(m.iter().all(|v| *v == 0.0 || *v == 1.0 / keep), "{p}");
            let kept = m.iter().filter(|v| **v > 0.0).count() as f32 / m.len() as f32;
            assert!(
                (kept - keep).abs() < 0.02,
                "kept {kept} of units with p {p}"
            );
            assert_eq!(m, masked(3));
            assert_ne!(m, masked(4));
        }
        let same = DropoutMasks::new(1).apply(&h, 0.0).unwrap();
        assert_eq!(
            same.sum_all().unwrap().to_scalar::<f32>().unwrap(),
            500.0 * 37.0
        );
    }
}
