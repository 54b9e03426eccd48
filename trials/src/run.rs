//! The runner: the paper's protocol, trial by trial, through the arm's
//! and the hand's own interfaces. Each motion is planned and checked
//! before anything is sent ([`crate::plan`]), sent as URScript, and
//! confirmed over RTDE; the hand is commanded through its pucks and
//! watched on the bus (the hand states its bridge publishes). The trial's
//! events go on the bus as a simulated trial's do, with the label at the
//! end, so the recorder writes the same trial log.
//!
//! A motion that does not end where it should, a controller that leaves
//! normal operation (a protective or emergency stop), a hand that stops
//! answering, or a stop request halt the run with `stopl` sent; the
//! trials completed so far are on the bus, labelled, and a resumed run
//! goes on after the last trial the bus knows.

use std::cell::RefCell;
use std::collections::VecDeque;
use std::io::{BufRead, Write};
use std::net::TcpStream;
use std::rc::Rc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde::Serialize;

use handful_bridge::barrett::can::{command, HandCommand};
use handful_bridge::barrett::hand::{CanBus, HandBusError, Scales};
use handful_bridge::barrett::puck::{F1, F2, F3};
use handful_bridge::sim::config::ObjectSpec;
use handful_bridge::sim::trial::TrialPolicy;
use handful_bridge::ur::client::{run_ur, ControllerModes, UrRequest};
use handful_bridge::ur::script::Motion;
use handful_bus::ipc::{Delivery, IpcNode, IpcPublisher};
use handful_bus::reader::BusReader;
use handful_bus::trials::TrialBook;
use handful_core::arm::{pose_to_iso, ArmModel};
use handful_core::fixed::Maybe;
use handful_core::hand::{FingerDrive, HandModel};
use handful_core::msg::{
    AnyMessage, ArmState, HandState, LabelSource, ObjectKind, PreGrasp, TrialEvent, TrialPhase,
};
use handful_core::sink::MessageSink;
use handful_core::topic::{RobotName, Topic};
use handful_pick::live::BusCounts;
use handful_pick::policy::{PolicyName, PolicySettings, RoundBrain};

use crate::plan::{
    motions, plan_trial, regrasp_motions, regrasp_place, Bin, GraspAt, Moves, PlanError,
    PreGraspDeg, TrialPlan,
};

/// Where each trial's label comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LabelMode {
    /// Asked in the terminal, the weighing shown as the suggestion.
    Prompt,
    /// Given from anywhere with `handful label --trial N --count K`.
    Bus,
    /// The weighing itself (unattended runs).
    Weigh,
}

/// Picking exactly `want` objects. At every grasp the hand waits, closed,
/// for the live estimator's decision (on the bus) and the `regrasp`
/// policy answers as it does in the simulator: lift on `want`; more, grasp
/// again shallower; fewer, at the planned depth elsewhere in the pile; a
/// decision that does not come, once more where it is, then the trial
/// ends without lifting.
#[derive(Clone, Debug)]
pub struct Goal {
    pub want: u32,
    /// The decision's method, the re-grasp steps and their limit.
    pub settings: PolicySettings,
    /// How long the closed hand waits for a decision.
    pub timeout: Duration,
}

impl Goal {
    /// What the closed hand does, as `--dry-run` prints it.
    pub fn describe(&self) -> String {
        let s = &self.settings;
        format!(
            "wait up to {:.1} s for the live estimator's `{}` decision; {}: lift; more: pre-shape, up to above the bin, again {} cm shallower; fewer: again at the planned depth {} cm aside (+x, -x, +y, -y); at most {} re-grasps; no decision twice: pre-shape, rise, stop the run",
            self.timeout.as_secs_f64(),
            s.decide_with,
            self.want,
            s.regrasp_step * 100.0,
            s.shift_step * 100.0,
            s.max_regrasps
        )
    }
}

/// What a run does.
#[derive(Clone, Debug)]
pub struct RunRequest {
    pub robot: RobotName,
    pub arm_host: String,
    pub rtde_port: u16,
    pub script_port: u16,
    pub objects: ObjectKind,
    /// Objects in the bin (the trial events' pile count).
    pub count: u32,
    pub bin: Bin,
    pub moves: Moves,
    /// Pre-grasps in order; each runs `repeats` times in a row.
    pub pre_grasps: Vec<PreGraspDeg>,
    pub repeats: u32,
    pub label: LabelMode,
    /// The first trial's id (a resumed run: after the last the bus knows).
    pub first_trial: u64,
    /// How long a hand may be silent on the bus before the run stops.
    pub hand_timeout: Duration,
    /// Pick exactly K (`--goal K --model DIR`).
    pub goal: Option<Goal>,
}

