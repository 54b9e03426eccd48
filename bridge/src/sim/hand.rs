//! The simulated Barrett hand: a palm that hangs on the arm's flange and
//! six finger links on revolute joints of one multibody articulation
//! rooted at the palm (reduced coordinates: a link cannot leave its axis,
//! and each joint's range is a limit of the articulation).
//!
//! The finger drive is the BH8's: each link is driven through a worm into
//! a worm gear, which a load cannot turn back. A link moves only while its
//! motor drives it, at the motor's speed, and stops where the load needs
//! more than the motor's torque; a link the motor does not drive holds
//! where it is. One motor per finger turns both worms: with the
//! TorqueSwitch clutch engaged the inner link turns at the motor's speed
//! and the outer at a third of it; when the inner link meets more than the
//! breakaway torque the clutch slips, the inner link stays and the outer
//! link alone closes on (at 4/3 of the inner speed); when the outer link
//! meets more than the stall torque the motor stalls and the finger stops.
//! Sensors are read off rapier's contact impulses. See docs/simulator.md.

use nalgebra::{Isometry3, Point3, Vector3};
use rapier3d::prelude::*;
use serde::Serialize;

use handful_core::hand::{joint, Clutch, Finger, HandModel, LinkBody, Pad};
use handful_core::msg::{TactilePads, CELLS_PER_PAD, HAND_JOINTS};

use super::config::{BinSpec, HandDriveSpec};
use super::world::{from_pose, to_pose, v3, SimWorld, Tag};

/// Link index: palm, then inner and outer of F1, F2, F3.
pub const PALM: usize = 0;

/// Collision group of the hand's links: they touch objects and the bin,
/// never each other.
const HAND_GROUP: Group = Group::GROUP_2;

/// Consecutive steps a drive carries its torque limit that make a stall
/// (or a breakaway).
const BLOCKED_STEPS: u32 = 2;
/// How near its target an opening link counts as there, rad.
const OPEN_TOLERANCE: f64 = 1e-3;

/// One finger's motor and clutch.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FingerMotor {
    pub clutch: Clutch,
    /// The finger stopped: its motor met the stall torque or a link its
    /// stop.
    pub stalled: bool,
    /// Consecutive steps each link's drive (inner, outer) has carried its
    /// torque limit.
    pub blocked: [u32; 2],
}

impl FingerMotor {
    fn engaged() -> Self {
        FingerMotor {
            clutch: Clutch::Engaged,
            stalled: false,
            blocked: [0; 2],
        }
    }
}

/// What the finger motors are doing.
#[derive(Clone, Copy, Debug, PartialEq)]
enum DriveMode {
    /// Every link held where its worm stands.
    Hold,
    /// Closing until every finger stalls.
    Close,
    /// Opening towards these joints (a re-grasp's pre-shape).
    Open([f64; HAND_JOINTS]),
    /// Driving each link towards these joints, opening or closing (a
    /// puck's move to a position); a link that meets its torque limit
    /// stops where it is.
    MoveTo([f64; HAND_JOINTS]),
}

/// What the sensors see this step, before any sensor profile.
#[derive(Clone, Debug, Default)]
pub struct Readout {
    /// Normal pressure per cell, N/cm^2.
    pub tactile: TactilePads,
    /// Load torque about each outer joint (opposing closing), N m.
    pub strain: [f64; 3],
    /// Force (N) and torque about the TCP (N m) that the hand's
    /// surroundings exert on it, as the wrist sensor measures it with the
    /// payload compensated: base-frame axes.
    pub wrench: [f64; 6],
    /// Objects touching any link, by index.
    pub touching: Vec<usize>,
    /// Vertical support the hand gives its contacts, N (= -wrench z).
    pub support: f64,
}

/// Link names by link index, as `sim trial --json` prints them.
pub const LINK_NAMES: [&str; 7] = [
    "palm", "f1_inner", "f1_outer", "f2_inner", "f2_outer", "f3_inner", "f3_outer",
];

/// Which face of a link a contact presses on. `front` is the side a
/// finger closes with (where the outer links carry their pads) and the
/// palm's surface; `back` the opposite side; `side` across a link's width
/// and the palm's edges; `tip` and `base` a finger link's two ends.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LinkFace {
    Front,
    Back,
    Side,
    Tip,
    Base,
}

impl LinkFace {
    /// The name `--json` gives it.
    pub fn name(self) -> &'static str {
        match self {
            LinkFace::Front => "front",
            LinkFace::Back => "back",
            LinkFace::Side => "side",
            LinkFace::Tip => "tip",
            LinkFace::Base => "base",
        }
    }

    /// The face whose outward normal is nearest `normal` (link frame),
    /// `front` being the link's pad normal: the palm's +z, a finger link's
    /// +y. A finger link runs along x to its tip, its width across z.
    pub fn of(link: usize, normal: &Vector3<f64>, front: &Vector3<f64>) -> LinkFace {
        let n = normal.normalize();
        let f = n.dot(front);
        let (along, across) = if link == PALM { (n.x, n.y) } else { (n.x, n.z) };
        if f.abs() >= along.abs().max(across.abs()) {
            if f > 0.0 {
                LinkFace::Front
            } else {
                LinkFace::Back
            }
        } else if link == PALM || across.abs() > along.abs() {
            LinkFace::Side
        } else if along > 0.0 {
            LinkFace::Tip
        } else {
            LinkFace::Base
        }
    }
}

/// One object pressing on one face of one link (a contact census entry).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LinkContact {
    /// The object's index in the pile (as in SceneState).
    pub object: u32,
    /// The link, one of [`LINK_NAMES`].
    pub link: &'static str,
    pub face: LinkFace,
    /// Compressive normal force on the link, N: the contact's points summed.
    pub force: f64,
}

