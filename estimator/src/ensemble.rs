//! The paper's data-driven ensemble: three pad autoencoders (palm; the
//! fixed finger F3; F1 and F2 sharing one) give 4 x 6 codes; three
//! classifiers (naive on the 106 raw inputs, encoder on 34 inputs: the 7
//! joints, the 24 codes and the 3 strain gauges, encoder-regression on the
//! same 34 with one output); P is the mean of their distributions.
//!
//! The regression output r becomes a distribution by splitting its mass
//! between the two classes around it: r clamped to [0, 4], P(floor r) =
//! 1 - frac(r), P(ceil r) = frac(r). Its mean is then r itself, so the
//! ensemble's expected count keeps the regressor's information.

use candle_core::{DType, Device, Tensor};
use candle_nn::{Optimizer, VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use handful_core::msg::{HandState, COUNT_CLASSES};

use crate::autoencoder::{
    pad_image, train_autoencoder_from, Autoencoder, PadKind, TrainedAutoencoder,
};
use crate::mlp::{
    adam, copy_vars, predict, seed_vars, stack_rows, train_classifier_from, BestWeights,
    DropoutMasks, Mlp, TrainConfig, Validation,
};

/// Per-input z-score normalisation, fitted on training rows.
#[derive(Clone, Debug, PartialEq)]
pub struct Normaliser {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

impl Normaliser {
    pub fn fit(rows: &[Vec<f32>]) -> Self {
        let n = rows.len().max(1) as f32;
        let k = rows.first().map_or(0, Vec::len);
        let mean: Vec<f32> = (0..k)
            .map(|j| rows.iter().map(|r| r[j]).sum::<f32>() / n)
            .collect();
        let std = (0..k)
            .map(|j| {
                let v = rows.iter().map(|r| (r[j] - mean[j]).powi(2)).sum::<f32>() / n;
                // Constant inputs pass through unscaled.
                if v > 1e-12 {
                    v.sqrt()
                } else {
                    1.0
                }
            })
            .collect();
        Normaliser { mean, std }
    }

    pub fn apply(&self, row: &[f32]) -> Vec<f32> {
        row.iter()
            .zip(self.mean.iter().zip(&self.std))
            .map(|(v, (m, s))| (v - m) / s)
            .collect()
    }
}

/// A regression output as a distribution over the count classes.
pub fn regression_distribution(r: f32) -> [f32; COUNT_CLASSES] {
    let top = (COUNT_CLASSES - 1) as f32;
    let r = if r.is_finite() {
        r.clamp(0.0, top)
    } else {
        0.0
    };
    let lo = r.floor();
    let frac = r - lo;
    let mut p = [0.0; COUNT_CLASSES];
    p[lo as usize] += 1.0 - frac;
    if frac > 0.0 {
        p[lo as usize + 1] += frac;
    }
    p
}

/// How many raw inputs a hand state gives (the paper's 106).
pub const RAW_INPUTS: usize = 106;

/// The paper's 106 raw inputs of a hand state.
pub fn raw_inputs(h: &HandState) -> Vec<f32> {
    let t = &h.tactile;
    h.joints
        .iter()
        .chain(t.palm.iter().chain(&t.f1).chain(&t.f2).chain(&t.f3))
        .chain(&h.strain)
        .map(|v| *v as f32)
        .collect()
}

/// Training settings of the whole ensemble.
#[derive(Clone, Debug)]
pub struct EnsembleConfig {
    pub classifier: TrainConfig,
    pub autoencoder_epochs: usize,
}

pub struct Ensemble {
    pub palm: TrainedAutoencoder,
    pub f3: TrainedAutoencoder,
    pub f12: TrainedAutoencoder,
    pub naive: (VarMap, Mlp),
    pub encoder: (VarMap, Mlp),
    pub regression: (VarMap, Mlp),
    pub raw_norm: Normaliser,
    pub coded_norm: Normaliser,
    /// Normalisation of the tactile images fed to the autoencoders.
    pub pad_scale: f32,
    /// Training loss per epoch of each part, then each part's validation
    /// score as "<part> (validation)" (the classifiers' class RMSE, the
    /// others' MSE; empty for a loaded model).
    pub losses: Vec<(String, Vec<f32>)>,
    /// The epoch each part scored best on the validation split (the one
    /// kept with `keep_best`); empty when trained without a validation
    /// split, and for a loaded model.
    pub best_epochs: Vec<(String, usize)>,
}

/// The four pads of `h` as the autoencoders' images (palm, F1, F2, F3),
/// divided by `scale`.
pub(crate) fn pad_images(h: &HandState, scale: f32) -> [[f32; 24]; 4] {
    let t = &h.tactile;
    let img = |k, c| pad_image(k, c).map(|v| v / scale);
    [
        img(PadKind::Palm, &t.palm),
        img(PadKind::Finger, &t.f1),
        img(PadKind::Finger, &t.f2),
        img(PadKind::Finger, &t.f3),
    ]
}

fn codes(ae: &Autoencoder, images: &[[f32; 24]]) -> candle_core::Result<Vec<Vec<f32>>> {
    let flat: Vec<f32> = images.iter().flat_map(|i| i.iter().copied()).collect();
    let x = Tensor::from_vec(flat, (images.len(), 24), &Device::Cpu)?;
    ae.encode(&x, None)?.to_vec2::<f32>()
}

impl Ensemble {
    /// Freezes the autoencoders' convolutions: the model is final.
    pub fn freeze(&self) -> candle_core::Result<()> {
        for ae in [&self.palm, &self.f3, &self.f12] {
            ae.model.freeze()?;
        }
        Ok(())
    }

    fn pads(&self, h: &HandState) -> [[f32; 24]; 4] {
        pad_images(h, self.pad_scale)
    }

    /// The 34 encoder inputs: 7 joints, palm/F1/F2/F3 codes, 3 strain.
    pub fn coded_inputs(&self, hands: &[HandState]) -> candle_core::Result<Vec<Vec<f32>>> {
        let pads: Vec<[[f32; 24]; 4]> = hands.iter().map(|h| self.pads(h)).collect();
        let pick = |k: usize| pads.iter().map(|p| p[k]).collect::<Vec<_>>();
        // F1 and F2 share an autoencoder: one call for both.
        let mut moving = pick(1);
        moving.extend(pick(2));
        let mut f12 = codes(&self.f12.model, &moving)?;
        let f2 = f12.split_off(hands.len());
        let (palm, f1, f3) = (
            codes(&self.palm.model, &pick(0))?,
            f12,
            codes(&self.f3.model, &pick(3))?,
        );
        Ok(hands
            .iter()
            .enumerate()
            .map(|(i, h)| {
                let mut v: Vec<f32> = h.joints.iter().map(|x| *x as f32).collect();
                for c in [&palm[i], &f1[i], &f2[i], &f3[i]] {
                    v.extend_from_slice(c);
                }
                v.extend(h.strain.iter().map(|x| *x as f32));
                v
            })
            .collect())
    }

    /// P for each hand state: the mean of the three distributions.
    pub fn predict(&self, hands: &[HandState]) -> candle_core::Result<Vec<[f32; COUNT_CLASSES]>> {
        Ok(self
            .predict_parts(hands)?
            .iter()
            .map(PartOutputs::ensemble)
            .collect())
    }

    /// The three classifiers' outputs for each hand state.
    pub fn predict_parts(&self, hands: &[HandState]) -> candle_core::Result<Vec<PartOutputs>> {
        if hands.is_empty() {
            return Ok(Vec::new());
        }
        let raw: Vec<Vec<f32>> = hands
            .iter()
            .map(|h| self.raw_norm.apply(&raw_inputs(h)))
            .collect();
        let coded: Vec<Vec<f32>> = self
            .coded_inputs(hands)?
            .iter()
            .map(|r| self.coded_norm.apply(r))
            .collect();
        let pn = predict(&self.naive.1, &raw)?;
        let pe = predict(&self.encoder.1, &coded)?;
        let flat: Vec<f32> = coded.iter().flatten().copied().collect();
        let x = Tensor::from_vec(flat, (coded.len(), 34), &Device::Cpu)?;
        let r = self
            .regression
            .1
            .forward(&x, None)?
            .flatten_all()?
            .to_vec1::<f32>()?;
        let arr = |v: &[f32]| -> [f32; COUNT_CLASSES] { std::array::from_fn(|k| v[k]) };
        Ok((0..hands.len())
            .map(|i| PartOutputs {
                naive: arr(&pn[i]),
                encoder: arr(&pe[i]),
                regression: r[i],
            })
            .collect())
    }
}

/// The ensemble's three members' outputs for one hand state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PartOutputs {
    pub naive: [f32; COUNT_CLASSES],
    pub encoder: [f32; COUNT_CLASSES],
    /// The encoder-regression's count.
    pub regression: f32,
}

impl PartOutputs {
    /// P: the mean of the three distributions.
    pub fn ensemble(&self) -> [f32; COUNT_CLASSES] {
        let pr = regression_distribution(self.regression);
        std::array::from_fn(|k| (self.naive[k] + self.encoder[k] + pr[k]) / 3.0)
    }

    pub fn all_finite(&self) -> bool {
        self.regression.is_finite()
            && self
                .naive
                .iter()
                .chain(&self.encoder)
                .all(|v| v.is_finite())
    }
}

/// What training a regressor gives: its weights, the training and the
/// validation loss per epoch, the best epoch on validation.
type TrainedRegressor = (VarMap, Mlp, Vec<f32>, Vec<f32>, Option<usize>);

/// Trains the regressor (34 inputs, one output) with MSE, scoring each
/// epoch by its MSE on `val` when given (the best kept with
/// `cfg.keep_best`).
fn train_regressor(
    x: &[Vec<f32>],
    y: &[u32],
    cfg: &TrainConfig,
    init: Option<&VarMap>,
    val: Option<Validation<Vec<f32>>>,
    on_epoch: &mut dyn FnMut(usize, f32),
) -> candle_core::Result<TrainedRegressor> {
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let model = Mlp::new(
        VarBuilder::from_varmap(&varmap, DType::F32, &dev),
        x[0].len(),
        1,
        cfg.dropout,
    )?;
    seed_vars(&varmap, cfg.seed ^ 0x5e_9e55)?;
    if let Some(init) = init {
        copy_vars(init, &varmap)?;
    }
    let mut opt = adam(&varmap, cfg.learning_rate)?;
    let mut masks = DropoutMasks::new(cfg.seed ^ 0x5e_9e55);
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x5e_9e55);
    let val = match val.and_then(Validation::nonempty) {
        Some(v) => Some((
            stack_rows(v.x)?,
            Tensor::from_vec(
                v.y.iter().map(|c| *c as f32).collect::<Vec<_>>(),
                (v.y.len(), 1),
                &dev,
            )?,
        )),
        None => None,
    };
    let mut best = BestWeights::new(cfg.keep_best);
    let mut losses = Vec::with_capacity(cfg.epochs);
    for epoch in 0..cfg.epochs {
        let mut order: Vec<usize> = (0..x.len()).collect();
        for i in (1..order.len()).rev() {
            order.swap(i, rng.random_range(0..=i));
        }
        let (mut sum, mut n) = (0.0, 0);
        for chunk in order.chunks(cfg.batch.max(1)) {
            let flat: Vec<f32> = chunk.iter().flat_map(|&i| x[i].iter().copied()).collect();
            let xb = Tensor::from_vec(flat, (chunk.len(), x[0].len()), &dev)?;
            let yb = Tensor::from_vec(
                chunk.iter().map(|&i| y[i] as f32).collect::<Vec<_>>(),
                (chunk.len(), 1),
                &dev,
            )?;
            let loss = candle_nn::loss::mse(&model.forward(&xb, Some(&mut masks))?, &yb)?;
            opt.backward_step(&loss)?;
            sum += loss.to_scalar::<f32>()?;
            n += 1;
        }
        losses.push(sum / n as f32);
        if let Some((vx, vy)) = &val {
            let loss = candle_nn::loss::mse(&model.forward(vx, None)?, vy)?;
            best.offer(epoch, loss.to_scalar::<f32>()?, &varmap)?;
        }
        on_epoch(epoch, sum / n as f32);
    }
    let (validation, best_epoch) = best.restore(&varmap)?;
    Ok((varmap, model, losses, validation, best_epoch))
}

