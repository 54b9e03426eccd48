//! CAN frames over a TCP stream, for hosts without a CAN interface: the
//! simulated hand's virtual pucks served on a socket (`handful bridge sim
//! --pucks-listen ADDR`), and the host side that connects to it wherever
//! the commands take a CAN interface (`--can HOST:PORT`).
//!
//! Each frame is Linux SocketCAN's classic `struct can_frame`, 16 bytes:
//! the identifier as a 32-bit little-endian word (11-bit ids; the flag
//! bits zero), the data length, three bytes of padding, and eight data
//! bytes (unused ones zero). A client in any language writes and reads
//! these with one fixed-size record, as it would a raw CAN socket.

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use handful_core::hand::FingerDrive;

use super::hand::{CanBus, PuckReadings, Scales, VirtualPucks};
use super::puck::Frame;

/// Bytes of one frame on the stream.
pub const FRAME_BYTES: usize = 16;

/// Encodes a frame as SocketCAN's `struct can_frame`.
pub fn encode(f: &Frame) -> [u8; FRAME_BYTES] {
    let mut b = [0u8; FRAME_BYTES];
    b[..4].copy_from_slice(&u32::from(f.id).to_le_bytes());
    let data = f.bytes();
    b[4] = data.len() as u8;
    b[8..8 + data.len()].copy_from_slice(data);
    b
}

/// Decodes one `struct can_frame`; an extended, remote or error frame, a
/// length beyond 8 or an id beyond 11 bits is refused.
pub fn decode(b: &[u8; FRAME_BYTES]) -> std::io::Result<Frame> {
    let bad = |why: String| std::io::Error::new(ErrorKind::InvalidData, why);
    let raw = u32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    if raw > 0x7FF {
        return Err(bad(format!(
            "CAN id word {raw:#x}: only 11-bit data frames are taken (no extended, remote or error flags)"
        )));
    }
    let len = b[4] as usize;
    if len > 8 {
        return Err(bad(format!("CAN frame length {len}: at most 8")));
    }
    Frame::new(raw as u16, &b[8..8 + len]).map_err(|e| bad(e.to_string()))
}

/// One end of a TCP-carried bus.
pub struct TcpCan {
    stream: TcpStream,
    /// A frame partly read when a receive timed out.
    partial: Vec<u8>,
}

impl TcpCan {
    /// Connects to a virtual pucks server.
    pub fn connect(addr: &str) -> std::io::Result<TcpCan> {
        let stream = TcpStream::connect(addr).map_err(|e| {
            std::io::Error::new(
                e.kind(),
                format!("virtual pucks at {addr}: {e} (is `handful bridge sim --pucks-listen {addr}` running?)"),
            )
        })?;
        TcpCan::of(stream)
    }

    fn of(stream: TcpStream) -> std::io::Result<TcpCan> {
        stream.set_nodelay(true)?;
        Ok(TcpCan {
            stream,
            partial: Vec::with_capacity(FRAME_BYTES),
        })
    }
}

impl CanBus for TcpCan {
    fn send(&mut self, f: &Frame) -> std::io::Result<()> {
        self.stream.write_all(&encode(f))
    }

    fn recv(&mut self, timeout: Duration) -> std::io::Result<Option<Frame>> {
        self.stream
            .set_read_timeout(Some(timeout.max(Duration::from_millis(1))))?;
        let mut buf = [0u8; FRAME_BYTES];
        while self.partial.len() < FRAME_BYTES {
            let want = FRAME_BYTES - self.partial.len();
            match self.stream.read(&mut buf[..want]) {
                Ok(0) => {
                    return Err(std::io::Error::new(
                        ErrorKind::BrokenPipe,
                        "the virtual pucks closed the connection",
                    ))
                }
                Ok(n) => self.partial.extend_from_slice(&buf[..n]),
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                    return Ok(None)
                }
                Err(e) => return Err(e),
            }
        }
        let mut frame = [0u8; FRAME_BYTES];
        frame.copy_from_slice(&self.partial);
        self.partial.clear();
        decode(&frame).map(Some)
    }
}

/// The CAN bus a command line names: a SocketCAN interface (`can0`), or
/// virtual pucks served on a socket (`HOST:PORT`).
pub fn open_bus(spec: &str) -> std::io::Result<Box<dyn CanBus>> {
    if spec.parse::<SocketAddr>().is_ok() || spec.contains(':') {
        Ok(Box::new(TcpCan::connect(spec)?))
    } else {
        Ok(Box::new(super::can::SocketCanBus::open(spec)?))
    }
}

