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

use handful_core::msg::{ArmState, CountEstimate, HandState, TrialEvent};
use handful_core::topic::{RobotName, Topic};
use handful_recorder::format::{Compression, SessionInfo};
use handful_recorder::reader::{read_summary, scan_file_raw_with_foxglove, AnyRaw};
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

/// Decisions by (robot, trial) into evaluate's rows, labelled, each
/// grouped by its pile where the trial record names one (else by itself),
/// as `evaluate` groups them.
fn decisions_table(
    decisions: &BTreeMap<(String, u64), Vec<CountEstimate>>,
    labels: &BTreeMap<(String, u64), u32>,
    piles: &BTreeMap<(String, u64), String>,
) -> Vec<TrialEstimates> {
    decisions
        .iter()
        .filter_map(|(key, ests)| {
            let label = *labels.get(key)?;
            let mut estimates = BTreeMap::new();
            for e in ests {
                for n in crate::evaluate::scored_as(e.method) {
                    estimates.insert(n.name(), *e);
                }
            }
            Some(TrialEstimates {
                trial_id: key.1,
                group: piles
                    .get(key)
                    .cloned()
                    .unwrap_or_else(|| format!("{}/{}", key.0, key.1)),
                label,
                estimates,
            })
        })
        .collect()
}

/// Frames estimated per stretch of the copy (a few batches per core).
const WINDOW: usize = BATCH * 4;

/// Stretches read ahead of the estimating and estimated ahead of the
/// writing: the three stages overlap, memory stays a few windows.
const WINDOWS_IN_FLIGHT: usize = 2;

/// A message kept in file order until written back.
enum Kept {
    /// A recorded message as stored: its robot (an index into the
    /// window's robots), topic, stamp and bytes (a range of the window's
    /// arena). The copy gets the same bytes, not a re-encoding.
    Stored {
        robot: u32,
        topic: Topic,
        stamp_ns: u64,
        at: usize,
        len: usize,
    },
    /// A message of the robot's Foxglove scene or transforms channel, as
    /// stored (kept when the input has the scene: it is what the writer
    /// would draw from the same messages).
    Foxglove {
        robot: u32,
        scene: bool,
        stamp_ns: u64,
        at: usize,
        len: usize,
    },
    /// New estimates to write here, right after what they answer.
    Estimates {
        robot: u32,
        ests: Vec<CountEstimate>,
    },
}

/// A stretch of the input not yet written: its messages in order, and
/// the work they gave with the slot of each one's estimates.
struct Window {
    robots: Vec<RobotName>,
    bytes: Vec<u8>,
    kept: Vec<Kept>,
    work: Vec<Work>,
    slots: Vec<usize>,
}

impl Window {
    /// Room for a usual window (about three messages of a few hundred
    /// bytes per frame), so filling one moves nothing.
    fn new() -> Window {
        Window {
            robots: Vec::new(),
            bytes: Vec::with_capacity(WINDOW * 2048),
            kept: Vec::with_capacity(WINDOW * 5),
            work: Vec::with_capacity(WINDOW),
            slots: Vec::with_capacity(WINDOW),
        }
    }

    /// Copies a message's bytes into the arena: where they start, and
    /// how many.
    fn stash(&mut self, data: &[u8]) -> (usize, usize) {
        let at = self.bytes.len();
        self.bytes.extend_from_slice(data);
        (at, data.len())
    }
}

/// What the reading stage found besides the windows.
struct ReadSide {
    scan: handful_recorder::reader::LogScan,
    hand_states: u64,
    /// The recorded decisions by (robot, trial).
    recorded: BTreeMap<(String, u64), Vec<CountEstimate>>,
}

