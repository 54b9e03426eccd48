//! `handful collect`: the paper's data collection with the simulator
//! in-process, on all cores, into rolling MCAP trial logs and a manifest.
//!
//! Trials are numbered over the whole run (pre-grasp by pre-grasp, repeat
//! by repeat); a shard takes every N-th; workers simulate in parallel and the
//! writer stores trials in number order, so the same seed gives the same
//! content whatever the number of jobs. An interrupted run resumes: complete
//! files keep their trials, an incomplete one is set aside as `.partial`
//! and its trials run again.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use handful_bridge::sim::{
    GraspPlan, PileSnapshot, SensorProfile, SimConfig, SimWorld, Simulator, TrialStart,
};
use handful_core::msg::{ArmState, CountEstimate, HandState, ObjectKind, SceneState, TrialEvent};
use handful_core::sink::MessageSink;

use crate::format::{Compression, SessionInfo};
use crate::reader::scan_file;
use crate::writer::TrialLogWriter;

pub use handful_bridge::sim::grid::{Grid, PreShape};

/// One shard of N, numbered from 1.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: u32,
    pub count: u32,
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("shard {s:?}: write I/N with 1 <= I <= N, e.g. 2/4");
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count): (u32, u32) =
            (i.parse().map_err(|_| bad())?, n.parse().map_err(|_| bad())?);
        if index == 0 || count == 0 || index > count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

impl Default for Shard {
    fn default() -> Self {
        Shard { index: 1, count: 1 }
    }
}

#[derive(Clone, Debug)]
pub struct CollectRequest {
    pub kind: ObjectKind,
    pub count: usize,
    pub out: PathBuf,
    pub grid: Grid,
    pub repeats: u32,
    pub profile: String,
    pub seed: u64,
    pub jobs: usize,
    pub shard: Shard,
    /// Trials per file before the next one starts.
    pub per_file: usize,
    pub compression: Compression,
    pub config: SimConfig,
    /// Pre-grasps to run instead of the grid's (the paper's second pass,
    /// from [`select_pre_grasps`]).
    pub selected: Option<Vec<SelectedPreGrasp>>,
}

impl CollectRequest {
    /// The command line's defaults: the quick grid, one repeat, `ideal`
    /// sensors, seed 7, every core, 500 trials per file, zstd, the default
    /// simulator, no selection.
    pub fn new(kind: ObjectKind, count: usize, out: PathBuf) -> Self {
        CollectRequest {
            kind,
            count,
            out,
            grid: Grid::Quick,
            repeats: 1,
            profile: "ideal".into(),
            seed: 7,
            jobs: std::thread::available_parallelism().map_or(1, |n| n.get()),
            shard: Shard::default(),
            per_file: 500,
            compression: Compression::Zstd,
            config: SimConfig::default(),
            selected: None,
        }
    }
}

/// A pre-grasp chosen for its success rate in an earlier collection.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SelectedPreGrasp {
    /// Spread, F1, F2, F3, degrees.
    pub shape: PreShape,
    pub trials: u64,
    /// Trials that held one or more objects.
    pub successes: u64,
    pub success_rate: f64,
}

/// The paper's second pass: the `k` pre-grasps of an earlier collection
/// (every trial log in `from`) that most often held one or more objects;
/// ties go to the one with more trials, then to the smaller angles.
pub fn select_pre_grasps(from: &Path, k: usize) -> Result<Vec<SelectedPreGrasp>, CollectError> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(from)
        .map_err(io_err(from))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(CollectError::Bad(format!(
            "{} holds no trial logs to select from",
            from.display()
        )));
    }
    // Keyed by hundredths of a degree: the angles went through radians.
    let mut by_shape: BTreeMap<[i64; 4], (u64, u64)> = BTreeMap::new();
    crate::dataset::read_trials(&files, Default::default(), &mut |row| {
        let g = row.pre_grasp;
        let key = [g.spread, g.fingers[0], g.fingers[1], g.fingers[2]]
            .map(|a| (a.to_degrees() * 100.0).round() as i64);
        let e = by_shape.entry(key).or_default();
        e.0 += 1;
        e.1 += (row.label > 0) as u64;
    })
    .map_err(|e| CollectError::Bad(e.to_string()))?;
    let mut all: Vec<SelectedPreGrasp> = by_shape
        .into_iter()
        .map(|(key, (trials, successes))| SelectedPreGrasp {
            shape: key.map(|v| v as f64 / 100.0),
            trials,
            successes,
            success_rate: successes as f64 / trials as f64,
        })
        .collect();
    all.sort_by(|a, b| {
        b.success_rate
            .total_cmp(&a.success_rate)
            .then(b.trials.cmp(&a.trials))
            .then(a.shape.partial_cmp(&b.shape).expect("finite"))
    });
    all.truncate(k);
    Ok(all)
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FileEntry {
    pub name: String,
    pub trials: u64,
}

