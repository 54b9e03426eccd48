//! `handful collect`: the paper's data collection with the simulator
//! in-process, on all cores, into rolling MCAP trial logs, a manifest and
//! a table of its pre-grasps ([`PreGraspTable`]).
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
use handful_core::hand::{JointLimits, RangeTally};
use handful_core::msg::{
    AnyMessage, ArmState, CountEstimate, HandState, ObjectKind, PickRound, SceneState, TrialEvent,
    HAND_JOINTS,
};
use handful_core::sink::MessageSink;

use handful_recorder::format::{Compression, SessionInfo};
use handful_recorder::reader::scan_file;
use handful_recorder::writer::TrialLogWriter;

pub use handful_bridge::sim::grid::{Grid, PreShape};

mod merge;
mod pregrasps;
mod shard;
pub use merge::{merge, Merged};
pub use pregrasps::*;
pub use shard::*;

/// Trials per file before the next one starts, unless told otherwise.
pub const DEFAULT_PER_FILE: usize = 500;

#[derive(Clone, Debug)]
pub struct CollectRequest {
    pub kind: ObjectKind,
    pub count: usize,
    pub out: PathBuf,
    pub grid: Grid,
    pub repeats: u32,
    /// Trials grasping in each pile: a pile is dropped for every this many
    /// trials of the run (1: a fresh pile per trial).
    pub trials_per_pile: u32,
    pub profile: String,
    pub seed: u64,
    pub jobs: usize,
    pub shard: Shard,
    /// Trials per file before the next one starts.
    pub per_file: usize,
    pub compression: Compression,
    /// Foxglove's 3D scene in the trial logs beside our channels.
    pub foxglove: bool,
    pub config: SimConfig,
    /// Pre-grasps to run instead of the grid's (the paper's second pass,
    /// from [`PreGraspTable::select`]).
    pub selected: Option<Vec<SelectedPreGrasp>>,
}

impl CollectRequest {
    /// The command line's defaults: the paper's first pass (its grid, with
    /// [`paper_repeats`] for the kind), a pile per
    /// [`DEFAULT_TRIALS_PER_PILE`] trials, `ideal` sensors, seed 7, every
    /// core, 500 trials per file, zstd, the default simulator, no
    /// selection.
    pub fn new(kind: ObjectKind, count: usize, out: PathBuf) -> Self {
        CollectRequest {
            kind,
            count,
            out,
            grid: Grid::Paper,
            repeats: paper_repeats(kind),
            trials_per_pile: DEFAULT_TRIALS_PER_PILE,
            profile: handful_bridge::sim::DEFAULT_PROFILE.into(),
            seed: handful_bridge::sim::DEFAULT_SEED,
            jobs: std::thread::available_parallelism().map_or(1, |n| n.get()),
            shard: Shard::default(),
            per_file: DEFAULT_PER_FILE,
            compression: Compression::Zstd,
            foxglove: true,
            config: SimConfig::default(),
            selected: None,
        }
    }
}

/// The paper's repeats of each pre-grasp in its first pass: 10 for
/// balls, 6 for cubes (foam cubes, the cubes' stand-in, as cubes).
pub fn paper_repeats(kind: ObjectKind) -> u32 {
    match kind {
        ObjectKind::Ball => 10,
        ObjectKind::Cube | ObjectKind::FoamCube => 6,
    }
}

/// Trials per pile by default: every pile serves at most 10 trials, each of
/// another pre-grasp (docs/datasets.md).
pub const DEFAULT_TRIALS_PER_PILE: u32 = 10;

/// How a run's trials share piles: trial `i` of `trials` grasps in pile
/// `i % piles`, so consecutive trials (the repeats of one pre-grasp) are
/// in different piles and a pile's trials are of different pre-grasps.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PilePlan {
    pub seed: u64,
    pub piles: u64,
}

