//! The UR5e over RTDE: the wire format ([`rtde`]), the client that bridges
//! a controller to the bus ([`client`]), and a virtual controller that
//! serves the simulated arm to any RTDE client ([`server`]) with every
//! output its controller version has ([`outputs`]); the URScript motions
//! a trial sends and the safety envelope they are checked against
//! ([`script`]); the virtual controller's script port, taking URScript
//! programs as a controller's secondary interface does ([`script_port`]).

pub mod client;
pub mod outputs;
pub mod rtde;
pub mod script;
pub mod script_port;
pub mod server;
