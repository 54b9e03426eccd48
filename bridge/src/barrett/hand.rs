//! The hand over the puck protocol: encoder and sensor scales, the pucks
//! the simulator answers as (virtual pucks on an in-process CAN bus: these
//! machines have no CAN hardware and no vcan), and the host's poll that
//! turns puck replies into HandState with the coupling and breakaway maths
//! of the hand model.

use std::sync::mpsc::{channel, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime};

use handful_core::hand::{joint, FingerDrive};
use handful_core::msg::{HandState, CELLS_PER_PAD};

use super::props::{tact, PropError, PropertyTable};
use super::puck::{
    self, decode, Address, Frame, Message, PuckError, TactileAssembler, HAND_GROUP, HAND_PUCKS,
    HOST, TACTILE_SCALE,
};

/// Counts per radian and strain-gauge scale: the values a calibration
/// fixes, defaults from the facts file.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scales {
    /// Motor encoder (P) counts per radian of the motor: 195,000 counts
    /// for 140 deg of the inner link at 125:1.
    pub motor_counts_per_rad: f64,
    /// Inner-link secondary encoder (JP) counts per radian of the link
    /// (a 4096-count encoder at 50:1).
    pub joint_counts_per_rad: f64,
    /// Spread puck P counts per radian of spread: 36,000 for 180 deg.
    pub spread_counts_per_rad: f64,
    /// Strain-gauge (SG) counts per N m about the outer joint, and the
    /// counts at zero torque (a per-hand calibration).
    pub strain_counts_per_nm: f64,
    pub strain_offset: f64,
}

/// A hand's strain-gauge calibration unless told otherwise: counts per
/// N m and counts at zero torque.
pub const DEFAULT_STRAIN_COUNTS_PER_NM: f64 = 2000.0;
pub const DEFAULT_STRAIN_OFFSET: f64 = 2048.0;

impl Default for Scales {
    fn default() -> Self {
        Scales {
            motor_counts_per_rad: 195_000.0 / (140f64.to_radians() * 125.0),
            joint_counts_per_rad: 4096.0 * 50.0 / std::f64::consts::TAU,
            spread_counts_per_rad: 36_000.0 / std::f64::consts::PI,
            strain_counts_per_nm: DEFAULT_STRAIN_COUNTS_PER_NM,
            strain_offset: DEFAULT_STRAIN_OFFSET,
        }
    }
}

/// A CAN bus as the bridge sees it.
pub trait CanBus: Send {
    fn send(&mut self, f: &Frame) -> std::io::Result<()>;
    /// The next frame, or None after `timeout`.
    fn recv(&mut self, timeout: Duration) -> std::io::Result<Option<Frame>>;
}

impl CanBus for Box<dyn CanBus> {
    fn send(&mut self, f: &Frame) -> std::io::Result<()> {
        (**self).send(f)
    }
    fn recv(&mut self, timeout: Duration) -> std::io::Result<Option<Frame>> {
        (**self).recv(timeout)
    }
}

/// One end of an in-process CAN bus with two ends.
pub struct BusEnd {
    tx: Sender<Frame>,
    rx: Receiver<Frame>,
}

/// A bus with two ends: the host's and the pucks'.
pub fn in_process_bus() -> (BusEnd, BusEnd) {
    let (a_tx, a_rx) = channel();
    let (b_tx, b_rx) = channel();
    (BusEnd { tx: a_tx, rx: b_rx }, BusEnd { tx: b_tx, rx: a_rx })
}

impl CanBus for BusEnd {
    fn send(&mut self, f: &Frame) -> std::io::Result<()> {
        self.tx
            .send(*f)
            .map_err(|_| std::io::Error::new(std::io::ErrorKind::BrokenPipe, "the bus is gone"))
    }

    fn recv(&mut self, timeout: Duration) -> std::io::Result<Option<Frame>> {
        match self.rx.recv_timeout(timeout) {
            Ok(f) => Ok(Some(f)),
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => Err(std::io::Error::new(
                std::io::ErrorKind::BrokenPipe,
                "the bus is gone",
            )),
        }
    }
}