pub struct SimHand {
    pub model: HandModel,
    pub drive: HandDriveSpec,
    /// The flange the palm hangs on (kinematic).
    pub mount: RigidBodyHandle,
    /// The joint between flange and palm: its reaction is what the wrist
    /// force/torque sensor measures.
    pub wrist: ImpulseJointHandle,
    pub bodies: [RigidBodyHandle; 7],
    pub colliders: [ColliderHandle; 7],
    /// Inner and outer joint of each finger, in the palm's multibody.
    pub joints_h: [[MultibodyJointHandle; 2]; 3],
    /// Joint readings as of the last step (spread set at placement).
    pub joints: [f64; HAND_JOINTS],
    pub motors: [FingerMotor; 3],
    /// Where each link's worm stands (inner, outer of F1, F2, F3), in
    /// link angle, rad: the link is sprung to it through the drive's
    /// stiffness.
    worms: [[f64; 2]; 3],
    mode: DriveMode,
    /// The palm frame in the world (where the arm puts it).
    pub pose: Isometry3<f64>,
}

fn link_bodies(model: &HandModel) -> [LinkBody; 7] {
    let (i, o) = (model.inner_body(), model.outer_body());
    [model.palm_body(), i, o, i, o, i, o]
}

/// Rotation taking +x to +z: rapier's revolute joints turn about local x,
/// the hand model's joints about their frames' z.
fn x_to_z() -> Isometry3<f64> {
    Isometry3::rotation(Vector3::y() * -std::f64::consts::FRAC_PI_2)
}

/// Rotation angle about z of a rotation that is (nearly) about z.
fn angle_about_z(iso: &Isometry3<f64>) -> f64 {
    let m = iso.rotation.to_rotation_matrix();
    m[(1, 0)].atan2(m[(0, 0)])
}

impl SimHand {
    /// Builds the hand with the spread and link angles of `joints`, the
    /// palm at `pose`, every link held there.
    pub fn new(
        world: &mut SimWorld,
        model: HandModel,
        drive: HandDriveSpec,
        pose: Isometry3<f64>,
        joints: [f64; HAND_JOINTS],
    ) -> Self {
        let frames = Self::link_frames(&model, &pose, &joints);
        let masses = [0.0, drive.inner_mass, drive.outer_mass];
        let mut bodies = [RigidBodyHandle::invalid(); 7];
        let mut colliders = [ColliderHandle::invalid(); 7];
        // The arm's flange: kinematic, no collider. The palm hangs on it by
        // a stiff fixed joint, so that every contact of the hand is between
        // dynamic bodies (rapier's impulses against kinematic bodies in a
        // pinch do not balance), and the joint's reaction is the wrist's
        // force/torque reading.
        let mount = world.world.insert_body(
            RigidBodyBuilder::kinematic_position_based()
                .pose(to_pose(&frames[PALM]))
                .build(),
        );
        for (k, b) in link_bodies(&model).iter().enumerate() {
            let body = RigidBodyBuilder::dynamic()
                .gravity_scale(0.0)
                .can_sleep(false)
                .pose(to_pose(&frames[k]))
                .build();
            let [hx, hy, hz] = b.half_extents.map(|v| v as f32);
            let [cx, cy, cz] = b.centre.map(|v| v as f32);
            let mut collider = ColliderBuilder::cuboid(hx, hy, hz)
                .translation(Vector::new(cx, cy, cz))
                .friction(drive.friction as f32)
                .restitution(0.1)
                .collision_groups(InteractionGroups::new(
                    HAND_GROUP,
                    !HAND_GROUP,
                    InteractionTestMode::And,
                ))
                .user_data(Tag::HandLink(k).encode());
            collider = collider.mass(if k == PALM {
                drive.palm_mass
            } else {
                masses[1 + (k + 1) % 2]
            } as f32);
            let (bh, ch) = world.world.insert(body, collider);
            bodies[k] = bh;
            colliders[k] = ch;
        }
        let fixed = FixedJointBuilder::new().build();
        let wrist = world
            .world
            .impulse_joints
            .insert(mount, bodies[PALM], fixed, true);
        let mut joints_h = [[MultibodyJointHandle::invalid(); 2]; 3];
        let lim = model.limits;
        for f in Finger::ALL {
            let fi = f.index();
            let zero = model.finger_pose(f, joints[joint::SPREAD], 0.0, 0.0);
            // Inner joint: on the palm at M, zero where the reading is zero.
            let inner_on_palm = zero.inner * x_to_z();
            // Outer joint: on the inner link at D.
            let outer_on_inner = zero.inner.inverse() * zero.outer * x_to_z();
            let specs = [
                (bodies[PALM], bodies[1 + 2 * fi], inner_on_palm, lim.inner),
                (
                    bodies[1 + 2 * fi],
                    bodies[2 + 2 * fi],
                    outer_on_inner,
                    lim.outer,
                ),
            ];
            for (n, (b1, b2, frame1, range)) in specs.into_iter().enumerate() {
                let mut j = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
                    .local_frame1(to_pose(&frame1))
                    .local_frame2(to_pose(&x_to_z()))
                    .contacts_enabled(false)
                    .build();
                j.set_limits(JointAxis::AngX, [range.min as f32, range.max as f32]);
                j.set_motor_model(JointAxis::AngX, MotorModel::ForceBased);
                joints_h[fi][n] = world
                    .world
                    .multibody_joints
                    .insert(b1, b2, j, true)
                    .expect("a finger link joins the palm's tree once");
            }
        }
        // The articulation starts at zero angles: put its joints at the
        // pre-shape and the link bodies where that places them.
        let w = &mut world.world;
        let link_of = |body: RigidBodyHandle| {
            *w.multibody_joints
                .rigid_body_link(body)
                .expect("a link of the hand's multibody")
        };
        let root = link_of(bodies[PALM]);
        let ids = Finger::ALL.map(|f| {
            let (ii, oi) = f.joint_indices();
            [ii, oi].map(|k| (k, link_of(bodies[k]).id))
        });
        let mb = w
            .multibody_joints
            .get_multibody_mut(root.multibody)
            .expect("the hand's multibody");
        mb.forward_kinematics(&w.bodies, true);
        let mut disp = vec![0.0f32; mb.ndofs()];
        let mut dofs = [[0usize; 2]; 3];
        for f in Finger::ALL {
            for (n, (reading, id)) in ids[f.index()].into_iter().enumerate() {
                let l = mb.link(id).expect("a finger link");
                dofs[f.index()][n] = l.assembly_id();
                disp[l.assembly_id()] = joints[reading] as f32;
            }
        }
        mb.apply_displacements(&disp);
        for (i, d) in mb.damping_mut().iter_mut().enumerate() {
            if dofs.iter().flatten().any(|&k| k == i) {
                *d = drive.link_damping as f32;
            }
        }
        mb.forward_kinematics(&w.bodies, false);
        mb.update_rigid_bodies(&mut w.bodies, true);
        let worms = Finger::ALL.map(|f| {
            let (ii, oi) = f.joint_indices();
            [joints[ii], joints[oi]]
        });
        let mut hand = SimHand {
            model,
            drive,
            mount,
            wrist,
            bodies,
            colliders,
            joints_h,
            joints,
            motors: [FingerMotor::engaged(); 3],
            worms,
            mode: DriveMode::Hold,
            pose,
        };
        hand.advance(world);
        hand
    }