impl PilePlan {
    /// A pile for every `trials_per_pile` trials, and never fewer piles
    /// than `repeats`: the simulator is deterministic, so two repeats of a
    /// pre-grasp in one pile would be one trial recorded twice.
    pub fn new(seed: u64, trials: u64, trials_per_pile: u32, repeats: u32) -> Self {
        PilePlan {
            seed,
            piles: trials
                .div_ceil(trials_per_pile.max(1) as u64)
                .max(repeats as u64)
                .max(1),
        }
    }

    /// The pile trial `i` grasps in.
    pub fn pile_of(&self, trial: u64) -> u64 {
        trial % self.piles
    }

    /// A shard's piles (whole piles: each is dropped on one machine), in
    /// pile order.
    pub fn piles_of(&self, shard: Shard) -> impl Iterator<Item = u64> {
        (shard.index as u64 - 1..self.piles).step_by(shard.count as usize)
    }

    /// The trials of pile `p` in a run of `total` trials, in order.
    pub fn trials_of(&self, p: u64, total: u64) -> impl Iterator<Item = u64> {
        (p..total).step_by(self.piles as usize)
    }

    /// The seed pile `p` is dropped from: a hash of the run's seed and
    /// `p` (SplitMix64), so that no two (seed, pile) pairs share a pile.
    pub fn drop_seed(&self, p: u64) -> u64 {
        splitmix64(splitmix64(self.seed) ^ p)
    }

    /// Pile `p`'s name in the trial records (`handful.trial` key `pile`):
    /// unique within a run and across seeds.
    pub fn name(&self, p: u64) -> String {
        format!("s{}-p{p}", self.seed)
    }
}

/// SplitMix64's finaliser: a fixed 64-bit mix.
fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FileEntry {
    pub name: String,
    pub trials: u64,
}

/// What a run collects and how: what makes manifests those of one run
/// (its shards, or the run resumed), all but how far it got.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Run {
    pub objects: ObjectKind,
    pub pile_count: usize,
    pub grid: Grid,
    pub pre_grasps: usize,
    pub repeats: u32,
    /// Trials per pile and the piles the whole run (every shard) drops.
    pub trials_per_pile: u32,
    pub piles: u64,
    pub profile: String,
    pub seed: u64,
    /// The pre-grasps of a second pass, with their first-pass success.
    pub selected: Option<Vec<SelectedPreGrasp>>,
}

impl Run {
    /// The first field in which `other` differs: its name, this run's
    /// value and `other`'s.
    pub fn first_difference(&self, other: &Run) -> Option<(String, String, String)> {
        let show = |v: &serde_json::Value| match v {
            serde_json::Value::String(s) => s.clone(),
            v => v.to_string(),
        };
        let (a, b) = (
            serde_json::to_value(self).expect("a run serializes"),
            serde_json::to_value(other).expect("a run serializes"),
        );
        let (a, b) = (a.as_object()?, b.as_object()?);
        a.iter()
            .find(|(k, v)| b.get(*k) != Some(v))
            .map(|(k, v)| (k.clone(), show(v), b.get(k).map(show).unwrap_or_default()))
    }
}

/// What a collection holds; `manifest.json` in the output directory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    #[serde(flatten)]
    pub run: Run,
    pub shard: Shard,
    pub files: Vec<FileEntry>,
    pub trials: u64,
    /// Pre-grasps the simulator refused (the hand does not fit the bin),
    /// counted once per repeat.
    pub refused: u64,
    /// Trials that held 0, 1, 2, 3 and >= 4 objects.
    pub label_histogram: [u64; 5],
    /// The simulated joints' true angles at each closed frame (before any
    /// sensor profile) against the BH8-282's ranges, over the trials this
    /// run simulated (not the resumed ones).
    #[serde(default)]
    pub closed_range: RangeTally,
    /// Trials found already written (a resumed run).
    pub resumed: u64,
    pub wall_seconds: f64,
    pub trials_per_second: f64,
    /// A manifest `collect --merge` wrote: the number of shards it sums
    /// (its wall time is theirs summed, its rate their trials over it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub merged_shards: Option<u32>,
}

impl Manifest {
    /// The number of shards of its run.
    pub fn shards(&self) -> u32 {
        self.merged_shards.unwrap_or(self.shard.count)
    }
}

