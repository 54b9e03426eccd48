//! `handful train`: fits every method of a model on labelled trials and
//! writes the model directory (crate::model), with the test split's
//! evaluation in the card and the report.
//!
//! The split is by a hash of robot and trial id (60/20/20 as the paper,
//! 40/10/50 when fine-tuning): train fits, validation calibrates ours,
//! test is only scored. With `from`, every learnt part starts from the
//! source model's weights and normalisation (transfer learning); the force
//! lines are refitted on the new data (they have two numbers each).

use std::path::{Path, PathBuf};
use std::time::Instant;

use handful_core::msg::{ObjectKind, COUNT_CLASSES};
use handful_recorder::dataset::{Split, SplitFractions};

use crate::closing::closing_inputs;
use crate::closing::ClosingModel;
use crate::ensemble::{train_ensemble_from, EnsembleConfig, ModelError};
use crate::evaluate::{evaluate, Evaluation};
use crate::force::ForceRegression;
use crate::gbdt::GbdtConfig;
use crate::mlp::{TrainConfig, Validation};
use crate::model::{Model, ModelCard, SplitCounts, TrainingInfo, MODEL_FORMAT, MODEL_VERSION};
use crate::plots;
use crate::samples::{load_samples, DataError, Sample};
use crate::volume::VolumeBound;
use crate::TrialInput;

#[derive(Clone, Debug)]
pub struct TrainRequest {
    pub objects: ObjectKind,
    pub data: Vec<PathBuf>,
    pub out: PathBuf,
    pub epochs: usize,
    /// The autoencoders' epochs (the paper: as many as the classifiers').
    pub autoencoder_epochs: usize,
    pub from: Option<PathBuf>,
    pub seed: u64,
    pub batch: usize,
    /// None: the paper's (60/20/20, or 40/10/50 with `from`).
    pub split: Option<SplitFractions>,
    /// Ball diameter or cube edge for the volume bound, m (default: the
    /// kind's nominal size).
    pub object_size: Option<f64>,
    /// The command line, for the card.
    pub command: String,
    /// Our estimator's boosting settings.
    pub trees: GbdtConfig,
    /// Keep each network's weights from the epoch that scored best on the
    /// validation split instead of the last epoch's (the paper's).
    pub keep_best: bool,
}

/// The paper's epochs of each network.
pub const PAPER_EPOCHS: usize = 3000;
/// The paper's batch size.
pub const PAPER_BATCH: usize = 500;
/// The seed of the networks' initial weights and of the batches, unless
/// told otherwise.
pub const DEFAULT_TRAIN_SEED: u64 = 1;

impl TrainRequest {
    /// The paper's settings ([`PAPER_EPOCHS`], [`PAPER_BATCH`]) for `objects`.
    pub fn new(objects: ObjectKind, data: Vec<PathBuf>, out: PathBuf) -> Self {
        TrainRequest {
            objects,
            data,
            out,
            epochs: PAPER_EPOCHS,
            autoencoder_epochs: PAPER_EPOCHS,
            from: None,
            seed: DEFAULT_TRAIN_SEED,
            batch: PAPER_BATCH,
            split: None,
            object_size: None,
            command: String::new(),
            trees: GbdtConfig::default(),
            keep_best: false,
        }
    }

    pub fn fractions(&self) -> SplitFractions {
        self.split.unwrap_or(if self.from.is_some() {
            SplitFractions::TRANSFER
        } else {
            SplitFractions::SIM
        })
    }
}

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error("{0} already holds a model (card.json); choose another --out or remove it")]
    Exists(String),
    #[error(
        "the data hold {0} labelled trials, {1} of them in the training split: too few to train on"
    )]
    TooFew(usize, usize),
    #[error("fitting {part}: {why}")]
    Fit { part: String, why: String },
    #[error("{0}")]
    Eval(String),
    #[error("{0}")]
    Bad(String),
}

/// What training reports as it goes.
pub enum Progress<'a> {
    Reading {
        file: usize,
        files: usize,
        path: &'a Path,
    },
    /// One epoch of a part done.
    Epoch {
        part: &'a str,
        epoch: usize,
        epochs: usize,
        loss: f32,
    },
}

/// What `train` did.
pub struct Trained {
    pub model: Model,
    /// On the test split.
    pub test: Option<Evaluation>,
}

fn fit_err(part: &str) -> impl Fn(candle_core::Error) -> TrainError + '_ {
    move |e| TrainError::Fit {
        part: part.into(),
        why: e.to_string(),
    }
}

