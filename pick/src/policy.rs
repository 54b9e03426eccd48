//! The policies a pick protocol compares: where each round grasps, and
//! what the hand does inside the round (re-grasp before the lift, open a
//! finger while lifting, carry or let go).
//!
//! - `lift`: the pre-grasp that most often held something in the first
//!   pass, lifted at once (the baseline; it ignores the goal).
//! - `table`: the pre-grasp whose first-pass trials, pooled with its
//!   neighbours' on the grid, most often held exactly the round's goal,
//!   lifted at once.
//! - `regrasp`: `table`'s pre-grasp; at the `closed` phase the decision
//!   estimate says how many the lift would take, and the hand grasps again
//!   shallower (too many), or at the planned depth at another place in the
//!   pile, 4 cm off round the first (too few: the planned grasp already
//!   goes as deep as the floor allows).
//! - `release`: `table`'s pre-grasp; while the hand rises the count is
//!   tracked on the hand's own readings, and while it says more than the
//!   goal the finger pressing least opens by a small step, letting the
//!   loosest object drop.
//! - `closed-loop`: both, and in a protocol that carries, a round whose
//!   tracked count after the hold is more than the goal, or zero, is let
//!   go over the first bin instead of carried (a lift spent, no
//!   overshoot); with no valid estimate it carries.
//!
//! The estimates come from a trained model's methods on the messages the
//! hand sends, never from the simulation's own count.

use std::cell::RefCell;
use std::rc::Rc;
use std::str::FromStr;

use handful_bridge::sim::goal::{DEFAULT_MAX_REGRASPS, DEFAULT_REGRASP_STEP};
use handful_bridge::sim::trial::{Regrasp, TrialPolicy};
use handful_bridge::sim::GraspPlan;
use handful_collect::{pooled_with_neighbours, rank_pre_grasps, success_rate, PreGraspStats};
use handful_core::hand::Finger;
use handful_core::msg::{ArmState, CountEstimate, HandState, TrialEvent};
use handful_core::sink::MessageSink;
use handful_estimator::live::{estimate, Tracker, Work};
use handful_estimator::model::Model;

/// A policy's name, as `--policy` takes it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum PolicyName {
    Lift,
    Table,
    Regrasp,
    Release,
    ClosedLoop,
}

impl PolicyName {
    pub const ALL: [PolicyName; 5] = [
        PolicyName::Lift,
        PolicyName::Table,
        PolicyName::Regrasp,
        PolicyName::Release,
        PolicyName::ClosedLoop,
    ];

    pub fn name(self) -> &'static str {
        match self {
            PolicyName::Lift => "lift",
            PolicyName::Table => "table",
            PolicyName::Regrasp => "regrasp",
            PolicyName::Release => "release",
            PolicyName::ClosedLoop => "closed-loop",
        }
    }

    /// Whether it reads a model's estimates.
    pub fn needs_model(self) -> bool {
        matches!(
            self,
            PolicyName::Regrasp | PolicyName::Release | PolicyName::ClosedLoop
        )
    }

    fn regrasps(self) -> bool {
        matches!(self, PolicyName::Regrasp | PolicyName::ClosedLoop)
    }

    fn releases(self) -> bool {
        matches!(self, PolicyName::Release | PolicyName::ClosedLoop)
    }
}

impl FromStr for PolicyName {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        PolicyName::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| {
                let known: Vec<&str> = PolicyName::ALL.iter().map(|p| p.name()).collect();
                format!("unknown policy {s:?} (known: {})", known.join(", "))
            })
    }
}

/// When a decision that is not the goal sends the hand to grasp again.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum RegraspGate {
    /// Whenever the decided count is not the goal.
    #[default]
    Class,
    /// Only when, besides, the decision gives the goal a probability
    /// below this: a grasp the estimate still rates likely enough to hold
    /// the goal is lifted rather than traded for a re-grasp, whose own
    /// chance is lower than a first grasp's (docs/pick.md).
    Below(f64),
}

impl RegraspGate {
    /// `class`, `below:0.25`.
    pub fn name(self) -> String {
        match self {
            RegraspGate::Class => "class".into(),
            RegraspGate::Below(p) => format!("below:{p}"),
        }
    }
}

impl FromStr for RegraspGate {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad =
            || format!("re-grasp gate {s:?}: give class, or below:P with P a probability (0 to 1)");
        match s.split_once(':') {
            None if s == "class" => Ok(RegraspGate::Class),
            Some(("below", p)) => match p.parse::<f64>() {
                Ok(p) if (0.0..=1.0).contains(&p) => Ok(RegraspGate::Below(p)),
                _ => Err(bad()),
            },
            _ => Err(bad()),
        }
    }
}

