//! `handful reestimate`: recordings replayed through a model on the live
//! estimator's code path ([`crate::live`]: the same tracker, the same
//! estimate function), message by message in file order. Each input gets
//! a copy in the output directory with every original record and the new
//! estimates on `handful/<robot>/estimate/count/<model version>`; the
//! report puts the evaluate tables of the recorded decisions and of the
//! new ones side by side, against the trials' labels.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

use handful_core::msg::{CountEstimate, Method};
use handful_core::topic::RobotName;
use handful_recorder::format::{Compression, SessionInfo};
use handful_recorder::reader::{scan_file, scan_file_topics, Record};
use handful_recorder::writer::TrialLogWriter;

use crate::evaluate::{evaluate, Evaluation, TrialEstimates};
use crate::live::{estimate, Tracker, Work};
use crate::model::Model;

/// Work estimated per batch (one at a time live; the same numbers).
const BATCH: usize = 256;

#[derive(Clone, Debug, Serialize)]
pub struct FileReport {
    pub input: String,
    pub output: String,
    pub messages: u64,
    pub hand_states: u64,
    pub estimates: u64,
    pub decisions: u64,
    pub problems: Vec<String>,
}

#[derive(Clone, Debug, Serialize)]
pub struct ReestimateReport {
    pub model: String,
    pub files: Vec<FileReport>,
    pub frames: u64,
    /// Wall time of everything: reading, estimating, writing.
    pub seconds: f64,
    pub frames_per_second: f64,
    /// Wall time of the estimating alone, and its rate.
    pub estimate_seconds: f64,
    pub estimate_frames_per_second: f64,
    /// `evaluate --json` of the recorded decisions (None when the files
    /// hold none, or no labels).
    pub recorded: Option<serde_json::Value>,
    /// The same of the new decisions.
    pub new: Option<serde_json::Value>,
    #[serde(skip)]
    pub tables: Vec<(String, Evaluation)>,
    /// Labelled trials by class 0, 1, 2, 3, >= 4.
    pub labels: [u64; 5],
}

/// The evaluate names a method's estimate is scored under.
fn eval_names(m: Method) -> &'static [&'static str] {
    match m {
        Method::Force => &["force_before"],
        Method::Volume => &["volume"],
        Method::Naive => &["naive"],
        Method::Encoder => &["encoder"],
        Method::EncoderRegression => &["encoder_regression"],
        Method::Ensemble => &["ensemble", "ensemble_mean"],
        Method::Closing => &["closing"],
    }
}

/// Decisions by (robot, trial) into evaluate's rows, labelled.
fn decisions_table(
    decisions: &BTreeMap<(String, u64), Vec<CountEstimate>>,
    labels: &BTreeMap<(String, u64), u32>,
) -> Vec<TrialEstimates> {
    decisions
        .iter()
        .filter_map(|(key, ests)| {
            let label = *labels.get(key)?;
            let mut estimates = BTreeMap::new();
            for e in ests {
                for n in eval_names(e.method) {
                    estimates.insert(*n, *e);
                }
            }
            Some(TrialEstimates {
                trial_id: key.1,
                label,
                estimates,
            })
        })
        .collect()
}

/// A recorded message, kept in file order until written back (held by
/// value: most are hand states, boxing them would only add allocations).
#[allow(clippy::large_enum_variant)]
enum Kept {
    Record(Record),
    /// New estimates to write here.
    Estimates(RobotName, Vec<CountEstimate>),
}

fn write_record<W: std::io::Write + std::io::Seek>(
    w: &mut TrialLogWriter<W>,
    r: &Record,
) -> Result<(), handful_recorder::writer::WriteError> {
    match r {
        Record::Hand(robot, m) => w.write(robot, m),
        Record::Arm(robot, m) => w.write(robot, m),
        // Events through write() (their trial records are copied as
        // recorded, below).
        Record::Event(robot, m) => w.write(robot, m),
        Record::Estimate(robot, m) => w.write(robot, m),
        Record::Scene(robot, m) => w.write(robot, m.as_ref()),
    }
}

/// Frames estimated per stretch of the copy (a few batches per core).
const WINDOW: usize = BATCH * 4;

/// A stretch of the input not yet written: its records in order, with
/// slots for the estimates of the work they gave.
#[derive(Default)]
struct Window {
    kept: Vec<Kept>,
    pending: Vec<(usize, RobotName, Work)>,
}

/// What has been written of one copy.
#[derive(Default)]
struct Written {
    frames: u64,
    estimates: u64,
    decisions: u64,
    estimate_seconds: f64,
}

/// Estimates a window's work and writes the window into the copy.
struct Sink<'a, W: std::io::Write + std::io::Seek> {
    model: &'a Model,
    methods: &'a [&'static str],
    version: &'a str,
    writer: &'a mut TrialLogWriter<W>,
    new: &'a mut BTreeMap<(String, u64), Vec<CountEstimate>>,
    written: &'a mut Written,
}

