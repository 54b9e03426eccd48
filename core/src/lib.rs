//! handful-core: what every handful process shares.
//!
//! - [`msg`]: the message schema, one definition per message giving its JSON
//!   form, JSON Schema, zero-copy layout and topic.
//! - [`topic`]: topic and robot names (`handful/<robot>/<topic>`).
//! - [`hand`]: the Barrett BH8-282 model (kinematics, coupling, tactile cells).
//! - [`arm`]: the UR5e model (forward and inverse kinematics, hand mount).
//! - [`bus`]: the bus arguments every process takes.
//! - [`logging`]: the one logging setup.
//! - [`sink`]: the interface sources publish messages through.

pub mod arm;
pub mod bus;
pub mod config;
pub mod fixed;
pub mod font;
pub mod hand;
pub mod launch;
pub mod logging;
pub mod msg;
pub mod order;
pub mod parts;
pub mod process;
pub mod report;
pub mod sink;
pub mod topic;
