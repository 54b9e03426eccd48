//! `handful bridge sim`: the simulator as a live source. Trials go round
//! the quick grid's pre-grasps, each on a fresh pile; every message goes
//! to the sink (the bus) as the simulation makes it, paced to wall time
//! (`realtime`) or as fast as the subscribers take it (`max`: the bus's
//! reliable delivery is the back-pressure, nothing is lost).

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::Serialize;

use handful_core::msg::{
    ArmState, CountEstimate, HandState, Message, ObjectKind, PickRound, SceneState, TrialEvent,
    TrialPhase,
};
use handful_core::sink::MessageSink;

use crate::sim::grid::Grid;
use crate::sim::{GraspPlan, SensorProfile, SimConfig, SimError, SimWorld, Simulator, TrialStart};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Rate {
    /// Simulated time paced to wall time.
    Realtime,
    /// As fast as the subscribers keep up.
    Max,
}

#[derive(Clone, Debug)]
pub struct LiveRequest {
    pub objects: ObjectKind,
    pub count: usize,
    /// Trial ids run: first_trial..trials (None: until stopped).
    pub trials: Option<u64>,
    /// The first trial's id (a restarted bridge goes on from where the
    /// last one stopped); it also picks the pre-grasp and the pile seed.
    pub first_trial: u64,
    pub seed: u64,
    pub rate: Rate,
    pub profile: String,
    pub config: SimConfig,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct LiveReport {
    pub trials: u64,
    /// Messages handed to the sink.
    pub messages: u64,
    pub labels: Vec<u32>,
    /// Re-grasps of each trial (all 0 without a grasp policy).
    pub regrasps: Vec<u32>,
    pub sim_seconds: f64,
    pub wall_seconds: f64,
}

/// The sensor rates as the simulator's step divisors: the hand every
/// `n` steps, the arm `k` times per step.
pub fn rates(config: &mut SimConfig, hand_hz: f64, arm_hz: f64) -> Result<(), SimError> {
    let step_hz = 1.0 / config.physics.dt;
    let every = step_hz / hand_hz;
    let per_step = arm_hz / step_hz;
    let whole = |v: f64| v >= 1.0 && (v - v.round()).abs() < 1e-9;
    if !whole(every) {
        return Err(SimError::OutOfRange(format!(
            "--hand-hz {hand_hz}: the physics steps at {step_hz} Hz, so the hand rate must divide it (e.g. 250, 125, 50)"
        )));
    }
    if !whole(per_step) {
        return Err(SimError::OutOfRange(format!(
            "--arm-hz {arm_hz}: must be a whole multiple of the {step_hz} Hz physics step (e.g. 250, 500, 1000)"
        )));
    }
    config.physics.hand_every = every.round() as u32;
    config.physics.arm_per_step = per_step.round() as u32;
    Ok(())
}

/// Paces messages to wall time by their stamps (realtime), and stops
/// passing them on once `stop` is set: the trial under way then ends where
/// it was (its phases reached before the stop were told; nothing after, so
/// it has no `end` and no label, as when its bridge is killed).
pub struct Paced<'a> {
    inner: &'a mut dyn MessageSink,
    rate: Rate,
    start: Instant,
    first_ns: Option<u64>,
    stop: &'a AtomicBool,
    sent: u64,
    /// The last trial whose `end` was passed on.
    ended: Option<u64>,
    /// The run's own seq per sensor topic (hand, arm, scene): a trial
    /// counts from 0, the run on across trials, so that a receiver sees a
    /// lost message as a jump (a gap) even across a trial's start.
    seqs: [u64; 3],
}

impl<'a> Paced<'a> {
    pub fn new(inner: &'a mut dyn MessageSink, rate: Rate, stop: &'a AtomicBool) -> Self {
        Paced {
            inner,
            rate,
            start: Instant::now(),
            first_ns: None,
            stop,
            sent: 0,
            ended: None,
            seqs: [0; 3],
        }
    }

    /// Messages passed on so far.
    pub fn sent(&self) -> u64 {
        self.sent
    }