/// The force regression fitted on after-lift frames (its model row name).
pub const AFTER_LIFT_FORCE: &str = "force_after";

/// How the estimate-driven policies act on their estimates.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicySettings {
    /// The method deciding at the `closed` phase, and the one tracking the
    /// count while the hand rises (model row names: `closing`, `ensemble`,
    /// `force_after`, ...).
    pub decide_with: &'static str,
    pub track_with: &'static str,
    /// Depth change per re-grasp when the decision says too many, m;
    /// how far the hand moves to another place in the pile when it says
    /// too few, m; re-grasps per round at most.
    pub regrasp_step: f64,
    pub shift_step: f64,
    pub max_regrasps: u32,
    /// How far one release opens a finger, rad.
    pub release_step: f64,
    /// Releases per round at most.
    pub max_releases: u32,
    /// Rise before the tracked count is acted on, m: objects the lift
    /// drags out of the pile fall back in the first centimetres.
    pub track_from_rise: f64,
    /// Hand states between tracked estimates.
    pub track_every: u32,
    /// First-pass trials a pre-grasp needs before `table` trusts its share.
    pub min_trials: u64,
    /// When a decision other than the goal re-grasps.
    pub regrasp_gate: RegraspGate,
}

impl Default for PolicySettings {
    fn default() -> Self {
        PolicySettings {
            decide_with: "closing",
            track_with: "ensemble",
            regrasp_step: DEFAULT_REGRASP_STEP,
            shift_step: 0.04,
            max_regrasps: DEFAULT_MAX_REGRASPS,
            release_step: 0.1,
            max_releases: 6,
            track_from_rise: 0.03,
            track_every: 5,
            min_trials: 3,
            regrasp_gate: RegraspGate::Class,
        }
    }
}

/// The first pass's statistics as the policies choose from them, pooled
/// once per run.
pub struct PreGraspChoice<'s> {
    raw: &'s [PreGraspStats],
    /// `raw[i]` with its grid neighbours' trials, [`pooled_with_neighbours`].
    pooled: Vec<PreGraspStats>,
    min_trials: u64,
}

impl<'s> PreGraspChoice<'s> {
    /// `min_trials`: first-pass trials of its own a pre-grasp needs to be
    /// chosen.
    pub fn new(stats: &'s [PreGraspStats], min_trials: u64) -> Self {
        PreGraspChoice {
            raw: stats,
            pooled: pooled_with_neighbours(stats),
            min_trials: min_trials.max(1),
        }
    }

    /// The spread and finger angles (degrees) `name` grasps with for a
    /// round wanting `want` objects: None when no pre-grasp qualifies.
    /// `lift` takes the best first-pass rate of holding anything, on the
    /// pre-grasp's own trials (the baseline as defined); the others the
    /// best share of exactly `want`, on its trials pooled with its grid
    /// neighbours' (the best of thousands of 10-trial shares is mostly
    /// luck: docs/pick.md).
    pub fn choose(&self, name: PolicyName, want: u32) -> Option<[f64; 4]> {
        let trusted = |i: &usize| self.raw[*i].trials() >= self.min_trials;
        let ids = (0..self.raw.len()).filter(trusted);
        let ranked = match name {
            PolicyName::Lift => rank_pre_grasps(ids.map(|i| &self.raw[i]), success_rate),
            _ => rank_pre_grasps(ids.map(|i| &self.pooled[i]), |s| s.share_exactly(want)),
        };
        ranked.first().map(|s| s.shape)
    }
}

/// The grasp plan of a pre-grasp over the bin centre.
pub fn plan_of(shape: [f64; 4], x: f64, y: f64) -> GraspPlan {
    GraspPlan {
        spread: shape[0].to_radians(),
        fingers: [shape[1], shape[2], shape[3]].map(f64::to_radians),
        x,
        y,
        yaw: 0.0,
        depth: None,
    }
}

/// Where a round's policy gets its counts: it sees the hand's messages
/// (the sink side) and answers the policy's three questions. In one
/// process a trained model answers ([`ModelCounts`]); live, the estimator
/// process does, over the bus (`crate::live`).
pub trait Counts: MessageSink {
    /// The decision estimate for the grasp that just closed (its count:
    /// [`class_of`]; it may say it could not tell): `Ok(None)` when there
    /// is none to wait for, `Err(Late)` when it did not come in time.
    fn decision(&mut self) -> Result<Option<CountEstimate>, Late>;
    /// The tracking method's count on the latest hand state, if any.
    fn tracked(&mut self) -> Option<u32>;
    /// The latest hand state seen.
    fn latest_hand(&self) -> Option<HandState>;
    /// Why estimating stopped, if it did.
    fn failure(&self) -> Option<String>;
}

