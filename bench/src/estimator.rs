//! `handful bench estimator`: training time per epoch in candle beside
//! the same architecture and loop in PyTorch on CPU, on the same data in
//! the same run (scripts/bench_torch.py), and per-frame inference latency
//! of a trained model.

use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{Device, Tensor};
use serde::Serialize;

use handful_core::msg::COUNT_CLASSES;

use handful_estimator::autoencoder::{pad_image, train_autoencoder_from, PadKind};
use handful_estimator::closing::closing_inputs;
use handful_estimator::ensemble::{raw_inputs, Normaliser};
use handful_estimator::mlp::{train_classifier_from, TrainConfig};
use handful_estimator::model::Model;
use handful_estimator::samples::{load_samples, Sample};

pub struct EstimatorBenchRequest {
    pub model: PathBuf,
    pub data: Vec<PathBuf>,
    pub epochs: usize,
    /// The Python that has torch and safetensors; None skips PyTorch.
    pub python: Option<String>,
    pub frames: usize,
}

#[derive(Clone, Debug, Serialize)]
pub struct Latency {
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
}

fn latency(mut us: Vec<f64>) -> Latency {
    us.sort_by(f64::total_cmp);
    let q = |p: f64| us[((us.len() - 1) as f64 * p).round() as usize];
    Latency {
        p50_us: q(0.5),
        p99_us: q(0.99),
        max_us: *us.last().unwrap_or(&0.0),
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct TrainingTimes {
    pub autoencoder_s_per_epoch: f64,
    pub classifier_s_per_epoch: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct EstimatorBench {
    pub rows: usize,
    pub epochs: usize,
    pub threads: usize,
    pub candle: TrainingTimes,
    pub torch: Option<TrainingTimes>,
    pub torch_version: Option<String>,
    /// candle's time over PyTorch's (below 1: candle faster).
    pub autoencoder_ratio: Option<f64>,
    pub classifier_ratio: Option<f64>,
    /// One frame at a time, the live estimator's case (its forward pass,
    /// [`handful_estimator::infer`]).
    pub ensemble: Latency,
    /// The same ensemble one frame at a time through candle (the
    /// reference: the framework it was trained in).
    pub ensemble_candle: Latency,
    pub closing: Latency,
    pub all_methods: Latency,
    /// Ensemble frames per second on one thread when batched 1000 at a
    /// time (offline re-estimation's case), ours and candle's.
    pub ensemble_batched_per_s: f64,
    pub ensemble_candle_batched_per_s: f64,
}

fn threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Times `epochs` epochs of the pad autoencoder and the naive classifier
/// on `samples` in candle.
fn candle_times(samples: &[Sample], epochs: usize) -> candle_core::Result<TrainingTimes> {
    let scale = 1.0f32.max(
        samples
            .iter()
            .flat_map(|s| s.before.0.tactile.palm)
            .fold(0.0f64, f64::max) as f32,
    );
    let palm: Vec<[f32; 24]> = samples
        .iter()
        .map(|s| pad_image(PadKind::Palm, &s.before.0.tactile.palm).map(|v| v / scale))
        .collect();
    let t = Instant::now();
    train_autoencoder_from(&palm, epochs, 500, 1, None, &[], false, &mut |_, _| {})?;
    let ae = t.elapsed().as_secs_f64() / epochs as f64;
    let (raw, labels) = raw_rows(samples);
    let cfg = TrainConfig {
        epochs,
        ..TrainConfig::default()
    };
    let t = Instant::now();
    train_classifier_from(
        &raw,
        &labels,
        COUNT_CLASSES,
        &cfg,
        None,
        None,
        &mut |_, _| {},
    )?;
    Ok(TrainingTimes {
        autoencoder_s_per_epoch: ae,
        classifier_s_per_epoch: t.elapsed().as_secs_f64() / epochs as f64,
    })
}

fn raw_rows(samples: &[Sample]) -> (Vec<Vec<f32>>, Vec<u32>) {
    let raw: Vec<Vec<f32>> = samples.iter().map(|s| raw_inputs(&s.before.0)).collect();
    let norm = Normaliser::fit(&raw);
    (
        raw.iter().map(|r| norm.apply(r)).collect(),
        samples
            .iter()
            .map(|s| s.label.min(COUNT_CLASSES as u32 - 1))
            .collect(),
    )
}

/// The same data for PyTorch, and its timings.
fn torch_times(
    python: &str,
    samples: &[Sample],
    epochs: usize,
    dir: &Path,
) -> anyhow::Result<(TrainingTimes, String)> {
    let dev = Device::Cpu;
    let scale = 1.0f32.max(
        samples
            .iter()
            .flat_map(|s| s.before.0.tactile.palm)
            .fold(0.0f64, f64::max) as f32,
    );
    let palm: Vec<f32> = samples
        .iter()
        .flat_map(|s| pad_image(PadKind::Palm, &s.before.0.tactile.palm).map(|v| v / scale))
        .collect();
    let (raw, labels) = raw_rows(samples);
    let n = samples.len();
    let tensors = [
        ("palm", Tensor::from_vec(palm, (n, 24), &dev)?),
        ("raw", Tensor::from_vec(raw.concat(), (n, 106), &dev)?),
        (
            "labels",
            Tensor::from_vec(
                labels.iter().map(|l| *l as i64).collect::<Vec<_>>(),
                n,
                &dev,
            )?,
        ),
    ];
    // This process's own directory (a shared temporary directory may hold
    // another user's files of the same name), removed whatever happens.
    let work = dir.join(format!("handful-bench-{}", std::process::id()));
    std::fs::create_dir_all(&work)?;
    let path = work.join("data.safetensors");
    // The script travels inside the binary.
    let script = work.join("bench_torch.py");
    let ran = candle_core::safetensors::save(&tensors.iter().cloned().collect(), &path)
        .map_err(anyhow::Error::from)
        .and_then(|_| {
            Ok(std::fs::write(
                &script,
                include_str!("../../scripts/bench_torch.py"),
            )?)
        })
        .and_then(|_| {
            std::process::Command::new(python)
                .arg(&script)
                .arg(&path)
                .arg(epochs.to_string())
                .arg(threads().to_string())
                .output()
                .map_err(|e| anyhow::anyhow!("running {python} {}: {e}", script.display()))
        });
    let _ = std::fs::remove_dir_all(&work);
    let out = ran?;
    if !out.status.success() {
        anyhow::bail!(
            "{python} {} failed (does it have torch and safetensors?): {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)?;
    let f = |k: &str| {
        v[k].as_f64()
            .ok_or_else(|| anyhow::anyhow!("the PyTorch script printed no {k}"))
    };
    Ok((
        TrainingTimes {
            autoencoder_s_per_epoch: f("autoencoder_s_per_epoch")?,
            classifier_s_per_epoch: f("classifier_s_per_epoch")?,
        },
        v["torch"].as_str().unwrap_or("?").to_string(),
    ))
}

pub fn bench_estimator(req: &EstimatorBenchRequest) -> anyhow::Result<EstimatorBench> {
    let model = Model::open(&req.model)?;
    let samples = load_samples(&req.data, model.card.object_kind, &mut |_, _, _| {})?.samples;
    if samples.is_empty() {
        anyhow::bail!("the data hold no labelled trials to benchmark with");
    }
    let epochs = req.epochs.max(1);
    let candle = candle_times(&samples, epochs)?;
    let (torch, torch_version) = match &req.python {
        Some(py) => {
            let (t, v) = torch_times(py, &samples, epochs, &std::env::temp_dir())?;
            (Some(t), Some(v))
        }
        None => (None, None),
    };
    let ratio = |c: f64, t: Option<f64>| t.map(|t| c / t);

    // Inference, one frame at a time, cycling through the trials, after a
    // warm-up (first calls allocate and fault pages in).
    for s in samples.iter().take(50) {
        std::hint::black_box(model.estimate_samples(std::slice::from_ref(s))?);
    }
    let frames = req.frames.max(10);
    let (mut ens, mut cand, mut clo, mut all) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for i in 0..frames {
        let s = &samples[i % samples.len()];
        let t = Instant::now();
        std::hint::black_box(model.infer.predict_parts(std::slice::from_ref(&s.before.0)));
        ens.push(t.elapsed().as_secs_f64() * 1e6);
        let t = Instant::now();
        std::hint::black_box(
            model
                .ensemble
                .predict_parts(std::slice::from_ref(&s.before.0))?,
        );
        cand.push(t.elapsed().as_secs_f64() * 1e6);
        let t = Instant::now();
        let input = s.before_input();
        let bound = model.volume.bound(&input.hand.joints);
        let row = closing_inputs(&input.hand, &input.arm, bound, &s.closing);
        std::hint::black_box(model.closing.predict(&[row]));
        clo.push(t.elapsed().as_secs_f64() * 1e6);
        let t = Instant::now();
        std::hint::black_box(model.estimate_samples(std::slice::from_ref(s))?);
        all.push(t.elapsed().as_secs_f64() * 1e6);
    }
    let hands: Vec<_> = (0..1000)
        .map(|i| samples[i % samples.len()].before.0)
        .collect();
    let reps = 5;
    let t = Instant::now();
    for _ in 0..reps {
        std::hint::black_box(model.infer.predict_parts(&hands));
    }
    let batched = (reps * hands.len()) as f64 / t.elapsed().as_secs_f64();
    let t = Instant::now();
    for _ in 0..reps {
        std::hint::black_box(model.ensemble.predict_parts(&hands)?);
    }
    let batched_candle = (reps * hands.len()) as f64 / t.elapsed().as_secs_f64();
    Ok(EstimatorBench {
        rows: samples.len(),
        epochs,
        threads: threads(),
        autoencoder_ratio: ratio(
            candle.autoencoder_s_per_epoch,
            torch.as_ref().map(|t| t.autoencoder_s_per_epoch),
        ),
        classifier_ratio: ratio(
            candle.classifier_s_per_epoch,
            torch.as_ref().map(|t| t.classifier_s_per_epoch),
        ),
        candle,
        torch,
        torch_version,
        ensemble: latency(ens),
        ensemble_candle: latency(cand),
        closing: latency(clo),
        all_methods: latency(all),
        ensemble_batched_per_s: batched,
        ensemble_candle_batched_per_s: batched_candle,
    })
}

impl std::fmt::Display for EstimatorBench {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        let vs = |c: f64, t: Option<f64>, r: Option<f64>| match (t, r) {
            (Some(t), Some(r)) => format!("{c:.4} s (PyTorch {t:.4} s, ratio {r:.2})"),
            _ => format!("{c:.4} s (no PyTorch reference: pass --python)"),
        };
        let t = self.torch.as_ref();
        writeln!(
            f,
            "training on {} trials, {} epochs, {} threads:",
            self.rows, self.epochs, self.threads
        )?;
        writeln!(
            f,
            "  pad autoencoder per epoch: {}",
            vs(
                self.candle.autoencoder_s_per_epoch,
                t.map(|t| t.autoencoder_s_per_epoch),
                self.autoencoder_ratio
            )
        )?;
        writeln!(
            f,
            "  naive classifier per epoch: {}",
            vs(
                self.candle.classifier_s_per_epoch,
                t.map(|t| t.classifier_s_per_epoch),
                self.classifier_ratio
            )
        )?;
        for (name, l) in [
            ("ensemble", &self.ensemble),
            ("ensemble in candle (reference)", &self.ensemble_candle),
            ("closing", &self.closing),
            ("all methods", &self.all_methods),
        ] {
            writeln!(
                f,
                "inference, one frame, {name}: p50 {:.0} us, p99 {:.0} us",
                l.p50_us, l.p99_us
            )?;
        }
        writeln!(
            f,
            "ensemble batched 1000, one thread: {:.0} frames/s (candle {:.0} frames/s)",
            self.ensemble_batched_per_s, self.ensemble_candle_batched_per_s
        )
    }
}
