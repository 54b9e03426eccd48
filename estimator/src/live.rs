//! Estimating from a stream of messages, the one code path of the live
//! estimator (`handful estimator`, on the bus) and of re-estimation
//! (`handful reestimate`, from recordings): a [`Tracker`] follows the
//! hand, arm and trial messages in order and says what to estimate; one
//! function, [`estimate`], estimates it with a [`Model`].
//!
//! The tracker's rules only look at stamps and at the order within each
//! topic, so a live run and a replay of its recording give the same
//! inputs bit for bit (a hand state that arrives before an event stamped
//! earlier than it, as one from another process can, is placed by its
//! stamp):
//! - each hand state is estimated with the latest arm state stamped
//!   strictly before it (a source publishes the arm state of `t - dt`
//!   before the hand state of `t`; one of the same stamp may come either
//!   side of it);
//! - the closing phase is every hand state after the trial's `approach`
//!   event up to its `closed` event (readings at `t` come before the event
//!   at `t`; recorder and estimator order ties that way,
//!   [`handful_core::topic::Topic::tie_rank`]);
//! - the decision is the estimate of the last hand state at or before the
//!   `closed` event, flagged `decision`.

use std::collections::VecDeque;

use handful_core::msg::{
    ArmState, CountEstimate, HandState, Method, ObjectKind, TrialEvent, TrialPhase,
};

use crate::closing::{ClosingTrace, CLOSING_FEATURES};
use crate::evaluate::Row;
use crate::model::Model;
use crate::samples::Sample;

/// Hand states kept for placing an event among them (at 250 Hz, 0.25 s:
/// far more than a message from another process arrives late).
const RECENT_HANDS: usize = 64;

/// The default `--methods`.
pub const DEFAULT_METHODS: &str = "ensemble,closing,force,volume";

/// Parses a comma-separated method list (the published [`Method`] names)
/// into the names [`Model::estimate_samples`] gives their estimates under
/// ([`crate::evaluate::scored_as`]), in the order given, each once.
pub fn parse_methods(list: &str) -> Result<Vec<&'static str>, String> {
    let mut out = Vec::new();
    for name in list.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let internal = crate::evaluate::scored_as(name.parse::<Method>()?)[0].name();
        if !out.contains(&internal) {
            out.push(internal);
        }
    }
    if out.is_empty() {
        return Err("no method given".into());
    }
    Ok(out)
}

/// One thing to estimate.
#[derive(Clone, Debug, PartialEq)]
pub struct Work {
    pub sample: Sample,
    /// The trial's decision (at its `closed` event).
    pub decision: bool,
}

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum TrackError {
    #[error("trial {trial_id} is of {found} objects, the model is for {wanted}: start the estimator with a {found} model")]
    WrongKind {
        trial_id: u64,
        found: &'static str,
        wanted: &'static str,
    },
}

struct OpenTrial {
    id: u64,
    kind: ObjectKind,
    closing: bool,
    trace: ClosingTrace,
}

/// Follows one robot's messages (see the module docs for the rules).
pub struct Tracker {
    robot: String,
    kind: ObjectKind,
    every: u64,
    /// Recent arm states, oldest first (a few: only the latest one before
    /// each hand state is ever needed).
    arms: VecDeque<ArmState>,
    trial: Option<OpenTrial>,
    /// Recent hand states, oldest first, with the arm state each was
    /// paired with (none yet for the first ones): enough to find the one
    /// at an event's stamp when later ones arrived before the event.
    recent: VecDeque<(HandState, Option<ArmState>)>,
    hands: u64,
    /// Whether samples carry the closing phase's features (only the
    /// `closing` method reads them; computing them costs per frame).
    closing_features: bool,
}

impl Tracker {
    /// A tracker for `robot`'s trials of `kind` objects (the model's),
    /// asking for an estimate of every `every`-th hand state (at least 1).
    pub fn new(robot: &str, kind: ObjectKind, every: u64) -> Self {
        Tracker {
            robot: robot.to_string(),
            kind,
            every: every.max(1),
            arms: VecDeque::new(),
            trial: None,
            recent: VecDeque::new(),
            hands: 0,
            closing_features: true,
        }
    }

