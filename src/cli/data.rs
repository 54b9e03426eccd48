//! Trial logs offline: collecting, inspecting, recovering, exporting,
//! training, evaluating, re-estimating.

use super::*;

#[derive(Args)]
pub(super) struct CollectArgs {
    #[command(flatten)]
    sim: PileArgs,
    /// Output directory (created; an existing run there is resumed).
    #[arg(long, value_name = "DIR", required_unless_present = "merge")]
    out: Option<PathBuf>,
    /// paper (7,260 pre-grasps, docs/datasets.md) or quick (9).
    #[arg(long, value_parser = grid, default_value = "paper")]
    grid: Grid,
    /// Trials of each pre-grasp, each in another pile [default: the
    /// paper's, 10 for balls, 6 for cubes and foam cubes].
    #[arg(long)]
    repeats: Option<u32>,
    /// Trials grasping in each pile at most (1: a fresh pile per trial);
    /// a run has at least as many piles as repeats.
    #[arg(long, default_value_t = handful_collect::DEFAULT_TRIALS_PER_PILE)]
    trials_per_pile: u32,
    /// Sensor profile: ideal or bh8-real.
    #[arg(long, default_value = DEFAULT_PROFILE)]
    profile: String,
    #[arg(long, default_value_t = DEFAULT_SEED)]
    seed: u64,
    /// Worker threads (default: every core).
    #[arg(long)]
    jobs: Option<usize>,
    /// This machine's part of the work, I/N [default: a job array's task
    /// (SLURM_ARRAY_TASK_ID, or JOB_COMPLETION_INDEX with --shards), else
    /// the whole run].
    #[arg(long, value_parser = shard)]
    shard: Option<Shard>,
    /// The number of shards a cluster's job array runs (needed with a
    /// Kubernetes Indexed Job; checked against a Slurm array).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    shards: Option<u32>,
    /// Check that the shards in DIR (their manifest-IofN.json) are the
    /// whole of one run, and write its manifest.json and pre-grasps.json.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["out", "select", "shard", "shards"])]
    merge: Option<PathBuf>,
    /// Trials per file before the next file starts.
    #[arg(long, default_value_t = handful_collect::DEFAULT_PER_FILE)]
    per_file: usize,
    /// Chunk compression: zstd, lz4 or none.
    #[arg(long, default_value = "zstd")]
    compression: Compression,
    /// Leave Foxglove's 3D scene (its transforms and scene channels) out
    /// of the trial logs.
    #[arg(long)]
    no_foxglove: bool,
    /// The paper's second pass: collect on the K pre-grasps of the
    /// first pass in --from that most often held something.
    #[arg(long, value_name = "K", requires = "from")]
    select: Option<usize>,
    /// The first pass --select chooses from: collections' directories
    /// (their trial logs) or their pre-grasp tables (pre-grasps*.json),
    /// summed; the shards of one pass, say.
    #[arg(long, value_name = "PATH", num_args = 1.., requires = "select")]
    from: Vec<PathBuf>,
    /// Print the manifest as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub(super) struct RecoverArgs {
    /// The damaged trial log.
    input: PathBuf,
    /// Where to write the recovered one.
    output: PathBuf,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub(super) struct InspectArgs {
    /// MCAP trial logs.
    #[arg(required = true)]
    files: Vec<PathBuf>,
    /// Print JSON (a list, one report per file).
    #[arg(long)]
    json: bool,
}

/// What `handful export` writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub(super) enum ExportFormat {
    /// One row per labelled trial: split, label, the paper's 106 inputs,
    /// the wrist, the closing phase (needs --objects).
    Csv,
    /// Each trial log as a rosbag2 bag (MCAP, CDR, ROS 2 message types;
    /// docs/ros2.md): --out is a directory, one bag per log in it.
    Ros2bag,
    /// A LeRobot dataset (v3.0, Parquet): one episode per labelled trial,
    /// every hand state a frame; --out is a new directory (needs
    /// --objects; docs/datasets.md).
    Lerobot,
}

