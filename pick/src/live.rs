//! A pick protocol live on the bus (`handful pick --live`): this process
//! is the sim bridge of the protocol's rounds (their hand, arm, trial and
//! scene messages and each round's [`PickRound`] published on this host's
//! iceoryx2 services, paced to wall time or as fast as subscribers take
//! them), and the policy's counts come from the estimator process: its
//! decision estimate at each `closed` phase and its estimates of the hand
//! states while the hand rises, as messages on estimate/count. No model is
//! loaded here.
//!
//! Waiting is the hand's: at a `closed` phase the hand holds, closed, until
//! the decision of that grasp comes; one that does not come within the
//! timeout is asked for again by grasping again where the hand is, and a
//! second late decision aborts the round (the hand opens and rises out
//! empty, nothing is lifted blind; the round's trial ends without a label
//! and its pick round says `aborted`). While lifting, the policy waits for
//! the estimate of one of its latest hand states the same way; one that
//! does not come leaves the count unknown (no finger opens on it).

use std::cell::RefCell;
use std::collections::VecDeque;
use std::rc::Rc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use handful_bridge::sim::live::{Paced, Rate};
use handful_bridge::sim::{SensorProfile, SimWorld, Simulator, TrialStart};
use handful_bus::ipc::{Delivery, IpcNode, IpcSink, IpcSubscriber, LINGER};
use handful_collect::{PilePlan, PreGraspStats};
use handful_core::msg::{
    ArmState, CountEstimate, HandState, Method, SceneState, TrialEvent, TrialPhase,
};
use handful_core::sink::MessageSink;
use handful_core::topic::RobotName;

use crate::policy::{class_of, Counts, Late};
use crate::{check, run_trial, summarise, PickError, PickReport, PickRequest, Stage};

/// How long the hand waits for a decision by default, s.
pub const DEFAULT_DECISION_TIMEOUT: f64 = 2.0;

/// How often a waiting hand looks for the estimate it waits on.
const LOOK_EVERY: Duration = Duration::from_millis(1);

/// The published method whose estimates carry a model row's numbers
/// (`closing`, `ensemble`, `ensemble_mean`, `force_before`, ...); None for
/// a row the live estimator does not publish (`force_after`: it has no
/// after-lift frame while the hand rises).
pub fn published_as(row: &str) -> Option<Method> {
    Method::ALL.into_iter().find(|m| {
        handful_estimator::evaluate::scored_as(*m)
            .iter()
            .any(|r| r.name() == row)
    })
}

