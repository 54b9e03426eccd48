//! handful-pick: taking a desired number of objects out of a pile, on the
//! embedded simulator, by the protocols of the multi-object grasping
//! benchmark (Chen et al., "Benchmarking Multi-Object Grasping"):
//!
//! - **OPO**, only pick once: one grasp and lift must hold exactly `goal`
//!   objects;
//! - **APT**, accurate pick-transferring: move exactly `goal` objects to a
//!   second bin, up to `per_round` a round, over as many rounds as needed;
//! - **PTA**, pick-transferring all: a bin of `goal` objects emptied into
//!   the second bin, `per_round` at a time, none lost.
//!
//! Every trial grasps in a fresh pile (the same piles for every policy of
//! a run); every lift is one simulated trial ([`policy`] says who decides
//! what in it). Success rates carry a Wilson 95 % interval over trials;
//! the picking accuracy is the RMSE of the count moved (OPO: held) against
//! the goal, divided by the goal.

pub mod live;
pub mod policy;

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::rc::Rc;
use std::str::FromStr;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;

use serde::{Deserialize, Serialize};

use handful_bridge::sim::config::BinSpec;
use handful_bridge::sim::trial::RoundSpec;
use handful_bridge::sim::{
    NullSink, PileSnapshot, SensorProfile, SimConfig, SimError, SimWorld, Simulator, TrialStart,
};
use handful_collect::{PilePlan, PreGraspStats, PreGraspTable, TrialMessages};
use handful_core::msg::{AnyMessage, ObjectKind, PickRound, PickStop};
use handful_core::report::wilson95;
use handful_core::sink::MessageSink;
use handful_core::sink::Tee;
use handful_estimator::model::Model;
use handful_recorder::{Compression, SessionInfo, TrialLogWriter, WriteError};

use policy::{Counts, ModelCounts, NoCounts, PreGraspChoice};
pub use policy::{PolicyName, PolicySettings, RegraspGate};

/// A pick protocol (the message schema's, so that a round's record names
/// it the same way).
pub use handful_core::msg::PickProtocol as Protocol;

/// Whether a protocol's rounds carry to the second bin.
pub(crate) fn carries(p: Protocol) -> bool {
    p != Protocol::Opo
}

/// Where each round's grasp goes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Aim {
    /// The hand axis over the bin centre (as the collections grasp).
    Centre,
    /// Over the centre of the objects left in the bin (what a camera over
    /// the bin gives), moved towards the bin centre as far as the
    /// pre-shaped hand needs to fit.
    Objects,
}

impl FromStr for Aim {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "centre" | "center" => Ok(Aim::Centre),
            "objects" => Ok(Aim::Objects),
            other => Err(format!("unknown aim {other:?} (known: centre, objects)")),
        }
    }
}

/// The grasp plan of pre-grasp `shape` on `pile` as `aim` says.
pub fn aim(
    aim: Aim,
    sim: &Simulator,
    shape: [f64; 4],
    pile: &PileSnapshot,
) -> handful_bridge::sim::GraspPlan {
    let [cx, cy] = [sim.config.bin.origin[0], sim.config.bin.origin[1]];
    let centre = policy::plan_of(shape, cx, cy);
    if aim == Aim::Centre || pile.objects.is_empty() {
        return centre;
    }
    let n = pile.objects.len() as f64;
    let ox = pile.objects.iter().map(|o| o.position[0]).sum::<f64>() / n;
    let oy = pile.objects.iter().map(|o| o.position[1]).sum::<f64>() / n;
    // From the objects' centre towards the bin's, the first place the
    // hand fits.
    (0..=10)
        .map(|k| {
            let f = k as f64 / 10.0;
            policy::plan_of(shape, ox + (cx - ox) * f, oy + (cy - oy) * f)
        })
        .find(|p| sim.check_plan(p, pile).is_ok())
        .unwrap_or(centre)
}

/// The file of first-pass statistics a model directory may carry.
pub const FIRST_PASS_FILE: &str = "first-pass.json";