    /// World poses of the seven link frames for `pose` and `joints`.
    pub fn link_frames(
        model: &HandModel,
        pose: &Isometry3<f64>,
        joints: &[f64; HAND_JOINTS],
    ) -> [Isometry3<f64>; 7] {
        let hp = model.forward(joints);
        let f = &hp.fingers;
        [
            pose * hp.palm,
            pose * f[0].inner,
            pose * f[0].outer,
            pose * f[1].inner,
            pose * f[1].outer,
            pose * f[2].inner,
            pose * f[2].outer,
        ]
    }

    /// Moves the palm towards `pose` during the next step.
    pub fn move_palm(&mut self, world: &mut SimWorld, pose: Isometry3<f64>) {
        world.world.bodies[self.mount].set_next_kinematic_position(to_pose(&pose));
        self.pose = pose;
    }

    /// Reads the link angles off the bodies (what the encoders report):
    /// the links' true angles, nothing clamped.
    pub fn read_joints(&mut self, world: &SimWorld) {
        let pos = |k: usize| from_pose(world.world.bodies[self.bodies[k]].position());
        let palm = pos(PALM);
        for f in Finger::ALL {
            let fi = f.index();
            let (ii, oi) = f.joint_indices();
            let zero = self
                .model
                .finger_pose(f, self.joints[joint::SPREAD], 0.0, 0.0);
            let inner = pos(1 + 2 * fi);
            let outer = pos(2 + 2 * fi);
            let rel_inner = (palm * zero.inner).inverse() * inner;
            let outer_zero = inner * zero.inner.inverse() * zero.outer;
            let rel_outer = outer_zero.inverse() * outer;
            self.joints[ii] = angle_about_z(&rel_inner);
            self.joints[oi] = angle_about_z(&rel_outer);
        }
    }

    /// The speed each link of finger `f` is driven at now (inner, outer),
    /// rad/s, positive closing.
    fn speeds(&self, f: Finger) -> [f64; 2] {
        let m = &self.motors[f.index()];
        let d = self.model.drive;
        let ratio = d.inner_ratio / d.outer_ratio;
        let w = self.drive.close_speed;
        match self.mode {
            DriveMode::Hold => [0.0, 0.0],
            DriveMode::Close if m.stalled => [0.0, 0.0],
            DriveMode::Close => match m.clutch {
                Clutch::Engaged => [w, w * ratio],
                Clutch::BrokenAway { .. } => [0.0, w * (1.0 + ratio)],
            },
            DriveMode::MoveTo(to) => {
                let (ii, oi) = f.joint_indices();
                let fi = f.index();
                [(ii, w), (oi, w * (1.0 + ratio))].map(|(k, speed)| {
                    let n = usize::from(k == oi);
                    let worm = self.worms[fi][n];
                    if worm > to[k] + OPEN_TOLERANCE {
                        -speed
                    } else if worm < to[k] - OPEN_TOLERANCE {
                        speed
                    } else {
                        0.0
                    }
                })
            }
            // Opening, each link runs back at its closing speed.
            DriveMode::Open(to) => {
                let (ii, oi) = f.joint_indices();
                let fi = f.index();
                [(ii, w), (oi, w * (1.0 + ratio))].map(|(k, speed)| {
                    let n = usize::from(k == oi);
                    if self.worms[fi][n] > to[k] + OPEN_TOLERANCE {
                        -speed
                    } else {
                        0.0
                    }
                })
            }
        }
    }

    /// The torque each link of finger `f` may take from its drive before
    /// the motor stops (inner, outer), N m: the breakaway torque on an
    /// engaged inner link, the stall torque otherwise.
    fn torque_limits(&self, f: Finger) -> [f64; 2] {
        let inner = match self.motors[f.index()].clutch {
            Clutch::Engaged => self.model.drive.breakaway_torque,
            Clutch::BrokenAway { .. } => self.drive.stall_torque,
        };
        [inner, self.drive.stall_torque]
    }

