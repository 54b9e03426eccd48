//! handful-bridge: the sources of hand and arm data. [`sim`] is the
//! embedded rapier3d simulation, the default source everywhere.

pub mod sim;