/// A decision that did not come in time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Late;

/// The class a method's estimate says (the count, or the rounded expected
/// count of a regression method); None when it is not valid.
pub fn class_of(method: &str, e: &CountEstimate) -> Option<u32> {
    e.valid
        .then(|| handful_estimator::class_of(handful_estimator::evaluate::point(method, e)) as u32)
}

/// The counts of a trained model in this process, on the messages seen.
pub struct ModelCounts<'m> {
    tracker: Tracker,
    model: &'m Model,
    decide_with: &'static str,
    track_with: &'static str,
    /// The decision estimate of this round's latest grasp.
    decided: Option<CountEstimate>,
    /// The latest frame, to track on.
    latest: Option<Work>,
    error: Option<String>,
}

impl<'m> ModelCounts<'m> {
    pub fn new(model: &'m Model, settings: &PolicySettings) -> Self {
        ModelCounts {
            tracker: Tracker::new("pick", model.card.object_kind, 1)
                .for_methods(&[settings.decide_with, settings.track_with]),
            model,
            decide_with: settings.decide_with,
            track_with: settings.track_with,
            decided: None,
            latest: None,
            error: None,
        }
    }
}

impl MessageSink for ModelCounts<'_> {
    fn hand_state(&mut self, m: &HandState) {
        if let Some(w) = self.tracker.hand(m) {
            self.latest = Some(w);
        }
    }
    fn arm_state(&mut self, m: &ArmState) {
        self.tracker.arm(m);
    }
    fn trial_event(&mut self, m: &TrialEvent) {
        match self.tracker.event(m) {
            Ok(Some(w)) if w.decision => {
                match estimate(self.model, std::slice::from_ref(&w), &[self.decide_with]) {
                    Ok(e) => self.decided = e.first().copied(),
                    Err(e) => self.error = Some(e.to_string()),
                }
            }
            Ok(_) => {}
            Err(e) => self.error = Some(e.to_string()),
        }
    }
}

impl Counts for ModelCounts<'_> {
    fn decision(&mut self) -> Result<Option<CountEstimate>, Late> {
        Ok(self.decided)
    }

    fn tracked(&mut self) -> Option<u32> {
        let mut work = self.latest.clone()?;
        // The after-lift force line reads the frame as an after-lift one.
        if self.track_with == AFTER_LIFT_FORCE {
            work.sample.after = Some(work.sample.before);
        }
        match estimate(self.model, std::slice::from_ref(&work), &[self.track_with]) {
            Ok(e) => e.first().and_then(|e| class_of(self.track_with, e)),
            Err(e) => {
                self.error = Some(e.to_string());
                None
            }
        }
    }

    fn latest_hand(&self) -> Option<HandState> {
        self.latest.as_ref().map(|w| w.sample.before.0)
    }

    fn failure(&self) -> Option<String> {
        self.error.clone()
    }
}

/// No counts at all: what the policies that read no estimate get.
pub struct NoCounts;

impl MessageSink for NoCounts {}

impl Counts for NoCounts {
    fn decision(&mut self) -> Result<Option<CountEstimate>, Late> {
        Ok(None)
    }
    fn tracked(&mut self) -> Option<u32> {
        None
    }
    fn latest_hand(&self) -> Option<HandState> {
        None
    }
    fn failure(&self) -> Option<String> {
        None
    }
}

/// Feeds the hand's messages to a round's counts (the sink side of a
/// round; the policy holds the other).
pub type Watch<'c> = Rc<RefCell<dyn Counts + 'c>>;

/// Late decisions a round takes before it is aborted: the first is
/// retried (the hand grasps again where it is, so that a new decision is
/// asked for), the second aborts.
pub const LATE_DECISIONS_PER_ROUND: u32 = 2;