    /// Moves each driven worm on by a step at its speed, unless the drive
    /// already carries its torque limit (the motor cannot turn against
    /// it), and sets every joint's servo: the link sprung to its worm
    /// through the drive's stiffness, up to the gear's hold torque. A worm
    /// never turns back under load; the spring's deflection is what keeps
    /// a stalled finger's grip.
    fn advance(&mut self, world: &mut SimWorld) {
        let dt = world.physics.dt;
        let k = self.drive.motor_stiffness;
        let lim = self.model.limits;
        for f in Finger::ALL {
            let fi = f.index();
            let (ii, oi) = f.joint_indices();
            let speeds = self.speeds(f);
            let limits = self.torque_limits(f);
            for (n, j) in [ii, oi].into_iter().enumerate() {
                let v = speeds[n];
                let worm = self.worms[fi][n];
                let m = &mut self.motors[fi];
                if v != 0.0 {
                    // The drive's torque on the link, in the sense of
                    // the motion.
                    let torque = k * (worm - self.joints[j]) * v.signum();
                    let mut target = lim.of(j).clamp(worm + v * dt);
                    if let DriveMode::Open(to) = self.mode {
                        target = target.max(to[j]);
                    }
                    if let DriveMode::MoveTo(to) = self.mode {
                        target = if v > 0.0 {
                            target.min(to[j])
                        } else {
                            target.max(to[j])
                        };
                    }
                    let at_stop = v > 0.0 && worm >= lim.of(j).max - 1e-9;
                    if at_stop {
                        m.blocked[n] = BLOCKED_STEPS;
                    } else if torque >= limits[n] {
                        m.blocked[n] += 1;
                    } else {
                        m.blocked[n] = 0;
                        self.worms[fi][n] = target;
                    }
                } else {
                    m.blocked[n] = 0;
                }
                let moving = self.worms[fi][n] - worm;
                let handle = self.joints_h[fi][n];
                if let Some((mb, id)) = world.world.multibody_joints.get_mut(handle) {
                    let data = &mut mb.link_mut(id).expect("a finger link").joint.data;
                    data.set_motor(
                        JointAxis::AngX,
                        self.worms[fi][n] as f32,
                        (moving / dt) as f32,
                        k as f32,
                        self.drive.motor_damping as f32,
                    );
                    data.set_motor_max_force(JointAxis::AngX, self.drive.hold_torque as f32);
                }
            }
        }
    }

    /// Before each physics step: a driven link whose drive has carried
    /// its torque limit for [`BLOCKED_STEPS`] steps, or that reached its
    /// stop, is blocked: an engaged inner link slips its clutch, an outer
    /// link stalls the motor (with the clutch engaged too: its worm turns
    /// with the motor), an opening link is as open as it gets. Then the
    /// worms move on and the servos are set for the coming step.
    pub fn drive_step(&mut self, world: &mut SimWorld) {
        match self.mode {
            DriveMode::Close => {
                for fi in 0..3 {
                    let m = &mut self.motors[fi];
                    if m.stalled {
                        continue;
                    }
                    if m.blocked[1] >= BLOCKED_STEPS {
                        m.stalled = true;
                    } else if m.clutch == Clutch::Engaged && m.blocked[0] >= BLOCKED_STEPS {
                        m.clutch = Clutch::BrokenAway {
                            inner: self.worms[fi][0],
                        };
                        m.blocked = [0; 2];
                    }
                }
            }
            DriveMode::Open(mut to) | DriveMode::MoveTo(mut to) => {
                for f in Finger::ALL {
                    let fi = f.index();
                    let (ii, oi) = f.joint_indices();
                    for (n, k) in [ii, oi].into_iter().enumerate() {
                        if self.motors[fi].blocked[n] >= BLOCKED_STEPS {
                            to[k] = self.worms[fi][n];
                        }
                    }
                }
                self.mode = match self.mode {
                    DriveMode::MoveTo(_) => DriveMode::MoveTo(to),
                    _ => DriveMode::Open(to),
                };
            }
            DriveMode::Hold => {}
        }
        self.advance(world);
    }

    /// Starts closing (from the next step): every motor engaged, none
    /// stalled.
    pub fn close(&mut self) {
        self.motors = [FingerMotor::engaged(); 3];
        self.mode = DriveMode::Close;
    }

    pub fn all_stalled(&self) -> bool {
        self.motors.iter().all(|m| m.stalled)
    }

    /// Holds every link on its worm (from the next step).
    pub fn hold(&mut self) {
        self.mode = DriveMode::Hold;
    }

    /// Opens toward the pre-shape `pre` (its joints as [`preshape`] gives
    /// them) at the motors' speed from the next step, the clutches
    /// engaged again; see [`SimHand::opened`].
    pub fn open_to(&mut self, pre: &[f64; HAND_JOINTS]) {
        self.motors = [FingerMotor::engaged(); 3];
        self.mode = DriveMode::Open(*pre);
    }

    /// Opens finger `f` by `angle` rad from where its worms stand (both
    /// links, no further than their open stops) at the motors' speed from
    /// the next step, the other fingers held where they are: letting go of
    /// what that finger pinches. See [`SimHand::opened`].
    pub fn release(&mut self, f: Finger, angle: f64) {
        let lim = self.model.limits;
        let mut to = self.joints;
        for g in Finger::ALL {
            let (ii, oi) = g.joint_indices();
            let [wi, wo] = self.worms[g.index()];
            let back = if g == f { angle.max(0.0) } else { 0.0 };
            to[ii] = lim.inner.clamp(wi - back);
            to[oi] = lim.outer.clamp(wo - back);
        }
        self.motors = [FingerMotor::engaged(); 3];
        self.mode = DriveMode::Open(to);
    }