/// The largest tactile reading of any pad of any hand state (the pads'
/// common scale; at least 1e-6).
fn largest_reading(hands: &[HandState]) -> f32 {
    hands
        .iter()
        .flat_map(|h| {
            h.tactile
                .palm
                .iter()
                .chain(&h.tactile.f1)
                .chain(&h.tactile.f2)
                .chain(&h.tactile.f3)
        })
        .fold(0.0f64, |m, v| m.max(*v))
        .max(1e-6) as f32
}

/// Trains the whole ensemble on before-lift hand states and labels (class
/// indices: counts of 4 or more are class 4).
pub fn train_ensemble(
    hands: &[HandState],
    labels: &[u32],
    cfg: &EnsembleConfig,
) -> candle_core::Result<Ensemble> {
    train_ensemble_from(hands, labels, cfg, None, None, &|_, _, _| {})
}

/// How a network's validation curve is named beside its training loss in
/// `Ensemble::losses`.
pub const VALIDATION_SUFFIX: &str = " (validation)";

/// The parts of the ensemble in training order, as `on_epoch` names them.
pub const ENSEMBLE_PARTS: [&str; 6] = [
    "autoencoder palm",
    "autoencoder f3",
    "autoencoder f1/f2",
    "naive",
    "encoder",
    "encoder-regression",
];