/// A first pass's table of pre-grasps (its statistics per pre-grasp and
/// the pile size they are of), of `objects`: from collections'
/// directories and pre-grasp tables (summed, as [`PreGraspTable::load`]).
pub fn load_stats(sources: &[PathBuf], objects: ObjectKind) -> Result<PreGraspTable, PickError> {
    let bad = |e: handful_collect::CollectError| PickError::Bad(e.to_string());
    let table = PreGraspTable::load(sources).map_err(bad)?;
    table.expect_objects(objects).map_err(bad)?;
    Ok(table)
}

/// The pile a run on `table` grasps in: `asked` if given, else the
/// table's own (its shares are of those piles), else the default; and a
/// warning when the two differ.
pub fn pile_for(table: &PreGraspTable, asked: Option<usize>) -> (usize, Option<String>) {
    let own = table.pile_count.map(|n| n as usize);
    let count = asked
        .or(own)
        .unwrap_or(handful_bridge::sim::config::DEFAULT_PILE_COUNT);
    let warning = match own {
        Some(n) if n != count => Some(format!(
            "the first pass grasped in piles of {n} objects, this run in piles of {count}: its shares of each count are of the deeper or shallower pile"
        )),
        _ => None,
    };
    (count, warning)
}

/// Rounds a carrying protocol may take, per round it needs at best.
pub const ROUNDS_PER_IDEAL_ROUND: u32 = 3;

/// What to run.
#[derive(Clone, Debug)]
pub struct PickRequest {
    pub protocol: Protocol,
    /// OPO: objects to hold; APT: objects to move; PTA: objects in the bin.
    pub goal: u32,
    /// APT and PTA: objects wanted per round (K).
    pub per_round: u32,
    pub objects: ObjectKind,
    /// Objects in the pile (OPO, APT; PTA's pile is `goal` objects).
    pub count: usize,
    pub trials: u64,
    pub seed: u64,
    /// In the order they are reported.
    pub policies: Vec<PolicyName>,
    pub settings: PolicySettings,
    pub profile: String,
    pub config: SimConfig,
    /// The second bin (default: [`BinSpec::beside`] the first).
    pub second_bin: Option<BinSpec>,
    pub jobs: usize,
    /// Write every round as a trial into `<dir>/<policy>.mcap`.
    pub record: Option<PathBuf>,
    /// Foxglove's 3D scene in those trial logs beside our channels.
    pub foxglove: bool,
    pub aim: Aim,
}

impl PickRequest {
    /// The command line's defaults for `protocol` and `goal`: balls, the
    /// default pile, 2 objects a round, 100 trials, seed 7, every policy,
    /// ideal sensors.
    pub fn new(protocol: Protocol, goal: u32) -> Self {
        PickRequest {
            protocol,
            goal,
            per_round: 2,
            objects: ObjectKind::Ball,
            count: handful_bridge::sim::config::DEFAULT_PILE_COUNT,
            trials: 100,
            seed: handful_bridge::sim::DEFAULT_SEED,
            policies: PolicyName::ALL.to_vec(),
            settings: PolicySettings::default(),
            profile: "ideal".into(),
            config: SimConfig::default(),
            second_bin: None,
            jobs: std::thread::available_parallelism().map_or(1, |n| n.get()),
            record: None,
            foxglove: true,
            aim: Aim::Centre,
        }
    }

    /// Objects dropped in the bin.
    pub fn pile_count(&self) -> usize {
        match self.protocol {
            Protocol::Pta => self.goal as usize,
            _ => self.count,
        }
    }