    /// Closes the fingers marked in `fingers` until each stalls (from the
    /// next step), their clutches engaged; a finger already closing goes
    /// on, the others hold where their worms stand. What a puck's CMD
    /// CLOSE does, one finger at a time.
    pub fn close_fingers(&mut self, fingers: [bool; 3]) {
        if self.mode != DriveMode::Close {
            self.motors = [FingerMotor::engaged(); 3];
            for m in &mut self.motors {
                m.stalled = true;
            }
            self.mode = DriveMode::Close;
        }
        for (m, on) in self.motors.iter_mut().zip(fingers) {
            if on {
                *m = FingerMotor::engaged();
            }
        }
    }

    /// The joints with every finger link where its worm stands: the
    /// targets of links told to hold.
    fn at_worms(&self) -> [f64; HAND_JOINTS] {
        let mut to = self.joints;
        for f in Finger::ALL {
            let (ii, oi) = f.joint_indices();
            [to[ii], to[oi]] = self.worms[f.index()];
        }
        to
    }

    /// Opens the fingers marked in `fingers` to their open stops at the
    /// motors' speed (from the next step); a finger already opening goes
    /// on to its target, the others hold where their worms stand. What a
    /// puck's CMD OPEN does, one finger at a time.
    pub fn open_fingers(&mut self, fingers: [bool; 3]) {
        let lim = self.model.limits;
        let mut to = match self.mode {
            DriveMode::Open(to) => to,
            _ => self.at_worms(),
        };
        for f in Finger::ALL {
            if fingers[f.index()] {
                let (ii, oi) = f.joint_indices();
                to[ii] = lim.inner.min;
                to[oi] = lim.outer.min;
            }
        }
        self.motors = [FingerMotor::engaged(); 3];
        self.mode = DriveMode::Open(to);
    }

    /// Drives the inner link of each finger given in `inner` to that
    /// angle (the outer link to its coupled angle), opening or closing at
    /// the motors' speed from the next step; the other fingers hold where
    /// their worms stand; a finger already moving so goes on to its
    /// target. What a puck's M does.
    pub fn move_fingers(&mut self, inner: [Option<f64>; 3]) {
        let lim = self.model.limits;
        let ratio = self.model.drive.inner_ratio / self.model.drive.outer_ratio;
        let mut to = match self.mode {
            DriveMode::MoveTo(to) => to,
            _ => self.at_worms(),
        };
        for f in Finger::ALL {
            if let Some(a) = inner[f.index()] {
                let (ii, oi) = f.joint_indices();
                to[ii] = lim.inner.clamp(a);
                to[oi] = lim.outer.clamp(a * ratio);
            }
        }
        self.motors = [FingerMotor::engaged(); 3];
        self.mode = DriveMode::MoveTo(to);
    }

    /// Whether every finger has stopped: closing, each stalled; opening,
    /// each at its target or blocked; holding, always.
    pub fn at_rest(&self) -> bool {
        match self.mode {
            DriveMode::Close => self.all_stalled(),
            _ => self.opened(),
        }
    }

    /// Takes the hand out of the world (its bodies, colliders and joints).
    pub fn remove(self, world: &mut SimWorld) {
        // Outer links first: the tree comes apart from its leaves.
        for b in self.bodies.iter().rev() {
            world.world.remove_body(*b);
        }
        world.world.remove_body(self.mount);
    }

    /// Whether an opening has reached its pre-shape (or every link that
    /// still lags it is blocked).
    pub fn opened(&self) -> bool {
        match self.mode {
            DriveMode::Open(_) | DriveMode::MoveTo(_) => {
                Finger::ALL.iter().all(|f| self.speeds(*f) == [0.0, 0.0])
            }
            _ => true,
        }
    }

    /// The lowest point of every link body, world z, and whether any body
    /// corner lies outside the bin's walls below the rim.
    pub fn clearance_of(
        model: &HandModel,
        pose: &Isometry3<f64>,
        joints: &[f64; HAND_JOINTS],
        bin: &BinSpec,
    ) -> (f64, bool) {
        let frames = Self::link_frames(model, pose, joints);
        let mut lowest = f64::INFINITY;
        let mut outside = false;
        for (frame, body) in frames.iter().zip(link_bodies(model)) {
            for corner in 0..8 {
                let s = |bit: usize| if corner & (1 << bit) != 0 { 1.0 } else { -1.0 };
                let local = Point3::new(
                    body.centre[0] + s(0) * body.half_extents[0],
                    body.centre[1] + s(1) * body.half_extents[1],
                    body.centre[2] + s(2) * body.half_extents[2],
                );
                let p = frame * local;
                lowest = lowest.min(p.z);
                let below_rim = p.z < bin.rim_z();
                let out_x = (p.x - bin.origin[0]).abs() > bin.inner[0] / 2.0;
                let out_y = (p.y - bin.origin[1]).abs() > bin.inner[1] / 2.0;
                outside |= below_rim && (out_x || out_y);
            }
        }
        (lowest, outside)
    }

    /// The lowest point of the hand's bodies, world z, for the hand frame
    /// at `pose` (with the frame at z = 0 this is the reach below it).
    pub fn probe_clearance(
        model: &HandModel,
        pose: &Isometry3<f64>,
        joints: &[f64; HAND_JOINTS],
    ) -> f64 {
        let far = BinSpec {
            inner: [1e3, 1e3, 1e3],
            origin: [0.0, 0.0, -1e3],
            ..BinSpec::default()
        };
        Self::clearance_of(model, pose, joints, &far).0
    }

