//! The simulated work cell driven from outside, as the real arm and hand
//! are: nothing moves unless a command says so, and the physics answers.
//!
//! - The arm runs URScript motions ([`crate::ur::script::Motion`]): a
//!   `movej` linear in joint space, its leading joint under the motion's
//!   speed and acceleration; a `movel` on a straight line of the TCP
//!   (position and orientation interpolated together) under its speed and
//!   acceleration; both with a trapezoidal speed profile; a `stopj` or
//!   `stopl` decelerates the motion under way along its path. A program
//!   replaces the one running, whose motion first brakes to a stop at its
//!   own acceleration (the controller's behaviour when a new program
//!   arrives). A pose the arm cannot reach on a `movel` ends the program
//!   with the arm where it was ([`SimCell::fault`]).
//! - The hand runs its pucks' commands ([`HandOrder`]): CMD CLOSE closes a
//!   finger through its worm drive and clutch until it stalls, CMD OPEN
//!   opens it to its open stops at the motors' speed, M on a finger puck
//!   drives its inner link (the outer link coupled) to a target at the
//!   motors' speed, opening or closing, stopping where it meets its torque
//!   limit; M on the spread puck moves the spread as a free move, taken at
//!   once (the simulated spread is not driven) and refused while anything
//!   touches the hand.
//!
//! The pile is dropped once, from the seed; what the hand lets go falls
//! back into the bin and stays there for the next grasp, as on a real
//! bench. Objects far from the hand that have come to rest are frozen and
//! thawed again when the hand comes near ([`crate::sim::config`]'s freeze
//! radius), which is what keeps a cell with a full pile at real time.

use std::collections::VecDeque;

use nalgebra::Isometry3;

use handful_core::arm::{iso_to_pose, pose_to_iso};
use handful_core::msg::{ArmState, HandState, CELLS_PER_PAD, HAND_JOINTS};
use handful_core::sink::MessageSink;
use rapier3d::prelude::RigidBodyType;

use super::hand::{preshape, Readout, SimHand};
use super::sensors::{SensorModel, SensorProfile};
use super::trial::{held_objects, pad_areas, scene_of};
use super::{SimConfig, SimError, SimWorld, Simulator};
use crate::ur::script::Motion;

/// How fast an object may still move and count as at rest for freezing,
/// m/s.
const REST_SPEED: f64 = 0.01;
/// Steps between two updates of which objects are frozen.
const FREEZE_EVERY: u64 = 25;
/// The force at the TCP beyond which the cell's controller makes a
/// protective stop, N. The e-Series sets its tool force limit from the
/// installation's risk assessment; this is the cell's, an assumed value.
pub const PROTECTIVE_STOP_FORCE: f64 = 150.0;
/// Over how long the force is averaged for that limit, s: UR gives 250 ms
/// as the worst-case detection time of its TCP force limit, so a contact
/// spike of a step or two does not stop the arm, a sustained push does.
pub const FORCE_DETECTION_TIME: f64 = 0.25;

/// A command a puck received, in the hand's terms.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum HandOrder {
    /// Close finger 0, 1 or 2 (F1, F2, F3) until it stalls.
    Close(usize),
    /// Open finger 0, 1 or 2 to its open stops.
    Open(usize),
    /// Move finger 0, 1 or 2's inner link to this angle, rad (the outer
    /// link coupled to it), driven at the motors' speed.
    Inner(usize, f64),
    /// Move the spread to this angle, rad, as a free move.
    Spread(f64),
}

/// The path a motion follows, and how far along it the arm is.
#[derive(Clone, Debug)]
struct Path {
    kind: PathKind,
    /// Path length: the leading joint's travel (rad) or the TCP's (m; the
    /// rotation angle in rad for a pure turn).
    length: f64,
    v: f64,
    a: f64,
    s: f64,
    speed: f64,
    /// Deceleration of a stop under way.
    braking: Option<f64>,
}

#[derive(Clone, Debug)]
enum PathKind {
    Joint {
        from: [f64; 6],
        to: [f64; 6],
    },
    Line {
        from: Isometry3<f64>,
        to: Isometry3<f64>,
    },
}