/// Raw readings of one hand state, as the pucks hold them.
#[derive(Clone, Debug, PartialEq)]
pub struct PuckReadings {
    /// P and JP of F1, F2, F3, and P of the spread.
    pub motor: [i32; 3],
    pub joint: [i32; 3],
    pub spread: i32,
    pub strain: [i32; 3],
    /// Raw 12-bit cells: F1, F2, F3, palm.
    pub tactile: [[u16; CELLS_PER_PAD]; 4],
}

fn cells(values: &[f64; CELLS_PER_PAD]) -> [u16; CELLS_PER_PAD] {
    values.map(|v| (v * TACTILE_SCALE).round().clamp(0.0, 4095.0) as u16)
}

impl PuckReadings {
    /// What the pucks of a hand in state `h` report.
    pub fn of(h: &HandState, drive: &FingerDrive, s: &Scales) -> PuckReadings {
        let finger = |i: usize, o: usize| {
            let (inner, outer) = (h.joints[i], h.joints[o]);
            let motor = (outer + inner) / (1.0 / drive.inner_ratio + 1.0 / drive.outer_ratio);
            (
                (motor * s.motor_counts_per_rad).round() as i32,
                (inner * s.joint_counts_per_rad).round() as i32,
            )
        };
        let f = [
            finger(joint::F1_INNER, joint::F1_OUTER),
            finger(joint::F2_INNER, joint::F2_OUTER),
            finger(joint::F3_INNER, joint::F3_OUTER),
        ];
        PuckReadings {
            motor: f.map(|x| x.0),
            joint: f.map(|x| x.1),
            spread: (h.joints[joint::SPREAD] * s.spread_counts_per_rad).round() as i32,
            strain: h
                .strain
                .map(|t| (t * s.strain_counts_per_nm + s.strain_offset).round() as i32),
            tactile: [
                cells(&h.tactile.f1),
                cells(&h.tactile.f2),
                cells(&h.tactile.f3),
                cells(&h.tactile.palm),
            ],
        }
    }

    /// The hand state these readings give (the bridge's maths): the inner
    /// link from its own encoder, the outer from motor and inner.
    pub fn hand_state(
        &self,
        drive: &FingerDrive,
        s: &Scales,
        stamp_ns: u64,
        seq: u64,
    ) -> HandState {
        let mut h = HandState {
            stamp_ns,
            seq,
            ..HandState::default()
        };
        h.joints[joint::SPREAD] = self.spread as f64 / s.spread_counts_per_rad;
        for (k, (i, o)) in [
            (joint::F1_INNER, joint::F1_OUTER),
            (joint::F2_INNER, joint::F2_OUTER),
            (joint::F3_INNER, joint::F3_OUTER),
        ]
        .into_iter()
        .enumerate()
        {
            let inner = self.joint[k] as f64 / s.joint_counts_per_rad;
            let motor = self.motor[k] as f64 / s.motor_counts_per_rad;
            h.joints[i] = inner;
            h.joints[o] = drive.outer_from_encoders(motor, inner);
        }
        h.strain = self
            .strain
            .map(|c| (c as f64 - s.strain_offset) / s.strain_counts_per_nm);
        let pad = |c: &[u16; CELLS_PER_PAD]| c.map(|v| v as f64 / TACTILE_SCALE);
        h.tactile.f1 = pad(&self.tactile[0]);
        h.tactile.f2 = pad(&self.tactile[1]);
        h.tactile.f3 = pad(&self.tactile[2]);
        h.tactile.palm = pad(&self.tactile[3]);
        h
    }
}

/// The firmware version the virtual pucks report.
pub const VIRTUAL_FIRMWARE: i32 = 180;

/// A set of a motion or tare property that a virtual puck received.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PuckCommand {
    pub puck: u8,
    pub property: &'static str,
    pub value: i64,
}

/// The pucks of a hand whose state a source keeps up to date, answering
/// the host on their end of the bus (a thread) as the real pucks do: VERS,
/// P (the packed P/JP reply on the position group), SG, TACT (a set to FULL
/// answered with the five tactile frames of each puck's pad, less the
/// cells held at the last TARE). The palm pad's frames come from the spread
/// puck. M (move) puts the puck at the target at once; CMD is recorded,
/// not acted on: a source that moves the hand (the simulator) replaces the
/// state on its next update.
pub struct VirtualPucks {
    state: Arc<Mutex<PuckReadings>>,
    /// CMD, M and TACT TARE sets received, in order.
    pub commands: Arc<Mutex<Vec<PuckCommand>>>,
}