    /// The reaction in the flange-palm joint over the last step: the wrist
    /// force/torque sensor. rapier keeps the joint impulse of the last
    /// substep, hence the scaling by the substep count.
    pub fn wrist_wrench(&self, world: &SimWorld, tcp: &Isometry3<f64>) -> [f64; 6] {
        let Some(j) = world.world.impulse_joints.get(self.wrist) else {
            return [0.0; 6];
        };
        let dt_sub = world.physics.dt / world.physics.solver_iterations.max(1) as f64;
        let imp = j.impulses.map(|v| v as f64 / dt_sub);
        let mount = from_pose(world.world.bodies[self.mount].position());
        let force = mount.rotation * Vector3::new(imp[0], imp[1], imp[2]);
        let torque_anchor = mount.rotation * Vector3::new(imp[3], imp[4], imp[5]);
        // Move the torque from the joint anchor (the flange) to the TCP.
        let lever = mount.translation.vector - tcp.translation.vector;
        let torque = torque_anchor + lever.cross(&force);
        [force.x, force.y, force.z, torque.x, torque.y, torque.z]
    }

    /// Sensor values from the contacts of the last step.
    pub fn read(&self, world: &SimWorld, tcp: &Isometry3<f64>) -> Readout {
        let dt = world.physics.dt;
        let mut r = Readout::default();
        let frames: Vec<Isometry3<f64>> = self
            .bodies
            .iter()
            .map(|b| from_pose(world.world.bodies[*b].position()))
            .collect();
        let pads: [Option<Pad>; 7] = [
            Some(Pad::Palm),
            None,
            Some(Pad::F1),
            None,
            Some(Pad::F2),
            None,
            Some(Pad::F3),
        ];
        let colliders = &world.world.colliders;
        for (k, link_is_1, other, pair) in self.link_pairs(world) {
            // Objects and the bin press on the sensors alike; only
            // objects count as touching.
            let obj = match other {
                Tag::Object(i) => Some(i),
                Tag::Static => None,
                Tag::HandLink(_) => continue,
            };
            let c1 = from_pose(colliders[pair.collider1].position());
            let mut touched = false;
            for m in pair.manifolds() {
                let n = v3(m.data.normal);
                let mut patch = Vec::with_capacity(m.points.len());
                for p in &m.points {
                    let impulse = p.data.impulse as f64;
                    if impulse <= 0.0 {
                        continue;
                    }
                    touched = true;
                    // The normal points from collider 1 to 2; collider 1
                    // is pushed back along it, and takes the friction
                    // impulse (kept as a world vector for warm starts).
                    let on_1 = -n * impulse + v3(p.data.warmstart_tangent_world);
                    let f_on_link = if link_is_1 { on_1 } else { -on_1 } / dt;
                    let point = c1 * Point3::from(v3(p.local_p1));
                    self.add_strain(&mut r, k, &frames, point, f_on_link);
                    patch.push((point, f_on_link));
                }
                if let Some(pad) = pads[k] {
                    self.add_pressure(&mut r, pad, &frames[k], &patch);
                }
            }
            if let Some(obj) = obj.filter(|o| touched && !r.touching.contains(o)) {
                r.touching.push(obj);
            }
        }
        r.touching.sort_unstable();
        r.wrench = self.wrist_wrench(world, tcp);
        r.support = -r.wrench[2];
        r
    }

    /// Every object pressing on the hand in the last step, by link and
    /// face, with its compressive force: what the sensors would have to
    /// see. The objects are the same as [`Readout::touching`]'s.
    pub fn contacts(&self, world: &SimWorld) -> Vec<LinkContact> {
        let dt = world.physics.dt;
        let palm_front = Vector3::from(self.model.tactile.pad(Pad::Palm)[0].normal);
        let finger_front = Vector3::from(self.model.tactile.pad(Pad::F1)[0].normal);
        let mut out: Vec<LinkContact> = Vec::new();
        for (k, link_is_1, other, pair) in self.link_pairs(world) {
            let Tag::Object(obj) = other else {
                continue;
            };
            let to_link = from_pose(world.world.bodies[self.bodies[k]].position())
                .rotation
                .inverse();
            let front = if k == PALM { palm_front } else { finger_front };
            for m in pair.manifolds() {
                let force: f64 = m
                    .points
                    .iter()
                    .map(|p| p.data.impulse as f64)
                    .filter(|i| *i > 0.0)
                    .sum::<f64>()
                    / dt;
                if force <= 0.0 {
                    continue;
                }
                // The manifold normal points from collider 1 to 2: out
                // of the link when the link is collider 1.
                let n = v3(m.data.normal);
                let outward = to_link * if link_is_1 { n } else { -n };
                let face = LinkFace::of(k, &outward, &front);
                let (object, link) = (obj as u32, LINK_NAMES[k]);
                match out
                    .iter_mut()
                    .find(|c| c.object == object && c.link == link && c.face == face)
                {
                    Some(c) => c.force += force,
                    None => out.push(LinkContact {
                        object,
                        link,
                        face,
                        force,
                    }),
                }
            }
        }
        out
    }