#[derive(Args)]
pub(super) struct ExportArgs {
    /// What to write.
    #[arg(long, value_enum, default_value_t = ExportFormat::Csv)]
    format: ExportFormat,
    /// Object kind of the trials: ball, cube or foam-cube (csv, lerobot).
    #[arg(long, required_if_eq_any([("format", "csv"), ("format", "lerobot")]))]
    objects: Option<ObjectKind>,
    /// Trial logs (.mcap files, or directories of them).
    #[arg(long, num_args = 1.., required = true)]
    data: Vec<PathBuf>,
    /// The CSV file to write, or the directory of the bags or the dataset.
    #[arg(long)]
    out: PathBuf,
    /// What was written as JSON (ros2bag, lerobot).
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub(super) struct TrainArgs {
    /// Object kind the model is for: ball, cube or foam-cube.
    #[arg(long)]
    objects: ObjectKind,
    /// Trial logs (.mcap files, or directories of them).
    #[arg(long, num_args = 1.., required = true)]
    data: Vec<PathBuf>,
    /// The model directory to write (must not hold a model yet).
    #[arg(long)]
    out: PathBuf,
    /// Epochs of each classifier (the paper: 3000).
    #[arg(long, default_value_t = handful_estimator::train::PAPER_EPOCHS)]
    epochs: usize,
    /// Epochs of each autoencoder (default: --epochs).
    #[arg(long)]
    autoencoder_epochs: Option<usize>,
    /// Keep each network's weights from the epoch that scored best on the
    /// validation split (classifiers: the RMSE of their class; regressor,
    /// autoencoders: MSE), not the last epoch's (the paper's).
    #[arg(long)]
    keep_best: bool,
    /// Fine-tune this model (transfer learning; split 40/10/50).
    #[arg(long)]
    from: Option<PathBuf>,
    #[arg(long, default_value_t = handful_estimator::train::DEFAULT_TRAIN_SEED)]
    seed: u64,
    #[arg(long, default_value_t = handful_estimator::train::PAPER_BATCH)]
    batch: usize,
    /// Ball diameter or cube edge for the volume bound, m (default: the
    /// kind's nominal size).
    #[arg(long)]
    object_size: Option<f64>,
    /// Print the test split's evaluation as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub(super) struct EvaluateArgs {
    /// The model directory.
    #[arg(long)]
    model: PathBuf,
    /// Trial logs (.mcap files, or directories of them).
    #[arg(long, num_args = 1.., required = true)]
    data: Vec<PathBuf>,
    /// Which trials: all, or one split of the model's own split.
    #[arg(long, default_value = "all")]
    split: EvalSplit,
    /// Write report.md and confusion matrices (PNG) here.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Score trials from piles the model trained or validated on (refused
    /// otherwise: such a score is not held out).
    #[arg(long)]
    allow_overlap: bool,
    /// Print exactly one JSON object.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub(super) struct ReestimateArgs {
    /// A trained model directory.
    #[arg(long)]
    model: PathBuf,
    /// Trial logs to replay.
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// Where the copies (and the report) go.
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value = handful_estimator::live::DEFAULT_METHODS)]
    methods: String,
    /// Also write report.md and report.json into --out.
    #[arg(long)]
    report: bool,
    /// Leave Foxglove's 3D scene (its transforms and scene channels) out
    /// of the copies.
    #[arg(long)]
    no_foxglove: bool,
    #[arg(long)]
    json: bool,
}

pub(super) fn cmd_collect(a: CollectArgs) -> anyhow::Result<()> {
    if let Some(dir) = &a.merge {
        let merged = handful_collect::merge(dir)?;
        if a.json {
            return print(&merged.manifest, true);
        }
        let logs = if merged.logs_checked {
            "every trial log present"
        } else {
            "no trial logs here: the manifests and tables merged, the logs not checked"
        };
        let written: Vec<String> = merged
            .written
            .iter()
            .map(|p| p.display().to_string())
            .collect();
        return out(&format!(
            "{}  {logs}\n  wrote {}\n",
            merged.manifest,
            written.join(", ")
        ));
    }
    let shard = handful_collect::shard_from_env(a.shard, a.shards, |k| std::env::var(k).ok())
        .map_err(|e| anyhow::anyhow!(e))?;
    let out_dir = a.out.expect("clap requires --out without --merge");
    let defaults = CollectRequest::new(a.sim.objects, a.sim.count, out_dir);
    let req = CollectRequest {
        grid: a.grid,
        repeats: a.repeats.unwrap_or(defaults.repeats),
        trials_per_pile: a.trials_per_pile,
        profile: a.profile,
        seed: a.seed,
        jobs: a.jobs.unwrap_or(defaults.jobs),
        shard,
        per_file: a.per_file,
        compression: a.compression,
        foxglove: !a.no_foxglove,
        config: sim_config(&a.sim.sim_config)?,
        selected: match a.select {
            Some(k) => {
                let table = PreGraspTable::load(&a.from)?;
                table.expect_objects(a.sim.objects)?;
                Some(table.select(k))
            }
            None => None,
        },
        ..defaults
    };
    let bar = indicatif::ProgressBar::new(0);
    if a.json {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let manifest = collect(&req, &|done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })?;
    bar.finish_and_clear();
    print(&manifest, a.json)
}