impl VirtualPucks {
    pub fn start(
        bus: impl CanBus + 'static,
        first: PuckReadings,
        scales: Scales,
        drive: FingerDrive,
    ) -> VirtualPucks {
        let pucks = VirtualPucks {
            state: Arc::new(Mutex::new(first)),
            commands: Arc::new(Mutex::new(Vec::new())),
        };
        pucks.answer_on(bus, scales, drive);
        pucks
    }

    /// Answers on one more bus end (another host's connection), from the
    /// same readings, recording into the same commands.
    pub fn answer_on(&self, mut bus: impl CanBus + 'static, scales: Scales, drive: FingerDrive) {
        let (st, cmds) = (self.state.clone(), self.commands.clone());
        let table = &super::props::MOTOR_FW_145;
        std::thread::spawn(move || {
            let id = |n: &str| table.get(n).map(|p| p.id()).unwrap_or(0xFF);
            let (vers, p, sg, tact_id, cmd, stat, mv) = (
                id("VERS"),
                id("P"),
                id("SG"),
                id("TACT"),
                id("CMD"),
                id("STAT"),
                id("M"),
            );
            // Pucks come up in reset and answer nothing until woken.
            let mut awake = [false; 4];
            let mut tare = [[0u16; CELLS_PER_PAD]; 4];
            loop {
                let f = match bus.recv(Duration::from_millis(200)) {
                    Ok(Some(f)) => f,
                    Ok(None) => continue,
                    Err(_) => return,
                };
                let targets: Vec<u8> = match Address::of(f.id) {
                    Address::Node { to, .. } => vec![to],
                    Address::Group {
                        group: HAND_GROUP, ..
                    } => HAND_PUCKS.to_vec(),
                    Address::Group { .. } => continue,
                };
                let Ok(msg) = decode(&f) else { continue };
                for puck in targets {
                    let k = HAND_PUCKS.iter().position(|&x| x == puck);
                    let Some(k) = k else { continue };
                    if let Message::Set { property, value } = &msg {
                        if *property == stat {
                            awake[k] = *value == super::props::stat::READY as i64;
                            continue;
                        }
                    }
                    if !awake[k] {
                        continue;
                    }
                    let record = |property: &'static str, value: i64| {
                        cmds.lock()
                            .unwrap_or_else(|e| e.into_inner())
                            .push(PuckCommand {
                                puck,
                                property,
                                value,
                            })
                    };
                    let s = st.lock().unwrap_or_else(|e| e.into_inner()).clone();
                    let replies: Vec<Frame> = match &msg {
                        Message::Get { property } if *property == vers => {
                            puck::answer(puck, table.get("VERS").unwrap(), VIRTUAL_FIRMWARE)
                                .into_iter()
                                .collect()
                        }
                        Message::Get { property } if *property == p => {
                            let (m, j) = if k < 3 {
                                (s.motor[k], s.joint[k])
                            } else {
                                (s.spread, s.spread)
                            };
                            puck::position(puck, m, j).into_iter().collect()
                        }
                        Message::Get { property } if *property == sg && k < 3 => {
                            puck::answer(puck, table.get("SG").unwrap(), s.strain[k])
                                .into_iter()
                                .collect()
                        }
                        Message::Set { property, value } if *property == tact_id => {
                            if *value == tact::FULL as i64 {
                                let mut cells = s.tactile[k];
                                for (c, t) in cells.iter_mut().zip(&tare[k]) {
                                    *c = c.saturating_sub(*t);
                                }
                                puck::tactile_frames(puck, &cells).unwrap_or_default()
                            } else {
                                if *value == tact::TARE as i64 {
                                    tare[k] = s.tactile[k];
                                    record("TACT", *value);
                                }
                                Vec::new()
                            }
                        }
                        Message::Set { property, value } if *property == mv => {
                            record("M", *value);
                            let mut now = st.lock().unwrap_or_else(|e| e.into_inner());
                            let target = (*value).clamp(i32::MIN as i64, i32::MAX as i64) as i32;
                            if k < 3 {
                                // A free move: the clutch engaged, the
                                // inner link at motor / inner_ratio.
                                let inner =
                                    target as f64 / scales.motor_counts_per_rad / drive.inner_ratio;
                                now.motor[k] = target;
                                now.joint[k] = (inner * scales.joint_counts_per_rad).round() as i32;
                            } else {
                                now.spread = target;
                            }
                            Vec::new()
                        }
                        Message::Set { property, value } if *property == cmd => {
                            record("CMD", *value);
                            Vec::new()
                        }
                        _ => Vec::new(),
                    };
                    for r in replies {
                        if bus.send(&r).is_err() {
                            return;
                        }
                    }
                }
            }
        });
    }

    /// Takes the commands received since the last call.
    pub fn take_commands(&self) -> Vec<PuckCommand> {
        std::mem::take(&mut *self.commands.lock().unwrap_or_else(|e| e.into_inner()))
    }

    /// The hand state the pucks report from now on.
    pub fn update(&self, r: PuckReadings) {
        *self.state.lock().unwrap_or_else(|e| e.into_inner()) = r;
    }
}