    /// Each contact pair of a hand link in the last step: the link's
    /// index, whether it is the pair's collider 1 (manifold normals point
    /// from 1 to 2), and what it touches.
    fn link_pairs<'w>(
        &'w self,
        world: &'w SimWorld,
    ) -> impl Iterator<Item = (usize, bool, Tag, &'w ContactPair)> + 'w {
        let colliders = &world.world.colliders;
        self.colliders.iter().enumerate().flat_map(move |(k, ch)| {
            world
                .world
                .narrow_phase
                .contact_pairs_with(*ch)
                .map(move |pair| {
                    let (link_is_1, other) = if pair.collider1 == *ch {
                        (true, pair.collider2)
                    } else {
                        (false, pair.collider1)
                    };
                    (k, link_is_1, Tag::decode(colliders[other].user_data), pair)
                })
        })
    }

    /// Strain: a finger closes by turning positively about its link
    /// frames' z axes; a load about the outer joint opposing that is
    /// positive.
    fn add_strain(
        &self,
        r: &mut Readout,
        link: usize,
        frames: &[Isometry3<f64>],
        point: Point3<f64>,
        force: Vector3<f64>,
    ) {
        if link != PALM && link.is_multiple_of(2) {
            let f = (link - 1) / 2;
            let outer = &frames[link];
            let axis = outer.rotation * Vector3::z();
            r.strain[f] -= (point.coords - outer.translation.vector)
                .cross(&force)
                .dot(&axis);
        }
    }

    /// Tactile: the compressive normal force of one contact manifold on a
    /// pad's face, spread over the patch its points span. A sphere touches
    /// at one point, which presses on the nearest cell; a flat face (a
    /// cube's) touches over a polygon whose corners rapier reports as the
    /// points, often at the link's edges beyond every cell, while the
    /// pressure acts on the cells inside it. So a patch's force is shared
    /// equally by a 1 mm lattice over the polygon, each lattice point
    /// pressing on its nearest cell as a single contact would.
    fn add_pressure(
        &self,
        r: &mut Readout,
        pad: Pad,
        frame: &Isometry3<f64>,
        patch: &[(Point3<f64>, Vector3<f64>)],
    ) {
        let cells = self.model.tactile.pad(pad);
        let normal = Vector3::from(cells[0].normal);
        let face = Vector3::from(cells[0].centre).dot(&normal);
        let world_normal = frame.rotation * normal;
        let to_link = frame.inverse();
        let mut force = 0.0;
        let mut points = Vec::with_capacity(patch.len());
        for (point, f) in patch {
            let local = to_link * point;
            if (local.coords.dot(&normal) - face).abs() > PAD_FACE_TOLERANCE {
                continue;
            }
            force += (-world_normal.dot(f)).max(0.0);
            points.push(local.coords - normal * (local.coords.dot(&normal) - face));
        }
        if force <= 0.0 {
            return;
        }
        let samples = patch_lattice(&points, &normal);
        let share = force / samples.len() as f64;
        let values = match pad {
            Pad::Palm => &mut r.tactile.palm,
            Pad::F1 => &mut r.tactile.f1,
            Pad::F2 => &mut r.tactile.f2,
            Pad::F3 => &mut r.tactile.f3,
        };
        for s in samples {
            let (best, dist) = cells
                .iter()
                .enumerate()
                .map(|(i, c)| {
                    let d = s - Vector3::from(c.centre);
                    (i, (d - normal * d.dot(&normal)).norm())
                })
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .expect("24 cells");
            // Beyond a cell's reach the force lands on uninstrumented surface.
            if dist <= CELL_REACH {
                values[best] += share / cells[best].area_cm2();
            }
        }
    }
}

/// Pre-shape joints: spread, and each finger's inner link with the
/// coupled outer link.
pub fn preshape(model: &HandModel, spread: f64, fingers: [f64; 3]) -> [f64; HAND_JOINTS] {
    let mut j = [0.0; HAND_JOINTS];
    j[joint::SPREAD] = spread;
    let ratio = model.drive.inner_ratio / model.drive.outer_ratio;
    for f in Finger::ALL {
        let (i, o) = f.joint_indices();
        j[i] = fingers[f.index()];
        j[o] = model.limits.outer.clamp(fingers[f.index()] * ratio);
    }
    j
}

/// Sum of a pad's cells.
pub fn pad_sum(values: &[f64; CELLS_PER_PAD]) -> f64 {
    values.iter().sum()
}

/// How far from a pad's plane a contact still presses on it, m.
const PAD_FACE_TOLERANCE: f64 = 0.003;
/// How far from a cell's centre (in the pad's plane) a contact still
/// presses on that cell, m.
const CELL_REACH: f64 = 0.006;
/// Spacing of the lattice that spreads a contact patch over the cells, m.
const PATCH_STEP: f64 = 0.001;

/// Points spread evenly over the patch spanned by contact points lying in
/// one plane (normal `normal`): the points themselves for a single point,
/// steps along the segment for points on a line, a lattice over the convex
/// polygon otherwise. Never empty when `points` is not.
fn patch_lattice(points: &[Vector3<f64>], normal: &Vector3<f64>) -> Vec<Vector3<f64>> {
    if points.len() <= 1 {
        return points.to_vec();
    }
    // In-plane axes.
    let u = if normal.x.abs() < 0.9 {
        Vector3::x().cross(normal).normalize()
    } else {
        Vector3::y().cross(normal).normalize()
    };
    let v = normal.cross(&u);
    let origin = points[0];
    let flat: Vec<[f64; 2]> = points
        .iter()
        .map(|p| [(p - origin).dot(&u), (p - origin).dot(&v)])
        .collect();
    let to_3d = |q: [f64; 2]| origin + u * q[0] + v * q[1];
    let hull = convex_hull_2d(&flat);
    let area = polygon_area(&hull);
    if hull.len() >= 3 && area >= PATCH_STEP * PATCH_STEP {
        let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
        for q in &hull {
            for k in 0..2 {
                lo[k] = lo[k].min(q[k]);
                hi[k] = hi[k].max(q[k]);
            }
        }
        let nx = ((hi[0] - lo[0]) / PATCH_STEP).ceil().max(1.0) as usize;
        let ny = ((hi[1] - lo[1]) / PATCH_STEP).ceil().max(1.0) as usize;
        let mut out = Vec::new();
        for i in 0..nx {
            for j in 0..ny {
                let q = [
                    lo[0] + (hi[0] - lo[0]) * (i as f64 + 0.5) / nx as f64,
                    lo[1] + (hi[1] - lo[1]) * (j as f64 + 0.5) / ny as f64,
                ];
                if inside_convex(&hull, q) {
                    out.push(to_3d(q));
                }
            }
        }
        if !out.is_empty() {
            return out;
        }
    }
    // A line (or a sliver): steps between its two farthest points.
    let (mut a, mut b, mut far) = (flat[0], flat[0], 0.0);
    for p in &flat {
        for q in &flat {
            let d = (p[0] - q[0]).hypot(p[1] - q[1]);
            if d > far {
                (a, b, far) = (*p, *q, d);
            }
        }
    }
    let n = (far / PATCH_STEP).ceil().max(1.0) as usize;
    (0..n)
        .map(|i| {
            let t = (i as f64 + 0.5) / n as f64;
            to_3d([a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t])
        })
        .collect()
}