impl fmt::Display for Manifest {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "collected {} trials of {} {}s ({} grid, {} pre-grasps x {} repeats on {} piles, {}), {} refused, {} resumed",
            self.trials,
            self.run.pile_count,
            self.run.objects.name(),
            serde_json::to_value(self.run.grid).ok().and_then(|v| v.as_str().map(String::from)).unwrap_or_default(),
            self.run.pre_grasps,
            self.run.repeats,
            self.run.piles,
            match self.merged_shards {
                Some(n) => format!("{n} shards merged"),
                None => format!("shard {}", self.shard),
            },
            self.refused,
            self.resumed
        )?;
        writeln!(f, "  labels 0/1/2/3/4+: {:?}", self.label_histogram)?;
        writeln!(f, "  closed frames: {}", self.closed_range)?;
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
    Write(#[from] handful_recorder::writer::WriteError),
    #[error("{path}: {error}")]
    Dir { path: String, error: std::io::Error },
    #[error("bad request: {0}")]
    Bad(String),
}

/// One trial's messages, buffered while it runs on a worker (estimates
/// are not kept: a simulated trial makes none; a pick round's outcome
/// is), to be written in order.
#[derive(Default)]
pub struct TrialMessages {
    pub messages: Vec<AnyMessage>,
}

impl MessageSink for TrialMessages {
    fn hand_state(&mut self, m: &HandState) {
        self.messages.push((*m).into());
    }
    fn arm_state(&mut self, m: &ArmState) {
        self.messages.push((*m).into());
    }
    fn trial_event(&mut self, m: &TrialEvent) {
        self.messages.push((*m).into());
    }
    fn count_estimate(&mut self, _m: &CountEstimate) {}
    fn scene_state(&mut self, m: &SceneState) {
        self.messages.push((*m).into());
    }
    fn pick_round(&mut self, m: &PickRound) {
        self.messages.push((*m).into());
    }
}

impl TrialMessages {
    /// Keeps the first and last scene only: scenes are for looking at, and
    /// 150 objects at 21 Hz would be most of the file.
    pub fn thin_scenes(&mut self) {
        let scenes: Vec<usize> = (0..self.messages.len())
            .filter(|&i| matches!(self.messages[i], AnyMessage::Scene(_)))
            .collect();
        if scenes.len() <= 2 {
            return;
        }
        let keep: BTreeSet<usize> = [scenes[0], *scenes.last().expect("non-empty")].into();
        let mut i = 0;
        self.messages.retain(|m| {
            let k = !matches!(m, AnyMessage::Scene(_)) || keep.contains(&i);
            i += 1;
            k
        });
    }
}

/// Simulated time between the starts of consecutive trials.
const TRIAL_SPACING_NS: u64 = 10_000_000_000;

/// The file a collection writes its manifest to.
pub fn manifest_file(shard: Shard) -> String {
    if shard.count == 1 {
        "manifest.json".into()
    } else {
        format!("manifest-{}of{}.json", shard.index, shard.count)
    }
}

/// The start of a shard's trial log names.
pub(crate) fn file_prefix(shard: Shard) -> String {
    format!("trials-{}of{}-", shard.index, shard.count)
}

fn file_name(shard: Shard, k: usize) -> String {
    format!("{}{k:04}.mcap", file_prefix(shard))
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> CollectError + '_ {
    move |error| CollectError::Dir {
        path: path.display().to_string(),
        error,
    }
}

