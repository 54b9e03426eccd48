//! handful-bridge: the sources of hand and arm data. [`sim`] is the
//! embedded rapier3d simulation, the default source everywhere; [`ur`]
//! speaks RTDE to a UR controller (and serves the simulated arm as one).

pub mod barrett;
pub mod sim;
pub mod ur;