/// One round's policy inside the trial.
pub struct RoundBrain<'c> {
    name: PolicyName,
    settings: PolicySettings,
    want: u32,
    counts: Rc<RefCell<dyn Counts + 'c>>,
    /// The present grasp's depth change from the planned one, m, and
    /// which place round the first it is at.
    deeper: f64,
    place: usize,
    releases: u32,
    calls: u32,
    /// The latest decision's count, and the last tracked count while
    /// lifting.
    pub decided: Option<u32>,
    pub tracked: Option<u32>,
    /// Decisions that did not come in time, and whether the last one
    /// stops the round from lifting.
    pub late: u32,
    abort: bool,
    /// Whether the round may carry only on a tracked count of `want`.
    carry_on_goal_only: bool,
    /// The probability the round's first decision gave the goal.
    pub first_p_goal: Option<f64>,
    /// Decisions other than the goal lifted on by the gate.
    pub gated: u32,
}

impl<'c> RoundBrain<'c> {
    /// The policy `name` for a round wanting `want` objects (1 to 4 for
    /// the estimate-driven ones), with its counts from `counts`, and the
    /// sink it watches the hand through.
    pub fn new(
        name: PolicyName,
        settings: &PolicySettings,
        want: u32,
        counts: Rc<RefCell<dyn Counts + 'c>>,
    ) -> (RoundBrain<'c>, Watch<'c>) {
        (
            RoundBrain {
                name,
                settings: settings.clone(),
                want,
                counts: counts.clone(),
                deeper: 0.0,
                place: 0,
                releases: 0,
                calls: 0,
                decided: None,
                tracked: None,
                late: 0,
                abort: false,
                carry_on_goal_only: name == PolicyName::ClosedLoop,
                first_p_goal: None,
                gated: 0,
            },
            counts,
        )
    }

    /// Why estimating stopped, if it did.
    pub fn failure(&self) -> Option<String> {
        self.counts.borrow().failure()
    }

    /// The count the tracking method gives the latest frame.
    fn track(&mut self) -> Option<u32> {
        self.counts.borrow_mut().tracked()
    }
}

/// The finger whose two pads press least in `h` (the loosest grip): the
/// one to open first.
fn loosest_finger(h: &HandState) -> Finger {
    let t = &h.tactile;
    let sums = [&t.f1, &t.f2, &t.f3].map(|p| p.iter().sum::<f64>());
    let mut best = Finger::F1;
    for f in Finger::ALL {
        if sums[f.index()] < sums[best.index()] {
            best = f;
        }
    }
    best
}