/// [`train_ensemble`], fine-tuning `init` when given (its weights are the
/// start; normalisation and pad scale are fitted anew), each part scored
/// after each epoch on `val` when given (before-lift hand states and
/// labels held out of training; the best epoch kept with
/// `cfg.classifier.keep_best`), calling `on_epoch(part, epoch, loss)`
/// after each epoch of each part.
pub fn train_ensemble_from(
    hands: &[HandState],
    labels: &[u32],
    cfg: &EnsembleConfig,
    init: Option<&Ensemble>,
    val: Option<Validation<HandState>>,
    on_epoch: &(dyn Fn(&str, usize, f32) + Sync),
) -> candle_core::Result<Ensemble> {
    if hands.is_empty() || hands.len() != labels.len() {
        candle_core::bail!(
            "need one label per hand state, and at least one ({} and {})",
            hands.len(),
            labels.len()
        );
    }
    let class_of = |l: &u32| (*l).min(COUNT_CLASSES as u32 - 1);
    let classes: Vec<u32> = labels.iter().map(class_of).collect();
    let val = val.and_then(Validation::nonempty);
    let val_hands = val.map_or(&[][..], |v| v.x);
    let val_classes: Vec<u32> = val.map_or(Vec::new(), |v| v.y.iter().map(class_of).collect());
    // One scale for all pads: their largest reading.
    // Normalisation is always fitted on the data trained on: a target
    // domain's sensors (offsets, noise, dead cells) differ from the
    // source's, and the source's scales can blow the new readings up
    // until every unit saturates (seen: a foam-cube transfer that
    // answered one class for everything). The weights carry over.
    let pad_scale = largest_reading(hands);
    let scaled = |k, c: &[f64; 24]| pad_image(k, c).map(|v| v / pad_scale);
    let palm_imgs: Vec<[f32; 24]> = hands
        .iter()
        .map(|h| scaled(PadKind::Palm, &h.tactile.palm))
        .collect();
    let f3_imgs: Vec<[f32; 24]> = hands
        .iter()
        .map(|h| scaled(PadKind::Finger, &h.tactile.f3))
        .collect();
    let f12 = |hands: &[HandState]| -> Vec<[f32; 24]> {
        hands
            .iter()
            .flat_map(|h| {
                [
                    scaled(PadKind::Finger, &h.tactile.f1),
                    scaled(PadKind::Finger, &h.tactile.f2),
                ]
            })
            .collect()
    };
    let f12_imgs = f12(hands);
    // The validation split's images, on the training split's scale.
    let val_palm: Vec<[f32; 24]> = val_hands
        .iter()
        .map(|h| scaled(PadKind::Palm, &h.tactile.palm))
        .collect();
    let val_f3: Vec<[f32; 24]> = val_hands
        .iter()
        .map(|h| scaled(PadKind::Finger, &h.tactile.f3))
        .collect();
    let val_f12 = f12(val_hands);
    let (e, b, s) = (
        cfg.autoencoder_epochs,
        cfg.classifier.batch,
        cfg.classifier.seed,
    );
    // The parts are small: each trains fastest on one core (docs/
    // benchmarks.md), so independent parts train side by side, two at a
    // time. Each has its own seeded streams: the result does not depend on
    // the order they finish in.
    let ae = |k: usize, imgs: &[[f32; 24]], val: &[[f32; 24]], init: Option<&VarMap>| {
        let part = ENSEMBLE_PARTS[k];
        let keep = cfg.classifier.keep_best;
        train_autoencoder_from(imgs, e, b, s + k as u64, init, val, keep, &mut |ep, l| {
            on_epoch(part, ep, l)
        })
    };
    let raw: Vec<Vec<f32>> = hands.iter().map(raw_inputs).collect();
    let raw_norm = Normaliser::fit(&raw);
    let raw: Vec<Vec<f32>> = raw.iter().map(|r| raw_norm.apply(r)).collect();
    let val_raw: Vec<Vec<f32>> = val_hands
        .iter()
        .map(|h| raw_norm.apply(&raw_inputs(h)))
        .collect();
    let (first, second) = std::thread::scope(|scope| {
        let a = scope.spawn(|| {
            let palm = ae(0, &palm_imgs, &val_palm, init.map(|i| &i.palm.varmap))?;
            let f3 = ae(1, &f3_imgs, &val_f3, init.map(|i| &i.f3.varmap))?;
            candle_core::Result::Ok((palm, f3))
        });
        let b = scope.spawn(|| {
            let f12 = ae(2, &f12_imgs, &val_f12, init.map(|i| &i.f12.varmap))?;
            let naive = train_classifier_from(
                &raw,
                &classes,
                COUNT_CLASSES,
                &cfg.classifier,
                init.map(|i| &i.naive.0),
                Some(Validation {
                    x: &val_raw,
                    y: &val_classes,
                }),
                &mut |ep, l| on_epoch(ENSEMBLE_PARTS[3], ep, l),
            )?;
            candle_core::Result::Ok((f12, naive))
        });
        (
            a.join().expect("autoencoder thread"),
            b.join().expect("autoencoder thread"),
        )
    });
    let ((palm, f3), (f12, naive)) = (first?, second?);
    // Per part: training losses, validation losses, the epoch kept.
    let mut curves: Vec<(Vec<f32>, Vec<f32>, Option<usize>)> = vec![
        (
            palm.losses.clone(),
            palm.validation.clone(),
            palm.best_epoch,
        ),
        (f3.losses.clone(), f3.validation.clone(), f3.best_epoch),
        (f12.losses.clone(), f12.validation.clone(), f12.best_epoch),
        (naive.losses, naive.validation, naive.best_epoch),
    ];
    let blank = |outputs| {
        Mlp::new(
            VarBuilder::from_varmap(&VarMap::new(), DType::F32, &Device::Cpu),
            34,
            outputs,
            0.5,
        )
    };
    let mut ens = Ensemble {
        palm,
        f3,
        f12,
        naive: (naive.varmap, naive.model),
        encoder: (VarMap::new(), blank(COUNT_CLASSES)?),
        regression: (VarMap::new(), blank(1)?),
        raw_norm,
        coded_norm: Normaliser {
            mean: vec![0.0; 34],
            std: vec![1.0; 34],
        },
        pad_scale,
        losses: Vec::new(),
        best_epochs: Vec::new(),
    };
    let coded = ens.coded_inputs(hands)?;
    ens.coded_norm = Normaliser::fit(&coded);
    let coded: Vec<Vec<f32>> = coded.iter().map(|r| ens.coded_norm.apply(r)).collect();
    let val_coded: Vec<Vec<f32>> = if val_hands.is_empty() {
        Vec::new()
    } else {
        ens.coded_inputs(val_hands)?
            .iter()
            .map(|r| ens.coded_norm.apply(r))
            .collect()
    };
    let val_coded = Validation {
        x: &val_coded,
        y: &val_classes,
    };
    let enc_cfg = TrainConfig {
        seed: s + 3,
        ..cfg.classifier.clone()
    };
    let reg_cfg = TrainConfig {
        seed: s + 4,
        ..cfg.classifier.clone()
    };
    let (encoder, regression) = std::thread::scope(|scope| {
        let a = scope.spawn(|| {
            train_classifier_from(
                &coded,
                &classes,
                COUNT_CLASSES,
                &enc_cfg,
                init.map(|i| &i.encoder.0),
                Some(val_coded),
                &mut |ep, l| on_epoch(ENSEMBLE_PARTS[4], ep, l),
            )
        });
        let b = scope.spawn(|| {
            train_regressor(
                &coded,
                &classes,
                &reg_cfg,
                init.map(|i| &i.regression.0),
                Some(val_coded),
                &mut |ep, l| on_epoch(ENSEMBLE_PARTS[5], ep, l),
            )
        });
        (
            a.join().expect("classifier thread"),
            b.join().expect("classifier thread"),
        )
    });
    let (encoder, (rv, rm, rl, rval, rbest)) = (encoder?, regression?);
    curves.push((encoder.losses, encoder.validation, encoder.best_epoch));
    curves.push((rl, rval, rbest));
    ens.encoder = (encoder.varmap, encoder.model);
    ens.regression = (rv, rm);
    for (part, (train, _, best)) in ENSEMBLE_PARTS.iter().zip(&curves) {
        ens.losses.push((part.to_string(), train.clone()));
        if let Some(epoch) = best {
            ens.best_epochs.push((part.to_string(), *epoch));
        }
    }
    for (part, (_, validation, _)) in ENSEMBLE_PARTS.iter().zip(curves) {
        if !validation.is_empty() {
            ens.losses
                .push((format!("{part}{VALIDATION_SUFFIX}"), validation));
        }
    }
    ens.freeze()?;
    Ok(ens)
}

