//! The Barrett puck protocol on CAN, as frames: addressing, property get
//! and set, the packed position replies and the full tactile reads. Pure
//! functions of bytes, both directions (the bridge asks, the virtual pucks
//! answer); decoding never panics.
//!
//! - Identifiers are 11 bits: `(from << 5) | to` between nodes,
//!   `0x400 | (from << 5) | group` for a group reply. The host is node 0.
//! - Set: `[0x80 | property, 0, value as little-endian bytes]`; get:
//!   `[property]`; the answer to a get is a set-shaped frame from the puck.
//! - Position (group 3): two signed 22-bit values, motor P then joint JP,
//!   each in three bytes, big-endian, the top two bits of the first byte
//!   unused.
//! - Full tactile (group 9): five frames; the high nibble of byte 0 is the
//!   frame's sequence number, then 12-bit cells back to back (five per
//!   frame, four in the last), most significant bits first.

use crate::barrett::props::Property;

/// The host's node id.
pub const HOST: u8 = 0;
/// The puck of each finger and of the spread.
pub const F1: u8 = 11;
pub const F2: u8 = 12;
pub const F3: u8 = 13;
pub const SPREAD: u8 = 14;
/// All hand pucks, in joint order of the motors: F1, F2, F3, spread.
pub const HAND_PUCKS: [u8; 4] = [F1, F2, F3, SPREAD];
/// The group every hand puck listens to.
pub const HAND_GROUP: u8 = 5;
/// Groups replies come on.
pub const POSITION_GROUP: u8 = 3;
pub const TACTILE_GROUP: u8 = 9;
/// Tactile cells per pad and frames per full read.
pub const CELLS: usize = 24;
pub const TACTILE_FRAMES: usize = 5;
/// Raw tactile counts per N/cm^2.
pub const TACTILE_SCALE: f64 = 256.0;

const GROUP_BIT: u16 = 0x400;

/// One classic CAN frame: an 11-bit identifier and up to 8 data bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Frame {
    pub id: u16,
    pub len: u8,
    pub data: [u8; 8],
}

impl Frame {
    pub fn new(id: u16, bytes: &[u8]) -> Result<Frame, PuckError> {
        if id > 0x7FF {
            return Err(PuckError::Id(id));
        }
        if bytes.len() > 8 {
            return Err(PuckError::Length(bytes.len()));
        }
        let mut data = [0u8; 8];
        data[..bytes.len()].copy_from_slice(bytes);
        Ok(Frame {
            id,
            len: bytes.len() as u8,
            data,
        })
    }

    pub fn bytes(&self) -> &[u8] {
        &self.data[..(self.len as usize).min(8)]
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PuckError {
    #[error("CAN id {0:#x} does not fit 11 bits")]
    Id(u16),
    #[error("a CAN frame holds at most 8 data bytes, not {0}")]
    Length(usize),
    #[error("node {0} is not a 5-bit CAN node id")]
    Node(u8),
    #[error("frame {id:#05x}: {why}")]
    Bad { id: u16, why: String },
}

/// Where a frame goes and comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Address {
    /// Node to node.
    Node { from: u8, to: u8 },
    /// A node's reply (or command) to a group.
    Group { from: u8, group: u8 },
}

impl Address {
    pub fn id(self) -> Result<u16, PuckError> {
        let check = |n: u8| {
            if n < 32 {
                Ok(n as u16)
            } else {
                Err(PuckError::Node(n))
            }
        };
        Ok(match self {
            Address::Node { from, to } => (check(from)? << 5) | check(to)?,
            Address::Group { from, group } => GROUP_BIT | (check(from)? << 5) | check(group)?,
        })
    }