    /// The most rounds one trial may take.
    pub fn max_rounds(&self) -> u32 {
        match self.protocol {
            Protocol::Opo => 1,
            _ => ROUNDS_PER_IDEAL_ROUND * self.goal.div_ceil(self.per_round.max(1)),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum PickError {
    #[error("{0}")]
    Bad(String),
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error("policy {policy}: {why}")]
    Policy { policy: &'static str, why: String },
    #[error("--record {path}: {error}")]
    Record { path: String, error: String },
}

/// One policy's results over the run's trials.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PolicyResult {
    pub success_rate: f64,
    /// Wilson 95 % interval of the success rate over trials.
    pub ci95: [f64; 2],
    /// RMSE of (count - goal) / goal over trials.
    pub picking_accuracy: f64,
    /// Lifts and transfers over all trials.
    pub lifts: u64,
    pub transfers: u64,
    /// Simulated time over all trials, s.
    pub sim_seconds: f64,
    pub trials: u64,
    pub successes: u64,
    pub regrasps: u64,
    pub releases: u64,
    /// Trials by the count they ended with (OPO: held; APT, PTA: moved).
    pub counts: BTreeMap<u32, u64>,
    /// Objects dropped outside both bins.
    pub lost: u64,
    /// Trials that ended without reaching the goal for a reason other
    /// than the count: "rounds" (the most rounds were used), "pile empty",
    /// "no decision" (a round aborted: its decision did not come in time).
    pub stopped: BTreeMap<String, u64>,
    /// Rounds aborted, and decisions that came late (live runs).
    pub aborted: u64,
    pub late_decisions: u64,
    /// The pre-grasp of the first round (spread, F1, F2, F3, degrees).
    pub pre_grasp: [f64; 4],
}

/// `handful pick --json`: one object.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PickReport {
    pub protocol: Protocol,
    pub goal: u32,
    /// APT and PTA: objects wanted per round.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub per_round: Option<u32>,
    pub objects: ObjectKind,
    pub trials: u64,
    pub seed: u64,
    /// Objects in each trial's pile.
    pub pile_count: usize,
    /// By policy name, each policy run.
    pub policies: BTreeMap<String, PolicyResult>,
    /// The model the estimate-driven policies read, if any.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    pub wall_seconds: f64,
}

/// What one trial (all its rounds) came to for one policy.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct TrialResult {
    policy: &'static str,
    trial: u64,
    count: u32,
    success: bool,
    lifts: u32,
    transfers: u32,
    sim_seconds: f64,
    regrasps: u32,
    releases: u32,
    lost: u32,
    stopped: Option<PickStop>,
    /// Rounds aborted (no decision in time) and decisions late.
    aborted: u32,
    late: u32,
    /// The probability the first round's first decision gave the goal.
    first_p_goal: Option<f64>,
}

/// Checks a request before anything is simulated (all but the model:
/// [`check_model`]).
pub fn check(req: &PickRequest, stats: &[PreGraspStats]) -> Result<(), PickError> {
    let bad = |s: String| Err(PickError::Bad(s));
    if req.goal == 0 {
        return bad(format!(
            "--goal 0: {} needs at least one object",
            req.protocol.name()
        ));
    }
    if req.trials == 0 || req.jobs == 0 {
        return bad("--trials and --jobs must be at least 1".into());
    }
    if req.policies.is_empty() {
        return bad("no policy to run".into());
    }
    let pile = req.pile_count();
    match req.protocol {
        Protocol::Opo if req.goal > 4 => {
            return bad(format!(
                "--goal {}: the hand holds 1 to 4 objects in one grasp (the estimators' classes end at >= 4)",
                req.goal
            ))
        }
        Protocol::Opo | Protocol::Apt if req.goal as usize > pile => {
            return bad(format!(
                "--goal {}: the bin holds only {pile} objects",
                req.goal
            ))
        }
        Protocol::Apt | Protocol::Pta if !(1..=4).contains(&req.per_round) => {
            return bad(format!(
                "--per-round {}: give 1 to 4 objects a round",
                req.per_round
            ))
        }
        Protocol::Apt if req.per_round > req.goal => {
            return bad(format!(
                "--per-round {} is more than the goal {}: the goal is reached in one round of {} (use --per-round {})",
                req.per_round, req.goal, req.goal, req.goal
            ))
        }
        _ => {}
    }
    if req.settings.regrasp_gate != RegraspGate::Class
        && !handful_estimator::evaluate::PROBABILISTIC.contains(&req.settings.decide_with)
    {
        return bad(format!(
            "--regrasp-gate {}: --decide-with {} gives no probabilities to gate on (decide with one of: {})",
            req.settings.regrasp_gate.name(),
            req.settings.decide_with,
            handful_estimator::evaluate::PROBABILISTIC.join(", ")
        ));
    }
    if stats.is_empty() {
        return bad("no first-pass statistics (--from DIR or FILE)".into());
    }
    if PreGraspChoice::new(stats, req.settings.min_trials)
        .choose(PolicyName::Table, first_want(req))
        .is_none()
    {
        return bad(format!(
            "no pre-grasp of the first pass has {} trials or more to choose from",
            req.settings.min_trials
        ));
    }
    let cfg = req.config.with_pile(req.objects, pile);
    cfg.validate()?;
    SimWorld::check_fits(&cfg.bin, &cfg.pile)?;
    SensorProfile::by_name(&req.profile)?;
    Ok(())
}