/// What a saved ensemble says about itself (`ensemble.json`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EnsembleCard {
    pub format: String,
    pub version: u32,
    pub object_kind: handful_core::msg::ObjectKind,
    pub raw_inputs: usize,
    pub coded_inputs: usize,
    pub classes: Vec<String>,
    pub raw_mean: Vec<f32>,
    pub raw_std: Vec<f32>,
    pub coded_mean: Vec<f32>,
    pub coded_std: Vec<f32>,
    pub pad_scale: f32,
}

pub const CARD_FORMAT: &str = "handful-ensemble";
/// The ensemble's own card in a model directory (weights' normalisation).
pub const ENSEMBLE_CARD: &str = "ensemble.json";
pub const CARD_VERSION: u32 = 1;
const PARTS: [&str; 6] = ["palm", "f3", "f12", "naive", "encoder", "regression"];

#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("model {path}: {why}")]
    Bad { path: String, why: String },
    #[error("model {path} is for {found:?} objects, the data are {wanted:?}")]
    WrongKind {
        path: String,
        found: handful_core::msg::ObjectKind,
        wanted: handful_core::msg::ObjectKind,
    },
}

impl Ensemble {
    fn vars(&self) -> [&VarMap; 6] {
        [
            &self.palm.varmap,
            &self.f3.varmap,
            &self.f12.varmap,
            &self.naive.0,
            &self.encoder.0,
            &self.regression.0,
        ]
    }