/// The reading stage: decodes what the trackers need, keeps every message's
/// bytes (the Foxglove scene's when `keep_scene`), and hands over a window
/// every [`WINDOW`] frames.
fn read_windows(
    input: &Path,
    kind: handful_core::msg::ObjectKind,
    methods: &[&str],
    keep_scene: bool,
    to_estimate: std::sync::mpsc::SyncSender<Window>,
) -> anyhow::Result<ReadSide> {
    let mut robots: Vec<RobotName> = Vec::new();
    let mut trackers: Vec<Tracker> = Vec::new();
    let mut window = Window::new();
    let mut failure: Option<anyhow::Error> = None;
    // The later stages stopped (their error is reported, not this one).
    let mut stopped = false;
    let mut hand_states = 0u64;
    let mut recorded: BTreeMap<(String, u64), Vec<CountEstimate>> = BTreeMap::new();
    let scan = scan_file_raw_with_foxglove(input, &mut |any| {
        if failure.is_some() || stopped {
            return true;
        }
        let robot = match &any {
            AnyRaw::Ours(m) => m.robot,
            AnyRaw::Foxglove(f) if keep_scene => f.robot,
            AnyRaw::Foxglove(_) => return true,
        };
        let r = match robots.iter().position(|r| r == robot) {
            Some(r) => r,
            None => {
                robots.push(robot.clone());
                trackers.push(Tracker::new(robot.as_str(), kind, 1).for_methods(methods));
                robots.len() - 1
            }
        };
        let m = match any {
            AnyRaw::Ours(m) => m,
            AnyRaw::Foxglove(f) => {
                let (at, len) = window.stash(f.data);
                window.kept.push(Kept::Foxglove {
                    robot: r as u32,
                    scene: f.scene,
                    stamp_ns: f.log_time,
                    at,
                    len,
                });
                return true;
            }
        };
        let t = &mut trackers[r];
        let work = match m.topic {
            Topic::HandState => match serde_json::from_slice::<HandState>(m.data) {
                Ok(h) => {
                    hand_states += 1;
                    t.hand(&h)
                }
                Err(_) => return false,
            },
            Topic::ArmState => match serde_json::from_slice::<ArmState>(m.data) {
                Ok(a) => {
                    t.arm(&a);
                    None
                }
                Err(_) => return false,
            },
            Topic::TrialEvent => match serde_json::from_slice::<TrialEvent>(m.data) {
                Ok(e) => match t.event(&e) {
                    Ok(w) => w,
                    Err(e) => {
                        failure = Some(anyhow::anyhow!("{}: {e}", input.display()));
                        None
                    }
                },
                Err(_) => return false,
            },
            Topic::EstimateCount => match serde_json::from_slice::<CountEstimate>(m.data) {
                Ok(e) => {
                    if e.decision {
                        recorded
                            .entry((m.robot.to_string(), e.trial_id))
                            .or_default()
                            .push(e);
                    }
                    None
                }
                Err(_) => return false,
            },
            // Nothing here needs the scene: copied as stored.
            Topic::SimScene | Topic::PickRound => None,
        };
        let (at, len) = window.stash(m.data);
        window.kept.push(Kept::Stored {
            robot: r as u32,
            topic: m.topic,
            stamp_ns: m.log_time,
            at,
            len,
        });
        if let Some(w) = work {
            window.kept.push(Kept::Estimates {
                robot: r as u32,
                ests: Vec::new(),
            });
            window.slots.push(window.kept.len() - 1);
            window.work.push(w);
        }
        if window.work.len() >= WINDOW {
            window.robots.clone_from(&robots);
            if to_estimate
                .send(std::mem::replace(&mut window, Window::new()))
                .is_err()
            {
                stopped = true;
            }
        }
        true
    });
    let scan = scan.map_err(|e| anyhow::anyhow!("{e}"))?;
    if let Some(e) = failure {
        return Err(e);
    }
    window.robots.clone_from(&robots);
    // A refused send means a later stage stopped: it reports why.
    let _ = to_estimate.send(window);
    Ok(ReadSide {
        scan,
        hand_states,
        recorded,
    })
}