impl TrialPolicy for RoundBrain<'_> {
    fn at_closed(&mut self, _trial_id: u64, attempt: u32) -> Option<Regrasp> {
        if !self.name.regrasps() {
            return None;
        }
        if attempt == 0 {
            self.deeper = 0.0;
            self.place = 0;
        }
        let decided = self.counts.borrow_mut().decision();
        let (count, p_goal) = match decided {
            Ok(estimate) => {
                let estimate = estimate?;
                self.decided = class_of(self.settings.decide_with, &estimate);
                let goal = (self.want as usize).min(estimate.probs.len() - 1);
                if attempt == 0 {
                    self.first_p_goal = Some(estimate.probs[goal]);
                }
                (self.decided?, estimate.probs[goal])
            }
            Err(Late) => {
                // The hand holds; no lift without a decision. Once more
                // where it is (a new closed phase asks again), then the
                // round is aborted.
                self.late += 1;
                tracing::warn!(late = self.late, "the decision did not come in time");
                if self.late >= LATE_DECISIONS_PER_ROUND {
                    self.abort = true;
                    return None;
                }
                return Some(Regrasp {
                    deeper: self.deeper,
                    shift: [0.0; 2],
                });
            }
        };
        if count == self.want || attempt >= self.settings.max_regrasps {
            return None;
        }
        if let RegraspGate::Below(p) = self.settings.regrasp_gate {
            if p_goal >= p {
                self.gated += 1;
                return None;
            }
        }
        if count > self.want {
            // Too many: shallower, here.
            self.deeper -= self.settings.regrasp_step;
            return Some(Regrasp {
                deeper: self.deeper,
                shift: [0.0; 2],
            });
        }
        // Too few (the planned depth is already the deepest): the planned
        // depth at the next place round the first.
        let d = self.settings.shift_step;
        let places = [[0.0, 0.0], [d, 0.0], [-d, 0.0], [0.0, d], [0.0, -d]];
        let from = places[self.place % places.len()];
        self.place += 1;
        let to = places[self.place % places.len()];
        self.deeper = 0.0;
        Some(Regrasp {
            deeper: 0.0,
            shift: [to[0] - from[0], to[1] - from[1]],
        })
    }

    fn may_lift(&mut self, _trial_id: u64) -> bool {
        !self.abort
    }

    fn while_lifting(&mut self, _trial_id: u64, rise: f64) -> Option<(Finger, f64)> {
        if !(self.name.releases() || self.carry_on_goal_only)
            || rise < self.settings.track_from_rise
        {
            return None;
        }
        self.calls += 1;
        if !(self.calls - 1).is_multiple_of(self.settings.track_every.max(1)) {
            return None;
        }
        self.tracked = self.track();
        let count = self.tracked?;
        if !self.name.releases()
            || count <= self.want
            || self.releases >= self.settings.max_releases
        {
            return None;
        }
        let hand = self.counts.borrow().latest_hand()?;
        self.releases += 1;
        Some((loosest_finger(&hand), self.settings.release_step))
    }

    fn transfer(&mut self, _trial_id: u64, _held: &[u32]) -> bool {
        if !self.carry_on_goal_only {
            return true;
        }
        // The count at the end of the hold, on the last frame seen: more
        // than wanted cannot be undone once in the second bin, fewer can
        // be made up by the next round.
        match self.track().or(self.tracked) {
            Some(count) => (1..=self.want).contains(&count),
            None => true,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Counts that give one decision estimate, whatever is asked.
    struct OneDecision(Option<CountEstimate>);

    impl MessageSink for OneDecision {}

    impl Counts for OneDecision {
        fn decision(&mut self) -> Result<Option<CountEstimate>, Late> {
            Ok(self.0)
        }
        fn tracked(&mut self) -> Option<u32> {
            None
        }
        fn latest_hand(&self) -> Option<HandState> {
            None
        }
        fn failure(&self) -> Option<String> {
            None
        }
    }

    /// A `closing` decision of `count` with these probabilities.
    fn decided(count: u32, probs: [f64; 5]) -> CountEstimate {
        CountEstimate {
            count,
            probs,
            expected: probs.iter().enumerate().map(|(i, p)| i as f64 * p).sum(),
            valid: true,
            decision: true,
            ..CountEstimate::default()
        }
    }

    fn at_closed(gate: RegraspGate, e: CountEstimate) -> (Option<Regrasp>, u32, Option<f64>) {
        let settings = PolicySettings {
            regrasp_gate: gate,
            ..PolicySettings::default()
        };
        let counts: Rc<RefCell<dyn Counts>> = Rc::new(RefCell::new(OneDecision(Some(e))));
        let (mut brain, _watch) = RoundBrain::new(PolicyName::Regrasp, &settings, 1, counts);
        let act = brain.at_closed(0, 0);
        (act, brain.gated, brain.first_p_goal)
    }

    #[test]
    fn the_gate_lifts_a_wrong_decision_that_still_rates_the_goal_likely_enough() {
        // Says two, but gives one 0.4.
        let e = decided(2, [0.05, 0.4, 0.45, 0.1, 0.0]);
        let (act, gated, p) = at_closed(RegraspGate::Below(0.3), e);
        assert_eq!((act, gated, p), (None, 1, Some(0.4)), "lifted on the gate");
        let (act, gated, _) = at_closed(RegraspGate::Below(0.6), e);
        assert!(act.is_some_and(|r| r.deeper < 0.0), "too many: shallower");
        assert_eq!(gated, 0);
        // The class gate re-grasps on the class alone.
        let (act, gated, _) = at_closed(RegraspGate::Class, e);
        assert!(act.is_some());
        assert_eq!(gated, 0);
        // A decision of the goal lifts under every gate.
        let right = decided(1, [0.1, 0.5, 0.3, 0.1, 0.0]);
        for gate in [RegraspGate::Class, RegraspGate::Below(0.9)] {
            assert_eq!(at_closed(gate, right), (None, 0, Some(0.5)));
        }
        // Too few, rated below the gate: another place, the planned depth.
        let few = decided(0, [0.7, 0.2, 0.1, 0.0, 0.0]);
        let (act, _, _) = at_closed(RegraspGate::Below(0.5), few);
        let r = act.expect("re-grasps");
        assert_eq!(r.deeper, 0.0);
        assert!(r.shift != [0.0; 2]);
    }

    #[test]
    fn a_regrasp_gate_is_named_as_the_flag_takes_it() {
        for g in [RegraspGate::Class, RegraspGate::Below(0.25)] {
            assert_eq!(g.name().parse::<RegraspGate>(), Ok(g));
        }
        for bad in ["always", "below:", "below:1.5", "below:x", "class:0.2"] {
            let e = bad.parse::<RegraspGate>().unwrap_err();
            assert!(e.contains("give class, or below:P"), "{bad}: {e}");
        }
    }
}