/// Checks the model the estimate-driven policies of `req` read in this
/// process.
pub fn check_model(req: &PickRequest, model: Option<&Model>) -> Result<(), PickError> {
    let bad = |s: String| Err(PickError::Bad(s));
    let needs_model = req.policies.iter().any(|p| p.needs_model());
    match model {
        None if needs_model => {
            let names: Vec<&str> = req
                .policies
                .iter()
                .filter(|p| p.needs_model())
                .map(|p| p.name())
                .collect();
            return bad(format!(
                "policies {} need a model (--model DIR)",
                names.join(", ")
            ));
        }
        Some(m) if needs_model && m.card.object_kind != req.objects => {
            return bad(format!(
                "model {} is for {}, the pile is of {}: give a {} model",
                m.dir.display(),
                m.card.object_kind.name(),
                req.objects.name(),
                req.objects.name()
            ))
        }
        _ => {}
    }
    Ok(())
}

/// Runs the protocol for every policy of `req` on the same piles;
/// `progress(done, total)` after each trial of each policy.
pub fn run_pick(
    req: &PickRequest,
    stats: &[PreGraspStats],
    model: Option<&Model>,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<PickReport, PickError> {
    check(req, stats)?;
    check_model(req, model)?;
    let wall = std::time::Instant::now();
    let choice = PreGraspChoice::new(stats, req.settings.min_trials);
    let cfg = req.config.with_pile(req.objects, req.pile_count());
    let sim = Simulator::new(cfg.clone());
    let profile = SensorProfile::by_name(&req.profile)?;
    let to = req.second_bin.unwrap_or_else(|| cfg.bin.beside());
    let piles = PilePlan::new(req.seed, req.trials, 1, 1);
    let total = req.trials * req.policies.len() as u64;
    let mut writers = match &req.record {
        Some(dir) => open_writers(dir, req, model)?,
        None => Vec::new(),
    };
    let recording = !writers.is_empty();
    let done = AtomicU64::new(0);
    let next = AtomicU64::new(0);
    let failed = AtomicBool::new(false);
    type Ran = Result<Vec<(TrialResult, Vec<RoundLog>)>, PickError>;
    let (tx, rx) = mpsc::channel::<(u64, Ran)>();
    let mut results: Vec<Vec<TrialResult>> = Vec::with_capacity(req.trials as usize);
    let mut first_error: Option<PickError> = None;
    std::thread::scope(|s| {
        for _ in 0..req.jobs.min(req.trials as usize) {
            let tx = tx.clone();
            let (next, failed, done, cfg, sim, profile, to, choice) =
                (&next, &failed, &done, &cfg, &sim, &profile, &to, &choice);
            s.spawn(move || loop {
                let t = next.fetch_add(1, Ordering::Relaxed);
                if t >= req.trials || failed.load(Ordering::Relaxed) {
                    return;
                }
                let run = (|| -> Ran {
                    let (_, pile) =
                        SimWorld::drop_pile(cfg.bin, cfg.pile, cfg.physics, piles.drop_seed(t))?;
                    let mut per_policy = Vec::with_capacity(req.policies.len());
                    for (k, &name) in req.policies.iter().enumerate() {
                        let mut stage = InProcess {
                            first_id: (t * req.policies.len() as u64 + k as u64)
                                * req.max_rounds() as u64,
                            seed: req.seed,
                            model: model.filter(|_| name.needs_model()),
                            settings: &req.settings,
                            messages: recording.then(TrialMessages::default),
                            logs: Vec::new(),
                            none: NullSink,
                        };
                        let r =
                            run_trial(req, sim, profile, to, choice, name, t, &pile, &mut stage)?;
                        tracing::debug!(
                            policy = name.name(),
                            trial = t,
                            count = r.count,
                            success = r.success,
                            lifts = r.lifts,
                            regrasps = r.regrasps,
                            releases = r.releases,
                            first_p_goal = r.first_p_goal,
                            "trial done"
                        );
                        let logs = stage
                            .logs
                            .into_iter()
                            .map(|(id, messages)| RoundLog {
                                id,
                                pile: piles.name(t),
                                messages,
                            })
                            .collect();
                        per_policy.push((r, logs));
                        progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
                    }
                    Ok(per_policy)
                })();
                if run.is_err() {
                    failed.store(true, Ordering::Relaxed);
                }
                if tx.send((t, run)).is_err() {
                    return;
                }
            });
        }
        drop(tx);
        // Trials are written in their order, whichever worker ran them.
        let mut pending = BTreeMap::new();
        for (t, ran) in rx {
            pending.insert(t, ran);
            while let Some(ran) = pending.remove(&(results.len() as u64)) {
                let per_policy = match ran {
                    Ok(r) => r,
                    Err(e) => {
                        first_error.get_or_insert(e);
                        failed.store(true, Ordering::Relaxed);
                        break;
                    }
                };
                let mut row = Vec::with_capacity(per_policy.len());
                for (k, (r, logs)) in per_policy.into_iter().enumerate() {
                    if let Some((w, path)) = writers.get_mut(k) {
                        if let Err(e) = write_rounds(w, logs) {
                            first_error.get_or_insert(PickError::Record {
                                path: path.clone(),
                                error: e.to_string(),
                            });
                            failed.store(true, Ordering::Relaxed);
                        }
                    }
                    row.push(r);
                }
                results.push(row);
            }
            if first_error.is_some() {
                break;
            }
        }
    });
    // What was written stays readable, whatever stopped the run.
    for (w, path) in writers {
        if let Err(e) = w.finish() {
            first_error.get_or_insert(PickError::Record {
                path,
                error: e.to_string(),
            });
        }
    }
    if let Some(e) = first_error {
        return Err(e);
    }
    let mut policies = BTreeMap::new();
    for (k, &name) in req.policies.iter().enumerate() {
        let trials: Vec<&TrialResult> = results.iter().map(|r| &r[k]).collect();
        let first = choice
            .choose(name, first_want(req))
            .expect("checked by run_trial");
        policies.insert(name.name().to_string(), summarise(req.goal, &trials, first));
    }
    Ok(PickReport {
        protocol: req.protocol,
        goal: req.goal,
        per_round: carries(req.protocol).then_some(req.per_round),
        objects: req.objects,
        trials: req.trials,
        seed: req.seed,
        pile_count: req.pile_count(),
        policies,
        model: model
            .filter(|_| req.policies.iter().any(|p| p.needs_model()))
            .map(|m| m.version.clone()),
        wall_seconds: wall.elapsed().as_secs_f64(),
    })
}

/// Objects the first round wants.
pub(crate) fn first_want(req: &PickRequest) -> u32 {
    match req.protocol {
        Protocol::Opo => req.goal,
        _ => req.per_round.min(req.goal),
    }
}

pub(crate) fn summarise(goal: u32, trials: &[&TrialResult], pre_grasp: [f64; 4]) -> PolicyResult {
    let n = trials.len() as u64;
    let successes = trials.iter().filter(|t| t.success).count() as u64;
    let se: f64 = trials
        .iter()
        .map(|t| ((t.count as f64 - goal as f64) / goal as f64).powi(2))
        .sum();
    let mut counts = BTreeMap::new();
    let mut stopped = BTreeMap::new();
    for t in trials {
        *counts.entry(t.count).or_insert(0) += 1;
        if let Some(why) = t.stopped {
            *stopped.entry(why.name().to_string()).or_insert(0) += 1;
        }
    }
    PolicyResult {
        success_rate: successes as f64 / n.max(1) as f64,
        ci95: wilson95(successes, n),
        picking_accuracy: (se / n.max(1) as f64).sqrt(),
        lifts: trials.iter().map(|t| t.lifts as u64).sum(),
        transfers: trials.iter().map(|t| t.transfers as u64).sum(),
        sim_seconds: trials.iter().map(|t| t.sim_seconds).sum(),
        trials: n,
        successes,
        regrasps: trials.iter().map(|t| t.regrasps as u64).sum(),
        releases: trials.iter().map(|t| t.releases as u64).sum(),
        counts,
        lost: trials.iter().map(|t| t.lost as u64).sum(),
        stopped,
        aborted: trials.iter().map(|t| t.aborted as u64).sum(),
        late_decisions: trials.iter().map(|t| t.late as u64).sum(),
        pre_grasp,
    }
}

/// One round's messages (its pick round last), for the recording.
struct RoundLog {
    id: u64,
    pile: String,
    messages: Vec<AnyMessage>,
}

/// A trial log being written to a file.
type FileLog = TrialLogWriter<std::io::BufWriter<std::fs::File>>;

/// One trial log per policy, `<dir>/<policy>.mcap` (refused if there).
fn open_writers(
    dir: &std::path::Path,
    req: &PickRequest,
    model: Option<&Model>,
) -> Result<Vec<(FileLog, String)>, PickError> {
    let err = |path: &std::path::Path, e: &dyn std::fmt::Display| PickError::Record {
        path: path.display().to_string(),
        error: e.to_string(),
    };
    std::fs::create_dir_all(dir).map_err(|e| err(dir, &e))?;
    let mut out = Vec::new();
    for name in &req.policies {
        let path = dir.join(format!("{}.mcap", name.name()));
        let mut session =
            SessionInfo::new("sim".parse().expect("valid"), &req.profile, Some(req.seed));
        if let Some(m) = model.filter(|_| name.needs_model()) {
            session.models.push(m.version.clone());
        }
        let mut w = TrialLogWriter::create(&path, session, Compression::Zstd)
            .map_err(|e| err(&path, &e))?;
        w.set_foxglove(req.foxglove);
        out.push((w, path.display().to_string()));
    }
    Ok(out)
}

/// Writes one trial's rounds as a recorder would: each round's messages,
/// its pick round (with its `handful.pick` record) last.
fn write_rounds(w: &mut FileLog, logs: Vec<RoundLog>) -> Result<(), WriteError> {
    let robot: handful_core::topic::RobotName = "sim".parse().expect("valid");
    for log in logs {
        w.name_pile(&robot, log.id, &log.pile);
        for m in &log.messages {
            w.record(&robot, m)?;
        }
    }
    Ok(())
}

/// Simulated time between the starts of consecutive rounds.
const ROUND_SPACING_NS: u64 = 10_000_000_000;

/// Where a trial's rounds run: their trial ids and clocks, the counts
/// their policy reads, and where their messages go (in this process:
/// [`InProcess`]; on the bus: `crate::live`).
pub(crate) trait Stage<'c> {
    /// The trial id, seed and clock of round `r` of the trial.
    fn start(&mut self, r: u32) -> TrialStart;
    /// The counts the round's policy reads.
    fn counts(&mut self) -> Rc<RefCell<dyn Counts + 'c>>;
    /// Where the round's messages go, its pick round last.
    fn sink(&mut self) -> &mut dyn MessageSink;
    /// The round started at `start` ended `sim_seconds` later.
    fn ended(&mut self, start: &TrialStart, sim_seconds: f64);
}