/// A policy's counts from the estimates on the bus, matched to the hand
/// states this process sent.
pub struct BusCounts {
    estimates: IpcSubscriber<CountEstimate>,
    decide: (Method, &'static str),
    track: (Method, &'static str),
    timeout: Duration,
    /// How many of the latest hand states an estimate may answer.
    window: usize,
    trial: Option<u64>,
    recent: VecDeque<HandState>,
    /// The stamp of the hand state the present grasp's decision answers.
    closed_at: Option<u64>,
    /// This trial's estimates received, oldest first (a few kept).
    received: VecDeque<CountEstimate>,
    error: Option<String>,
}

impl BusCounts {
    /// Estimates of `robot` read through `node`, for a policy deciding
    /// with `decide_with` and tracking with `track_with` (model row
    /// names), estimates answering one of the latest `window` hand states.
    pub fn new(
        node: &IpcNode,
        decide_with: &'static str,
        track_with: &'static str,
        timeout: Duration,
        window: usize,
    ) -> Result<Self, PickError> {
        let method = |flag: &str, row: &'static str| {
            published_as(row).map(|m| (m, row)).ok_or_else(|| {
                PickError::Bad(format!(
                    "{flag} {row}: the live estimator does not publish it (it publishes: {})",
                    Method::ALL.map(|m| m.name()).join(", ")
                ))
            })
        };
        Ok(BusCounts {
            estimates: node
                .subscriber()
                .map_err(|e| PickError::Bad(e.to_string()))?,
            decide: method("--decide-with", decide_with)?,
            track: method("--track-with", track_with)?,
            timeout,
            window: window.max(1),
            trial: None,
            recent: VecDeque::new(),
            closed_at: None,
            received: VecDeque::new(),
            error: None,
        })
    }

    /// Takes what came; keeps the present trial's.
    fn take(&mut self) {
        loop {
            match self.estimates.receive() {
                Ok(Some(e)) => {
                    if Some(e.trial_id) == self.trial {
                        self.received.push_back(e);
                        while self.received.len() > 256 {
                            self.received.pop_front();
                        }
                    }
                }
                Ok(None) => return,
                Err(e) => {
                    self.error.get_or_insert(e.to_string());
                    return;
                }
            }
        }
    }

    /// Waits at most the timeout for an estimate `matches` accepts.
    fn wait_for(&mut self, matches: impl Fn(&CountEstimate) -> bool) -> Option<CountEstimate> {
        let deadline = Instant::now() + self.timeout;
        loop {
            self.take();
            if let Some(e) = self.received.iter().rev().find(|e| matches(e)) {
                return Some(*e);
            }
            if Instant::now() >= deadline || self.error.is_some() {
                return None;
            }
            std::thread::sleep(LOOK_EVERY);
        }
    }
}

impl MessageSink for BusCounts {
    fn hand_state(&mut self, m: &HandState) {
        self.recent.push_back(*m);
        while self.recent.len() > self.window {
            self.recent.pop_front();
        }
    }
    fn arm_state(&mut self, _m: &ArmState) {}
    fn trial_event(&mut self, m: &TrialEvent) {
        if self.trial != Some(m.trial_id) {
            self.trial = Some(m.trial_id);
            self.received.clear();
            self.closed_at = None;
        }
        if m.phase == TrialPhase::Closed {
            self.closed_at = self.recent.back().map(|h| h.stamp_ns);
        }
    }
    fn scene_state(&mut self, _m: &SceneState) {}
}

impl Counts for BusCounts {
    fn decision(&mut self) -> Result<Option<CountEstimate>, Late> {
        let (method, _) = self.decide;
        let (trial, at) = (self.trial, self.closed_at.unwrap_or(0));
        self.wait_for(|e| {
            e.decision && e.method == method && Some(e.trial_id) == trial && e.stamp_ns >= at
        })
        .map(Some)
        .ok_or(Late)
    }

    fn tracked(&mut self) -> Option<u32> {
        let (method, row) = self.track;
        let trial = self.trial;
        let from = self.recent.front()?.stamp_ns;
        let e = self.wait_for(|e| {
            !e.decision && e.method == method && Some(e.trial_id) == trial && e.stamp_ns >= from
        });
        if e.is_none() {
            tracing::warn!(trial, "no estimate of the latest hand states came in time");
        }
        class_of(row, &e?)
    }

    fn latest_hand(&self) -> Option<HandState> {
        self.recent.back().copied()
    }

    fn failure(&self) -> Option<String> {
        self.error.clone()
    }
}

/// The rounds of a live run: trial ids one after another from the first,
/// clocks from the wall time at the start, each round starting one step
/// after the last one's end, every message to the bus.
struct OnTheBus<'a> {
    next_id: u64,
    seed: u64,
    epoch_ns: u64,
    dt_ns: u64,
    counts: Rc<RefCell<BusCounts>>,
    sink: &'a mut dyn MessageSink,
}

impl<'a> Stage<'a> for OnTheBus<'a> {
    fn start(&mut self, _r: u32) -> TrialStart {
        let id = self.next_id;
        self.next_id += 1;
        TrialStart::new(id, self.seed.wrapping_add(id), self.epoch_ns)
    }
    fn counts(&mut self) -> Rc<RefCell<dyn Counts + 'a>> {
        self.counts.clone()
    }
    fn sink(&mut self) -> &mut dyn MessageSink {
        &mut *self.sink
    }
    fn ended(&mut self, start: &TrialStart, sim_seconds: f64) {
        self.epoch_ns = start.epoch_ns + (sim_seconds * 1e9) as u64 + self.dt_ns;
    }
}