impl<W: std::io::Write + std::io::Seek> Sink<'_, W> {
    fn flush(&mut self, window: &mut Window) -> anyhow::Result<()> {
        // Estimate in batches on the live code path, the batches shared
        // among the cores (each frame's numbers do not depend on its batch).
        let estimating = std::time::Instant::now();
        let chunks: Vec<&[(usize, RobotName, Work)]> = window.pending.chunks(BATCH).collect();
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        let next = std::sync::atomic::AtomicUsize::new(0);
        let (model, methods) = (self.model, self.methods);
        let results: Vec<(usize, candle_core::Result<Vec<CountEstimate>>)> =
            std::thread::scope(|scope| {
                let workers: Vec<_> = (0..threads.min(chunks.len()).max(1))
                    .map(|_| {
                        scope.spawn(|| {
                            let mut mine = Vec::new();
                            loop {
                                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                                let Some(chunk) = chunks.get(i) else { break };
                                let work: Vec<Work> =
                                    chunk.iter().map(|(_, _, w)| w.clone()).collect();
                                mine.push((i, estimate(model, &work, methods)));
                            }
                            mine
                        })
                    })
                    .collect();
                workers
                    .into_iter()
                    .flat_map(|w| w.join().expect("an estimating thread panicked"))
                    .collect()
            });
        self.written.estimate_seconds += estimating.elapsed().as_secs_f64();
        let mut by_chunk: Vec<Option<Vec<CountEstimate>>> = vec![None; chunks.len()];
        for (i, r) in results {
            by_chunk[i] = Some(r?);
        }
        let per = methods.len();
        for (chunk, ests) in chunks.iter().zip(by_chunk) {
            let ests = ests.expect("every batch estimated");
            anyhow::ensure!(ests.len() == chunk.len() * per, "a method gave no estimate");
            for ((slot, robot, w), e) in chunk.iter().zip(ests.chunks(per)) {
                if let Kept::Estimates(_, v) = &mut window.kept[*slot] {
                    v.extend_from_slice(e);
                }
                if w.decision {
                    self.new
                        .entry((robot.to_string(), w.sample.trial_id))
                        .or_default()
                        .extend_from_slice(e);
                }
            }
            self.written.frames += chunk.len() as u64;
        }
        for k in window.kept.drain(..) {
            match k {
                Kept::Record(r) => write_record(self.writer, &r)?,
                Kept::Estimates(robot, v) => {
                    for e in &v {
                        self.writer.write_on(&robot, Some(self.version), e)?;
                        self.written.estimates += 1;
                        self.written.decisions += e.decision as u64;
                    }
                }
            }
        }
        window.pending.clear();
        Ok(())
    }
}