/// Why a run stopped early.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Plan(#[from] PlanError),
    #[error("the arm at {0}: {1}")]
    Arm(String, String),
    #[error("the arm stopped: {0} (clear it on the pendant, move the arm clear of the pile, then --resume)")]
    Halted(String),
    #[error("{what} did not end where it should within {secs:.1} s: {why}")]
    Missed {
        what: String,
        secs: f64,
        why: String,
    },
    #[error("the hand: {0}")]
    Hand(String),
    #[error("the hand stopped answering: no hand state on the bus for {0:.1} s (is its bridge running?)")]
    HandSilent(f64),
    #[error("the label: {0}")]
    Label(String),
    #[error("the decision: {0}")]
    Decision(String),
    #[error("the bus: {0}")]
    Bus(String),
    #[error("stopped")]
    Stopped,
}

/// One trial as run.
#[derive(Clone, Debug, Serialize)]
pub struct TrialDone {
    pub trial_id: u64,
    pub pre_grasp: PreGraspDeg,
    pub label: u32,
    pub source: &'static str,
    /// The weighing's count, and the wrist's vertical force before and
    /// after (N).
    pub weighed: u32,
    pub force_before: f64,
    pub force_after: f64,
    pub seconds: f64,
    /// With `--label weigh`: how many times the hand, weighed as still
    /// holding something before the grasp, was closed and opened again
    /// over the bin before it weighed empty.
    #[serde(skip_serializing_if = "is_zero")]
    pub freed: u32,
    /// With a goal: the grasps made again, and the count the decision the
    /// lift went on said (none: it could not tell, or re-grasps ran out
    /// on another count).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub regrasps: Option<u32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub decided: Option<u32>,
}