/// The rounds of one policy's trial in this process: ids in blocks of
/// the most rounds a trial may take, clocks spaced by
/// [`ROUND_SPACING_NS`], a model's counts, messages kept per round for
/// the recording (if any).
struct InProcess<'m, 's> {
    first_id: u64,
    seed: u64,
    model: Option<&'m Model>,
    settings: &'s PolicySettings,
    messages: Option<TrialMessages>,
    logs: Vec<(u64, Vec<AnyMessage>)>,
    none: NullSink,
}

impl<'m> Stage<'m> for InProcess<'m, '_> {
    fn start(&mut self, r: u32) -> TrialStart {
        let id = self.first_id + r as u64;
        TrialStart::new(id, self.seed.wrapping_add(id), id * ROUND_SPACING_NS)
    }
    fn counts(&mut self) -> Rc<RefCell<dyn Counts + 'm>> {
        match self.model {
            Some(m) => Rc::new(RefCell::new(ModelCounts::new(m, self.settings))),
            None => Rc::new(RefCell::new(NoCounts)),
        }
    }
    fn sink(&mut self) -> &mut dyn MessageSink {
        match &mut self.messages {
            Some(m) => m,
            None => &mut self.none,
        }
    }
    fn ended(&mut self, start: &TrialStart, _sim_seconds: f64) {
        if let Some(m) = &mut self.messages {
            m.thin_scenes();
            self.logs
                .push((start.trial_id, std::mem::take(&mut m.messages)));
        }
    }
}

