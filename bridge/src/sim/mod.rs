//! The embedded simulator: a Barrett BH8-282 on a UR5e grasping in a pile
//! of ping-pong balls or cubes (rapier3d), running the paper's trial
//! protocol. See docs/simulator.md.

pub mod cell;
pub mod config;
pub mod goal;
pub mod grid;
pub mod hand;
pub mod live;
pub mod report;
pub mod sensors;
pub mod serve;
pub mod sweep;
pub mod trial;
pub mod world;

pub use config::SimConfig;
pub use handful_core::sink::{CollectSink, MessageSink, NullSink};
pub use sensors::{SensorProfile, DEFAULT_PROFILE};

/// The seed of the simulator's piles unless told otherwise (live bridge,
/// single trials, sweeps and collections alike).
pub const DEFAULT_SEED: u64 = 7;
pub use trial::{GraspPlan, Simulator, TrialOutcome, TrialStart};
pub use world::{PileSnapshot, SimWorld};

/// Why the simulator refused to run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    #[error("out of range: {0}")]
    OutOfRange(String),
    #[error("unreachable for the UR5e: {0}")]
    Unreachable(String),
    #[error("the pile does not fit: {0}")]
    PileTooLarge(String),
    #[error("unknown sensor profile {0:?} (known: ideal, bh8-real)")]
    UnknownProfile(String),
    #[error("bad simulator configuration: {0}")]
    BadConfig(String),
}
