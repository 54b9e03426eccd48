//! The Barrett hand on a real bus: a SocketCAN interface (Linux, e.g.
//! can0 at 1 Mbit/s) through the `socketcan` crate, and the bridge loop
//! that polls the hand at a fixed rate into HandState.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::Serialize;
use socketcan::{CanFrame, CanSocket, EmbeddedFrame, Id, Socket, StandardId};

use handful_core::hand::FingerDrive;
use handful_core::sink::MessageSink;

use super::hand::{CanBus, HandBusError, PuckHost, Scales};
use super::puck::Frame;

/// A SocketCAN interface.
pub struct SocketCanBus {
    socket: CanSocket,
}

impl SocketCanBus {
    pub fn open(iface: &str) -> Result<SocketCanBus, std::io::Error> {
        let socket = CanSocket::open(iface).map_err(|e| {
            std::io::Error::new(
                e.kind(),
                format!(
                    "CAN interface {iface}: {e} (bring it up with: ip link set {iface} up type can bitrate 1000000)"
                ),
            )
        })?;
        Ok(SocketCanBus { socket })
    }
}

impl CanBus for SocketCanBus {
    fn send(&mut self, f: &Frame) -> std::io::Result<()> {
        let bad =
            |what: &str| std::io::Error::new(std::io::ErrorKind::InvalidInput, what.to_string());
        let id = StandardId::new(f.id).ok_or_else(|| bad("CAN id beyond 11 bits"))?;
        let frame = CanFrame::new(id, f.bytes()).ok_or_else(|| bad("CAN frame beyond 8 bytes"))?;
        self.socket.write_frame(&frame)
    }

    fn recv(&mut self, timeout: Duration) -> std::io::Result<Option<Frame>> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.socket.read_frame_timeout(left) {
                Ok(CanFrame::Data(d)) => {
                    // The pucks use 11-bit ids only; others share the bus.
                    if let Id::Standard(s) = d.id() {
                        if let Ok(f) = Frame::new(s.as_raw(), d.data()) {
                            return Ok(Some(f));
                        }
                    }
                }
                Ok(_) => {} // remote and error frames
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => return Ok(None),
                Err(e) => return Err(e),
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
        }
    }
}

/// A motion command to the hand's motor pucks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum HandCommand {
    /// Close the fingers until they stall (CMD CLOSE).
    Close,
    /// Open the fingers fully (CMD OPEN).
    Open,
}

/// Wakes the pucks and sends `cmd` to each of `pucks` (node ids); returns
/// the frames sent.
pub fn command<B: CanBus>(
    bus: &mut B,
    cmd: HandCommand,
    pucks: &[u8],
) -> Result<usize, HandBusError> {
    let table = &super::props::MOTOR_FW_145;
    let (stat, cmd_p) = (table.get("STAT")?, table.get("CMD")?);
    let value = match cmd {
        HandCommand::Close => super::props::cmd::CLOSE,
        HandCommand::Open => super::props::cmd::OPEN,
    };
    let mut sent = 0;
    for &p in pucks {
        let to = super::puck::Address::Node {
            from: super::puck::HOST,
            to: p,
        };
        bus.send(&super::puck::set(to, stat, super::props::stat::READY)?)?;
        sent += 1;
    }
    std::thread::sleep(super::hand::WAKE_TIME);
    for &p in pucks {
        let to = super::puck::Address::Node {
            from: super::puck::HOST,
            to: p,
        };
        bus.send(&super::puck::set(to, cmd_p, value)?)?;
        sent += 1;
    }
    Ok(sent)
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct BarrettReport {
    pub readings: u64,
    /// Readings that failed (a puck silent or a frame lost) and were
    /// skipped.
    pub failed: u64,
}

/// How many readings in a row may fail before the bridge gives up.
pub const MAX_FAILED_IN_A_ROW: u32 = 50;

/// Polls the hand on `bus` at `hz` until `stop`, each reading into `sink`.
pub fn run_barrett<B: CanBus>(
    bus: B,
    hz: f64,
    scales: Scales,
    stop: &AtomicBool,
    sink: &mut dyn MessageSink,
    on_ready: &mut dyn FnMut(),
) -> Result<BarrettReport, HandBusError> {
    let mut host = PuckHost::connect(bus, scales, FingerDrive::default())?;
    on_ready();
    let period = Duration::from_secs_f64(1.0 / hz);
    let mut next = Instant::now();
    let mut report = BarrettReport::default();
    let mut in_a_row = 0u32;
    while !stop.load(Ordering::Relaxed) {
        match host.read() {
            Ok(h) => {
                sink.hand_state(&h);
                report.readings += 1;
                in_a_row = 0;
            }
            Err(e) => {
                report.failed += 1;
                in_a_row += 1;
                tracing::warn!("hand reading skipped: {e}");
                if in_a_row >= MAX_FAILED_IN_A_ROW {
                    return Err(e);
                }
            }
        }
        next += period;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            next = now;
        }
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::barrett::hand::{in_process_bus, PuckReadings, VirtualPucks};
    use handful_core::msg::HandState;

    #[test]
    fn commands_reach_the_chosen_pucks() {
        use crate::barrett::puck::{F1, F3};
        let (mut host_end, puck_end) = in_process_bus();
        let pucks = VirtualPucks::start(
            puck_end,
            PuckReadings::of(
                &HandState::default(),
                &FingerDrive::default(),
                &Scales::default(),
            ),
        );
        assert_eq!(
            command(&mut host_end, HandCommand::Close, &[F1, F3]).unwrap(),
            4
        );
        command(&mut host_end, HandCommand::Open, &[F3]).unwrap();
        std::thread::sleep(Duration::from_millis(100));
        let got = pucks.commands.lock().unwrap().clone();
        assert_eq!(got, [(F1, 18), (F3, 18), (F3, 20)]);
    }

    #[test]
    fn a_missing_interface_says_how_to_bring_it_up() {
        let e = SocketCanBus::open("nocan7").err().unwrap().to_string();
        assert!(
            e.contains("nocan7") && e.contains("ip link set nocan7 up type can bitrate 1000000"),
            "{e}"
        );
    }

    #[test]
    fn the_bridge_loop_publishes_every_reading_and_stops() {
        let (host_end, puck_end) = in_process_bus();
        let h = HandState {
            joints: [0.3, 1.0, 0.4, 1.0, 0.4, 1.0, 0.4],
            ..HandState::default()
        };
        let _pucks = VirtualPucks::start(
            puck_end,
            PuckReadings::of(&h, &FingerDrive::default(), &Scales::default()),
        );
        /// Stops the loop after 30 readings.
        struct Thirty<'a> {
            hands: Vec<HandState>,
            stop: &'a AtomicBool,
        }
        impl MessageSink for Thirty<'_> {
            fn hand_state(&mut self, m: &HandState) {
                self.hands.push(*m);
                if self.hands.len() == 30 {
                    self.stop.store(true, Ordering::Relaxed);
                }
            }
        }
        let stop = AtomicBool::new(false);
        let mut sink = Thirty {
            hands: Vec::new(),
            stop: &stop,
        };
        let mut ready = false;
        let r = run_barrett(
            host_end,
            100.0,
            Scales::default(),
            &stop,
            &mut sink,
            &mut || ready = true,
        )
        .unwrap();
        assert!(ready);
        assert_eq!((r.readings, r.failed), (30, 0));
        assert!(sink.hands.windows(2).all(|w| w[1].seq == w[0].seq + 1));
        assert!(sink.hands.iter().all(|x| (x.joints[1] - 1.0).abs() < 1e-4));
    }
}