    pub fn of(id: u16) -> Address {
        let (from, low) = (((id >> 5) & 0x1F) as u8, (id & 0x1F) as u8);
        if id & GROUP_BIT != 0 {
            Address::Group { from, group: low }
        } else {
            Address::Node { from, to: low }
        }
    }
}

/// What a frame says.
#[derive(Clone, Debug, PartialEq)]
pub enum Message {
    /// Ask `property` (host -> puck).
    Get { property: u8 },
    /// Set `property` to `value`, or a puck's answer to a get.
    Set { property: u8, value: i64 },
    /// Motor and joint position, encoder counts.
    Position { motor: i32, joint: i32 },
    /// One frame of a full tactile read.
    Tactile { seq: u8, cells: Vec<u16> },
}

fn bad(id: u16, why: impl Into<String>) -> PuckError {
    PuckError::Bad {
        id,
        why: why.into(),
    }
}

/// A get of `property` from node `to`.
pub fn get(to: u8, property: Property) -> Result<Frame, PuckError> {
    Frame::new(Address::Node { from: HOST, to }.id()?, &[property.id()])
}

/// A set of `property` to `value` (four value bytes: the pucks' 32-bit
/// properties) on node or group address `at`.
pub fn set(at: Address, property: Property, value: i32) -> Result<Frame, PuckError> {
    let mut b = vec![0x80 | property.id(), 0];
    b.extend_from_slice(&value.to_le_bytes());
    Frame::new(at.id()?, &b)
}

/// A puck's answer to a get: a set-shaped frame to the host.
pub fn answer(from: u8, property: Property, value: i32) -> Result<Frame, PuckError> {
    set(Address::Node { from, to: HOST }, property, value)
}

/// Sign-extends the low 22 bits of `v`.
pub fn sign_extend_22(v: u32) -> i32 {
    ((v << 10) as i32) >> 10
}

/// The three bytes of a 22-bit position (values outside +-2^21 wrap).
fn pack22(v: i32) -> [u8; 3] {
    let u = (v as u32) & 0x3F_FFFF;
    [(u >> 16) as u8, (u >> 8) as u8, u as u8]
}

fn unpack22(b: &[u8]) -> i32 {
    sign_extend_22(((b[0] as u32 & 0x3F) << 16) | ((b[1] as u32) << 8) | b[2] as u32)
}

/// A puck's position reply to the position group.
pub fn position(from: u8, motor: i32, joint: i32) -> Result<Frame, PuckError> {
    let mut b = Vec::with_capacity(6);
    b.extend(pack22(motor));
    b.extend(pack22(joint));
    Frame::new(
        Address::Group {
            from,
            group: POSITION_GROUP,
        }
        .id()?,
        &b,
    )
}

/// The five frames of a full tactile read of `cells` (raw 12-bit counts,
/// larger values clipped) from puck `from`.
pub fn tactile_frames(from: u8, cells: &[u16; CELLS]) -> Result<Vec<Frame>, PuckError> {
    let id = Address::Group {
        from,
        group: TACTILE_GROUP,
    }
    .id()?;
    (0..TACTILE_FRAMES)
        .map(|seq| {
            let chunk = &cells[seq * 5..(seq * 5 + 5).min(CELLS)];
            // The sequence nibble, then 12 bits per cell.
            let mut bits: u64 = seq as u64;
            let mut nbits: usize = 4;
            for &c in chunk {
                bits = (bits << 12) | (c.min(4095) as u64);
                nbits += 12;
            }
            let nbytes = nbits.div_ceil(8);
            bits <<= nbytes * 8 - nbits;
            let all = bits.to_be_bytes();
            Frame::new(id, &all[8 - nbytes..])
        })
        .collect()
}

/// Decodes a frame the host receives, knowing which property it asked
/// when the frame is a set-shaped answer.
pub fn decode(frame: &Frame) -> Result<Message, PuckError> {
    let id = frame.id;
    let b = frame.bytes();
    match Address::of(id) {
        Address::Group {
            group: POSITION_GROUP,
            ..
        } => {
            if b.len() != 6 {
                return Err(bad(
                    id,
                    format!("position reply of {} bytes, expected 6", b.len()),
                ));
            }
            Ok(Message::Position {
                motor: unpack22(&b[0..3]),
                joint: unpack22(&b[3..6]),
            })
        }
        Address::Group {
            group: TACTILE_GROUP,
            ..
        } => {
            let Some(&first) = b.first() else {
                return Err(bad(id, "empty tactile frame"));
            };
            let seq = first >> 4;
            if seq as usize >= TACTILE_FRAMES {
                return Err(bad(
                    id,
                    format!("tactile frame number {seq}, expected 0 to 4"),
                ));
            }
            let n: usize = if seq as usize == TACTILE_FRAMES - 1 {
                4
            } else {
                5
            };
            let want = (4 + 12 * n).div_ceil(8);
            if b.len() != want {
                return Err(bad(
                    id,
                    format!("tactile frame {seq} of {} bytes, expected {want}", b.len()),
                ));
            }
            let mut bits = 0u64;
            for &x in b {
                bits = (bits << 8) | x as u64;
            }
            let total = b.len() * 8;
            let cells = (0..n)
                .map(|k| ((bits >> (total - 4 - 12 * (k + 1))) & 0xFFF) as u16)
                .collect();
            Ok(Message::Tactile { seq, cells })
        }
        _ => match b {
            [] => Err(bad(id, "empty frame")),
            [p] if p & 0x80 == 0 => Ok(Message::Get { property: *p }),
            [p, _, value @ ..] if p & 0x80 != 0 && (1..=6).contains(&value.len()) => {
                // Little-endian, sign-extended from its length.
                let mut v: i64 = 0;
                for (i, &x) in value.iter().enumerate() {
                    v |= (x as i64) << (8 * i);
                }
                let shift = 64 - 8 * value.len();
                Ok(Message::Set {
                    property: p & 0x7F,
                    value: (v << shift) >> shift,
                })
            }
            _ => Err(bad(
                id,
                format!("{} bytes: neither a get nor a set", b.len()),
            )),
        },
    }
}

/// Collects the five frames of one pad's full read, in any order.
#[derive(Clone, Debug, Default)]
pub struct TactileAssembler {
    cells: [u16; CELLS],
    seen: u8,
}

impl TactileAssembler {
    /// Takes one frame's cells; the pad's 24 raw cells once all five came.
    pub fn push(&mut self, seq: u8, cells: &[u16]) -> Option<[u16; CELLS]> {
        let start = seq as usize * 5;
        for (k, &c) in cells.iter().enumerate() {
            if let Some(slot) = self.cells.get_mut(start + k) {
                *slot = c;
            }
        }
        self.seen |= 1 << seq.min(7);
        if self.seen & 0x1F == 0x1F {
            self.seen = 0;
            Some(self.cells)
        } else {
            None
        }
    }
}

#[cfg(test)]
mod tests;