/// What a collection holds; `manifest.json` in the output directory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub objects: ObjectKind,
    pub pile_count: usize,
    pub grid: Grid,
    pub pre_grasps: usize,
    pub repeats: u32,
    pub profile: String,
    pub seed: u64,
    pub shard: Shard,
    pub files: Vec<FileEntry>,
    pub trials: u64,
    /// Pre-grasps the simulator refused (the hand does not fit the bin),
    /// counted once per repeat.
    pub refused: u64,
    /// Trials that held 0, 1, 2, 3 and >= 4 objects.
    pub label_histogram: [u64; 5],
    /// Trials found already written (a resumed run).
    pub resumed: u64,
    /// The pre-grasps of a second pass, with their first-pass success.
    pub selected: Option<Vec<SelectedPreGrasp>>,
    pub wall_seconds: f64,
    pub trials_per_second: f64,
}

impl fmt::Display for Manifest {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "collected {} trials of {} {}s ({} grid, {} pre-grasps x {} repeats, shard {}/{}), {} refused, {} resumed",
            self.trials,
            self.pile_count,
            self.objects.name(),
            serde_json::to_value(self.grid).ok().and_then(|v| v.as_str().map(String::from)).unwrap_or_default(),
            self.pre_grasps,
            self.repeats,
            self.shard.index,
            self.shard.count,
            self.refused,
            self.resumed
        )?;
        writeln!(f, "  labels 0/1/2/3/4+: {:?}", self.label_histogram)?;
        writeln!(
            f,
            "  {} files; {:.1} trials/s over {:.1} s",
            self.files.len(),
            self.trials_per_second,
            self.wall_seconds
        )
    }
}