/// One trial of the protocol (all its rounds) for policy `name`, trial
/// `t` of the run, on `pile`; every round's messages and its pick round
/// go to the stage's sink.
#[allow(clippy::too_many_arguments)]
pub(crate) fn run_trial<'c>(
    req: &PickRequest,
    sim: &Simulator,
    profile: &SensorProfile,
    to: &BinSpec,
    choice: &PreGraspChoice,
    name: PolicyName,
    t: u64,
    pile: &PileSnapshot,
    stage: &mut dyn Stage<'c>,
) -> Result<TrialResult, PickError> {
    let max_rounds = req.max_rounds();
    let mut pile = pile.clone();
    let mut out = TrialResult {
        policy: name.name(),
        trial: t,
        ..TrialResult::default()
    };
    let spec = RoundSpec {
        transfer_to: carries(req.protocol).then_some(*to),
        keep_pile: carries(req.protocol),
    };
    let policy_err = |why: String| PickError::Policy {
        policy: name.name(),
        why,
    };
    let want_of = |count: u32, left: usize| match req.protocol {
        Protocol::Opo => req.goal,
        Protocol::Apt => req.per_round.min(req.goal - count),
        Protocol::Pta => req.per_round.min(left as u32),
    };
    for r in 0..max_rounds {
        let want = want_of(out.count, pile.objects.len());
        let shape = choice.choose(name, want).ok_or_else(|| {
            policy_err(format!(
                "no pre-grasp of the first pass has {} trials or more",
                req.settings.min_trials
            ))
        })?;
        let plan = aim(req.aim, sim, shape, &pile);
        let counts = stage.counts();
        let (mut brain, mut watch) = policy::RoundBrain::new(name, &req.settings, want, counts);
        let start = stage.start(r);
        let round = {
            let mut tee = Tee {
                a: stage.sink(),
                b: &mut watch,
            };
            sim.run_round(&pile, &plan, profile, start, &mut tee, &mut brain, &spec)?
        };
        if let Some(why) = brain.failure() {
            return Err(policy_err(format!("its estimator: {why}")));
        }
        let aborted = round.trial.aborted;
        if r == 0 {
            out.first_p_goal = brain.first_p_goal;
        }
        out.lifts += u32::from(!aborted);
        out.aborted += u32::from(aborted);
        out.late += brain.late;
        out.sim_seconds += round.trial.sim_seconds;
        out.regrasps += round.trial.regrasps;
        out.releases += round.trial.releases;
        let d = round.delivery.clone().unwrap_or_default();
        match req.protocol {
            Protocol::Opo => out.count = round.trial.label,
            _ => {
                out.transfers += u32::from(d.carried);
                out.count += d.transferred.len() as u32;
                out.lost += d.lost.len() as u32;
                pile = round.left.clone().expect("a carrying round keeps the pile");
            }
        }
        // Whether the trial goes on, and why not.
        let met = match req.protocol {
            Protocol::Opo => true,
            Protocol::Apt => out.count >= req.goal,
            Protocol::Pta => pile.objects.is_empty(),
        };
        if aborted {
            out.stopped = Some(PickStop::NoDecision);
        } else if !met && r + 1 == max_rounds {
            out.stopped = Some(PickStop::Rounds);
        } else if !met
            && req.protocol == Protocol::Apt
            && pile.objects.len() < want_of(out.count, pile.objects.len()) as usize
        {
            out.stopped = Some(PickStop::PileEmpty);
        }
        let done = met || out.stopped.is_some();
        out.success = done && success(req, &out);
        let report = PickRound {
            stamp_ns: start.epoch_ns + (round.trial.sim_seconds * 1e9) as u64,
            trial_id: start.trial_id,
            protocol: req.protocol,
            goal: req.goal,
            per_round: req.per_round,
            policy: handful_core::fixed::FixedStr::new(name.name()).expect("policy names fit"),
            trial: t,
            round: r,
            want,
            held: round.trial.label,
            carried: d.carried,
            transferred: d.transferred.len() as u32,
            lost: d.lost.len() as u32,
            regrasps: round.trial.regrasps,
            releases: round.trial.releases,
            late_decisions: brain.late,
            aborted,
            trial_count: out.count,
            trial_done: done,
            trial_success: out.success,
            trial_stopped: out.stopped.unwrap_or_default(),
        };
        stage.sink().pick_round(&report);
        stage.ended(&start, round.trial.sim_seconds);
        if done {
            break;
        }
    }
    Ok(out)
}

