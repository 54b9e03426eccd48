//! handful-estimator: how many objects will stay in the hand.
//!
//! Every method is an [`Estimator`]: from one trial's inputs at a moment
//! (the hand and arm state) to a [`CountEstimate`]. The paper's two
//! analytical baselines: [`force::ForceRegression`] (vertical tactile force
//! against the count) and [`volume::VolumeBound`] (the grasp's convex hull
//! as an upper bound); its data-driven ensemble in candle: [`mlp`] (the
//! classifiers' body), [`autoencoder`] (the pad autoencoders) and
//! [`ensemble`] (the three classifiers on raw and encoded inputs,
//! averaged); and ours, [`closing`] (boosted trees, [`gbdt`], on the
//! closing phase). [`samples`] reads labelled trials, [`train`] fits a
//! [`model`] directory, [`evaluate`] computes the paper's tables, [`plots`]
//! draws them, [`scoring`] scores a model on trial logs with both; [`live`] and [`serve`] estimate from the bus,
//! [`reestimate`] replays recordings.

pub mod autoencoder;
pub mod closing;
pub mod ensemble;
pub mod evaluate;
pub mod features;
pub mod force;
pub mod gbdt;
pub mod infer;
pub mod live;
pub mod mlp;
pub mod model;
pub mod padconv;
pub mod plots;
pub mod reestimate;
pub mod samples;
pub mod scoring;
pub mod serve;
pub mod train;
pub mod volume;

use handful_core::fixed::{FixedStr, Maybe};
use handful_core::msg::{ArmState, CountEstimate, HandState, Method, ObjectKind, COUNT_CLASSES};

/// What an estimator sees of a trial at one moment.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrialInput {
    pub trial_id: u64,
    pub object_kind: ObjectKind,
    pub hand: HandState,
    pub arm: ArmState,
}

pub trait Estimator {
    fn method(&self) -> Method;
    /// The estimate for `input`; invalid (flagged, never a silent number)
    /// when the inputs hold NaN or out-of-range values.
    fn estimate(&self, input: &TrialInput) -> CountEstimate;
}

/// The class of a count: 0, 1, 2, 3, or 4 for ">= 4".
pub fn class_of(count: f64) -> usize {
    if !count.is_finite() || count <= 0.0 {
        return 0;
    }
    (count.round() as usize).min(COUNT_CLASSES - 1)
}

/// A CountEstimate from an expected count, all probability on its class.
pub fn point_estimate(
    method: Method,
    model: &str,
    input: &TrialInput,
    expected: f64,
    valid: bool,
) -> CountEstimate {
    let class = class_of(expected);
    let mut probs = [0.0; COUNT_CLASSES];
    if valid {
        probs[class] = 1.0;
    }
    CountEstimate {
        stamp_ns: input.hand.stamp_ns,
        trial_id: input.trial_id,
        hand_seq: input.hand.seq,
        method,
        model: FixedStr::new(&model[..model.len().min(32)]).unwrap_or_default(),
        probs,
        count: class as u32,
        // 0 when not valid (`valid` says so): JSON has no NaN, and an
        // estimate must cross the bus and land in a trial log.
        expected: if valid { expected } else { 0.0 },
        volume_bound: Maybe::none(),
        latency_ns: 0,
        valid,
        decision: false,
    }
}

/// Whether every input value is finite.
pub fn finite_inputs(input: &TrialInput) -> bool {
    let h = &input.hand;
    let t = &h.tactile;
    h.joints
        .iter()
        .chain(&h.strain)
        .chain(t.palm.iter().chain(&t.f1).chain(&t.f2).chain(&t.f3))
        .chain(&input.arm.q)
        .all(|v| v.is_finite())
}
