//! The Barrett BH8-282 over CAN: puck property ids as data ([`props`]) and
//! the puck protocol's frames ([`puck`]). The bridge on a SocketCAN bus and
//! the virtual pucks come next; nothing here touches a bus yet.

pub mod props;
pub mod puck;