#[derive(Debug, thiserror::Error)]
pub enum HandBusError {
    #[error("CAN: {0}")]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Puck(#[from] PuckError),
    #[error(transparent)]
    Props(#[from] PropError),
    #[error(
        "puck {puck} did not answer {what} within {ms} ms (is the hand powered and the bus up?)"
    )]
    Silent {
        puck: u8,
        what: &'static str,
        ms: u64,
    },
}

/// How long pucks take to wake.
pub const WAKE_TIME: Duration = Duration::from_millis(300);

/// The host side: wakes the pucks, then asks every puck once per
/// [`PuckHost::read`].
pub struct PuckHost<B: CanBus> {
    bus: B,
    table: &'static PropertyTable,
    pub scales: Scales,
    pub drive: FingerDrive,
    pub timeout: Duration,
    seq: u64,
}

impl<B: CanBus> PuckHost<B> {
    /// Asks each puck its firmware version and takes the matching table.
    pub fn connect(mut bus: B, scales: Scales, drive: FingerDrive) -> Result<Self, HandBusError> {
        let timeout = Duration::from_millis(100);
        let probe = &super::props::MOTOR_FW_145;
        let vers = probe.get("VERS")?;
        // Wake every puck (STAT and its values are the same in every
        // firmware) and give them a moment to come up.
        let stat = probe.get("STAT")?;
        for &p in &HAND_PUCKS {
            bus.send(&puck::set(
                Address::Node { from: HOST, to: p },
                stat,
                super::props::stat::READY,
            )?)?;
        }
        std::thread::sleep(WAKE_TIME);
        let mut version = None;
        for &p in &HAND_PUCKS {
            bus.send(&puck::get(p, vers)?)?;
            let v = loop {
                match bus.recv(timeout)? {
                    Some(f) => {
                        if let (
                            Address::Node { from, to: HOST },
                            Ok(Message::Set { property, value }),
                        ) = (Address::of(f.id), decode(&f))
                        {
                            if from == p && property == vers.id() {
                                break value;
                            }
                        }
                    }
                    None => {
                        return Err(HandBusError::Silent {
                            puck: p,
                            what: "VERS",
                            ms: timeout.as_millis() as u64,
                        })
                    }
                }
            };
            version = Some(version.map_or(v, |w: i64| w.min(v)));
        }
        let table = PropertyTable::for_firmware(version.unwrap_or(0).max(0) as u32)?;
        Ok(PuckHost {
            bus,
            table,
            scales,
            drive,
            timeout,
            seq: 0,
        })
    }

    /// The bus back, e.g. to send a command between readings.
    pub fn into_bus(self) -> B {
        self.bus
    }

