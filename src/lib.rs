//! What the `handful` binary runs that spans every crate: the demo.

pub mod demo;