#[derive(Debug, thiserror::Error)]
pub enum CollectError {
    #[error(transparent)]
    Sim(#[from] handful_bridge::sim::SimError),
    #[error(transparent)]
    Write(#[from] crate::writer::WriteError),
    #[error("output directory {path}: {error}")]
    Dir { path: String, error: std::io::Error },
    #[error("bad request: {0}")]
    Bad(String),
}

/// One trial's messages, buffered while it runs on a worker.
#[derive(Default)]
struct Buffered {
    messages: Vec<Msg>,
}

enum Msg {
    Hand(Box<HandState>),
    Arm(ArmState),
    Event(TrialEvent),
    Scene(Box<SceneState>),
}

impl MessageSink for Buffered {
    fn hand_state(&mut self, m: &HandState) {
        self.messages.push(Msg::Hand(Box::new(*m)));
    }
    fn arm_state(&mut self, m: &ArmState) {
        self.messages.push(Msg::Arm(*m));
    }
    fn trial_event(&mut self, m: &TrialEvent) {
        self.messages.push(Msg::Event(*m));
    }
    fn count_estimate(&mut self, _m: &CountEstimate) {}
    fn scene_state(&mut self, m: &SceneState) {
        self.messages.push(Msg::Scene(Box::new(*m)));
    }
}

impl Buffered {
    /// Keeps the first and last scene only: scenes are for looking at, and
    /// 150 objects at 21 Hz would be most of the file.
    fn thin_scenes(&mut self) {
        let scenes: Vec<usize> = (0..self.messages.len())
            .filter(|&i| matches!(self.messages[i], Msg::Scene(_)))
            .collect();
        if scenes.len() <= 2 {
            return;
        }
        let keep: BTreeSet<usize> = [scenes[0], *scenes.last().expect("non-empty")].into();
        let mut i = 0;
        self.messages.retain(|m| {
            let k = !matches!(m, Msg::Scene(_)) || keep.contains(&i);
            i += 1;
            k
        });
    }
}

/// Simulated time between the starts of consecutive trials.
const TRIAL_SPACING_NS: u64 = 10_000_000_000;

fn file_name(shard: Shard, k: usize) -> String {
    format!("trials-{}of{}-{k:04}.mcap", shard.index, shard.count)
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> CollectError + '_ {
    move |error| CollectError::Dir {
        path: path.display().to_string(),
        error,
    }
}

/// Runs (or resumes) a collection; `progress(done, total)` after each trial.
pub fn collect(
    req: &CollectRequest,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Manifest, CollectError> {
    if req.jobs == 0 || req.repeats == 0 || req.per_file == 0 {
        return Err(CollectError::Bad(
            "jobs, repeats and per-file must be at least 1".into(),
        ));
    }
    let profile = SensorProfile::by_name(&req.profile)?;
    let cfg = req.config.with_pile(req.kind, req.count);
    SimWorld::check_fits(&cfg.bin, &cfg.pile)?;
    std::fs::create_dir_all(&req.out).map_err(io_err(&req.out))?;
    let wall = Instant::now();

    // What is already written.
    let mut done: BTreeSet<u64> = BTreeSet::new();
    let mut files: Vec<FileEntry> = Vec::new();
    let mut hist = [0u64; 5];
    let mut next_file = 0;
    let prefix = format!("trials-{}of{}-", req.shard.index, req.shard.count);
    let mut existing: Vec<PathBuf> = std::fs::read_dir(&req.out)
        .map_err(io_err(&req.out))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension().is_some_and(|e| e == "mcap")
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with(&prefix))
        })
        .collect();
    existing.sort();
    for path in existing {
        let name = path
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or_default()
            .to_string();
        let k: usize = name[prefix.len()..name.len() - 5].parse().unwrap_or(0);
        next_file = next_file.max(k + 1);
        match scan_file(&path, &mut |_| {}) {
            Ok(scan) if scan.complete => {
                for t in scan.trials.values() {
                    done.insert(t.trial_id);
                    if let Some(l) = t.label {
                        hist[(l as usize).min(4)] += 1;
                    }
                }
                files.push(FileEntry {
                    name,
                    trials: scan.trials.len() as u64,
                });
            }
            _ => {
                let aside = path.with_extension("mcap.partial");
                tracing::warn!(
                    "{} is incomplete: set aside as {}, its trials run again",
                    path.display(),
                    aside.display()
                );
                std::fs::rename(&path, &aside).map_err(io_err(&path))?;
            }
        }
    }
    let resumed = done.len() as u64;

    let shapes: Vec<PreShape> = match &req.selected {
        Some(sel) if sel.is_empty() => {
            return Err(CollectError::Bad("no pre-grasps selected".into()))
        }
        Some(sel) => sel.iter().map(|s| s.shape).collect(),
        None => req.grid.pre_shapes(),
    };
    let total = shapes.len() * req.repeats as usize;
    let jobs: Vec<u64> = (0..total as u64)
        .filter(|i| i % req.shard.count as u64 == (req.shard.index - 1) as u64)
        .filter(|i| !done.contains(i))
        .collect();
    let piles: Vec<PileSnapshot> = (0..req.repeats)
        .map(|r| {
            SimWorld::drop_pile(
                cfg.bin,
                cfg.pile,
                cfg.physics,
                req.seed.wrapping_mul(1_000_003).wrapping_add(r as u64),
            )
            .map(|(_, s)| s)
        })
        .collect::<Result<_, _>>()?;
    let sim = Simulator::new(cfg.clone());
    let next = AtomicUsize::new(0);
    let finished = AtomicUsize::new(0);
    let (tx, rx) = mpsc::sync_channel::<(usize, Option<(Buffered, u32)>)>(2 * req.jobs);
    let mut refused = 0u64;
    let mut written = 0u64;

