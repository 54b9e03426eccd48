//! The UR5e over RTDE: the wire format ([`rtde`]), the client that bridges
//! a controller to the bus ([`client`]), and a virtual controller that
//! serves the simulated arm to any RTDE client ([`server`]) with every
//! output its controller version has ([`outputs`]); the URScript motions
//! a trial sends and the safety envelope they are checked against
//! ([`script`]).

pub mod client;
pub mod outputs;
pub mod rtde;
pub mod script;
pub mod server;