    /// One full reading of the hand: positions, strain, tactile.
    pub fn read(&mut self) -> Result<HandState, HandBusError> {
        let p = self.table.get("P")?;
        let sg = self.table.get("SG")?;
        let tact_p = self.table.get("TACT")?;
        let mut r = PuckReadings {
            motor: [0; 3],
            joint: [0; 3],
            spread: 0,
            strain: [0; 3],
            tactile: [[0; CELLS_PER_PAD]; 4],
        };
        for (k, &puck_id) in HAND_PUCKS.iter().enumerate() {
            self.bus.send(&puck::get(puck_id, p)?)?;
            let m = self.wait(puck_id, "P", |m| matches!(m, Message::Position { .. }))?;
            if let Message::Position { motor, joint } = m {
                if k < 3 {
                    r.motor[k] = motor;
                    r.joint[k] = joint;
                } else {
                    r.spread = motor;
                }
            }
            if k < 3 {
                self.bus.send(&puck::get(puck_id, sg)?)?;
                let sgid = sg.id();
                let m = self.wait(
                    puck_id,
                    "SG",
                    |m| matches!(m, Message::Set { property, .. } if *property == sgid),
                )?;
                if let Message::Set { value, .. } = m {
                    r.strain[k] = value as i32;
                }
            }
        }
        // One set of TACT to the hand group: every puck answers its pad.
        self.bus.send(&puck::set(
            Address::Group {
                from: HOST,
                group: HAND_GROUP,
            },
            tact_p,
            tact::FULL,
        )?)?;
        let mut pads: [TactileAssembler; 4] = Default::default();
        let mut done = [false; 4];
        while !done.iter().all(|d| *d) {
            let Some(f) = self.bus.recv(self.timeout)? else {
                let missing = HAND_PUCKS[done.iter().position(|d| !d).unwrap_or(0)];
                return Err(HandBusError::Silent {
                    puck: missing,
                    what: "TACT",
                    ms: self.timeout.as_millis() as u64,
                });
            };
            let Address::Group { from, .. } = Address::of(f.id) else {
                continue;
            };
            let Some(k) = HAND_PUCKS.iter().position(|&x| x == from) else {
                continue;
            };
            if let Ok(Message::Tactile { seq, cells }) = decode(&f) {
                if let Some(all) = pads[k].push(seq, &cells) {
                    r.tactile[k] = all;
                    done[k] = true;
                }
            }
        }
        let stamp = SystemTime::now()
            .duration_since(SystemTime::UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0);
        let h = r.hand_state(&self.drive, &self.scales, stamp, self.seq);
        self.seq += 1;
        Ok(h)
    }