    fn next_seq(&mut self, topic: usize) -> u64 {
        let s = self.seqs[topic];
        self.seqs[topic] += 1;
        s
    }
}

impl Paced<'_> {
    fn wait(&mut self, stamp_ns: u64) -> bool {
        if self.stop.load(Ordering::Relaxed) {
            return false;
        }
        if self.rate == Rate::Realtime {
            let first = *self.first_ns.get_or_insert(stamp_ns);
            let due = Duration::from_nanos(stamp_ns.saturating_sub(first));
            let now = self.start.elapsed();
            if due > now {
                std::thread::sleep(due - now);
            }
        }
        true
    }
}

impl MessageSink for Paced<'_> {
    fn hand_state(&mut self, m: &HandState) {
        if self.wait(m.stamp_ns()) {
            self.sent += 1;
            let m = HandState {
                seq: self.next_seq(0),
                ..*m
            };
            self.inner.hand_state(&m)
        }
    }
    fn arm_state(&mut self, m: &ArmState) {
        if self.wait(m.stamp_ns()) {
            self.sent += 1;
            let m = ArmState {
                seq: self.next_seq(1),
                ..*m
            };
            self.inner.arm_state(&m)
        }
    }
    fn trial_event(&mut self, m: &TrialEvent) {
        if self.wait(m.stamp_ns()) {
            self.sent += 1;
            if m.phase == TrialPhase::End {
                self.ended = Some(m.trial_id);
            }
            self.inner.trial_event(m)
        }
    }
    fn count_estimate(&mut self, m: &CountEstimate) {
        if self.wait(m.stamp_ns()) {
            self.sent += 1;
            self.inner.count_estimate(m)
        }
    }
    fn scene_state(&mut self, m: &SceneState) {
        if self.wait(m.stamp_ns()) {
            self.sent += 1;
            let m = SceneState {
                seq: self.next_seq(2),
                ..*m
            };
            self.inner.scene_state(&m)
        }
    }
    fn pick_round(&mut self, m: &PickRound) {
        if self.wait(m.stamp_ns()) {
            self.sent += 1;
            self.inner.pick_round(m)
        }
    }
}

/// Runs trials into `sink` until `trials` are done or `stop` is set
/// (a trial under way finishes its simulation but sends nothing more, so
/// it stays without an end unless it had reached it). Trial `i` runs pre-grasp `i mod 9` of the quick grid on
/// a pile dropped from seed `seed + i`; the clock starts at the wall time
/// of the run's start and each trial begins where the last one ended, so
/// stamps run on continuously.
pub fn run_live(
    req: &LiveRequest,
    sink: &mut dyn MessageSink,
    stop: &AtomicBool,
    on_trial: &mut dyn FnMut(u64, u32),
) -> Result<LiveReport, SimError> {
    run_live_with(req, sink, stop, on_trial, None)
}