/// Counter-clockwise convex hull (Andrew's monotone chain), collinear
/// points dropped.
fn convex_hull_2d(points: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let mut p = points.to_vec();
    p.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * p.len());
    let push = |hull: &mut Vec<[f64; 2]>, floor: usize, q: [f64; 2]| {
        while hull.len() >= floor + 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], q) <= 0.0
        {
            hull.pop();
        }
        hull.push(q);
    };
    // The lower chain left to right, then the upper one back.
    for q in &p {
        push(&mut hull, 0, *q);
    }
    let lower = hull.len() - 1;
    for q in p.iter().rev().skip(1) {
        push(&mut hull, lower, *q);
    }
    hull.pop();
    hull
}

fn polygon_area(poly: &[[f64; 2]]) -> f64 {
    let n = poly.len();
    (0..n)
        .map(|i| {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum::<f64>()
        .abs()
        / 2.0
}

/// Whether `q` lies in a counter-clockwise convex polygon (edges included).
fn inside_convex(poly: &[[f64; 2]], q: [f64; 2]) -> bool {
    let n = poly.len();
    (0..n).all(|i| {
        let (a, b) = (poly[i], poly[(i + 1) % n]);
        (b[0] - a[0]) * (q[1] - a[1]) - (b[1] - a[1]) * (q[0] - a[0]) >= -1e-12
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_contact_normal_names_the_face_it_leaves() {
        let palm = Vector3::z();
        let finger = Vector3::y();
        let f = |link, n: [f64; 3], front| LinkFace::of(link, &Vector3::from(n), front);
        assert_eq!(f(PALM, [0.1, 0.0, 1.0], &palm), LinkFace::Front);
        assert_eq!(f(PALM, [0.0, 0.2, -1.0], &palm), LinkFace::Back);
        assert_eq!(f(PALM, [-1.0, 0.3, 0.5], &palm), LinkFace::Side);
        assert_eq!(f(PALM, [0.0, 1.0, 0.2], &palm), LinkFace::Side);
        for link in [1, 2, 6] {
            assert_eq!(f(link, [0.2, 2.0, 0.0], &finger), LinkFace::Front);
            assert_eq!(f(link, [0.0, -1.0, 0.4], &finger), LinkFace::Back);
            assert_eq!(f(link, [0.1, 0.3, -1.0], &finger), LinkFace::Side);
            assert_eq!(f(link, [1.0, 0.3, 0.2], &finger), LinkFace::Tip);
            assert_eq!(f(link, [-1.0, -0.3, 0.2], &finger), LinkFace::Base);
        }
    }

    #[test]
    fn a_hull_keeps_the_corners_counter_clockwise() {
        let pts = [
            [0.0, 0.0],
            [2.0, 0.0],
            [1.0, 1.0],
            [2.0, 2.0],
            [0.0, 2.0],
            [1.0, 0.0],
        ];
        let hull = convex_hull_2d(&pts);
        assert_eq!(hull, vec![[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]]);
        assert!((polygon_area(&hull) - 4.0).abs() < 1e-12);
        assert!(inside_convex(&hull, [1.0, 1.0]) && inside_convex(&hull, [2.0, 1.0]));
        assert!(!inside_convex(&hull, [2.1, 1.0]));
    }

    #[test]
    fn a_patch_spreads_over_its_polygon_a_point_stays_a_point() {
        let n = Vector3::y();
        let one = [Vector3::new(0.01, 0.0, 0.002)];
        assert_eq!(patch_lattice(&one, &n), one.to_vec());
        // A 25 x 25 mm square face: its corners in, 625 lattice points out,
        // centred on the square.
        let square: Vec<Vector3<f64>> = [
            (0.0, -0.0125),
            (0.025, -0.0125),
            (0.025, 0.0125),
            (0.0, 0.0125),
        ]
        .iter()
        .map(|&(x, z)| Vector3::new(x, 0.0, z))
        .collect();
        let lattice = patch_lattice(&square, &n);
        assert_eq!(lattice.len(), 625);
        let mean = lattice.iter().sum::<Vector3<f64>>() / lattice.len() as f64;
        assert!(
            (mean - Vector3::new(0.0125, 0.0, 0.0)).norm() < 1e-9,
            "{mean}"
        );
        assert!(lattice.iter().all(|p| p.y.abs() < 1e-12));
        // An edge: steps along it.
        let edge = [
            Vector3::new(0.0, 0.0, -0.005),
            Vector3::new(0.0, 0.0, 0.005),
        ];
        let steps = patch_lattice(&edge, &n);
        assert_eq!(steps.len(), 10);
        assert!(steps.iter().all(|p| p.x.abs() < 1e-12 && p.z.abs() < 0.005));
    }
}