    fn wait(
        &mut self,
        puck_id: u8,
        what: &'static str,
        want: impl Fn(&Message) -> bool,
    ) -> Result<Message, HandBusError> {
        loop {
            let Some(f) = self.bus.recv(self.timeout)? else {
                return Err(HandBusError::Silent {
                    puck: puck_id,
                    what,
                    ms: self.timeout.as_millis() as u64,
                });
            };
            let from = match Address::of(f.id) {
                Address::Node { from, .. } | Address::Group { from, .. } => from,
            };
            if from != puck_id {
                continue;
            }
            if let Ok(m) = decode(&f) {
                if want(&m) {
                    return Ok(m);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> HandState {
        let mut h = HandState {
            joints: [0.6, 1.2, 0.45, 1.0, 0.5, 0.9, 0.7],
            strain: [0.12, -0.3, 0.05],
            ..HandState::default()
        };
        for i in 0..CELLS_PER_PAD {
            h.tactile.f1[i] = i as f64 * 0.1;
            h.tactile.palm[i] = 3.0 - i as f64 * 0.05;
        }
        h.tactile.f3[5] = 20.0; // beyond the 12-bit range: clipped
        h
    }

    #[test]
    fn readings_invert_to_the_hand_state_within_a_count() {
        let (drive, s) = (FingerDrive::default(), Scales::default());
        let h = sample();
        let back = PuckReadings::of(&h, &drive, &s).hand_state(&drive, &s, 0, 0);
        for j in 0..7 {
            assert!(
                (back.joints[j] - h.joints[j]).abs() < 2e-4,
                "joint {j}: {} vs {}",
                back.joints[j],
                h.joints[j]
            );
        }
        for k in 0..3 {
            assert!((back.strain[k] - h.strain[k]).abs() <= 0.5 / s.strain_counts_per_nm + 1e-12);
        }
        assert!((back.tactile.f1[7] - 0.7).abs() <= 0.5 / 256.0);
        assert_eq!(back.tactile.f3[5], 4095.0 / 256.0);
    }

    #[test]
    fn the_host_reads_the_virtual_pucks_over_the_bus() {
        let (drive, s) = (FingerDrive::default(), Scales::default());
        let (host_end, puck_end) = in_process_bus();
        let h = sample();
        let pucks = VirtualPucks::start(puck_end, PuckReadings::of(&h, &drive, &s), s, drive);
        let mut host = PuckHost::connect(host_end, s, drive).unwrap();
        let expect = PuckReadings::of(&h, &drive, &s).hand_state(&drive, &s, 0, 0);
        for n in 0..3 {
            let got = host.read().unwrap();
            assert_eq!(got.seq, n);
            assert_eq!(got.joints, expect.joints);
            assert_eq!(got.strain, expect.strain);
            assert_eq!(got.tactile, expect.tactile);
        }
        // A new state is what the next read reports.
        let mut h2 = h;
        h2.joints[joint::F2_INNER] = 1.4;
        pucks.update(PuckReadings::of(&h2, &drive, &s));
        let got = host.read().unwrap();
        assert!((got.joints[joint::F2_INNER] - 1.4).abs() < 1e-4);
    }

    /// A simulated trial's hand states, read through the virtual pucks,
    /// come back as the sim published them, to the encoders' resolution.
    #[test]
    fn the_sim_hand_through_the_pucks_is_the_sim_hand() {
        use crate::sim::report::{run_trial, TrialRequest};
        use handful_core::sink::CollectSink;
        let mut sink = CollectSink::default();
        run_trial(
            &TrialRequest {
                kind: handful_core::msg::ObjectKind::Ball,
                count: 150,
                seed: 3,
                spread_deg: 40.0,
                fingers_deg: [60.0; 3],
                offset: [0.0; 2],
                yaw_deg: 0.0,
                depth: None,
                profile: "ideal".into(),
                pile: None,
                config: crate::sim::SimConfig::default(),
            },
            &mut sink,
        )
        .unwrap();
        assert!(sink.hands.len() > 100);
        let (drive, s) = (FingerDrive::default(), Scales::default());
        let (host_end, puck_end) = in_process_bus();
        let pucks = VirtualPucks::start(
            puck_end,
            PuckReadings::of(&sink.hands[0], &drive, &s),
            s,
            drive,
        );
        let mut host = PuckHost::connect(host_end, s, drive).unwrap();
        let mut touched = 0;
        for h in sink.hands.iter().step_by(7) {
            pucks.update(PuckReadings::of(h, &drive, &s));
            let got = host.read().unwrap();
            for j in 0..7 {
                assert!((got.joints[j] - h.joints[j]).abs() < 2e-4, "joint {j}");
            }
            for k in 0..3 {
                assert!(
                    (got.strain[k] - h.strain[k]).abs() <= 0.5 / s.strain_counts_per_nm + 1e-12
                );
            }
            let pads = |x: &HandState| [x.tactile.palm, x.tactile.f1, x.tactile.f2, x.tactile.f3];
            for (a, b) in pads(&got).iter().zip(pads(h).iter()) {
                for (x, y) in a.iter().zip(b) {
                    assert!((x - y.min(4095.0 / 256.0)).abs() <= 0.5 / 256.0 + 1e-12);
                    touched += (*y > 0.0) as usize;
                }
            }
        }
        assert!(touched > 0, "the trial touched nothing: a weak test");
    }

    #[test]
    fn pucks_answer_only_once_woken() {
        let (drive, s) = (FingerDrive::default(), Scales::default());
        let (mut host_end, puck_end) = in_process_bus();
        let _pucks =
            VirtualPucks::start(puck_end, PuckReadings::of(&sample(), &drive, &s), s, drive);
        let vers = crate::barrett::props::MOTOR_FW_145.get("VERS").unwrap();
        host_end.send(&puck::get(puck::F1, vers).unwrap()).unwrap();
        assert_eq!(host_end.recv(Duration::from_millis(150)).unwrap(), None);
        // connect wakes them first.
        assert!(PuckHost::connect(host_end, s, drive).is_ok());
    }

    #[test]
    fn a_silent_hand_is_named() {
        let (host_end, _puck_end) = in_process_bus();
        let e = PuckHost::connect(host_end, Scales::default(), FingerDrive::default())
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("puck 11 did not answer VERS"), "{e}");
    }
}