/// How a live run runs.
#[derive(Clone, Debug)]
pub struct LiveSpec {
    pub robot: RobotName,
    pub rate: Rate,
    /// How long the hand waits for a decision, or for the estimate of a
    /// hand state while rising.
    pub timeout: Duration,
    /// The first round's trial id (rounds count on from it).
    pub first_trial: u64,
}

/// Runs `req` (one policy) live on the bus until its trials are done or
/// `stop` is set (between trials); `on_ready` once the bus ports exist,
/// `progress(done, total)` after each trial.
pub fn run_live(
    req: &PickRequest,
    stats: &[PreGraspStats],
    spec: &LiveSpec,
    stop: &AtomicBool,
    on_ready: &mut dyn FnMut(),
    progress: &dyn Fn(u64, u64),
) -> Result<PickReport, PickError> {
    check(req, stats)?;
    let [name] = req.policies[..] else {
        return Err(PickError::Bad(format!(
            "--live runs one policy at a time ({} given): give one --policy",
            req.policies.len()
        )));
    };
    let wall = Instant::now();
    let choice = crate::policy::PreGraspChoice::new(stats, req.settings.min_trials);
    let cfg = req.config.with_pile(req.objects, req.pile_count());
    let sim = Simulator::new(cfg.clone());
    let profile = SensorProfile::by_name(&req.profile)?;
    let to = req.second_bin.unwrap_or_else(|| cfg.bin.beside());
    let piles = PilePlan::new(req.seed, req.trials, 1, 1);
    let bus = |e: &dyn std::fmt::Display| PickError::Bad(format!("the bus: {e}"));
    let node = IpcNode::new(&spec.robot, "pick").map_err(|e| bus(&e))?;
    let mut ipc = IpcSink::new(&node, Delivery::Reliable).map_err(|e| bus(&e))?;
    let counts = Rc::new(RefCell::new(BusCounts::new(
        &node,
        req.settings.decide_with,
        req.settings.track_with,
        spec.timeout,
        req.settings.track_every.max(1) as usize,
    )?));
    on_ready();
    let epoch_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    let mut paced = Paced::new(&mut ipc, spec.rate, stop);
    let mut stage = OnTheBus {
        next_id: spec.first_trial,
        seed: req.seed,
        epoch_ns,
        dt_ns: (cfg.physics.dt * 1e9) as u64,
        counts,
        sink: &mut paced,
    };
    let mut results = Vec::new();
    for t in 0..req.trials {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        let (_, pile) = SimWorld::drop_pile(cfg.bin, cfg.pile, cfg.physics, piles.drop_seed(t))?;
        let r = run_trial(
            req, &sim, &profile, &to, &choice, name, t, &pile, &mut stage,
        )?;
        if stop.load(Ordering::Relaxed) {
            // Cut by the stop: the bus was told nothing after it, so the
            // report leaves it out too.
            break;
        }
        tracing::info!(
            trial = t,
            count = r.count,
            success = r.success,
            lifts = r.lifts,
            aborted = r.aborted,
            "trial done"
        );
        results.push(r);
        progress(results.len() as u64, req.trials);
    }
    drop(stage);
    // Let the subscribers take the last messages before we go.
    std::thread::sleep(LINGER);
    if let Some(e) = &ipc.first_error {
        return Err(bus(&format!(
            "{} messages could not be published; the first: {e}",
            ipc.errors
        )));
    }
    let trials: Vec<_> = results.iter().collect();
    let first = choice
        .choose(name, crate::first_want(req))
        .expect("checked");
    let mut policies = std::collections::BTreeMap::new();
    policies.insert(name.name().to_string(), summarise(req.goal, &trials, first));
    Ok(PickReport {
        protocol: req.protocol,
        goal: req.goal,
        per_round: crate::carries(req.protocol).then_some(req.per_round),
        objects: req.objects,
        trials: results.len() as u64,
        seed: req.seed,
        pile_count: req.pile_count(),
        policies,
        model: None,
        wall_seconds: wall.elapsed().as_secs_f64(),
    })
}