/// One trial of a collection: pre-grasp `shape` on `pile`, its sensor seed
/// `seed + i`, its clock starting at `i` trial spacings; None when the
/// simulator refuses the pre-grasp (the hand does not fit the bin).
fn run_one(
    sim: &Simulator,
    pile: &PileSnapshot,
    shape: PreShape,
    profile: &SensorProfile,
    seed: u64,
    i: u64,
) -> Option<(TrialMessages, u32, [f64; HAND_JOINTS])> {
    let plan = GraspPlan {
        spread: shape[0].to_radians(),
        fingers: [shape[1], shape[2], shape[3]].map(f64::to_radians),
        x: sim.config.bin.origin[0],
        y: sim.config.bin.origin[1],
        yaw: 0.0,
        depth: None,
    };
    let mut buf = TrialMessages::default();
    let start = TrialStart::new(i, seed.wrapping_add(i), i * TRIAL_SPACING_NS);
    let out = sim.run_trial(pile, &plan, profile, start, &mut buf).ok()?;
    buf.thin_scenes();
    Some((buf, out.label, out.joints_before_lift))
}

/// Runs (or resumes) a collection; `progress(done, total)` after each trial.
pub fn collect(
    req: &CollectRequest,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Manifest, CollectError> {
    if req.jobs == 0 || req.repeats == 0 || req.per_file == 0 || req.trials_per_pile == 0 {
        return Err(CollectError::Bad(
            "jobs, repeats, trials per pile and per-file must be at least 1".into(),
        ));
    }
    let profile = SensorProfile::by_name(&req.profile)?;
    let cfg = req.config.with_pile(req.kind, req.count);
    cfg.validate()?;
    SimWorld::check_fits(&cfg.bin, &cfg.pile)?;
    let shapes: Vec<PreShape> = match &req.selected {
        Some(sel) if sel.is_empty() => {
            return Err(CollectError::Bad("no pre-grasps selected".into()))
        }
        Some(sel) => sel.iter().map(|s| s.shape).collect(),
        None => req.grid.pre_shapes(),
    };
    // Nothing is made for a request refused above.
    std::fs::create_dir_all(&req.out).map_err(io_err(&req.out))?;
    let wall = Instant::now();

    let total = shapes.len() as u64 * req.repeats as u64;
    let plan = PilePlan::new(req.seed, total, req.trials_per_pile, req.repeats);
    let run = Run {
        objects: req.kind,
        pile_count: req.count,
        grid: req.grid,
        pre_grasps: shapes.len(),
        repeats: req.repeats,
        trials_per_pile: req.trials_per_pile,
        piles: plan.piles,
        profile: profile.name.clone(),
        seed: req.seed,
        selected: req.selected.clone(),
    };
    // Resume only the same run (a directory holds one).
    merge::check_same_run(&req.out, &run, req.shard.count)?;

    // What is already written.
    let mut done: BTreeSet<u64> = BTreeSet::new();
    let mut files: Vec<FileEntry> = Vec::new();
    let mut hist = [0u64; 5];
    let mut closed_range = RangeTally::default();
    let limits = JointLimits::default();
    let mut next_file = 0;
    let prefix = file_prefix(req.shard);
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

    // This shard's piles (whole piles: each is dropped on one machine), in
    // pile order, each with its trials not yet written.
    let groups: Vec<(u64, Vec<u64>)> = plan
        .piles_of(req.shard)
        .map(|p| {
            let trials = plan
                .trials_of(p, total)
                .filter(|i| !done.contains(i))
                .collect();
            (p, trials)
        })
        .filter(|(_, trials): &(u64, Vec<u64>)| !trials.is_empty())
        .collect();
    let todo: usize = groups.iter().map(|(_, t)| t.len()).sum();
    let sim = Simulator::new(cfg.clone());
    let next = AtomicUsize::new(0);
    let finished = AtomicUsize::new(0);
    type Ran = Vec<(u64, Option<(TrialMessages, u32, [f64; HAND_JOINTS])>)>;
    let (tx, rx) = mpsc::sync_channel::<(usize, Result<Ran, CollectError>)>(2 * req.jobs);
    let mut refused = 0u64;
    let mut written = 0u64;

    std::thread::scope(|scope| -> Result<(), CollectError> {
        for _ in 0..req.jobs {
            let tx = tx.clone();
            let (sim, cfg, shapes, groups, next, finished, profile) =
                (&sim, &cfg, &shapes, &groups, &next, &finished, &profile);
            scope.spawn(move || loop {
                let n = next.fetch_add(1, Ordering::Relaxed);
                let Some((p, trials)) = groups.get(n) else {
                    break;
                };
                let ran = SimWorld::drop_pile(cfg.bin, cfg.pile, cfg.physics, plan.drop_seed(*p))
                    .map_err(CollectError::from)
                    .map(|(_, pile)| {
                        trials
                            .iter()
                            .map(|&i| {
                                let shape = shapes[(i / req.repeats as u64) as usize];
                                let result = run_one(sim, &pile, shape, profile, req.seed, i);
                                progress(finished.fetch_add(1, Ordering::Relaxed) + 1, todo);
                                (i, result)
                            })
                            .collect::<Ran>()
                    });
                if tx.send((n, ran)).is_err() {
                    break;
                }
            });
        }
        drop(tx);
        // Store pile by pile in pile order, whatever order the workers
        // finish in.
        let mut pending: BTreeMap<usize, Result<Ran, CollectError>> = BTreeMap::new();
        let mut want = 0usize;
        let mut writer: Option<(TrialLogWriter<_>, String)> = None;
        let mut in_file = 0usize;
        let session =
            SessionInfo::new("sim".parse().expect("valid"), &profile.name, Some(req.seed));
        let robot = session.robot.clone();
        for (n, r) in rx {
            pending.insert(n, r);
            while let Some(ran) = pending.remove(&want) {
                let pile = plan.name(groups[want].0);
                want += 1;
                for (trial_id, r) in ran? {
                    let Some((buf, label, closed_joints)) = r else {
                        refused += 1;
                        continue;
                    };
                    if writer.is_none() {
                        let name = file_name(req.shard, next_file);
                        next_file += 1;
                        let mut w = TrialLogWriter::create(
                            &req.out.join(&name),
                            session.clone(),
                            req.compression,
                        )?;
                        w.set_foxglove(req.foxglove);
                        writer = Some((w, name));
                        in_file = 0;
                    }
                    let (w, _) = writer.as_mut().expect("just opened");
                    w.name_pile(&robot, trial_id, &pile);
                    for m in &buf.messages {
                        w.record(&robot, m)?;
                    }
                    hist[(label as usize).min(4)] += 1;
                    closed_range.add(&limits, &closed_joints);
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
    let path = req.out.join(manifest_file(req.shard));
    let table_path = req.out.join(pre_grasps_file(req.shard));
    if written == 0 {
        // A finished run run again: its manifest keeps the account of the
        // run that wrote the trials (their joint ranges, wall time, rate).
        let earlier = std::fs::read_to_string(&path)
            .ok()
            .and_then(|t| serde_json::from_str::<Manifest>(&t).ok())
            .filter(|m| m.trials == resumed && m.label_histogram == hist && m.files == files);
        if let Some(m) = earlier {
            tracing::info!(
                "{}: every trial is there already; its manifest is kept as the run that wrote them left it",
                req.out.display()
            );
            if !table_path.exists() {
                PreGraspTable::from_trial_logs(&pregrasps::trial_logs(&req.out, Some(req.shard))?)?
                    .write(&table_path)?;
            }
            return Ok(m);
        }
    }
    let seconds = wall.elapsed().as_secs_f64();
    let manifest = Manifest {
        run,
        shard: req.shard,
        trials: resumed + written,
        files,
        refused,
        label_histogram: hist,
        closed_range,
        resumed,
        wall_seconds: seconds,
        trials_per_second: written as f64 / seconds.max(1e-9),
        merged_shards: None,
    };
    std::fs::write(
        &path,
        serde_json::to_string_pretty(&manifest).expect("serialises") + "\n",
    )
    .map_err(io_err(&path))?;
    let table = if manifest.trials == 0 {
        PreGraspTable {
            objects: req.kind,
            pile_count: Some(req.count as u32),
            pre_grasps: Vec::new(),
        }
    } else {
        PreGraspTable::from_trial_logs(&pregrasps::trial_logs(&req.out, Some(req.shard))?)?
    };
    table.write(&table_path)?;
    Ok(manifest)
}
