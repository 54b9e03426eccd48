//! handful-core: what every handful process shares.
//!
//! - [`msg`]: the message schema, one definition per message giving its JSON
//!   form, JSON Schema, zero-copy layout and topic.
//! - [`topic`]: topic and robot names (`handful/<robot>/<topic>`).
//! - [`hand`]: the Barrett BH8-282 model (kinematics, coupling, tactile cells).
//! - [`arm`]: the UR5e model (forward and inverse kinematics, hand mount,
//!   velocities and the joint torques that hold a load).
//! - [`sink`]: the interface sources publish messages through.

pub mod arm;
pub mod colour;
pub mod config;
pub mod fixed;
pub mod font;
pub mod hand;
pub mod msg;
pub mod report;
pub mod ros2;
pub mod sink;
pub mod topic;

/// Standard gravity, m/s^2: the simulator's world and the arm model's loads.
pub const GRAVITY: f64 = 9.81;