/// The estimating stage's work on one window: its frames in batches on
/// the live code path, the batches shared among the cores (each frame's
/// numbers do not depend on its batch); decisions also go to `new`.
fn estimate_window(
    model: &Model,
    methods: &[&'static str],
    window: &mut Window,
    new: &mut BTreeMap<(String, u64), Vec<CountEstimate>>,
) -> anyhow::Result<()> {
    let chunks: Vec<&[Work]> = window.work.chunks(BATCH).collect();
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<(usize, candle_core::Result<Vec<CountEstimate>>)> =
        std::thread::scope(|scope| {
            let workers: Vec<_> = (0..threads.min(chunks.len()).max(1))
                .map(|_| {
                    scope.spawn(|| {
                        let mut mine = Vec::new();
                        loop {
                            let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                            let Some(chunk) = chunks.get(i) else { break };
                            mine.push((i, estimate(model, chunk, methods)));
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
    let mut by_chunk: Vec<Option<Vec<CountEstimate>>> = vec![None; chunks.len()];
    for (i, r) in results {
        by_chunk[i] = Some(r?);
    }
    let per = methods.len();
    let ests: Vec<CountEstimate> = by_chunk
        .into_iter()
        .flat_map(|e| e.expect("every batch estimated"))
        .collect();
    anyhow::ensure!(
        ests.len() == window.work.len() * per,
        "a method gave no estimate"
    );
    for ((slot, w), e) in window.slots.iter().zip(&window.work).zip(ests.chunks(per)) {
        if let Kept::Estimates { robot, ests } = &mut window.kept[*slot] {
            ests.extend_from_slice(e);
            if w.decision {
                new.entry((
                    window.robots[*robot as usize].to_string(),
                    w.sample.trial_id,
                ))
                .or_default()
                .extend_from_slice(e);
            }
        }
    }
    Ok(())
}

/// What has been written of one copy.
#[derive(Default)]
struct Written {
    estimates: u64,
    decisions: u64,
}

/// The writing stage's work on one window: every message in order.
fn write_window<W: std::io::Write + std::io::Seek>(
    writer: &mut TrialLogWriter<W>,
    version: &str,
    window: &Window,
    written: &mut Written,
) -> Result<(), handful_recorder::writer::WriteError> {
    for k in &window.kept {
        match k {
            Kept::Stored {
                robot,
                topic,
                stamp_ns,
                at,
                len,
            } => writer.write_encoded(
                &window.robots[*robot as usize],
                *topic,
                None,
                *stamp_ns,
                &window.bytes[*at..at + len],
            )?,
            Kept::Foxglove {
                robot,
                scene,
                stamp_ns,
                at,
                len,
            } => writer.write_foxglove_encoded(
                &window.robots[*robot as usize],
                *scene,
                *stamp_ns,
                &window.bytes[*at..at + len],
            )?,
            Kept::Estimates { robot, ests } => {
                for e in ests {
                    writer.write_on(&window.robots[*robot as usize], Some(version), e)?;
                    written.estimates += 1;
                    written.decisions += e.decision as u64;
                }
            }
        }
    }
    Ok(())
}

type CopyWriter = TrialLogWriter<std::io::BufWriter<std::fs::File>>;

/// One input copied: what was read, the frames estimated, the time spent
/// estimating, what was written, and the writer to finish the copy with.
struct Copied {
    read: ReadSide,
    frames: u64,
    estimate_seconds: f64,
    written: Written,
    writer: CopyWriter,
}

/// One input into its copy, the three stages (reading, estimating,
/// writing) overlapped on their own threads.
fn copy_one(
    model: &Model,
    methods: &[&'static str],
    version: &str,
    input: &Path,
    keep_scene: bool,
    mut writer: CopyWriter,
    new: &mut BTreeMap<(String, u64), Vec<CountEstimate>>,
) -> anyhow::Result<Copied> {
    let (to_estimate, read) = std::sync::mpsc::sync_channel::<Window>(WINDOWS_IN_FLIGHT);
    let (to_write, estimated) = std::sync::mpsc::sync_channel::<Window>(WINDOWS_IN_FLIGHT);
    let kind = model.card.object_kind;
    std::thread::scope(|scope| {
        let reading =
            scope.spawn(move || read_windows(input, kind, methods, keep_scene, to_estimate));
        let writing = scope.spawn(move || {
            let mut written = Written::default();
            for window in estimated {
                write_window(&mut writer, version, &window, &mut written)?;
            }
            Ok::<_, handful_recorder::writer::WriteError>((written, writer))
        });
        let (mut frames, mut estimate_seconds) = (0u64, 0.0);
        let mut failed: Option<anyhow::Error> = None;
        for mut window in read {
            let started = std::time::Instant::now();
            if let Err(e) = estimate_window(model, methods, &mut window, new) {
                failed = Some(e);
                break;
            }
            estimate_seconds += started.elapsed().as_secs_f64();
            frames += window.work.len() as u64;
            if to_write.send(window).is_err() {
                break;
            }
        }
        // Closing both ends stops the other stages early after a failure.
        drop(to_write);
        let read_side = reading.join().expect("the reading thread panicked");
        let write_side = writing.join().expect("the writing thread panicked");
        // The first stage's error first: a later stage may only have
        // stopped because of it.
        let read_side = read_side?;
        if let Some(e) = failed {
            return Err(e);
        }
        let (written, writer) = write_side.map_err(|e| anyhow::anyhow!("{e}"))?;
        Ok(Copied {
            read: read_side,
            frames,
            estimate_seconds,
            written,
            writer,
        })
    })
}

/// Re-estimates `inputs` with the model in `model_dir` into `out`.
pub fn reestimate(
    model: &Model,
    inputs: &[PathBuf],
    out: &Path,
    methods: &[&'static str],
    foxglove: bool,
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
    let mut piles: BTreeMap<(String, u64), String> = BTreeMap::new();
    let mut data = Vec::new();
    let mut frames = 0u64;
    let mut estimate_seconds = 0.0;
    // Every input checked before anything is written: a bad one late in
    // the list leaves no copies of the ones before it.
    let mut planned = Vec::new();
    for input in inputs {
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
        anyhow::ensure!(
            !planned.iter().any(|(_, o, _, _)| *o == output),
            "{}: another input has the same file name, and both copies would be {}",
            input.display(),
            output.display()
        );
        // The session header and the summary's channels (a pass that
        // opens no chunk): the copy is written as the input streams by.
        let summary = read_summary(input).map_err(|e| anyhow::anyhow!("{e}"))?;
        // An input with Foxglove's scene keeps it, as stored (drawing it
        // again from the same messages gives the same bytes at a third of
        // the speed); one without has it drawn.
        let has_scene = summary
            .channels
            .values()
            .any(|c| handful_recorder::foxglove::parse_channel(&c.topic, &c.schema).is_some());
        planned.push((input, output, summary.session, has_scene));
    }
    for (i, (input, output, session, has_scene)) in planned.into_iter().enumerate() {
        on_file(i, inputs.len(), input);
        let session = session.unwrap_or_else(|| {
            SessionInfo::new("unknown".parse().expect("a valid name"), "unknown", None)
        });
        let seeds: Vec<u64> = session.seed.into_iter().collect();
        let hashed;
        // Compressed on the writing stage's own thread (0 zstd workers).
        let mut w = TrialLogWriter::create_with(&output, session, Compression::default(), Some(0))
            .map_err(|e| anyhow::anyhow!("{}: {e}", output.display()))?;
        let keep_scene = foxglove && has_scene;
        w.set_foxglove(foxglove && !has_scene);
        let Copied {
            read,
            frames: estimated,
            estimate_seconds: seconds,
            written,
            writer: mut w,
        } = match std::thread::scope(|scope| {
            // The input's hash for the report, read beside the copy.
            let hashing = scope.spawn(|| crate::samples::sha256_of(input));
            let copied = copy_one(model, methods, &version, input, keep_scene, w, &mut new);
            let hash = hashing.join().expect("the hashing thread panicked");
            copied.and_then(|c| Ok((c, hash?)))
        }) {
            Ok((done, hash)) => {
                hashed = hash;
                done
            }
            Err(e) => {
                // No half copy is left behind (the writer is closed).
                let _ = std::fs::remove_file(&output);
                return Err(e);
            }
        };
        let ReadSide {
            scan,
            hand_states,
            recorded: here,
        } = read;
        for (k, v) in here {
            recorded.entry(k).or_default().extend(v);
        }
        frames += estimated;
        estimate_seconds += seconds;
        // What the recorder knew it missed stays marked in the copy.
        for g in &scan.gaps {
            w.write_gap(g)?;
        }
        let mut labelled = 0;
        for t in scan.trials.values() {
            w.write_trial(t)?;
            let key = (t.robot.to_string(), t.trial_id);
            if let Some(p) = &t.pile {
                piles.insert(key.clone(), p.clone());
            }
            if let Some(l) = t.label {
                labels.insert(key, l);
                labelled += 1;
            }
        }
        let stats = w.finish()?;
        for p in &scan.problems {
            tracing::warn!(
                "{}: {p}: only its readable part is re-estimated",
                input.display()
            );
        }
        let (bytes, sha256) = hashed;
        data.push(crate::samples::DataFile {
            path: input.display().to_string(),
            bytes,
            sha256,
            trials: labelled,
            seeds,
        });
        files.push(FileReport {
            input: input.display().to_string(),
            output: output.display().to_string(),
            messages: stats.messages,
            hand_states,
            estimates: written.estimates,
            decisions: written.decisions,
            problems: scan.problems.clone(),
        });
    }
    let trained = &model.card.training.piles;
    let seen = labels
        .keys()
        .filter(|k| {
            piles
                .get(*k)
                .is_some_and(|p| crate::scoring::trained_on(trained, p))
        })
        .count();
    if seen > 0 {
        tracing::warn!(
            "{seen} of the {} labelled trials come from piles model {version} trained or validated on: their scores are not held out",
            labels.len()
        );
    }
    let seconds = started.elapsed().as_secs_f64();
    let mut tables = Vec::new();
    let mut to_json = |name: &str, d: &BTreeMap<(String, u64), Vec<CountEstimate>>| {
        let rows = decisions_table(d, &labels, &piles);
        evaluate(&rows).ok().map(|mut ev| {
            ev.data.clone_from(&data);
            ev.problems = files
                .iter()
                .flat_map(|f| f.problems.iter().map(|p| format!("{}: {p}", f.input)))
                .collect();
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