    /// Whether samples carry the closing phase's features: say which
    /// methods will estimate them (without `closing`, the features are
    /// left zero and not computed).
    pub fn for_methods(mut self, methods: &[&str]) -> Self {
        self.closing_features = methods.contains(&Row::Closing.name());
        self
    }

    pub fn arm(&mut self, a: &ArmState) {
        self.arms.push_back(*a);
        while self.arms.len() > 8 {
            self.arms.pop_front();
        }
    }

    fn arm_before(&self, stamp_ns: u64) -> Option<ArmState> {
        self.arms
            .iter()
            .rev()
            .find(|a| a.stamp_ns < stamp_ns)
            .copied()
    }

    fn sample(&self, hand: HandState, arm: ArmState) -> Sample {
        let (trial_id, kind, closing) = match &self.trial {
            Some(t) if self.closing_features => (t.id, t.kind, t.trace.features()),
            Some(t) => (t.id, t.kind, [0.0; CLOSING_FEATURES]),
            None if self.closing_features => (0, self.kind, ClosingTrace::new().features()),
            None => (0, self.kind, [0.0; CLOSING_FEATURES]),
        };
        Sample {
            robot: self.robot.clone(),
            trial_id,
            object_kind: kind,
            pile: None,
            label: 0,
            before: (hand, arm),
            after: None,
            closing,
        }
    }

    /// A hand state: what to estimate for it, if anything (every n-th one,
    /// once an arm state before it is known).
    pub fn hand(&mut self, h: &HandState) -> Option<Work> {
        if let Some(t) = self.trial.as_mut() {
            if t.closing {
                t.trace.push(h);
            }
        }
        let arm = self.arm_before(h.stamp_ns);
        self.recent.push_back((*h, arm));
        while self.recent.len() > RECENT_HANDS {
            self.recent.pop_front();
        }
        let arm = arm?;
        self.hands += 1;
        if !(self.hands - 1).is_multiple_of(self.every) {
            return None;
        }
        Some(Work {
            sample: self.sample(*h, arm),
            decision: false,
        })
    }

    /// A trial event: at `closed`, the decision to estimate. A trial of
    /// another object kind than the model's is refused.
    pub fn event(&mut self, e: &TrialEvent) -> Result<Option<Work>, TrackError> {
        if e.object_kind != self.kind && e.phase != TrialPhase::Label {
            return Err(TrackError::WrongKind {
                trial_id: e.trial_id,
                found: e.object_kind.name(),
                wanted: self.kind.name(),
            });
        }
        if self.trial.as_ref().is_none_or(|t| t.id != e.trial_id) && e.phase != TrialPhase::Label {
            self.trial = Some(OpenTrial {
                id: e.trial_id,
                kind: e.object_kind,
                closing: false,
                trace: ClosingTrace::new(),
            });
        }
        let Some(t) = self.trial.as_mut() else {
            return Ok(None);
        };
        match e.phase {
            TrialPhase::Approach => {
                t.closing = true;
                t.trace = ClosingTrace::new();
                for (h, _) in self.recent.iter().filter(|(h, _)| h.stamp_ns > e.stamp_ns) {
                    t.trace.push(h);
                }
                Ok(None)
            }
            TrialPhase::Closed if t.id == e.trial_id => {
                t.closing = false;
                t.trace.keep_until(e.stamp_ns);
                let at = self.recent.iter().rev().find_map(|(h, a)| match a {
                    Some(a) if h.stamp_ns <= e.stamp_ns => Some((*h, *a)),
                    _ => None,
                });
                let Some((hand, arm)) = at else {
                    return Ok(None);
                };
                Ok(Some(Work {
                    sample: self.sample(hand, arm),
                    decision: true,
                }))
            }
            _ => Ok(None),
        }
    }
}