impl Path {
    /// Moves on by `dt`; true once the path is done (the end reached, or
    /// a stop come to rest).
    fn advance(&mut self, dt: f64) -> bool {
        match self.braking {
            Some(a) => self.speed = (self.speed - a * dt).max(0.0),
            None => {
                let left = (self.length - self.s).max(0.0);
                let brake = (2.0 * self.a * left).sqrt();
                self.speed = (self.speed + self.a * dt).min(self.v).min(brake);
            }
        }
        self.s = (self.s + self.speed * dt).min(self.length);
        // The braking law approaches the end ever slower: within what one
        // step at full deceleration covers, the motion has arrived.
        let arrived = self.length - self.s <= self.a * dt * dt;
        if arrived && self.braking.is_none() {
            self.s = self.length;
        }
        arrived || (self.braking.is_some() && self.speed == 0.0)
    }

    fn fraction(&self) -> f64 {
        if self.length > 0.0 {
            self.s / self.length
        } else {
            1.0
        }
    }
}

/// The cell: the world, the hand on the arm, and the motion under way.
pub struct SimCell {
    sim: Simulator,
    world: SimWorld,
    hand: Option<SimHand>,
    sensors: SensorModel,
    areas: [[f64; CELLS_PER_PAD]; 4],
    q: [f64; 6],
    path: Option<Path>,
    program: VecDeque<Motion>,
    /// A program waiting for the motion under way to brake.
    next: Option<Vec<Motion>>,
    fault: Option<String>,
    /// A protective stop holds the arm until the next program.
    protective_stop: bool,
    /// The TCP force of the last [`FORCE_DETECTION_TIME`] of steps.
    forces: VecDeque<f64>,
    readout: Readout,
    step: u64,
    epoch_ns: u64,
    seqs: [u64; 3],
}

impl SimCell {
    /// A cell with the pile of `config` dropped from `seed`, the arm at
    /// its home joints and the hand open (spread 0) on it; simulated time
    /// zero is `epoch_ns`.
    pub fn new(
        config: SimConfig,
        profile: SensorProfile,
        seed: u64,
        epoch_ns: u64,
    ) -> Result<SimCell, SimError> {
        config.validate()?;
        let sim = Simulator::new(config);
        let cfg = &sim.config;
        let (mut world, _) = SimWorld::drop_pile(cfg.bin, cfg.pile, cfg.physics, seed)?;
        let q = cfg.arm_home;
        let pose = sim.arm.forward(&q).hand;
        let joints = preshape(&sim.hand, 0.0, [0.0; 3]);
        let hand = SimHand::new(&mut world, sim.hand.clone(), cfg.drive, pose, joints);
        let areas = pad_areas(&sim.hand);
        let mut cell = SimCell {
            sensors: SensorModel::new(profile, seed),
            sim,
            world,
            hand: Some(hand),
            areas,
            q,
            path: None,
            program: VecDeque::new(),
            next: None,
            fault: None,
            protective_stop: false,
            forces: VecDeque::new(),
            readout: Readout::default(),
            step: 0,
            epoch_ns,
            seqs: [0; 3],
        };
        cell.refreeze();
        Ok(cell)
    }

    pub fn simulator(&self) -> &Simulator {
        &self.sim
    }

    fn hand(&self) -> &SimHand {
        self.hand.as_ref().expect("the cell always has its hand")
    }

    fn hand_mut(&mut self) -> &mut SimHand {
        self.hand.as_mut().expect("the cell always has its hand")
    }

    /// The arm's joints now, rad.
    pub fn q(&self) -> [f64; 6] {
        self.q
    }

    /// The hand's joints as of the last step (true angles), rad.
    pub fn joints(&self) -> [f64; HAND_JOINTS] {
        self.hand().joints
    }

    /// Simulated seconds since the cell started.
    pub fn time(&self) -> f64 {
        self.step as f64 * self.sim.config.physics.dt
    }

    /// Whether a motion is under way or waiting.
    pub fn moving(&self) -> bool {
        self.path.is_some() || !self.program.is_empty() || self.next.is_some()
    }

