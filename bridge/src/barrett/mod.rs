//! The Barrett BH8-282 over CAN: puck property ids as data ([`props`]),
//! the puck protocol's frames ([`puck`]), and the hand on a bus
//! ([`hand`]): the host's poll into HandState and virtual pucks that answer
//! from the simulator on an in-process bus; [`can`] puts the host on a
//! SocketCAN interface and polls the hand at a fixed rate; [`relay`] reads
//! a source's hand through virtual pucks (`bridge sim --barrett-pucks`);
//! [`tcp`] carries CAN frames over a socket, for the simulated hand's
//! pucks served to other processes (`bridge sim --pucks-listen`).

pub mod can;
pub mod hand;
pub mod props;
pub mod puck;
pub mod relay;
pub mod tcp;