/// The estimates of `work` by `methods` (names as
/// [`Model::estimate_samples`] gives them), in the order of `work` and
/// then of `methods`; decisions flagged. One call per item live; batches
/// offline give the same numbers (tested).
pub fn estimate(
    model: &Model,
    work: &[Work],
    methods: &[&str],
) -> candle_core::Result<Vec<CountEstimate>> {
    let samples: Vec<&Sample> = work.iter().map(|w| &w.sample).collect();
    let all = model.estimate_samples_by(&samples, methods)?;
    let mut out = Vec::with_capacity(work.len() * methods.len());
    for (w, t) in work.iter().zip(all) {
        for m in methods {
            if let Some(e) = t.estimates.get(m) {
                let mut e = *e;
                e.decision = w.decision;
                out.push(e);
            }
        }
    }
    Ok(out)
}

/// The decision estimates of a source's trials as they happen, for a grasp
/// policy in the source's own process (`handful bridge sim --goal K`): a
/// sink fed the source's messages in the order it makes them, running the
/// live tracker and estimating each `closed` phase with one method.
pub struct Decider {
    tracker: Tracker,
    model: Model,
    method: &'static str,
    /// The latest decision, and an error that stopped deciding.
    pub last: Option<CountEstimate>,
    pub error: Option<String>,
}

impl Decider {
    /// `method` as [`parse_methods`] gives it.
    pub fn new(model: Model, method: &'static str) -> Self {
        Decider {
            // Only decisions: per-frame work is never asked for.
            tracker: Tracker::new("policy", model.card.object_kind, u64::MAX),
            model,
            method,
            last: None,
            error: None,
        }
    }

    /// The class the latest decision of `trial_id` says, as the
    /// evaluation scores it (the count, or the rounded expected count for
    /// regression methods).
    pub fn decided(&self, trial_id: u64) -> Option<u32> {
        let e = self.last.filter(|e| e.trial_id == trial_id && e.valid)?;
        Some(crate::class_of(crate::evaluate::point(self.method, &e)) as u32)
    }
}

impl handful_core::sink::Decides for Decider {
    fn decided(&self, trial_id: u64) -> Option<u32> {
        Decider::decided(self, trial_id)
    }
    fn failure(&self) -> Option<String> {
        self.error.clone()
    }
}