/// [`run_live`] with a grasp policy at each `closed` phase (see
/// [`Simulator::run_trial_with`]).
pub fn run_live_with(
    req: &LiveRequest,
    sink: &mut dyn MessageSink,
    stop: &AtomicBool,
    on_trial: &mut dyn FnMut(u64, u32),
    mut policy: Option<&mut dyn FnMut(u64, u32) -> Option<f64>>,
) -> Result<LiveReport, SimError> {
    let profile = SensorProfile::by_name(&req.profile)?;
    let config = req.config.with_pile(req.objects, req.count);
    config.validate()?;
    SimWorld::check_fits(&config.bin, &config.pile)?;
    let sim = Simulator::new(config.clone());
    let shapes = Grid::Quick.pre_shapes();
    let mut epoch_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    let started = Instant::now();
    let mut report = LiveReport::default();
    let mut paced = Paced::new(sink, req.rate, stop);
    let mut i = req.first_trial;
    while req.trials.is_none_or(|n| i < n) && !stop.load(Ordering::Relaxed) {
        let shape = shapes[i as usize % shapes.len()];
        let plan = GraspPlan {
            spread: shape[0].to_radians(),
            fingers: [shape[1], shape[2], shape[3]].map(f64::to_radians),
            x: config.bin.origin[0],
            y: config.bin.origin[1],
            yaw: 0.0,
            depth: None,
        };
        let seed = req.seed.wrapping_add(i);
        let (_, pile) = SimWorld::drop_pile(config.bin, config.pile, config.physics, seed)?;
        let start = TrialStart::new(i, seed, epoch_ns);
        let out = sim.run_trial_with(
            &pile,
            &plan,
            &profile,
            start,
            &mut paced,
            policy
                .as_mut()
                .map(|p| &mut **p as &mut dyn FnMut(u64, u32) -> Option<f64>),
        )?;
        // The next trial starts one step after this one's last message.
        epoch_ns += (out.sim_seconds * 1e9) as u64 + (config.physics.dt * 1e9) as u64;
        if stop.load(Ordering::Relaxed) && paced.ended != Some(i) {
            break;
        }
        report.trials += 1;
        report.labels.push(out.label);
        report.regrasps.push(out.regrasps);
        report.sim_seconds += out.sim_seconds;
        on_trial(i, out.label);
        i += 1;
    }
    report.messages = paced.sent;
    report.wall_seconds = started.elapsed().as_secs_f64();
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Takes trial events, and sets `stop` once it sees `stop_at`.
    struct Watch<'a> {
        stop: &'a AtomicBool,
        stop_at: (u64, TrialPhase),
        events: Vec<(u64, TrialPhase)>,
        sensors_after_stop: u64,
    }

    impl MessageSink for Watch<'_> {
        fn hand_state(&mut self, _: &HandState) {
            self.sensors_after_stop += u64::from(self.stop.load(Ordering::Relaxed));
        }
        fn arm_state(&mut self, _: &ArmState) {
            self.sensors_after_stop += u64::from(self.stop.load(Ordering::Relaxed));
        }
        fn trial_event(&mut self, m: &TrialEvent) {
            self.events.push((m.trial_id, m.phase));
            if (m.trial_id, m.phase) == self.stop_at {
                self.stop.store(true, Ordering::Relaxed);
            }
        }
    }

    fn run(stop_at: (u64, TrialPhase)) -> (LiveReport, Vec<(u64, TrialPhase)>, u64) {
        let stop = AtomicBool::new(false);
        let mut watch = Watch {
            stop: &stop,
            stop_at,
            events: Vec::new(),
            sensors_after_stop: 0,
        };
        let req = LiveRequest {
            objects: ObjectKind::Ball,
            count: 30,
            trials: Some(3),
            first_trial: 0,
            seed: 5,
            rate: Rate::Max,
            profile: "ideal".into(),
            config: SimConfig::default(),
        };
        let report = run_live(&req, &mut watch, &stop, &mut |_, _| {}).unwrap();
        (report, watch.events, watch.sensors_after_stop)
    }

    #[test]
    fn a_trial_stopped_in_the_pile_tells_nothing_after_the_stop() {
        // Stopped at trial 1's approach: trial 0 whole, trial 1 started and
        // approaching, then nothing (no closed, no end, no label).
        let (report, events, after) = run((1, TrialPhase::Approach));
        assert_eq!(report.trials, 1);
        assert_eq!(
            events.iter().rev().find(|e| e.0 == 0),
            Some(&(0, TrialPhase::End))
        );
        let one: Vec<_> = events.iter().filter(|e| e.0 == 1).map(|e| e.1).collect();
        assert_eq!(one, [TrialPhase::Start, TrialPhase::Approach]);
        assert!(events.iter().all(|e| e.0 <= 1), "{events:?}");
        assert_eq!(after, 0);
        // Stopped as trial 0's end went out: the trial is whole, and
        // counted; no trial after it starts.
        let (report, events, _) = run((0, TrialPhase::End));
        assert_eq!((report.trials, report.labels.len()), (1, 1));
        assert!(events.iter().all(|e| e.0 == 0), "{events:?}");
    }
}