    /// Writes the weights (safetensors, one file per part) and `card.json`.
    pub fn save(
        &self,
        dir: &std::path::Path,
        object_kind: handful_core::msg::ObjectKind,
    ) -> Result<(), ModelError> {
        let bad = |why: String| ModelError::Bad {
            path: dir.display().to_string(),
            why,
        };
        std::fs::create_dir_all(dir).map_err(|e| bad(e.to_string()))?;
        for (name, vars) in PARTS.iter().zip(self.vars()) {
            vars.save(dir.join(format!("{name}.safetensors")))
                .map_err(|e| bad(e.to_string()))?;
        }
        let card = EnsembleCard {
            format: CARD_FORMAT.into(),
            version: CARD_VERSION,
            object_kind,
            raw_inputs: self.raw_norm.mean.len(),
            coded_inputs: self.coded_norm.mean.len(),
            classes: ["0", "1", "2", "3", ">=4"].map(String::from).to_vec(),
            raw_mean: self.raw_norm.mean.clone(),
            raw_std: self.raw_norm.std.clone(),
            coded_mean: self.coded_norm.mean.clone(),
            coded_std: self.coded_norm.std.clone(),
            pad_scale: self.pad_scale,
        };
        std::fs::write(
            dir.join(ENSEMBLE_CARD),
            serde_json::to_string_pretty(&card).expect("serialises"),
        )
        .map_err(|e| bad(e.to_string()))
    }