impl handful_core::sink::MessageSink for Decider {
    fn hand_state(&mut self, m: &HandState) {
        let _ = self.tracker.hand(m);
    }
    fn arm_state(&mut self, m: &ArmState) {
        self.tracker.arm(m);
    }
    fn trial_event(&mut self, m: &TrialEvent) {
        match self.tracker.event(m) {
            Ok(Some(w)) if w.decision => {
                match estimate(&self.model, std::slice::from_ref(&w), &[self.method]) {
                    Ok(e) => self.last = e.first().copied(),
                    Err(e) => self.error = Some(e.to_string()),
                }
            }
            Ok(_) => {}
            Err(e) => self.error = Some(e.to_string()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn methods_parse_by_their_live_names() {
        assert_eq!(
            parse_methods("ensemble, force,ensemble").unwrap(),
            ["ensemble", "force_before"]
        );
        let e = parse_methods("ensemble,forse").unwrap_err();
        assert!(e.contains("\"forse\"") && e.contains("closing"), "{e}");
        assert!(parse_methods(" , ").is_err());
    }

    fn hand(stamp_ns: u64, seq: u64) -> HandState {
        HandState {
            stamp_ns,
            seq,
            ..HandState::default()
        }
    }

    fn arm(stamp_ns: u64) -> ArmState {
        ArmState {
            stamp_ns,
            ..ArmState::default()
        }
    }

    fn event(stamp_ns: u64, trial_id: u64, phase: TrialPhase) -> TrialEvent {
        TrialEvent {
            stamp_ns,
            trial_id,
            phase,
            object_kind: ObjectKind::Ball,
            ..TrialEvent::default()
        }
    }

    #[test]
    fn the_tracker_pairs_by_stamp_and_decides_at_closed() {
        let mut t = Tracker::new("r", ObjectKind::Ball, 1);
        // No arm state before it yet: nothing to estimate.
        assert!(t.hand(&hand(10, 0)).is_none());
        t.arm(&arm(10));
        // An arm state of the same stamp does not pair with it...
        assert!(t.hand(&hand(10, 1)).is_none());
        t.arm(&arm(12));
        // ...one before it does.
        let w = t.hand(&hand(14, 2)).unwrap();
        assert_eq!(w.sample.before.1.stamp_ns, 12);
        assert!(!w.decision);
        assert!(t
            .event(&event(14, 3, TrialPhase::Approach))
            .unwrap()
            .is_none());
        for (i, s) in [16, 18, 20].into_iter().enumerate() {
            t.arm(&arm(s - 1));
            t.hand(&hand(s, 3 + i as u64)).unwrap();
        }
        let d = t.event(&event(20, 3, TrialPhase::Closed)).unwrap().unwrap();
        assert!(d.decision);
        assert_eq!(d.sample.trial_id, 3);
        assert_eq!(d.sample.before.0.seq, 5);
        // The closing phase: the three hand states after the approach.
        let mut trace = ClosingTrace::new();
        for (i, s) in [16, 18, 20].into_iter().enumerate() {
            trace.push(&hand(s, 3 + i as u64));
        }
        assert_eq!(d.sample.closing, trace.features());
        // After closed the trace stops growing.
        t.arm(&arm(21));
        let after = t.hand(&hand(22, 6)).unwrap();
        assert_eq!(after.sample.closing, trace.features());
        // A cube trial for a ball model is refused, naming both.
        let mut cube = event(30, 4, TrialPhase::Approach);
        cube.object_kind = ObjectKind::Cube;
        let e = t.event(&cube).unwrap_err().to_string();
        assert!(e.contains("cube") && e.contains("ball"), "{e}");
    }

    #[test]
    fn a_closed_event_arriving_after_later_hand_states_decides_as_in_stamp_order() {
        // The same stream twice: in stamp order, and with the approach and
        // closed events each arriving two hand states late, as a runner's
        // events (another process than the hand's bridge) can.
        let run = |late: bool| {
            let mut t = Tracker::new("r", ObjectKind::Ball, 1);
            let hand_at = |t: &mut Tracker, s: u64| {
                t.arm(&arm(s - 1));
                let mut h = hand(s, s);
                h.joints[1] = s as f64 * 0.01;
                h.tactile.palm[0] = s as f64;
                t.hand(&h);
            };
            let mut decision = None;
            for s in 1..=40 {
                let approach = |t: &mut Tracker| {
                    assert!(t
                        .event(&event(10, 1, TrialPhase::Approach))
                        .unwrap()
                        .is_none())
                };
                let closed = |t: &mut Tracker| t.event(&event(30, 1, TrialPhase::Closed)).unwrap();
                if !late {
                    hand_at(&mut t, s);
                }
                match (s, late) {
                    (10, false) | (12, true) => approach(&mut t),
                    (30, false) | (32, true) => decision = closed(&mut t),
                    _ => {}
                }
                if late {
                    hand_at(&mut t, s);
                }
            }
            decision.expect("a decision")
        };
        let (in_order, late) = (run(false), run(true));
        assert_eq!(in_order.sample.before.0.stamp_ns, 30);
        assert_eq!(late, in_order);
    }

    #[test]
    fn every_nth_hand_state_is_estimated() {
        let mut t = Tracker::new("r", ObjectKind::Ball, 3);
        t.arm(&arm(0));
        let got: Vec<bool> = (1..=7).map(|s| t.hand(&hand(s, s)).is_some()).collect();
        assert_eq!(got, [true, false, false, true, false, false, true]);
    }
}