    /// Whether the arm is in a protective stop: the force at the TCP went
    /// over [`PROTECTIVE_STOP_FORCE`] and the arm stopped where it was.
    pub fn protective_stop(&self) -> bool {
        self.protective_stop
    }

    /// Why the last program ended early, if it did.
    pub fn fault(&self) -> Option<&str> {
        self.fault.as_deref()
    }

    /// Objects the hand supports now (pile indices).
    pub fn held(&self) -> Vec<usize> {
        held_objects(&self.world, &self.readout.touching)
    }

    /// Runs `motions` as a new program: the one running stops (its
    /// motion under way brakes at its own acceleration first).
    pub fn run_program(&mut self, motions: Vec<Motion>) {
        self.fault = None;
        // Sending a program unlocks a protective stop here (a real
        // controller needs the pendant or its dashboard server), and the
        // force limit watches afresh.
        if self.protective_stop {
            self.forces.clear();
        }
        self.protective_stop = false;
        self.program.clear();
        match &mut self.path {
            Some(p) => {
                p.braking.get_or_insert(p.a);
                self.next = Some(motions);
            }
            None => self.program = motions.into(),
        }
    }

    /// Takes a command the hand's pucks received. A move of the spread
    /// while anything touches the hand, or a target out of range, is
    /// refused, naming why.
    pub fn hand_order(&mut self, order: HandOrder) -> Result<(), String> {
        let one = |f: usize| {
            let mut on = [false; 3];
            on[f.min(2)] = true;
            on
        };
        match order {
            HandOrder::Close(f) => self.hand_mut().close_fingers(one(f)),
            HandOrder::Open(f) => self.hand_mut().open_fingers(one(f)),
            HandOrder::Inner(f, a) => {
                if !self.sim.hand.limits.inner.contains(a) {
                    return Err(format!("{order:?}: outside the hand's joint ranges"));
                }
                let mut inner = [None; 3];
                inner[f.min(2)] = Some(a);
                self.hand_mut().move_fingers(inner);
            }
            HandOrder::Spread(a) => {
                let lim = self.sim.hand.limits;
                if !lim.spread.contains(a) {
                    return Err(format!("{order:?}: outside the hand's joint ranges"));
                }
                let spread = handful_core::hand::joint::SPREAD;
                // Already there: nothing to move.
                if (self.hand().joints[spread] - a).abs() < 1e-4 {
                    return Ok(());
                }
                if !self.readout.touching.is_empty() {
                    return Err(format!(
                        "{order:?}: the hand touches {} objects; the spread moves only in free air here",
                        self.readout.touching.len()
                    ));
                }
                // The links not moved stay where they are, on the right
                // side of their stops (a link resting on one reads a
                // hair beyond it).
                let mut joints: [f64; HAND_JOINTS] =
                    std::array::from_fn(|k| lim.of(k).clamp(self.hand().joints[k]));
                joints[spread] = a;
                let pose = self.hand().pose;
                let old = self.hand.take().expect("the cell always has its hand");
                old.remove(&mut self.world);
                let hand = SimHand::new(
                    &mut self.world,
                    self.sim.hand.clone(),
                    self.sim.config.drive,
                    pose,
                    joints,
                );
                self.hand = Some(hand);
            }
        }
        Ok(())
    }

    /// Starts the program's next motion, if no path is under way.
    fn start_next(&mut self) {
        if self.path.is_some() || self.protective_stop {
            return;
        }
        if let Some(next) = self.next.take() {
            self.program = next.into();
        }
        while let Some(m) = self.program.pop_front() {
            let path = match m {
                Motion::MoveJ { q, a, v } => {
                    let length = (0..6).map(|i| (q[i] - self.q[i]).abs()).fold(0.0, f64::max);
                    Path {
                        kind: PathKind::Joint {
                            from: self.q,
                            to: q,
                        },
                        length,
                        v,
                        a,
                        s: 0.0,
                        speed: 0.0,
                        braking: None,
                    }
                }
                Motion::MoveL { pose, a, v } => {
                    let from = self.sim.arm.forward(&self.q).tcp;
                    let to = pose_to_iso(&pose);
                    let dist = (to.translation.vector - from.translation.vector).norm();
                    let turn = from.rotation.angle_to(&to.rotation);
                    Path {
                        kind: PathKind::Line { from, to },
                        length: if dist > 1e-9 { dist } else { turn },
                        v,
                        a,
                        s: 0.0,
                        speed: 0.0,
                        braking: None,
                    }
                }
                // Nothing is moving: a stop has nothing to stop.
                Motion::StopJ { .. } | Motion::StopL { .. } => continue,
            };
            self.path = Some(path);
            return;
        }
    }