/// Re-estimates `inputs` with the model in `model_dir` into `out`.
pub fn reestimate(
    model: &Model,
    inputs: &[PathBuf],
    out: &Path,
    methods: &[&'static str],
    on_file: &mut dyn FnMut(usize, usize, &Path),
) -> anyhow::Result<ReestimateReport> {
    anyhow::ensure!(!inputs.is_empty(), "give at least one recording");
    std::fs::create_dir_all(out).map_err(|e| anyhow::anyhow!("creating {}: {e}", out.display()))?;
    let started = std::time::Instant::now();
    let version = model.version.clone();
    let mut files = Vec::new();
    let mut labels: BTreeMap<(String, u64), u32> = BTreeMap::new();
    let mut recorded: BTreeMap<(String, u64), Vec<CountEstimate>> = BTreeMap::new();
    let mut new: BTreeMap<(String, u64), Vec<CountEstimate>> = BTreeMap::new();
    let mut frames = 0u64;
    let mut estimate_seconds = 0.0;
    for (i, input) in inputs.iter().enumerate() {
        on_file(i, inputs.len(), input);
        let name = input
            .file_name()
            .ok_or_else(|| anyhow::anyhow!("{}: not a file", input.display()))?;
        let output = out.join(name);
        anyhow::ensure!(
            output.canonicalize().ok() != input.canonicalize().ok(),
            "{}: the output would overwrite the input; choose another --out",
            input.display()
        );
        anyhow::ensure!(
            !output.exists(),
            "{} exists already: choose another --out or move it away (nothing is overwritten)",
            output.display()
        );
        // The session header first (a pass that decodes no message), so
        // the copy can be written as the input streams by.
        let head =
            scan_file_topics(input, &|_| false, &mut |_| {}).map_err(|e| anyhow::anyhow!("{e}"))?;
        let session = head.session.clone().unwrap_or_else(|| {
            SessionInfo::new("unknown".parse().expect("a valid name"), "unknown", None)
        });
        let mut w = TrialLogWriter::create(&output, session, Compression::default())
            .map_err(|e| anyhow::anyhow!("{}: {e}", output.display()))?;
        // Read every record in order and the work it gives; every WINDOW
        // frames, estimate them and write that stretch of the copy, so
        // memory stays bounded whatever the recording's length.
        let mut window = Window::default();
        let mut trackers: BTreeMap<String, Tracker> = BTreeMap::new();
        let mut failure: Option<anyhow::Error> = None;
        let kind = model.card.object_kind;
        let mut hand_states = 0u64;
        let mut written = Written::default();
        let mut sink = Sink {
            model,
            methods,
            version: &version,
            writer: &mut w,
            new: &mut new,
            written: &mut written,
        };
        let scan = scan_file(input, &mut |r| {
            if failure.is_some() {
                return;
            }
            let robot = match &r {
                Record::Hand(rb, _)
                | Record::Arm(rb, _)
                | Record::Event(rb, _)
                | Record::Estimate(rb, _)
                | Record::Scene(rb, _) => rb.clone(),
            };
            let t = trackers
                .entry(robot.to_string())
                .or_insert_with(|| Tracker::new(robot.as_str(), kind, 1));
            let work = match &r {
                Record::Hand(_, h) => {
                    hand_states += 1;
                    t.hand(h)
                }
                Record::Arm(_, a) => {
                    t.arm(a);
                    None
                }
                Record::Event(_, e) => match t.event(e) {
                    Ok(w) => w,
                    Err(e) => {
                        failure = Some(anyhow::anyhow!("{}: {e}", input.display()));
                        None
                    }
                },
                Record::Estimate(rb, e) => {
                    if e.decision {
                        recorded
                            .entry((rb.to_string(), e.trial_id))
                            .or_default()
                            .push(*e);
                    }
                    None
                }
                Record::Scene(..) => None,
            };
            window.kept.push(Kept::Record(r));
            if let Some(w) = work {
                // The estimates go right after what they answer.
                window.kept.push(Kept::Estimates(robot.clone(), Vec::new()));
                window.pending.push((window.kept.len() - 1, robot, w));
            }
            if window.pending.len() >= WINDOW {
                if let Err(e) = sink.flush(&mut window) {
                    failure = Some(e);
                }
            }
        });
        let scan = match (scan, failure) {
            (Ok(scan), None) => sink.flush(&mut window).map(|_| scan),
            (Err(e), _) => Err(anyhow::anyhow!("{e}")),
            (_, Some(e)) => Err(e),
        };
        let scan = match scan {
            Ok(scan) => scan,
            Err(e) => {
                // No half copy is left behind.
                drop(w);
                let _ = std::fs::remove_file(&output);
                return Err(e);
            }
        };
        frames += written.frames;
        estimate_seconds += written.estimate_seconds;
        // What the recorder knew it missed stays marked in the copy.
        for g in &scan.gaps {
            w.write_gap(g)?;
        }
        for t in scan.trials.values() {
            w.write_trial(t)?;
            if let Some(l) = t.label {
                labels.insert((t.robot.to_string(), t.trial_id), l);
            }
        }
        let stats = w.finish()?;
        let (estimates, decisions) = (written.estimates, written.decisions);
        files.push(FileReport {
            input: input.display().to_string(),
            output: output.display().to_string(),
            messages: stats.messages,
            hand_states,
            estimates,
            decisions,
            problems: scan.problems.clone(),
        });
    }
    let seconds = started.elapsed().as_secs_f64();
    let mut tables = Vec::new();
    let mut to_json = |name: &str, d: &BTreeMap<(String, u64), Vec<CountEstimate>>| {
        let rows = decisions_table(d, &labels);
        evaluate(&rows).ok().map(|ev| {
            let j = ev.to_json();
            tables.push((name.to_string(), ev));
            j
        })
    };
    let recorded_json = to_json("recorded", &recorded);
    let new_json = to_json(&version, &new);
    let mut hist = [0u64; 5];
    for l in labels.values() {
        hist[(*l as usize).min(4)] += 1;
    }
    Ok(ReestimateReport {
        model: version,
        files,
        frames,
        seconds,
        frames_per_second: frames as f64 / seconds.max(1e-9),
        estimate_seconds,
        estimate_frames_per_second: frames as f64 / estimate_seconds.max(1e-9),
        recorded: recorded_json,
        new: new_json,
        tables,
        labels: hist,
    })
}

impl ReestimateReport {
    /// The report as markdown: the files, then each table.
    pub fn markdown(&self) -> String {
        let mut s = format!(
            "# Re-estimation with {}\n\n{} frames in {:.1} s ({:.0} frames/s; estimating alone {:.1} s, {:.0} frames/s).\n\n",
            self.model,
            self.frames,
            self.seconds,
            self.frames_per_second,
            self.estimate_seconds,
            self.estimate_frames_per_second
        );
        s +=
            "| input | output | hand states | new estimates | decisions |\n|---|---|---|---|---|\n";
        for f in &self.files {
            s += &format!(
                "| {} | {} | {} | {} | {} |\n",
                f.input, f.output, f.hand_states, f.estimates, f.decisions
            );
        }
        s += &format!(
            "\nLabelled trials by class (0, 1, 2, 3, >= 4): {:?}\n",
            self.labels
        );
        if self.tables.is_empty() {
            s += "\nNo labelled trials with decisions: no tables.\n";
        }
        for (name, ev) in &self.tables {
            s += &format!("\n## Decisions: {name}\n\n{}", ev.markdown());
        }
        s
    }
}

impl std::fmt::Display for ReestimateReport {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str(&self.markdown())
    }
}
