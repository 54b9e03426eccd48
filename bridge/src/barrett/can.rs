//! The Barrett hand on a real bus: a SocketCAN interface (Linux, e.g.
//! can0 at 1 Mbit/s) through the `socketcan` crate, and the bridge loop
//! that polls the hand at a fixed rate into HandState.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::Serialize;
use socketcan::{CanFrame, CanSocket, EmbeddedFrame, Id, Socket, StandardId};

use handful_core::hand::{FingerDrive, JointLimits, JointRangeError, Range};
use handful_core::sink::MessageSink;

use super::hand::{CanBus, HandBusError, PuckHost, Scales};
use super::puck::{Address, Frame, HAND_PUCKS, HOST};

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

/// A command to the hand's pucks.
#[derive(Clone, Debug, PartialEq)]
pub enum HandCommand {
    /// Close the fingers (puck ids) until they stall (CMD CLOSE).
    Close { fingers: Vec<u8> },
    /// Open the fingers fully (CMD OPEN).
    Open { fingers: Vec<u8> },
    /// Move the spread and each finger's inner link to these angles, rad
    /// (M, a trapezoidal move; the outer link follows at 1:3).
    Preshape { spread: f64, inner: [f64; 3] },
    /// Zero every pad at its present load (TACT TARE): do it with the hand
    /// open and touching nothing.
    Tare,
}

/// The fingers of a list such as "1,3", as puck ids.
pub fn finger_pucks(list: &str) -> Result<Vec<u8>, String> {
    use super::puck::{F1, F2, F3};
    let mut pucks = Vec::new();
    for f in list.split(',').map(str::trim) {
        let p = match f {
            "1" => F1,
            "2" => F2,
            "3" => F3,
            other => return Err(format!("{other:?} is not a finger (give 1, 2 or 3)")),
        };
        if !pucks.contains(&p) {
            pucks.push(p);
        }
    }
    Ok(pucks)
}

impl HandCommand {
    /// A pre-shape in degrees, checked against the joint ranges.
    pub fn preshape_deg(spread: f64, inner: [f64; 3]) -> Result<HandCommand, JointRangeError> {
        let limits = JointLimits::default();
        let check = |name: &'static str, r: Range, deg: f64| {
            let v = deg.to_radians();
            if r.contains(v) {
                Ok(v)
            } else {
                Err(JointRangeError {
                    name,
                    value: v,
                    min: r.min,
                    max: r.max,
                })
            }
        };
        Ok(HandCommand::Preshape {
            spread: check("spread", limits.spread, spread)?,
            inner: [
                check("f1_inner", limits.inner, inner[0])?,
                check("f2_inner", limits.inner, inner[1])?,
                check("f3_inner", limits.inner, inner[2])?,
            ],
        })
    }

    /// The sets this command is made of: (puck, property, value).
    fn sets(&self, scales: &Scales, drive: &FingerDrive) -> Vec<(u8, &'static str, i32)> {
        use super::props::{cmd, tact};
        use super::puck::{F1, F2, F3, SPREAD};
        match self {
            HandCommand::Close { fingers } => {
                fingers.iter().map(|&p| (p, "CMD", cmd::CLOSE)).collect()
            }
            HandCommand::Open { fingers } => {
                fingers.iter().map(|&p| (p, "CMD", cmd::OPEN)).collect()
            }
            HandCommand::Preshape { spread, inner } => {
                let motor = |a: f64| {
                    (drive.motor_for_inner(a) * scales.motor_counts_per_rad).round() as i32
                };
                vec![
                    (
                        SPREAD,
                        "M",
                        (spread * scales.spread_counts_per_rad).round() as i32,
                    ),
                    (F1, "M", motor(inner[0])),
                    (F2, "M", motor(inner[1])),
                    (F3, "M", motor(inner[2])),
                ]
            }
            HandCommand::Tare => HAND_PUCKS
                .iter()
                .map(|&p| (p, "TACT", tact::TARE))
                .collect(),
        }
    }
}