pub(super) fn cmd_recover(a: RecoverArgs) -> anyhow::Result<()> {
    print(&recover(&a.input, &a.output)?, a.json)
}

pub(super) fn cmd_inspect(a: InspectArgs) -> anyhow::Result<()> {
    let mut reports = Vec::new();
    for f in &a.files {
        reports.push(inspect_file(f)?);
    }
    if a.json {
        out(&(serde_json::to_string_pretty(&reports)? + "\n"))
    } else {
        let text: Vec<String> = reports.iter().map(|r| r.to_string()).collect();
        out(&text.join("\n"))
    }
}

pub(super) fn cmd_export(a: ExportArgs) -> anyhow::Result<()> {
    use handful_estimator::samples::{load_samples, trial_logs, write_csv};
    let objects = match (a.format, a.objects) {
        (ExportFormat::Ros2bag, _) => {
            let files = trial_logs(&a.data)?;
            let bags = handful_recorder::ros2bag::export_ros2bags(&files, &a.out)?;
            if a.json {
                return out(&format!("{}\n", serde_json::to_string_pretty(&bags)?));
            }
            let mut text = String::new();
            for b in &bags {
                for p in &b.problems {
                    tracing::warn!(log = %b.input, "{p}");
                }
                text.push_str(&format!(
                    "{}: {} ROS 2 messages on {} topics from {} of ours ({} without a ROS 2 type)\n",
                    b.bag,
                    b.messages,
                    b.topics.len(),
                    b.read,
                    b.left_out
                ));
            }
            return out(&text);
        }
        (ExportFormat::Lerobot, Some(k)) => {
            let files = trial_logs(&a.data)?;
            let r = handful_recorder::lerobot::export_lerobot(&files, k, &a.out)?;
            for p in &r.problems {
                tracing::warn!("{p}");
            }
            if a.json {
                return out(&format!("{}\n", serde_json::to_string_pretty(&r)?));
            }
            let splits: Vec<String> = r.splits.iter().map(|(s, n)| format!("{n} {s}")).collect();
            return out(&format!(
                "{}: {} episodes ({}) of {} frames at {} Hz from {} piles, in {} data files\n",
                r.out,
                r.episodes,
                splits.join(", "),
                r.frames,
                r.fps,
                r.piles,
                r.data_files
            ));
        }
        (ExportFormat::Csv, Some(k)) => k,
        (ExportFormat::Lerobot, None) => anyhow::bail!("--format lerobot needs --objects"),
        (ExportFormat::Csv, None) => anyhow::bail!("--format csv needs --objects"),
    };
    if a.json {
        anyhow::bail!("--json is for --format ros2bag and lerobot");
    }
    // Checked before reading (write_csv refuses it too).
    anyhow::ensure!(
        !a.out.exists(),
        "{} exists already: choose another --out or move it away (nothing is overwritten)",
        a.out.display()
    );
    // Said as the other formats say it: --objects asked, not a model.
    let loaded = load_samples(&a.data, objects, &mut |_, _, _| {}).map_err(|e| match e {
        handful_estimator::samples::DataError::WrongKind {
            path,
            trial_id,
            found,
            wanted,
        } => anyhow::anyhow!("{path}: trial {trial_id} is of {found}, not {wanted} (--objects)"),
        e => e.into(),
    })?;
    let volume = handful_estimator::volume::VolumeBound::new(
        objects,
        objects.volume_of(objects.nominal_size()),
    );
    write_csv(
        &a.out,
        &loaded.samples,
        handful_recorder::dataset::SplitFractions::SIM,
        &volume,
    )?;
    out(&format!(
        "{} trials written to {}\n",
        loaded.samples.len(),
        a.out.display()
    ))
}