/// Whether a finished trial met its protocol's goal.
fn success(req: &PickRequest, out: &TrialResult) -> bool {
    match req.protocol {
        Protocol::Opo | Protocol::Apt => out.count == req.goal,
        Protocol::Pta => out.count == req.goal && out.lost == 0,
    }
}

impl std::fmt::Display for PickReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let per_round = self
            .per_round
            .map(|k| format!(", {k} a round"))
            .unwrap_or_default();
        writeln!(
            f,
            "{} goal {}{per_round}: {} trials on fresh piles of {} {} (seed {}){}",
            self.protocol.name().to_uppercase(),
            self.goal,
            self.trials,
            self.pile_count,
            self.objects.name(),
            self.seed,
            self.model
                .as_ref()
                .map(|m| format!(", model {m}"))
                .unwrap_or_default()
        )?;
        writeln!(
            f,
            "{:<12} {:>8} {:>15} {:>9} {:>7} {:>9} {:>8} {:>8} {:>9}",
            "policy",
            "success",
            "95 % interval",
            "accuracy",
            "lifts",
            "transfers",
            "regrasps",
            "releases",
            "sim s"
        )?;
        for (name, r) in &self.policies {
            writeln!(
                f,
                "{:<12} {:>7.1}% {:>6.1}-{:>5.1} % {:>9.3} {:>7} {:>9} {:>8} {:>8} {:>9.1}",
                name,
                100.0 * r.success_rate,
                100.0 * r.ci95[0],
                100.0 * r.ci95[1],
                r.picking_accuracy,
                r.lifts,
                r.transfers,
                r.regrasps,
                r.releases,
                r.sim_seconds
            )?;
        }
        writeln!(
            f,
            "accuracy: RMSE of (count - goal) / goal over trials; interval: Wilson 95 % over trials"
        )
    }
}