/// Wakes the pucks a command addresses and sends it; returns the frames
/// sent.
pub fn command<B: CanBus + ?Sized>(
    bus: &mut B,
    cmd: &HandCommand,
    scales: &Scales,
    drive: &FingerDrive,
) -> Result<usize, HandBusError> {
    let table = &super::props::MOTOR_FW_145;
    let stat = table.get("STAT")?;
    let sets = cmd.sets(scales, drive);
    let mut woken: Vec<u8> = Vec::new();
    let mut sent = 0;
    for &(p, _, _) in &sets {
        if woken.contains(&p) {
            continue;
        }
        woken.push(p);
        let to = Address::Node { from: HOST, to: p };
        bus.send(&super::puck::set(to, stat, super::props::stat::READY)?)?;
        sent += 1;
    }
    std::thread::sleep(super::hand::WAKE_TIME);
    for (p, name, value) in sets {
        let to = Address::Node { from: HOST, to: p };
        bus.send(&super::puck::set(to, table.get(name)?, value)?)?;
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
    use handful_core::msg::{HandState, CELLS_PER_PAD};

    fn virtual_hand(h: &HandState) -> (crate::barrett::hand::BusEnd, VirtualPucks) {
        let (host_end, puck_end) = in_process_bus();
        let (s, d) = (Scales::default(), FingerDrive::default());
        let pucks = VirtualPucks::start(puck_end, PuckReadings::of(h, &d, &s), s, d);
        (host_end, pucks)
    }

    fn sent(pucks: &VirtualPucks) -> Vec<(u8, &'static str, i64)> {
        std::thread::sleep(Duration::from_millis(100));
        let got = pucks.commands.lock().unwrap().clone();
        got.iter().map(|c| (c.puck, c.property, c.value)).collect()
    }

    #[test]
    fn commands_reach_the_chosen_pucks() {
        use crate::barrett::puck::{F1, F3};
        let (mut bus, pucks) = virtual_hand(&HandState::default());
        let (s, d) = (Scales::default(), FingerDrive::default());
        let close = HandCommand::Close {
            fingers: finger_pucks("1, 3").unwrap(),
        };
        assert_eq!(command(&mut bus, &close, &s, &d).unwrap(), 4);
        let open = HandCommand::Open {
            fingers: finger_pucks("3").unwrap(),
        };
        command(&mut bus, &open, &s, &d).unwrap();
        assert_eq!(
            sent(&pucks),
            [(F1, "CMD", 18), (F3, "CMD", 18), (F3, "CMD", 20)]
        );
        let e = finger_pucks("1,4").unwrap_err();
        assert!(e.contains("\"4\""), "{e}");
    }

    /// A pre-shape sent as move targets reads back, through the pucks'
    /// encoders, as the angles asked for.
    #[test]
    fn a_preshape_moves_the_hand_to_the_angles_asked() {
        use handful_core::hand::joint;
        let (mut bus, pucks) = virtual_hand(&HandState::default());
        let (s, d) = (Scales::default(), FingerDrive::default());
        let cmd = HandCommand::preshape_deg(40.0, [60.0, 45.0, 90.0]).unwrap();
        assert_eq!(command(&mut bus, &cmd, &s, &d).unwrap(), 8);
        let got = sent(&pucks);
        assert_eq!(got.len(), 4);
        assert!(got.iter().all(|c| c.1 == "M"), "{got:?}");
        let mut host = PuckHost::connect(bus, s, d).unwrap();
        let h = host.read().unwrap();
        let close = |a: f64, deg: f64| (a - deg.to_radians()).abs() < 2e-4;
        assert!(close(h.joints[joint::SPREAD], 40.0), "{:?}", h.joints);
        for (i, o, deg) in [
            (joint::F1_INNER, joint::F1_OUTER, 60.0),
            (joint::F2_INNER, joint::F2_OUTER, 45.0),
            (joint::F3_INNER, joint::F3_OUTER, 90.0),
        ] {
            assert!(close(h.joints[i], deg), "{:?}", h.joints);
            // The clutch engaged: the outer link at a third of the inner.
            assert!(close(h.joints[o], deg / 3.0), "{:?}", h.joints);
        }
    }

    #[test]
    fn a_preshape_out_of_range_is_named() {
        let e = HandCommand::preshape_deg(40.0, [60.0, 150.0, 60.0])
            .unwrap_err()
            .to_string();
        assert!(e.contains("f2_inner") && e.contains("150.00 deg"), "{e}");
        let e = HandCommand::preshape_deg(-5.0, [60.0; 3])
            .unwrap_err()
            .to_string();
        assert!(e.contains("spread"), "{e}");
    }

    /// After a tare the pads read zero at the load they had, and a new
    /// load reads above it.
    #[test]
    fn a_tare_zeroes_the_pads_at_their_load() {
        let mut h = HandState::default();
        h.tactile.palm = [0.5; CELLS_PER_PAD];
        h.tactile.f2[3] = 1.0;
        let (bus, pucks) = virtual_hand(&h);
        let (s, d) = (Scales::default(), FingerDrive::default());
        let mut host = PuckHost::connect(bus, s, d).unwrap();
        assert_eq!(host.read().unwrap().tactile.palm, [0.5; CELLS_PER_PAD]);
        let mut bus = host.into_bus();
        command(&mut bus, &HandCommand::Tare, &s, &d).unwrap();
        assert_eq!(sent(&pucks).len(), 4);
        let mut host = PuckHost::connect(bus, s, d).unwrap();
        let r = host.read().unwrap();
        assert_eq!(r.tactile.palm, [0.0; CELLS_PER_PAD]);
        assert_eq!(r.tactile.f2[3], 0.0);
        h.tactile.palm[0] = 2.0;
        pucks.update(PuckReadings::of(&h, &d, &s));
        assert_eq!(host.read().unwrap().tactile.palm[0], 1.5);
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
        let (s, d) = (Scales::default(), FingerDrive::default());
        let _pucks = VirtualPucks::start(puck_end, PuckReadings::of(&h, &d, &s), s, d);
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