    std::thread::scope(|scope| -> Result<(), CollectError> {
        for _ in 0..req.jobs {
            let tx = tx.clone();
            let (sim, piles, shapes, jobs, next, finished, profile) =
                (&sim, &piles, &shapes, &jobs, &next, &finished, &profile);
            scope.spawn(move || loop {
                let n = next.fetch_add(1, Ordering::Relaxed);
                let Some(&i) = jobs.get(n) else { break };
                let shape = shapes[i as usize / req.repeats as usize];
                let repeat = i as usize % req.repeats as usize;
                let plan = GraspPlan {
                    spread: shape[0].to_radians(),
                    fingers: [shape[1], shape[2], shape[3]].map(f64::to_radians),
                    x: sim.config.bin.origin[0],
                    y: sim.config.bin.origin[1],
                    yaw: 0.0,
                    depth: None,
                };
                let mut buf = Buffered::default();
                let start = TrialStart::new(i, req.seed.wrapping_add(i), i * TRIAL_SPACING_NS);
                let result = sim
                    .run_trial(&piles[repeat], &plan, profile, start, &mut buf)
                    .ok()
                    .map(|out| {
                        buf.thin_scenes();
                        (buf, out.label)
                    });
                progress(finished.fetch_add(1, Ordering::Relaxed) + 1, jobs.len());
                if tx.send((n, result)).is_err() {
                    break;
                }
            });
        }
        drop(tx);
        // Store in trial order, whatever order the workers finish in.
        let mut pending: BTreeMap<usize, Option<(Buffered, u32)>> = BTreeMap::new();
        let mut want = 0usize;
        let mut writer: Option<(TrialLogWriter<_>, String)> = None;
        let mut in_file = 0usize;
        let session =
            SessionInfo::new("sim".parse().expect("valid"), &profile.name, Some(req.seed));
        for (n, r) in rx {
            pending.insert(n, r);
            while let Some(r) = pending.remove(&want) {
                want += 1;
                let Some((buf, label)) = r else {
                    refused += 1;
                    continue;
                };
                if writer.is_none() {
                    let name = file_name(req.shard, next_file);
                    next_file += 1;
                    let w = TrialLogWriter::create(
                        &req.out.join(&name),
                        session.clone(),
                        req.compression,
                    )?;
                    writer = Some((w, name));
                    in_file = 0;
                }
                let (w, _) = writer.as_mut().expect("just opened");
                let robot = session.robot.clone();
                for m in &buf.messages {
                    match m {
                        Msg::Hand(m) => w.write(&robot, m.as_ref())?,
                        Msg::Arm(m) => w.write(&robot, m)?,
                        Msg::Event(m) => w.write_event(&robot, m)?,
                        Msg::Scene(m) => w.write(&robot, m.as_ref())?,
                    }
                }
                hist[(label as usize).min(4)] += 1;
                written += 1;
                in_file += 1;
                if in_file == req.per_file {
                    let (w, name) = writer.take().expect("open");
                    let stats = w.finish()?;
                    files.push(FileEntry {
                        name,
                        trials: stats.trials,
                    });
                }
            }
        }
        if let Some((w, name)) = writer.take() {
            let stats = w.finish()?;
            files.push(FileEntry {
                name,
                trials: stats.trials,
            });
        }
        Ok(())
    })?;

    files.sort_by(|a, b| a.name.cmp(&b.name));
    let seconds = wall.elapsed().as_secs_f64();
    let manifest = Manifest {
        objects: req.kind,
        pile_count: req.count,
        grid: req.grid,
        pre_grasps: shapes.len(),
        repeats: req.repeats,
        profile: profile.name.clone(),
        seed: req.seed,
        shard: req.shard,
        trials: resumed + written,
        files,
        refused,
        label_histogram: hist,
        resumed,
        selected: req.selected.clone(),
        wall_seconds: seconds,
        trials_per_second: written as f64 / seconds.max(1e-9),
    };
    let path = req.out.join(if req.shard.count == 1 {
        "manifest.json".to_string()
    } else {
        format!("manifest-{}of{}.json", req.shard.index, req.shard.count)
    });
    std::fs::write(
        &path,
        serde_json::to_string_pretty(&manifest).expect("serialises") + "\n",
    )
    .map_err(io_err(&path))?;
    Ok(manifest)
}