    /// Where the arm is at the path's point now.
    fn q_on(&self, path: &Path) -> Result<[f64; 6], String> {
        let f = path.fraction();
        match &path.kind {
            PathKind::Joint { from, to } => {
                Ok(std::array::from_fn(|i| from[i] + (to[i] - from[i]) * f))
            }
            PathKind::Line { from, to } => {
                let tcp = from.lerp_slerp(to, f);
                self.sim
                    .arm
                    .inverse_nearest(&tcp, &self.q)
                    .map_err(|e| format!("movel to {:?}: {e}", iso_to_pose(to)))
            }
        }
    }

    /// Freezes resting objects far from the hand, thaws those near it.
    fn refreeze(&mut self) {
        let p = self.hand().pose.translation.vector;
        let r = self.sim.config.physics.freeze_radius;
        for o in &self.world.objects {
            let b = &mut self.world.world.bodies[o.body];
            let t = b.translation();
            let d = ((t.x as f64 - p.x).powi(2) + (t.y as f64 - p.y).powi(2)).sqrt();
            let resting = (b.linvel().length() as f64) < REST_SPEED;
            match b.body_type() {
                RigidBodyType::Dynamic if d > r && resting => {
                    b.set_body_type(RigidBodyType::Fixed, false)
                }
                RigidBodyType::Fixed if d <= r => b.set_body_type(RigidBodyType::Dynamic, true),
                _ => {}
            }
        }
    }

    fn stamp_at(&self, step: f64) -> u64 {
        self.epoch_ns + (step * self.sim.config.physics.dt * 1e9).round() as u64
    }