    /// Loads a saved ensemble, refusing one made for another object kind,
    /// another format version or other input sizes, and naming the file
    /// that is missing or corrupt.
    pub fn load(
        dir: &std::path::Path,
        object_kind: handful_core::msg::ObjectKind,
    ) -> Result<(Ensemble, EnsembleCard), ModelError> {
        let card_path = dir.join(ENSEMBLE_CARD);
        let bad = |path: &std::path::Path, why: String| ModelError::Bad {
            path: path.display().to_string(),
            why,
        };
        let text =
            std::fs::read_to_string(&card_path).map_err(|e| bad(&card_path, e.to_string()))?;
        let card: EnsembleCard =
            serde_json::from_str(&text).map_err(|e| bad(&card_path, e.to_string()))?;
        if card.format != CARD_FORMAT || card.version > CARD_VERSION {
            return Err(bad(
                &card_path,
                format!(
                    "format {} v{} is not {CARD_FORMAT} v{CARD_VERSION} or older",
                    card.format, card.version
                ),
            ));
        }
        if card.raw_inputs != 106
            || card.coded_inputs != 34
            || card.raw_mean.len() != 106
            || card.coded_mean.len() != 34
        {
            return Err(bad(
                &card_path,
                format!(
                    "inputs {} and {}, expected 106 and 34",
                    card.raw_inputs, card.coded_inputs
                ),
            ));
        }
        if card.object_kind != object_kind {
            return Err(ModelError::WrongKind {
                path: dir.display().to_string(),
                found: card.object_kind,
                wanted: object_kind,
            });
        }
        let dev = Device::Cpu;
        let mut maps: Vec<VarMap> = (0..6).map(|_| VarMap::new()).collect();
        let vb = |m: &VarMap| VarBuilder::from_varmap(m, DType::F32, &dev);
        let shape_err = |e: candle_core::Error| bad(dir, e.to_string());
        let palm = Autoencoder::new(vb(&maps[0]), 0.5).map_err(shape_err)?;
        let f3 = Autoencoder::new(vb(&maps[1]), 0.5).map_err(shape_err)?;
        let f12 = Autoencoder::new(vb(&maps[2]), 0.5).map_err(shape_err)?;
        let naive = Mlp::new(vb(&maps[3]), 106, COUNT_CLASSES, 0.5).map_err(shape_err)?;
        let encoder = Mlp::new(vb(&maps[4]), 34, COUNT_CLASSES, 0.5).map_err(shape_err)?;
        let regression = Mlp::new(vb(&maps[5]), 34, 1, 0.5).map_err(shape_err)?;
        for (name, map) in PARTS.iter().zip(maps.iter_mut()) {
            let path = dir.join(format!("{name}.safetensors"));
            if !path.exists() {
                return Err(bad(&path, "missing".into()));
            }
            map.load(&path).map_err(|e| bad(&path, e.to_string()))?;
        }
        let mut maps = maps.into_iter();
        let mut next = || maps.next().expect("six parts");
        let ae = |varmap, model| TrainedAutoencoder {
            varmap,
            model,
            losses: Vec::new(),
            validation: Vec::new(),
            best_epoch: None,
        };
        let ens = Ensemble {
            palm: ae(next(), palm),
            f3: ae(next(), f3),
            f12: ae(next(), f12),
            naive: (next(), naive),
            encoder: (next(), encoder),
            regression: (next(), regression),
            raw_norm: Normaliser {
                mean: card.raw_mean.clone(),
                std: card.raw_std.clone(),
            },
            coded_norm: Normaliser {
                mean: card.coded_mean.clone(),
                std: card.coded_std.clone(),
            },
            pad_scale: card.pad_scale,
            losses: Vec::new(),
            best_epochs: Vec::new(),
        };
        ens.freeze().map_err(|e| bad(dir, e.to_string()))?;
        Ok((ens, card))
    }
}