/// Virtual pucks answering every host that connects; stops when dropped.
pub struct PuckServer {
    pub pucks: Arc<VirtualPucks>,
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
}

impl PuckServer {
    /// Listens on `addr` and answers each connection with the same pucks.
    pub fn bind(
        addr: &str,
        first: PuckReadings,
        scales: Scales,
        drive: FingerDrive,
    ) -> std::io::Result<PuckServer> {
        let listener = TcpListener::bind(addr)?;
        listener.set_nonblocking(true)?;
        let addr = listener.local_addr()?;
        let (host_end, puck_end) = super::hand::in_process_bus();
        // The pucks' own end stays open so that they keep their state
        // while no host is connected.
        let pucks = Arc::new(VirtualPucks::start(puck_end, first, scales, drive));
        let stop = Arc::new(AtomicBool::new(false));
        let (p, halt) = (pucks.clone(), stop.clone());
        std::thread::spawn(move || {
            let _keep = host_end;
            while !halt.load(Ordering::Relaxed) {
                match listener.accept() {
                    Ok((stream, peer)) => {
                        if stream.set_nonblocking(false).is_err() {
                            continue;
                        }
                        match TcpCan::of(stream) {
                            Ok(bus) => {
                                tracing::info!(%peer, "a host connected to the virtual pucks");
                                p.answer_on(bus, scales, drive);
                            }
                            Err(e) => tracing::warn!(%peer, "virtual pucks: {e}"),
                        }
                    }
                    Err(e) if e.kind() == ErrorKind::WouldBlock => {
                        std::thread::sleep(Duration::from_millis(20))
                    }
                    Err(e) => {
                        tracing::warn!("virtual pucks: {e}");
                        std::thread::sleep(Duration::from_millis(20))
                    }
                }
            }
        });
        Ok(PuckServer { pucks, addr, stop })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }
}

impl Drop for PuckServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::barrett::can::{command, HandCommand};
    use crate::barrett::hand::PuckHost;
    use handful_core::msg::HandState;

    #[test]
    fn a_frame_is_socketcans_can_frame() {
        let f = Frame::new(0x1AB, &[1, 2, 3]).unwrap();
        let b = encode(&f);
        assert_eq!(&b[..4], &[0xAB, 0x01, 0, 0]);
        assert_eq!(b[4], 3);
        assert_eq!(&b[8..11], &[1, 2, 3]);
        assert_eq!(decode(&b).unwrap(), f);
        let mut ext = b;
        ext[3] = 0x80; // CAN_EFF_FLAG
        assert!(decode(&ext).unwrap_err().to_string().contains("11-bit"));
        let mut long = b;
        long[4] = 9;
        assert!(decode(&long).unwrap_err().to_string().contains("at most 8"));
    }

    #[test]
    fn hosts_on_the_socket_read_the_hand_and_their_commands_are_recorded() {
        let (s, d) = (Scales::default(), FingerDrive::default());
        let mut h = HandState::default();
        h.joints[1] = 0.5;
        let server = PuckServer::bind("127.0.0.1:0", PuckReadings::of(&h, &d, &s), s, d).unwrap();
        let addr = server.local_addr().to_string();
        let mut host = PuckHost::connect(open_bus(&addr).unwrap(), s, d).unwrap();
        let read = host.read().unwrap();
        assert!((read.joints[1] - 0.5).abs() < 1e-3, "{:?}", read.joints);
        // A second host, as `handful hand` beside a bridge.
        let mut other = open_bus(&addr).unwrap();
        command(
            &mut other,
            &HandCommand::Close {
                fingers: vec![11, 13],
            },
            &s,
            &d,
        )
        .unwrap();
        std::thread::sleep(Duration::from_millis(200));
        let cmds = server.pucks.take_commands();
        let closes: Vec<u8> = cmds
            .iter()
            .filter(|c| c.property == "CMD")
            .map(|c| c.puck)
            .collect();
        assert_eq!(closes, vec![11, 13]);
        assert!(server.pucks.take_commands().is_empty());
    }

    #[test]
    fn nothing_listening_is_named() {
        let e = open_bus("127.0.0.1:9").err().unwrap().to_string();
        assert!(e.contains("--pucks-listen 127.0.0.1:9"), "{e}");
    }
}