    /// One physics step: the arm on along its path, the hand's drives,
    /// the world; the sensors' readings to `sink` at their rates.
    pub fn step(&mut self, sink: &mut dyn MessageSink) {
        let physics = self.sim.config.physics;
        let dt = physics.dt;
        self.start_next();
        let from_q = self.q;
        if let Some(mut path) = self.path.take() {
            let done = path.advance(dt);
            match self.q_on(&path) {
                Ok(q) => {
                    self.q = q;
                    if !done {
                        self.path = Some(path);
                    }
                }
                Err(e) => {
                    tracing::warn!("program stopped: {e}");
                    self.fault = Some(e);
                    self.program.clear();
                    self.next = None;
                }
            }
        }
        let pose = self.sim.arm.forward(&self.q).hand;
        let hand = self.hand.as_mut().expect("the cell always has its hand");
        hand.drive_step(&mut self.world);
        hand.move_palm(&mut self.world, pose);
        self.world.world.step();
        self.step += 1;
        let hand = self.hand.as_mut().expect("the cell always has its hand");
        hand.read_joints(&self.world);
        let fk = self.sim.arm.forward(&self.q);
        self.readout = hand.read(&self.world, &fk.tcp);
        if self.step.is_multiple_of(FREEZE_EVERY) {
            self.refreeze();
        }
        let w = self.readout.wrench;
        let window = (FORCE_DETECTION_TIME / dt).round().max(1.0) as usize;
        self.forces
            .push_back((w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt());
        if self.forces.len() > window {
            self.forces.pop_front();
        }
        let force = self.forces.iter().sum::<f64>() / window as f64;
        if force > PROTECTIVE_STOP_FORCE && !self.protective_stop {
            let why = format!(
                "protective stop: {force:.0} N at the TCP over {:.0} ms (limit {PROTECTIVE_STOP_FORCE:.0} N)",
                FORCE_DETECTION_TIME * 1e3
            );
            tracing::warn!("{why}");
            self.fault = Some(why);
            self.protective_stop = true;
            self.path = None;
            self.program.clear();
            self.next = None;
        }
        // The arm's states between steps, linear in joint space.
        let n = physics.arm_per_step.max(1);
        let qd: [f64; 6] = std::array::from_fn(|i| (self.q[i] - from_q[i]) / dt);
        for k in 1..=n {
            let f = k as f64 / n as f64;
            let q: [f64; 6] = std::array::from_fn(|i| from_q[i] + (self.q[i] - from_q[i]) * f);
            let mut wrench = self.readout.wrench;
            self.sensors.apply_wrench(&mut wrench);
            let arm = ArmState {
                stamp_ns: self.stamp_at(self.step as f64 - 1.0 + f),
                seq: self.seqs[1],
                q,
                qd,
                tcp_pose: iso_to_pose(&self.sim.arm.forward(&q).tcp),
                wrench,
            };
            self.seqs[1] += 1;
            sink.arm_state(&arm);
        }
        if self.step.is_multiple_of(physics.hand_every as u64) {
            let hand = self.hand();
            let mut h = HandState {
                stamp_ns: self.stamp_at(self.step as f64),
                seq: self.seqs[0],
                joints: hand.joints,
                strain: self.readout.strain,
                tactile: self.readout.tactile,
            };
            self.sensors.apply_hand(&mut h, &self.areas);
            self.seqs[0] += 1;
            sink.hand_state(&h);
        }
        if self.step.is_multiple_of(physics.scene_every as u64) {
            let held = self.held();
            let s = scene_of(
                &self.world,
                &held,
                self.stamp_at(self.step as f64),
                self.seqs[2],
                0,
            );
            self.seqs[2] += 1;
            sink.scene_state(&s);
        }
    }

    /// Whether the hand's drives have all come to rest.
    pub fn hand_at_rest(&self) -> bool {
        self.hand().at_rest()
    }

    /// The hand frame in the world now.
    pub fn hand_pose(&self) -> Isometry3<f64> {
        self.hand().pose
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use handful_core::msg::ObjectKind;
    use handful_core::sink::{CollectSink, NullSink};

    use crate::sim::hand::SimHand;
    use crate::ur::script::{MOVEJ_DEFAULT, MOVEL_DEFAULT};

    fn cell(count: usize) -> SimCell {
        let config = SimConfig::default().with_pile(ObjectKind::Ball, count);
        SimCell::new(config, SensorProfile::by_name("ideal").unwrap(), 5, 0).unwrap()
    }

    fn run_until_still(c: &mut SimCell, max_s: f64) -> f64 {
        let t0 = c.time();
        while (c.moving() || !c.hand_at_rest()) && c.time() - t0 < max_s {
            c.step(&mut NullSink);
        }
        c.time() - t0
    }

    #[test]
    fn a_movej_ends_at_its_target_within_its_speed() {
        let mut c = cell(20);
        let mut to = c.q();
        to[0] += 0.3;
        to[5] -= 0.1;
        let (a, _) = MOVEJ_DEFAULT;
        c.run_program(vec![Motion::MoveJ { q: to, a, v: 0.5 }]);
        let mut sink = CollectSink::default();
        let mut fastest: f64 = 0.0;
        while c.moving() && c.time() < 5.0 {
            c.step(&mut sink);
        }
        for m in &sink.arms {
            fastest = fastest.max(m.qd[0].abs());
        }
        assert!(!c.moving());
        for (i, (q, t)) in c.q().iter().zip(&to).enumerate() {
            assert!((q - t).abs() < 1e-9, "joint {i}: {:?}", c.q());
        }
        assert!(fastest <= 0.5 + 1e-6, "base joint at {fastest} rad/s");
        // Accelerating at 1.4 rad/s^2 to 0.5 rad/s over 0.3 rad: about
        // 0.6 + 0.36 s.
        assert!(c.time() > 0.9 && c.time() < 1.2, "took {} s", c.time());
    }

    #[test]
    fn a_movel_keeps_the_tcp_on_its_line_and_a_stop_brakes_it() {
        let mut c = cell(20);
        let from = c.simulator().arm.forward(&c.q()).tcp;
        // Up and back down, in free air above the bin.
        let mut to = iso_to_pose(&from);
        to[2] += 0.1;
        let (a, _) = MOVEL_DEFAULT;
        c.run_program(vec![Motion::MoveL {
            pose: to,
            a,
            v: 0.1,
        }]);
        run_until_still(&mut c, 5.0);
        let end = c.simulator().arm.forward(&c.q()).tcp;
        assert!((end.translation.z - to[2]).abs() < 1e-6);
        assert!((end.translation.x - from.translation.x).abs() < 1e-6);
        // A stop halfway: the TCP ends short of the target, at rest.
        let mut back = to;
        back[2] -= 0.1;
        c.run_program(vec![Motion::MoveL {
            pose: back,
            a,
            v: 0.1,
        }]);
        for _ in 0..100 {
            c.step(&mut NullSink);
        }
        c.run_program(vec![Motion::StopL { a: 2.0 }]);
        run_until_still(&mut c, 2.0);
        let z = c.simulator().arm.forward(&c.q()).tcp.translation.z;
        assert!(z < to[2] - 0.01 && z > back[2] + 0.01, "stopped at {z}");
        assert!(!c.moving());
    }

    /// Up, clear of the bin's rim, for the fingers to move in free air.
    fn raise(c: &mut SimCell) {
        let mut up = iso_to_pose(&c.simulator().arm.forward(&c.q()).tcp);
        up[2] += 0.15;
        c.run_program(vec![Motion::MoveL {
            pose: up,
            a: MOVEL_DEFAULT.0,
            v: MOVEL_DEFAULT.1,
        }]);
        run_until_still(c, 5.0);
    }

    #[test]
    fn fingers_close_until_they_stall_and_open_again_in_range() {
        let mut c = cell(20);
        raise(&mut c);
        for f in 0..3 {
            c.hand_order(HandOrder::Close(f)).unwrap();
        }
        run_until_still(&mut c, 5.0);
        let lim = c.simulator().hand.limits;
        let j = c.joints();
        for (k, a) in j.iter().enumerate() {
            let r = lim.of(k);
            assert!(*a >= r.min - 1e-2 && *a <= r.max + 1e-2, "joint {k} at {a}");
        }
        assert!(
            j[1] > 1.0,
            "F1 closed in free air: {j:?}, hand at {:?}, touching {:?}, bin {:?}",
            c.hand_pose().translation,
            c.readout.touching,
            c.simulator().config.bin
        );
        for f in 0..3 {
            c.hand_order(HandOrder::Open(f)).unwrap();
        }
        run_until_still(&mut c, 5.0);
        assert!(c.joints()[1] < 0.05, "F1 opened: {:?}", c.joints());
    }

    #[test]
    fn a_move_drives_the_links_to_their_targets_and_is_refused_out_of_range() {
        let mut c = cell(20);
        raise(&mut c);
        c.hand_order(HandOrder::Spread(0.5)).unwrap();
        c.hand_order(HandOrder::Inner(0, 0.4)).unwrap();
        c.hand_order(HandOrder::Inner(2, 1.0)).unwrap();
        run_until_still(&mut c, 5.0);
        let j = c.joints();
        assert!(
            (j[handful_core::hand::joint::SPREAD] - 0.5).abs() < 1e-3,
            "{j:?}"
        );
        assert!(
            (j[1] - 0.4).abs() < 1e-2 && (j[5] - 1.0).abs() < 1e-2,
            "{j:?}"
        );
        // And back, opening.
        c.hand_order(HandOrder::Inner(2, 0.2)).unwrap();
        run_until_still(&mut c, 5.0);
        assert!((c.joints()[5] - 0.2).abs() < 1e-2, "{:?}", c.joints());
        let e = c.hand_order(HandOrder::Inner(1, 4.0)).unwrap_err();
        assert!(e.contains("joint ranges"), "{e}");
    }

    /// A cell on the 150-ball pile of seed 5, its hand raised and
    /// pre-shaped (spread and every inner link in degrees) in free air;
    /// the TCP poses just above the bin (the hand's lowest point 3 cm over
    /// the rim) and at the grasp (4 mm over the floor).
    fn preshaped_over_pile(
        spread_deg: f64,
        inner_deg: f64,
    ) -> (
        SimCell,
        handful_core::arm::UrPose,
        handful_core::arm::UrPose,
    ) {
        let mut c = cell(150);
        let sim = c.simulator();
        let (x, y) = (sim.config.bin.origin[0], sim.config.bin.origin[1]);
        let (spread, pre) = (spread_deg.to_radians(), [inner_deg.to_radians(); 3]);
        let joints = preshape(&sim.hand, spread, pre);
        let probe = SimHand::probe_clearance(&sim.hand, &sim.hand_pose(x, y, 0.0, 0.0), &joints);
        let floor = sim.config.bin.floor_z() + sim.config.protocol.floor_clearance;
        let at = |z: f64| iso_to_pose(&sim.tcp_for_hand(&sim.hand_pose(x, y, z, 0.0)));
        let (above, bottom) = (at(sim.config.bin.rim_z() + 0.03 - probe), at(floor - probe));
        raise(&mut c);
        c.hand_order(HandOrder::Spread(spread)).unwrap();
        for (f, a) in pre.iter().enumerate() {
            c.hand_order(HandOrder::Inner(f, *a)).unwrap();
        }
        run_until_still(&mut c, 5.0);
        (c, above, bottom)
    }

    #[test]
    fn a_grasp_in_the_pile_holds_the_stops_and_lifts_what_it_holds() {
        // A pre-grasp the simulator's own trial on this pile lifts two
        // balls with (`handful sim trial --seed 5`).
        let (mut c, above, bottom) = preshaped_over_pile(40.0, 60.0);
        let (a, v) = MOVEL_DEFAULT;
        c.run_program(vec![
            Motion::MoveL { pose: above, a, v },
            Motion::MoveL {
                pose: bottom,
                a,
                v: 0.4,
            },
        ]);
        run_until_still(&mut c, 10.0);
        for f in 0..3 {
            c.hand_order(HandOrder::Close(f)).unwrap();
        }
        run_until_still(&mut c, 5.0);
        let lim = c.simulator().hand.limits;
        let closed = c.joints();
        for (k, a) in closed.iter().enumerate() {
            let r = lim.of(k);
            let out = (r.min - a).max(a - r.max).max(0.0);
            assert!(
                out < 1f64.to_radians(),
                "link {k} {:.2} deg out",
                out.to_degrees()
            );
        }
        let mut up = bottom;
        up[2] += 0.2;
        c.run_program(vec![Motion::MoveL {
            pose: up,
            a,
            v: 0.5,
        }]);
        let mut sink = CollectSink::default();
        while c.moving() {
            c.step(&mut sink);
        }
        for _ in 0..75 {
            c.step(&mut sink);
        }
        // The links stay in range under the load of what they lift.
        for h in &sink.hands {
            for (k, a) in h.joints.iter().enumerate() {
                let r = lim.of(k);
                assert!(*a > r.min - 1f64.to_radians() && *a < r.max + 1f64.to_radians());
            }
        }
        let held = c.held();
        // This pile and pre-grasp lift two balls here, as the simulator's
        // own trial does (approaching from just above the pile).
        assert_eq!(held.len(), 2, "held {held:?}");
        let scene = sink.scenes.last().unwrap();
        let marked = scene.objects.as_slice().iter().filter(|o| o.held).count();
        assert_eq!(held.len(), marked);
        // What is held is in the air, the rest in the bin.
        for o in scene.objects.as_slice().iter() {
            if o.held {
                assert!(o.position[2] > sim_rim(&c), "{o:?}");
            }
        }
    }

    /// The wrist's vertical reading (the wrist joint's impulse, as
    /// published) and Newton's law on the hand and what it holds (their
    /// masses times acceleration and the gravity they feel, from their
    /// velocities before and after each step: the step's true mean force
    /// on them), averaged over 125 steps (0.5 s), N; and how many objects
    /// the hand holds.
    fn wrist_and_newton(c: &mut SimCell) -> (f64, f64, usize) {
        let dt = c.world.physics.dt;
        let g = crate::sim::config::GRAVITY;
        let (mut w, mut n) = (0.0, 0.0);
        let steps = 125;
        let mut count = 0;
        for _ in 0..steps {
            let held = c.held();
            count = held.len();
            let mut set: Vec<rapier3d::prelude::RigidBodyHandle> = c.hand().bodies.to_vec();
            set.extend(held.iter().map(|&i| c.world.objects[i].body));
            let before: Vec<(f64, f64, f64)> = set
                .iter()
                .map(|b| {
                    let rb = &c.world.world.bodies[*b];
                    let gravity = g * rb.gravity_scale() as f64;
                    (rb.mass() as f64, rb.linvel().z as f64, gravity)
                })
                .collect();
            c.step(&mut NullSink);
            let mut f = 0.0;
            for (b, (m, v0, gravity)) in set.iter().zip(&before) {
                let v1 = c.world.world.bodies[*b].linvel().z as f64;
                f += m * ((v1 - v0) / dt + gravity);
            }
            n += f;
            w += c.readout.wrench[2];
        }
        (w / steps as f64, n / steps as f64, count)
    }

    /// A measurement, not a check (`cargo test -p handful-bridge --lib
    /// wrist_reading_against_newton -- --ignored --nocapture`): the hand
    /// weighed by its wrist and by Newton's law before and after lifting
    /// from a 150-ball pile, for eight pre-shapes. Rapier keeps a joint's
    /// impulse of the step's last substep only, and a pinched ball that
    /// chatters from substep to substep in step with the step biases the
    /// wrist's reading; Newton's figure is the step's mean (docs/simulator.md).
    #[test]
    #[ignore = "a measurement; prints its table"]
    fn wrist_reading_against_newton() {
        // The wrist weighs by its reading's fall from the empty hand over
        // the bin; Newton weighs the hand and what it holds at the top.
        println!("spread fingers held  wrist  newton (ball weights)");
        let pre_shapes = [
            (0.0, 40.0),
            (0.0, 60.0),
            (40.0, 60.0),
            (90.0, 60.0),
            (40.0, 80.0),
            (90.0, 40.0),
            (0.0, 80.0),
            (20.0, 50.0),
        ];
        for (spread_deg, fingers) in pre_shapes {
            let (mut c, above, bottom) = preshaped_over_pile(spread_deg, fingers);
            let (a, v) = MOVEL_DEFAULT;
            c.run_program(vec![Motion::MoveL { pose: above, a, v }]);
            run_until_still(&mut c, 10.0);
            let empty = wrist_and_newton(&mut c);
            c.run_program(vec![Motion::MoveL {
                pose: bottom,
                a,
                v: 0.4,
            }]);
            run_until_still(&mut c, 10.0);
            for f in 0..3 {
                c.hand_order(HandOrder::Close(f)).unwrap();
            }
            run_until_still(&mut c, 5.0);
            let mut up = bottom;
            up[2] += 0.2;
            c.run_program(vec![Motion::MoveL {
                pose: up,
                a,
                v: 0.5,
            }]);
            while c.moving() {
                c.step(&mut NullSink);
            }
            for _ in 0..75 {
                c.step(&mut NullSink);
            }
            let full = wrist_and_newton(&mut c);
            let w = crate::sim::config::ObjectSpec::ball().weight();
            // The wrist reads the hand's pull on the flange: negative.
            println!(
                "{spread_deg:6.0} {fingers:7.0} {:4} {:6.2} {:7.2}",
                full.2,
                (empty.0 - full.0) / w,
                full.1 / w,
            );
        }
    }

    fn sim_rim(c: &SimCell) -> f64 {
        c.simulator().config.bin.rim_z()
    }
}