pub(super) fn cmd_train(a: TrainArgs) -> anyhow::Result<()> {
    let mut req = TrainRequest::new(a.objects, a.data, a.out);
    req.epochs = a.epochs;
    req.autoencoder_epochs = a.autoencoder_epochs.unwrap_or(a.epochs);
    req.keep_best = a.keep_best;
    req.from = a.from;
    req.seed = a.seed;
    req.batch = a.batch;
    req.object_size = a.object_size;
    req.command = std::env::args().collect::<Vec<_>>().join(" ");
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg:28} {wide_bar} {pos}/{len} {eta}")
            .expect("template"),
    );
    if a.json {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    // The ensemble's six parts train two at a time: the bar counts
    // their epochs together; the trees' rounds show in the message.
    let ensemble_epochs = 3 * (req.autoencoder_epochs + req.epochs) as u64;
    let trained = train(&req, &|p| match p {
        Progress::Reading { file, files, path } => {
            bar.set_length(files as u64);
            bar.set_position(file as u64);
            bar.set_message(format!("reading {}", path.display()));
        }
        Progress::Epoch {
            part, epoch, loss, ..
        } if part.starts_with("closing") => {
            bar.set_message(format!("{part} round {epoch} {loss:.4}"));
        }
        Progress::Epoch { part, loss, .. } => {
            if bar.length() != Some(ensemble_epochs) {
                bar.set_length(ensemble_epochs);
                bar.set_position(0);
            }
            bar.inc(1);
            bar.set_message(format!("{part} {loss:.4}"));
        }
    })?;
    bar.finish_and_clear();
    let card = &trained.model.card;
    if a.json {
        return out(&(serde_json::to_string(&card.metrics)? + "\n"));
    }
    let mut text = format!(
        "model {} written: {} trials ({} train, {} validation, {} test), {:.0} s\n",
        req.out.display(),
        card.training.trials.train + card.training.trials.validation + card.training.trials.test,
        card.training.trials.train,
        card.training.trials.validation,
        card.training.trials.test,
        card.training.wall_seconds
    );
    if let Some(line) = card.training.best_epochs_line() {
        text += &format!("{line}\n");
    }
    if let Some(ev) = &trained.test {
        text += &format!("\ntest split:\n{}", ev.markdown());
    }
    out(&text)
}

pub(super) fn cmd_evaluate(a: EvaluateArgs) -> anyhow::Result<()> {
    let (ev, _) =
        handful_estimator::scoring::evaluate_model(&a.model, &a.data, a.split, a.allow_overlap)?;
    if let Some(dir) = &a.report {
        handful_estimator::scoring::write_evaluation_report(&a.model, dir, &ev)?;
    }
    if a.json {
        out(&(serde_json::to_string(&ev.to_json())? + "\n"))
    } else {
        out(&ev.markdown())
    }
}

pub(super) fn cmd_reestimate(a: ReestimateArgs) -> anyhow::Result<()> {
    let methods = handful_estimator::live::parse_methods(&a.methods)
        .map_err(|e| anyhow::anyhow!("--methods {}: {e}", a.methods))?;
    let model = handful_estimator::serve::load_model(&a.model)?;
    let bar = indicatif::ProgressBar::new(a.inputs.len() as u64);
    if a.json {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let report = handful_estimator::reestimate::reestimate(
        &model,
        &a.inputs,
        &a.out,
        &methods,
        !a.no_foxglove,
        &mut |i, _, p| {
            bar.set_position(i as u64);
            bar.set_message(p.display().to_string());
        },
    )?;
    bar.finish_and_clear();
    if a.report {
        std::fs::write(a.out.join("report.md"), report.markdown())?;
        std::fs::write(
            a.out.join("report.json"),
            serde_json::to_string_pretty(&report)? + "\n",
        )?;
    }
    print(&report, a.json)
}