pub fn train(
    req: &TrainRequest,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<Trained, TrainError> {
    let started = Instant::now();
    let bad = |m: String| Err(TrainError::Bad(m));
    if req.epochs == 0 || req.autoencoder_epochs == 0 {
        return bad(format!(
            "--epochs {} / --autoencoder-epochs {}: give at least 1 (an untrained network is no model)",
            req.epochs, req.autoencoder_epochs
        ));
    }
    if req.batch == 0 {
        return bad("--batch 0: give at least 1 trial a batch".into());
    }
    if let Some(size) = req.object_size {
        if !(size.is_finite() && size > 0.0) {
            return bad(format!(
                "--object-size {size}: give the ball's diameter or the cube's edge in m, above 0"
            ));
        }
    }
    if req.out.join("card.json").exists() {
        return Err(TrainError::Exists(req.out.display().to_string()));
    }
    // The source may be for another kind: the paper fine-tunes its
    // simulated-cube model on real foam cubes.
    let source = match &req.from {
        Some(dir) => Some(Model::open(dir)?),
        None => None,
    };
    let loaded = load_samples(&req.data, req.objects, &mut |file, files, path| {
        progress(Progress::Reading { file, files, path })
    })?;
    let fractions = req.fractions();
    let mut parts: [Vec<&Sample>; 3] = Default::default();
    for s in &loaded.samples {
        let k = match s.split(fractions) {
            Split::Train => 0,
            Split::Validation => 1,
            Split::Test => 2,
        };
        parts[k].push(s);
    }
    let [train_set, validation_set, test_set] = &parts;
    if train_set.len() < 2 {
        return Err(TrainError::TooFew(loaded.samples.len(), train_set.len()));
    }
    if req.keep_best && validation_set.is_empty() {
        return bad(format!(
            "--keep-best picks epochs on the validation split, and these {} trials put none in it (more piles would)",
            loaded.samples.len()
        ));
    }
    let mut part_seconds = Vec::new();
    let mut timed =
        |name: &str, t: Instant| part_seconds.push((name.to_string(), t.elapsed().as_secs_f64()));

    // The analytical baselines.
    let t = Instant::now();
    let pairs = |after: bool| -> Vec<(TrialInput, u32)> {
        train_set
            .iter()
            .filter_map(|s| {
                let i = if after {
                    s.after_input()?
                } else {
                    s.before_input()
                };
                Some((i, s.label))
            })
            .collect()
    };
    let force_before =
        ForceRegression::fit(&pairs(false), "before_lift").map_err(|e| TrainError::Fit {
            part: "force before lift".into(),
            why: e.to_string(),
        })?;
    // Not every collection can fit it (no after-lift frames, or nothing
    // felt after the lift in any training trial): the model goes without,
    // said so.
    let force_after = ForceRegression::fit(&pairs(true), "after_lift")
        .inspect_err(|e| tracing::warn!("the force after lift is not fitted: {e}"))
        .ok();
    let object_size = req.object_size.unwrap_or(req.objects.nominal_size());
    let volume = VolumeBound::new(req.objects, req.objects.volume_of(object_size));
    timed("force and volume", t);

    // The paper's ensemble.
    let t = Instant::now();
    let classifier = TrainConfig {
        epochs: req.epochs,
        batch: req.batch,
        seed: req.seed,
        keep_best: req.keep_best,
        ..TrainConfig::default()
    };
    let cfg = EnsembleConfig {
        classifier: classifier.clone(),
        autoencoder_epochs: req.autoencoder_epochs,
    };
    let hands: Vec<_> = train_set.iter().map(|s| s.before.0).collect();
    let labels: Vec<u32> = train_set.iter().map(|s| s.label).collect();
    let val_hands: Vec<_> = validation_set.iter().map(|s| s.before.0).collect();
    let val_labels: Vec<u32> = validation_set.iter().map(|s| s.label).collect();
    let ensemble = train_ensemble_from(
        &hands,
        &labels,
        &cfg,
        source.as_ref().map(|m| &m.ensemble),
        Some(Validation {
            x: &val_hands,
            y: &val_labels,
        }),
        &|part, epoch, loss| {
            let epochs = if part.starts_with("autoencoder") {
                cfg.autoencoder_epochs
            } else {
                cfg.classifier.epochs
            };
            progress(Progress::Epoch {
                part,
                epoch,
                epochs,
                loss,
            })
        },
    )
    .map_err(fit_err("the ensemble"))?;
    timed("ensemble", t);

    // Ours.
    let t = Instant::now();
    let rows = |set: &[&Sample]| -> Vec<(Vec<f32>, u32)> {
        set.iter()
            .map(|s| {
                let i = s.before_input();
                let bound = volume.bound(&i.hand.joints);
                (closing_inputs(&i.hand, &i.arm, bound, &s.closing), s.label)
            })
            .collect()
    };
    let closing = ClosingModel::train(
        &rows(train_set),
        &rows(validation_set),
        &req.trees,
        source.as_ref().map(|m| &m.closing),
        &mut |part, round, loss| {
            progress(Progress::Epoch {
                part,
                epoch: round,
                epochs: req.trees.rounds,
                loss: loss as f32,
            })
        },
    )
    .map_err(|why| TrainError::Fit {
        part: "the closing model".into(),
        why,
    })?;
    timed("closing", t);

    let mut histogram = [0u64; COUNT_CLASSES];
    for s in &loaded.samples {
        histogram[crate::class_of(s.label as f64)] += 1;
    }
    let name = req
        .out
        .file_name()
        .map_or("model".into(), |n| n.to_string_lossy().to_string());
    let card = ModelCard {
        format: MODEL_FORMAT.into(),
        version: MODEL_VERSION,
        name,
        object_kind: req.objects,
        classes: ["0", "1", "2", "3", ">=4"].map(String::from).to_vec(),
        object_size,
        force_before: force_before.clone(),
        force_after: force_after.clone(),
        closing: closing.card.clone(),
        training: TrainingInfo {
            command: req.command.clone(),
            epochs: req.epochs,
            autoencoder_epochs: req.autoencoder_epochs,
            batch: req.batch,
            learning_rate: classifier.learning_rate,
            dropout: classifier.dropout,
            seed: req.seed,
            split: [fractions.train, fractions.validation],
            from: req.from.as_ref().map(|p| p.display().to_string()),
            trials: SplitCounts {
                train: train_set.len(),
                validation: validation_set.len(),
                test: test_set.len(),
            },
            label_histogram: histogram,
            wall_seconds: 0.0,
            part_seconds: Vec::new(),
            keep_best: req.keep_best,
            best_epochs: ensemble.best_epochs.clone(),
            piles: train_set
                .iter()
                .chain(validation_set.iter())
                .filter_map(|s| s.pile.clone())
                .collect::<std::collections::BTreeSet<_>>()
                .into_iter()
                .collect(),
        },
        data: loaded.files.clone(),
        metrics: serde_json::Value::Null,
    };
    let losses: Vec<(String, Vec<f32>)> = ensemble
        .losses
        .iter()
        .cloned()
        .chain(closing.losses())
        .collect();
    let infer = crate::infer::FrozenEnsemble::new(&ensemble).map_err(fit_err("the ensemble"))?;
    let mut model = Model {
        infer,
        // Known once the files exist (Model::open gives it).
        version: format!("{}@unsaved", card.name),
        dir: req.out.clone(),
        card,
        force_before,
        force_after,
        volume,
        ensemble,
        closing,
    };
    let test_samples: Vec<Sample> = test_set.iter().map(|s| (*s).clone()).collect();
    let test = if test_samples.is_empty() {
        None
    } else {
        let est = model
            .estimate_samples(&test_samples)
            .map_err(fit_err("the test split"))?;
        Some(evaluate(&est).map_err(|e| TrainError::Eval(e.to_string()))?)
    };
    model.card.metrics = test
        .as_ref()
        .map_or(serde_json::Value::Null, Evaluation::to_json);
    model.card.training.part_seconds = part_seconds;
    model.card.training.wall_seconds = started.elapsed().as_secs_f64();
    std::fs::create_dir_all(&req.out).map_err(|e| DataError::Io {
        path: req.out.display().to_string(),
        why: e.to_string(),
    })?;
    model.save(&req.out)?;
    let io = |p: &Path, e: String| DataError::Io {
        path: p.display().to_string(),
        why: e,
    };
    let png = req.out.join("losses.png");
    plots::loss_curves(&png, &losses).map_err(|e| io(&png, e))?;
    if let Some(ev) = &test {
        plots::write_report(&req.out, &model.card.name, ev, Some(&model.card))
            .map_err(|e| io(&req.out, e))?;
    }
    Ok(Trained { model, test })
}