fn is_zero(n: &u32) -> bool {
    *n == 0
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct RunReport {
    pub trials: Vec<TrialDone>,
    /// Why the run stopped before its last trial, if it did.
    pub stopped: Option<String>,
}

/// The arm: its state over RTDE (a client thread), its programs over the
/// script port.
pub struct UrArm {
    latest: Arc<Mutex<Option<(Instant, ArmState)>>>,
    forces: Arc<Mutex<VecDeque<(Instant, f64)>>>,
    modes: Arc<ControllerModes>,
    stop: Arc<AtomicBool>,
    script: String,
    host: String,
}

/// The latest arm state, and the last second's wrist forces (each state's
/// arrival and vertical force) for weighing.
struct Latest {
    latest: Arc<Mutex<Option<(Instant, ArmState)>>>,
    forces: Arc<Mutex<VecDeque<(Instant, f64)>>>,
}

impl MessageSink for Latest {
    fn arm_state(&mut self, m: &ArmState) {
        let now = Instant::now();
        *self.latest.lock().unwrap_or_else(|e| e.into_inner()) = Some((now, *m));
        let mut f = self.forces.lock().unwrap_or_else(|e| e.into_inner());
        f.push_back((now, m.wrench[2]));
        while f
            .front()
            .is_some_and(|(t, _)| now.duration_since(*t) > Duration::from_secs(1))
        {
            f.pop_front();
        }
    }
}

impl UrArm {
    /// Connects to the controller's RTDE and waits for its first state.
    pub fn connect(host: &str, rtde_port: u16, script_port: u16) -> Result<UrArm, RunError> {
        // The e-Series' highest rate: a weighing averages every state (a
        // pinched object chatters from one 2 ms state to the next; a slower
        // stream samples the chatter, not its mean).
        let req = UrRequest::new(host, rtde_port, 500.0);
        let modes = req.modes.clone();
        let latest = Arc::new(Mutex::new(None));
        let forces = Arc::new(Mutex::new(VecDeque::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let mut sink = Latest {
            latest: latest.clone(),
            forces: forces.clone(),
        };
        let s = stop.clone();
        std::thread::spawn(move || {
            if let Err(e) = run_ur(&req, &mut sink, &s, &mut |_| {}) {
                tracing::error!("RTDE: {e}");
            }
        });
        let arm = UrArm {
            latest,
            forces,
            modes,
            stop,
            script: format!("{host}:{script_port}"),
            host: format!("{host}:{rtde_port}"),
        };
        let t = Instant::now();
        while arm.state().is_none() {
            if t.elapsed() > Duration::from_secs(5) {
                return Err(RunError::Arm(
                    arm.host.clone(),
                    "no RTDE data in 5 s (is the controller on, and port 30004 reachable?)".into(),
                ));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        Ok(arm)
    }

    pub fn state(&self) -> Option<ArmState> {
        self.latest
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .map(|(_, s)| s)
    }

    /// How long since the last state came.
    fn silent(&self) -> Duration {
        self.latest
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .map_or(Duration::MAX, |(t, _)| t.elapsed())
    }

    /// Sends one program (URScript text) to the script port.
    pub fn send(&self, program: &str) -> Result<(), RunError> {
        let gone = |e: std::io::Error| {
            RunError::Arm(
                self.script.clone(),
                format!("the controller stopped answering on its script port: {e}"),
            )
        };
        let mut s = TcpStream::connect(&self.script).map_err(gone)?;
        s.write_all(program.as_bytes()).map_err(gone)
    }

    /// Brings the arm to a halt (stopl), best effort.
    pub fn halt(&self) {
        let _ = self.send(&format!("{}\n", Motion::StopL { a: 2.0 }));
    }

    fn check_modes(&self) -> Result<(), RunError> {
        let silent = self.silent();
        if silent > ARM_TIMEOUT {
            return Err(RunError::Arm(
                self.host.clone(),
                format!(
                    "no RTDE state for {:.1} s: the controller stopped answering",
                    silent.as_secs_f64()
                ),
            ));
        }
        match self.modes.halted() {
            Some(why) => Err(RunError::Halted(why)),
            None => Ok(()),
        }
    }
}

impl Drop for UrArm {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// How long the controller's state stream may pause before the run stops.
const ARM_TIMEOUT: Duration = Duration::from_millis(500);
/// How near a motion's target the arm must come, and how still.
const AT_POSITION: f64 = 1e-3;
const AT_JOINTS: f64 = 2e-3;
const STILL_SPEED: f64 = 5e-3;
/// A hand's joints that moved less than this over [`STILL_WINDOW`] are
/// still, rad.
const STILL_JOINTS: f64 = 2e-3;
const STILL_WINDOW: Duration = Duration::from_millis(300);
/// Longest a finger motion may take (closing through a pile, opening from
/// closed).
const HAND_MOTION_TIME: Duration = Duration::from_secs(6);
/// How near its pre-shape the hand must stand before it goes down, deg.
const PRESHAPE_TOLERANCE: f64 = 2.0;
/// Arm states averaged for a weighing.
const WEIGH_TIME: Duration = Duration::from_millis(500);
/// How long what the hand lets go is given to fall back into the bin.
const LET_GO_TIME: Duration = Duration::from_millis(1000);
/// How many times a hand found still holding before a grasp is closed and
/// opened again over the bin before the run stops for an operator.
const FREE_TRIES: u32 = 2;

/// The runner's view of the bus: the hand states the hand's bridge
/// publishes, operators' labels, and the trial events it publishes.
pub struct BusSide {
    reader: BusReader,
    /// The trials this runner published, for whoever asks the bus (a
    /// resumed run, a restarted recorder).
    book: TrialBook,
    events: IpcPublisher<TrialEvent>,
    hands: Vec<(Instant, HandState)>,
    labels: Vec<TrialEvent>,
    /// With a goal: the estimator's decisions, fed what the runner sees
    /// and publishes.
    counts: Option<Rc<RefCell<BusCounts>>>,
    node: IpcNode,
}

impl BusSide {
    pub fn open(robot: &RobotName, book: TrialBook) -> Result<BusSide, RunError> {
        let bus = |e: handful_bus::ipc::IpcError| RunError::Bus(e.to_string());
        let reader = BusReader::open(robot, "trials-run", &[Topic::HandState, Topic::TrialEvent])
            .map_err(bus)?;
        let node = IpcNode::new(robot, "trials-run-events").map_err(bus)?;
        let events = node
            .publisher::<TrialEvent>(Delivery::Reliable)
            .map_err(bus)?;
        Ok(BusSide {
            reader,
            book,
            events,
            hands: Vec::new(),
            labels: Vec::new(),
            counts: None,
            node,
        })
    }

    /// Reads the live estimator's decisions for `goal`.
    pub fn with_decisions(mut self, goal: &Goal) -> Result<BusSide, RunError> {
        let counts = BusCounts::new(
            &self.node,
            goal.settings.decide_with,
            goal.settings.track_with,
            goal.timeout,
            1,
        )
        .map_err(|e| RunError::Decision(e.to_string()))?;
        self.counts = Some(Rc::new(RefCell::new(counts)));
        Ok(self)
    }

    fn poll(&mut self) -> Result<(), RunError> {
        self.reader
            .drain()
            .map_err(|e| RunError::Bus(e.to_string()))?;
        let now = Instant::now();
        for m in self.reader.flush() {
            match m {
                AnyMessage::Hand(h) => {
                    if let Some(c) = &self.counts {
                        c.borrow_mut().hand_state(&h);
                    }
                    self.hands.push((now, h))
                }
                AnyMessage::Event(e) if e.phase == TrialPhase::Label => self.labels.push(e),
                _ => {}
            }
        }
        // A few seconds of hand states are all the runner looks at.
        if let Some(keep) = now.checked_sub(Duration::from_secs(3)) {
            self.hands.retain(|(t, _)| *t >= keep);
        }
        Ok(())
    }

    fn last_hand(&self) -> Option<&HandState> {
        self.hands.last().map(|(_, h)| h)
    }

    fn publish(&self, e: &TrialEvent) -> Result<(), RunError> {
        self.book.note(e);
        if let Some(c) = &self.counts {
            c.borrow_mut().trial_event(e);
        }
        self.events
            .send(e)
            .map(|_| ())
            .map_err(|e| RunError::Bus(e.to_string()))
    }
}

/// The runner: the devices, the bus, the request.
pub struct Runner<'a> {
    pub req: &'a RunRequest,
    pub arm: &'a UrArm,
    pub hand: &'a mut dyn CanBus,
    pub bus: &'a mut BusSide,
    pub stop: &'a AtomicBool,
    /// Where a prompt is asked and answered.
    pub prompt_in: &'a mut dyn BufRead,
    pub prompt_out: &'a mut dyn Write,
}

impl Runner<'_> {
    fn stopped(&self) -> Result<(), RunError> {
        if self.stop.load(Ordering::Relaxed) {
            Err(RunError::Stopped)
        } else {
            Ok(())
        }
    }

    fn tick(&mut self) -> Result<(), RunError> {
        self.stopped()?;
        self.arm.check_modes()?;
        self.bus.poll()?;
        let silent = self
            .bus
            .hands
            .last()
            .map_or(Duration::ZERO, |(t, _)| t.elapsed());
        if silent > self.req.hand_timeout {
            return Err(RunError::HandSilent(silent.as_secs_f64()));
        }
        std::thread::sleep(Duration::from_millis(5));
        Ok(())
    }

    /// Sends `m` and waits until the arm is still where it should end.
    fn move_arm(&mut self, m: &Motion) -> Result<(), RunError> {
        let expected = match m {
            Motion::MoveJ { q, a, v } => {
                let from = self.arm.state().map_or(*q, |s| s.q);
                let d = (0..6).map(|i| (q[i] - from[i]).abs()).fold(0.0, f64::max);
                d / v + v / a
            }
            Motion::MoveL { pose, a, v } => {
                let from = self.arm.state().map_or(*pose, |s| s.tcp_pose);
                let d = (0..3)
                    .map(|i| (pose[i] - from[i]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                d / v + v / a
            }
            Motion::StopJ { .. } | Motion::StopL { .. } => 1.0,
        };
        let budget = Duration::from_secs_f64(2.0 * expected + 2.0);
        self.arm.send(&format!("{m}\n"))?;
        let started = Instant::now();
        loop {
            self.tick()?;
            let Some(s) = self.arm.state() else { continue };
            let still = s.qd.iter().all(|v| v.abs() < STILL_SPEED);
            let there = match m {
                Motion::MoveJ { q, .. } => (0..6).all(|i| (s.q[i] - q[i]).abs() < AT_JOINTS),
                Motion::MoveL { pose, .. } => {
                    // The controller's own TCP, as it reports it.
                    let at = pose_to_iso(&s.tcp_pose);
                    let want = pose_to_iso(pose);
                    (at.translation.vector - want.translation.vector).norm() < AT_POSITION
                        && at.rotation.angle_to(&want.rotation) < AT_JOINTS
                }
                _ => true,
            };
            if still && there && started.elapsed() > Duration::from_millis(50) {
                return Ok(());
            }
            if started.elapsed() > budget {
                self.arm.halt();
                return Err(RunError::Missed {
                    what: m.to_string(),
                    secs: budget.as_secs_f64(),
                    why: format!("the arm is at {:?} (TCP), moving: {}", s.tcp_pose, !still),
                });
            }
        }
    }

    /// Sends a hand command and waits until the fingers have moved (if
    /// they do) and come to rest.
    fn move_hand(&mut self, cmd: &HandCommand) -> Result<(), RunError> {
        self.bus.poll()?;
        let before = self.bus.last_hand().map(|h| h.joints);
        command(self.hand, cmd, &Scales::default(), &FingerDrive::default()).map_err(|e| {
            RunError::Hand(match e {
                HandBusError::Io(e) => format!("its CAN bus stopped answering: {e}"),
                e => e.to_string(),
            })
        })?;
        let sent = Instant::now();
        let mut moved = false;
        loop {
            self.tick()?;
            let Some(now) = self.bus.last_hand().map(|h| h.joints) else {
                continue;
            };
            if let Some(b) = before {
                moved |= (0..7).any(|k| (now[k] - b[k]).abs() > STILL_JOINTS);
            }
            // Not moved within a second: the fingers were where they were
            // told (or blocked); otherwise still over the window.
            let waited = sent.elapsed();
            if (moved || waited > Duration::from_secs(1)) && self.hand_still() {
                return Ok(());
            }
            if waited > HAND_MOTION_TIME {
                return Err(RunError::Hand(format!(
                    "{cmd:?}: the fingers were still moving after {} s",
                    HAND_MOTION_TIME.as_secs()
                )));
            }
        }
    }

    fn hand_still(&self) -> bool {
        let Some((t_last, last)) = self.bus.hands.last() else {
            return false;
        };
        let window: Vec<&HandState> = self
            .bus
            .hands
            .iter()
            .filter(|(t, _)| *t_last - *t <= STILL_WINDOW)
            .map(|(_, h)| h)
            .collect();
        let spans_window = self
            .bus
            .hands
            .first()
            .is_some_and(|(t, _)| *t_last - *t >= STILL_WINDOW);
        spans_window
            && window
                .iter()
                .all(|h| (0..7).all(|k| (h.joints[k] - last.joints[k]).abs() < STILL_JOINTS))
    }

    /// Whether the hand stands at the pre-shape asked (within
    /// [`PRESHAPE_TOLERANCE`]): a finger blocked on the way, or a spread
    /// that did not move, stops the run before the hand goes down.
    fn check_preshape(&mut self, pre: &PreGraspDeg) -> Result<(), RunError> {
        self.bus.poll()?;
        let Some(h) = self.bus.last_hand() else {
            return Err(RunError::HandSilent(0.0));
        };
        let want = [
            (0, pre.spread),
            (1, pre.fingers[0]),
            (3, pre.fingers[1]),
            (5, pre.fingers[2]),
        ];
        for (k, deg) in want {
            let at = h.joints[k].to_degrees();
            if (at - deg).abs() > PRESHAPE_TOLERANCE {
                return Err(RunError::Hand(format!(
                    "the pre-shape {pre} was not reached: joint {k} at {at:.1} deg, asked {deg} deg (blocked, or a puck did not move)"
                )));
            }
        }
        Ok(())
    }

    /// The wrist's vertical force, averaged over [`WEIGH_TIME`] of arm
    /// states, N.
    fn weigh(&mut self) -> Result<f64, RunError> {
        let t = Instant::now();
        while t.elapsed() < WEIGH_TIME {
            self.tick()?;
        }
        let forces = self.arm.forces.lock().unwrap_or_else(|e| e.into_inner());
        let taken: Vec<f64> = forces
            .iter()
            .filter(|(at, _)| *at >= t)
            .map(|(_, f)| *f)
            .collect();
        if taken.is_empty() {
            return Err(RunError::Arm(
                self.arm.host.clone(),
                "no state while weighing".into(),
            ));
        }
        Ok(taken.iter().sum::<f64>() / taken.len() as f64)
    }

    fn event(
        &mut self,
        trial_id: u64,
        phase: TrialPhase,
        pre: &PreGrasp,
        label: Option<(u32, LabelSource)>,
    ) -> Result<(), RunError> {
        self.bus.poll()?;
        let stamp_ns = self.bus.last_hand().map_or(0, |h| h.stamp_ns);
        let e = TrialEvent {
            stamp_ns,
            trial_id,
            phase,
            pre_grasp: *pre,
            object_kind: self.req.objects,
            pile_count: self.req.count,
            label: Maybe::from(label.map(|l| l.0)),
            source: label.map_or(LabelSource::Sim, |l| l.1),
        };
        self.bus.publish(&e)
    }

    fn label(&mut self, trial_id: u64, weighed: u32) -> Result<(u32, LabelSource), RunError> {
        match self.req.label {
            LabelMode::Weigh => Ok((weighed, LabelSource::Weighed)),
            LabelMode::Prompt => loop {
                write!(
                    self.prompt_out,
                    "trial {trial_id}: objects held? (the weighing says {weighed}; Enter takes it) "
                )
                .and_then(|_| self.prompt_out.flush())
                .map_err(|e| RunError::Label(e.to_string()))?;
                let mut line = String::new();
                let n = self
                    .prompt_in
                    .read_line(&mut line)
                    .map_err(|e| RunError::Label(e.to_string()))?;
                if n == 0 {
                    return Err(RunError::Label(format!(
                        "trial {trial_id}: the terminal closed before a label was given"
                    )));
                }
                match line.trim() {
                    "" => return Ok((weighed, LabelSource::Operator)),
                    t => match t.parse::<u32>() {
                        Ok(k) => return Ok((k, LabelSource::Operator)),
                        Err(_) => {
                            let _ =
                                writeln!(self.prompt_out, "{t:?} is not a count (0, 1, 2, ...)");
                        }
                    },
                }
            },
            LabelMode::Bus => {
                tracing::info!(
                    trial = trial_id,
                    weighed,
                    "waiting for the label: handful label --trial {trial_id} --count K"
                );
                loop {
                    self.tick()?;
                    if let Some(e) = self.bus.labels.iter().find(|e| e.trial_id == trial_id) {
                        let k = e.label.get().ok_or_else(|| {
                            RunError::Label(format!(
                                "trial {trial_id}: a label event without a count"
                            ))
                        })?;
                        return Ok((k, LabelSource::Operator));
                    }
                }
            }
        }
    }

    /// Runs one trial of `plan`. `empty` is an earlier trial of this run
    /// and its weighing before the grasp (the hand empty then): with
    /// `--label weigh`, a hand that weighs at least half an object more
    /// now still holds something and the trial does not start.
    pub fn trial(
        &mut self,
        trial_id: u64,
        plan: &TrialPlan,
        empty: Option<(u64, f64)>,
    ) -> Result<TrialDone, RunError> {
        let started = Instant::now();
        let moves = &self.req.moves;
        let [to_clear, to_above, down, lift, _] = motions(plan, moves);
        let fingers = vec![F1, F2, F3];
        let preshape = plan.pre_grasp.command()?;
        self.move_arm(&to_clear)?;
        self.move_hand(&preshape)?;
        self.check_preshape(&plan.pre_grasp)?;
        // Weighed in free air, where a hand found holding something can
        // be opened fully.
        let mut force_before = self.weigh()?;
        let weight = ObjectSpec::for_kind(self.req.objects).weight();
        let mut freed = 0;
        if let (LabelMode::Weigh, Some((earlier, force))) = (self.req.label, empty) {
            loop {
                // The objects held pull the wrist down: its vertical force
                // falls by their weight.
                let carried = ((force - force_before) / weight).round();
                if carried < 1.0 {
                    break;
                }
                if freed == FREE_TRIES {
                    return Err(RunError::Hand(format!(
                        "the hand still holds about {carried} objects before the grasp (weighed against trial {earlier}'s empty hand), closed and opened {FREE_TRIES} times over the bin: take them out (`handful hand open` over the bin), then --resume"
                    )));
                }
                tracing::warn!(
                    trial = trial_id,
                    carried,
                    "the hand still holds something before the grasp: closing and opening it over the bin"
                );
                self.free_hand(&preshape)?;
                self.check_preshape(&plan.pre_grasp)?;
                force_before = self.weigh()?;
                freed += 1;
            }
        }
        self.move_arm(&to_above)?;
        let pre = PreGrasp {
            spread: plan.pre_grasp.spread.to_radians(),
            fingers: plan.pre_grasp.fingers.map(f64::to_radians),
            wrist_pose: plan.grasp,
        };
        self.event(trial_id, TrialPhase::Start, &pre, None)?;
        self.event(trial_id, TrialPhase::Approach, &pre, None)?;
        self.move_arm(&down)?;
        self.move_hand(&HandCommand::Close {
            fingers: fingers.clone(),
        })?;
        self.event(trial_id, TrialPhase::Closed, &pre, None)?;
        let (mut regrasps, mut decided) = (None, None);
        let (mut lift, mut pre) = (lift, pre);
        if let Some(goal) = &self.req.goal {
            let (plan_now, n, d) = self.decide(trial_id, plan, goal, pre)?;
            let [.., to_top, _] = motions(&plan_now, moves);
            pre.wrist_pose = plan_now.grasp;
            (regrasps, decided, lift) = (Some(n), d, to_top);
        }
        self.event(trial_id, TrialPhase::Lift, &pre, None)?;
        self.move_arm(&lift)?;
        let hold = Instant::now();
        while hold.elapsed() < Duration::from_secs_f64(moves.hold_time) {
            self.tick()?;
        }
        self.event(trial_id, TrialPhase::Settled, &pre, None)?;
        let force_after = self.weigh()?;
        let weighed = ((force_before - force_after) / weight).round().max(0.0) as u32;
        let (label, source) = self.label(trial_id, weighed)?;
        self.event(trial_id, TrialPhase::End, &pre, Some((label, source)))?;
        tracing::info!(trial = trial_id, label, weighed, "trial done");
        Ok(TrialDone {
            trial_id,
            pre_grasp: plan.pre_grasp,
            label,
            source: match source {
                LabelSource::Weighed => "weighed",
                LabelSource::Operator => "operator",
                LabelSource::Sim => "sim",
            },
            weighed,
            force_before,
            force_after,
            seconds: started.elapsed().as_secs_f64(),
            freed,
            regrasps,
            decided,
        })
    }

    /// With the hand closed at `plan`'s grasp: waits for each decision and
    /// grasps again as the `regrasp` policy says until it says lift. The
    /// plan the hand is at then, the re-grasps made and the count the last
    /// decision said.
    fn decide(
        &mut self,
        trial_id: u64,
        plan: &TrialPlan,
        goal: &Goal,
        pre: PreGrasp,
    ) -> Result<(TrialPlan, u32, Option<u32>), RunError> {
        let counts = self
            .bus
            .counts
            .clone()
            .ok_or_else(|| RunError::Decision("the bus was opened without decisions".into()))?;
        let (mut brain, _) =
            RoundBrain::new(PolicyName::Regrasp, &goal.settings, goal.want, counts);
        let (arm_model, hand_model) = (ArmModel::default(), HandModel::default());
        let moves = &self.req.moves;
        let preshape = plan.pre_grasp.command()?;
        let mut now = plan.clone();
        let mut at = GraspAt::default();
        let mut regrasps = 0;
        loop {
            self.bus.poll()?;
            let next = brain.at_closed(trial_id, regrasps);
            if let Some(why) = brain.failure() {
                return Err(RunError::Bus(why));
            }
            let Some(r) = next else { break };
            let q = self.joints()?;
            let (place, mut next_plan) = regrasp_place(
                &arm_model,
                &hand_model,
                &self.req.bin,
                moves,
                plan.pre_grasp,
                &q,
                at,
                r.shift,
                r.deeper,
            )?;
            if place.shift != [at.shift[0] + r.shift[0], at.shift[1] + r.shift[1]] {
                tracing::info!(
                    trial = trial_id,
                    "the place asked is too near a wall for the pre-shaped hand: grasping again here"
                );
            }
            at = place;
            // Letting go goes back to the trial's own clear pose.
            (next_plan.clear, next_plan.clear_q) = (plan.clear, plan.clear_q);
            let [up, across, down] =
                regrasp_motions(&arm_model, &self.req.bin, moves, &now, &next_plan, &q)?;
            tracing::info!(
                trial = trial_id,
                decided = brain.decided,
                want = goal.want,
                shift = ?at.shift,
                deeper = at.deeper,
                "grasping again"
            );
            self.move_hand(&preshape)?;
            self.move_arm(&up)?;
            self.move_arm(&across)?;
            let pre_now = PreGrasp {
                wrist_pose: next_plan.grasp,
                ..pre
            };
            self.event(trial_id, TrialPhase::Approach, &pre_now, None)?;
            self.move_arm(&down)?;
            self.move_hand(&HandCommand::Close {
                fingers: vec![F1, F2, F3],
            })?;
            self.event(trial_id, TrialPhase::Closed, &pre_now, None)?;
            now = next_plan;
            regrasps += 1;
        }
        if !brain.may_lift(trial_id) {
            // Nothing is lifted blind: open and rise out of the pile empty.
            self.move_hand(&preshape)?;
            let q = self.joints()?;
            let [up, ..] = regrasp_motions(&arm_model, &self.req.bin, moves, &now, &now, &q)?;
            self.move_arm(&up)?;
            return Err(RunError::Decision(format!(
                "no decision came from the live estimator within {:.1} s, twice (is `handful estimator --robot {} --model DIR` running, with a model for {}?): the hand opened and rose out of the pile without lifting",
                goal.timeout.as_secs_f64(),
                self.req.robot,
                self.req.objects.name()
            )));
        }
        Ok((now, regrasps, brain.decided))
    }

    fn joints(&self) -> Result<[f64; 6], RunError> {
        self.arm
            .state()
            .map(|s| s.q)
            .ok_or_else(|| RunError::Arm(self.arm.host.clone(), "no state".into()))
    }

    /// After a trial: at the top of the lift, back to the pre-shape (what
    /// was held falls into the middle of the bin); then at the clear pose
    /// open fully, which frees what a pre-shape can leave wedged between a
    /// finger and the palm.
    pub fn let_go(&mut self, plan: &TrialPlan) -> Result<(), RunError> {
        let [.., back] = motions(plan, &self.req.moves);
        self.move_hand(&plan.pre_grasp.command()?)?;
        self.wait(LET_GO_TIME)?;
        self.move_arm(&back)?;
        self.move_hand(&HandCommand::Open {
            fingers: vec![F1, F2, F3],
        })?;
        self.wait(LET_GO_TIME)
    }

    /// At the clear pose, a hand that still holds something after letting
    /// go: closing sweeps the fingers through what rests on or between
    /// them, opening fully then drops it over the bin (the closed and the
    /// open hand both stay over the rim there); then the pre-shape again.
    fn free_hand(&mut self, preshape: &HandCommand) -> Result<(), RunError> {
        let fingers = vec![F1, F2, F3];
        self.move_hand(&HandCommand::Close {
            fingers: fingers.clone(),
        })?;
        self.move_hand(&HandCommand::Open { fingers })?;
        self.wait(LET_GO_TIME)?;
        self.move_hand(preshape)
    }

    fn wait(&mut self, time: Duration) -> Result<(), RunError> {
        let t = Instant::now();
        while t.elapsed() < time {
            self.tick()?;
        }
        Ok(())
    }

    /// Every trial of the request from `first_trial` on: trial `i` runs
    /// pre-grasp `i / repeats` of the list. Stops at the first problem,
    /// the arm halted; what was done is in the report.
    pub fn run(&mut self, on_trial: &mut dyn FnMut(&TrialDone)) -> RunReport {
        let mut report = RunReport::default();
        let total = self.req.pre_grasps.len() as u64 * self.req.repeats as u64;
        let arm_model = ArmModel::default();
        let hand_model = HandModel::default();
        let mut empty = None;
        for trial_id in self.req.first_trial..total {
            let pre = self.req.pre_grasps[(trial_id / self.req.repeats as u64) as usize];
            let result = (|| {
                let from = self
                    .arm
                    .state()
                    .ok_or_else(|| RunError::Arm(self.arm.host.clone(), "no state".into()))?
                    .q;
                let plan = plan_trial(
                    &arm_model,
                    &hand_model,
                    &self.req.bin,
                    &self.req.moves,
                    pre,
                    &from,
                )?;
                Ok((self.trial(trial_id, &plan, empty)?, plan))
            })();
            // A trial that ended is done, whatever happens as it lets go.
            let result = result
                .map_err(|e: RunError| format!("trial {trial_id}: {e}"))
                .and_then(|(done, plan)| {
                    empty.get_or_insert((done.trial_id, done.force_before));
                    on_trial(&done);
                    report.trials.push(done);
                    self.let_go(&plan)
                        .map_err(|e| format!("after trial {trial_id}, letting go: {e}"))
                });
            if let Err(why) = result {
                self.arm.halt();
                tracing::error!(trial = trial_id, "run stopped, the arm halted: {why}");
                report.stopped = Some(why);
                break;
            }
        }
        report
    }
}
