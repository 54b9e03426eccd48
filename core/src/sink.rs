//! Where messages go: the one interface a source (the simulator, a
//! hardware bridge) publishes through, whatever is behind it (the bus, an
//! MCAP file, a test's vectors).

use crate::msg::{ArmState, CountEstimate, HandState, PickRound, SceneState, TrialEvent};

/// Receives messages in the order they happen. Every method defaults to
/// dropping the message.
pub trait MessageSink {
    fn hand_state(&mut self, _m: &HandState) {}
    fn arm_state(&mut self, _m: &ArmState) {}
    fn trial_event(&mut self, _m: &TrialEvent) {}
    fn count_estimate(&mut self, _m: &CountEstimate) {}
    fn scene_state(&mut self, _m: &SceneState) {}
    fn pick_round(&mut self, _m: &PickRound) {}
}

/// Every message to the sink borrowed.
impl<T: MessageSink + ?Sized> MessageSink for &mut T {
    fn hand_state(&mut self, m: &HandState) {
        (**self).hand_state(m)
    }
    fn arm_state(&mut self, m: &ArmState) {
        (**self).arm_state(m)
    }
    fn trial_event(&mut self, m: &TrialEvent) {
        (**self).trial_event(m)
    }
    fn count_estimate(&mut self, m: &CountEstimate) {
        (**self).count_estimate(m)
    }
    fn scene_state(&mut self, m: &SceneState) {
        (**self).scene_state(m)
    }
    fn pick_round(&mut self, m: &PickRound) {
        (**self).pick_round(m)
    }
}

/// A sink shared with whoever else holds it (a policy that asks it
/// questions while a trial feeds it): every message to the one inside.
impl<T: MessageSink + ?Sized> MessageSink for std::rc::Rc<std::cell::RefCell<T>> {
    fn hand_state(&mut self, m: &HandState) {
        self.borrow_mut().hand_state(m)
    }
    fn arm_state(&mut self, m: &ArmState) {
        self.borrow_mut().arm_state(m)
    }
    fn trial_event(&mut self, m: &TrialEvent) {
        self.borrow_mut().trial_event(m)
    }
    fn count_estimate(&mut self, m: &CountEstimate) {
        self.borrow_mut().count_estimate(m)
    }
    fn scene_state(&mut self, m: &SceneState) {
        self.borrow_mut().scene_state(m)
    }
    fn pick_round(&mut self, m: &PickRound) {
        self.borrow_mut().pick_round(m)
    }
}

/// Keeps nothing.
pub struct NullSink;
impl MessageSink for NullSink {}

/// Keeps everything (tests, small runs).
#[derive(Default)]
pub struct CollectSink {
    pub hands: Vec<HandState>,
    pub arms: Vec<ArmState>,
    pub events: Vec<TrialEvent>,
    pub estimates: Vec<CountEstimate>,
    pub scenes: Vec<SceneState>,
    pub picks: Vec<PickRound>,
}

impl MessageSink for CollectSink {
    fn hand_state(&mut self, m: &HandState) {
        self.hands.push(*m);
    }
    fn arm_state(&mut self, m: &ArmState) {
        self.arms.push(*m);
    }
    fn trial_event(&mut self, m: &TrialEvent) {
        self.events.push(*m);
    }
    fn count_estimate(&mut self, m: &CountEstimate) {
        self.estimates.push(*m);
    }
    fn scene_state(&mut self, m: &SceneState) {
        self.scenes.push(*m);
    }
    fn pick_round(&mut self, m: &PickRound) {
        self.picks.push(*m);
    }
}

/// A sink that watches a source's trials and decides, at each `closed`
/// phase, how many objects the lift would take: what a grasp policy in
/// the source's own process asks (the live estimator's decision, for
/// `handful bridge sim --goal K`).
pub trait Decides: MessageSink {
    /// The count decided for `trial_id` so far, if any.
    fn decided(&self, trial_id: u64) -> Option<u32>;
    /// Why deciding stopped, if it did.
    fn failure(&self) -> Option<String> {
        None
    }
}

/// Hands every message to both sinks, `a` first.
pub struct Tee<'a> {
    pub a: &'a mut dyn MessageSink,
    pub b: &'a mut dyn MessageSink,
}

impl MessageSink for Tee<'_> {
    fn hand_state(&mut self, m: &HandState) {
        self.a.hand_state(m);
        self.b.hand_state(m);
    }
    fn arm_state(&mut self, m: &ArmState) {
        self.a.arm_state(m);
        self.b.arm_state(m);
    }
    fn trial_event(&mut self, m: &TrialEvent) {
        self.a.trial_event(m);
        self.b.trial_event(m);
    }
    fn count_estimate(&mut self, m: &CountEstimate) {
        self.a.count_estimate(m);
        self.b.count_estimate(m);
    }
    fn scene_state(&mut self, m: &SceneState) {
        self.a.scene_state(m);
        self.b.scene_state(m);
    }
    fn pick_round(&mut self, m: &PickRound) {
        self.a.pick_round(m);
        self.b.pick_round(m);
    }
}
