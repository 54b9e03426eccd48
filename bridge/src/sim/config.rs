//! Everything the simulator can be told, with defaults and their reasons
//! (docs/simulator.md). All lengths m, masses kg, times s, angles rad.

use serde::{Deserialize, Serialize};

use handful_core::msg::ObjectKind;

use super::SimError;

/// Physical properties of one object kind.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectSpec {
    pub kind: ObjectKind,
    /// Ball diameter or cube edge.
    pub size: f64,
    pub mass: f64,
    pub friction: f64,
    pub restitution: f64,
}

impl ObjectSpec {
    /// A regulation ping-pong ball: 40 mm, 2.7 g, celluloid/ABS shell.
    pub fn ball() -> Self {
        ObjectSpec {
            kind: ObjectKind::Ball,
            size: ObjectKind::Ball.nominal_size(),
            mass: 0.0027,
            friction: 0.4,
            restitution: 0.5,
        }
    }

    /// The paper's simulated cube (it gives no size or mass): 25 mm, 5 g.
    pub fn cube() -> Self {
        ObjectSpec {
            kind: ObjectKind::Cube,
            size: ObjectKind::Cube.nominal_size(),
            mass: 0.005,
            friction: 0.7,
            restitution: 0.1,
        }
    }

    /// The target domain's foam cube (the paper's real objects, "light"):
    /// 30 mm, 2 g, grippy and dead (foam barely bounces).
    pub fn foam_cube() -> Self {
        ObjectSpec {
            kind: ObjectKind::FoamCube,
            size: ObjectKind::FoamCube.nominal_size(),
            mass: 0.002,
            friction: 0.9,
            restitution: 0.05,
        }
    }

    pub fn for_kind(kind: ObjectKind) -> Self {
        match kind {
            ObjectKind::Ball => Self::ball(),
            ObjectKind::Cube => Self::cube(),
            ObjectKind::FoamCube => Self::foam_cube(),
        }
    }

    /// Volume of one object, m^3.
    pub fn volume(&self) -> f64 {
        self.kind.volume_of(self.size)
    }

    /// Distance from the centre to the lowest point when resting flat.
    pub fn half_height(&self) -> f64 {
        self.size / 2.0
    }

    pub fn weight(&self) -> f64 {
        self.mass * GRAVITY
    }
}

pub use handful_core::GRAVITY;

/// The bin, standing on the table (the table top is z = 0 of the arm base).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BinSpec {
    /// Inner size x, y, z.
    pub inner: [f64; 3],
    /// Centre of the bin floor (= table top) in the arm base frame.
    pub origin: [f64; 3],
    pub wall_thickness: f64,
    pub friction: f64,
}

impl Default for BinSpec {
    fn default() -> Self {
        BinSpec {
            inner: [0.30, 0.30, 0.15],
            origin: [0.10, -0.50, 0.0],
            wall_thickness: 0.01,
            friction: 0.3,
        }
    }
}

impl BinSpec {
    /// The pick protocols' second bin: 0.25 m square, as deep as this
    /// one, on the table 5 cm beyond this one's +x wall.
    pub fn beside(&self) -> BinSpec {
        let inner = [0.25, 0.25, self.inner[2]];
        let t = self.wall_thickness;
        BinSpec {
            inner,
            origin: [
                self.origin[0] + self.inner[0] / 2.0 + 2.0 * t + 0.05 + inner[0] / 2.0,
                self.origin[1],
                self.origin[2],
            ],
            ..*self
        }
    }

    /// Whether a point lies inside the walls, no higher than the rim and
    /// an object `size` above it.
    pub fn holds(&self, p: [f64; 3], size: f64) -> bool {
        (p[0] - self.origin[0]).abs() <= self.inner[0] / 2.0
            && (p[1] - self.origin[1]).abs() <= self.inner[1] / 2.0
            && p[2] >= self.floor_z()
            && p[2] <= self.rim_z() + size
    }

    pub fn floor_z(&self) -> f64 {
        self.origin[2]
    }
    pub fn rim_z(&self) -> f64 {
        self.origin[2] + self.inner[2]
    }
}

/// Solver settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhysicsSpec {
    /// Physics step.
    pub dt: f64,
    /// Arm states per physics step (4 ms / 2 = 500 Hz, the UR5e's rate).
    pub arm_per_step: u32,
    /// Hand state every this many steps (4 ms: 250 Hz).
    pub hand_every: u32,
    /// Scene state every this many steps.
    pub scene_every: u32,
    /// rapier's substeps per step (4 ms / 4: 1 ms substeps).
    pub solver_iterations: usize,
    /// Constraint iterations within each substep.
    pub pgs_iterations: usize,
    /// Objects further than this (horizontally) from the grasp axis are
    /// frozen during a trial: a settled pile does not move far from the
    /// hand, and frozen objects cost nothing.
    pub freeze_radius: f64,
    pub linear_damping: f64,
    pub angular_damping: f64,
    /// Natural frequency of the contact springs, Hz.
    pub contact_frequency: f64,
    /// Freeze the pile once the lifted hand is clear of it.
    pub freeze_cleared_pile: bool,
}

impl Default for PhysicsSpec {
    fn default() -> Self {
        PhysicsSpec {
            dt: 0.004,
            arm_per_step: 2,
            hand_every: 1,
            scene_every: 12,
            solver_iterations: 4,
            pgs_iterations: 1,
            freeze_radius: 0.16,
            linear_damping: 0.2,
            angular_damping: 0.5,
            contact_frequency: 300.0,
            freeze_cleared_pile: true,
        }
    }
}

/// The finger drives and the hand's contact material.
///
/// Each finger link is driven through a single-start worm into a worm
/// gear, which the load cannot turn back: a link's worm moves only while
/// its motor drives it, at the motor's speed, and stops when the drive
/// carries the motor's torque (the breakaway torque on an engaged inner
/// link, the stall torque otherwise); a worm the motor does not drive
/// stands still. The link is sprung to its worm through the drive train's
/// stiffness (docs/simulator.md, The hand).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandDriveSpec {
    /// Inner-link speed while closing with the clutch engaged, rad/s.
    pub close_speed: f64,
    /// Drive torque on the outer joint at which the motor stalls, N m.
    pub stall_torque: f64,
    /// Friction of the link surfaces (rubber-covered pads).
    pub friction: f64,
    /// Longest close before the fingers are declared stalled, s.
    pub max_close_time: f64,
    /// Link masses, kg (the BH8-282 weighs 1.2 kg; a finger about 0.1 kg).
    pub inner_mass: f64,
    pub outer_mass: f64,
    pub palm_mass: f64,
    /// Stiffness of the drive train between a worm and its link (gears and
    /// the outer link's cable), N m/rad, and its damping, N m s/rad. A
    /// stalled finger keeps its grip through this spring's deflection
    /// (stall torque / stiffness), and a load deflects a held link by load
    /// / stiffness and no further.
    pub motor_stiffness: f64,
    pub motor_damping: f64,
    /// Viscous damping of each finger joint, N m s/rad.
    pub link_damping: f64,
    /// Most torque a worm gear holds before it gives, N m. A worm drive
    /// does not back-drive: this only has to stand above any load the
    /// pile can put on a link (a few N m at most), so that the gear, not
    /// the solver, decides.
    pub hold_torque: f64,
}

impl Default for HandDriveSpec {
    fn default() -> Self {
        HandDriveSpec {
            close_speed: 1.5,
            stall_torque: 0.25,
            friction: 0.8,
            max_close_time: 1.5,
            inner_mass: 0.06,
            outer_mass: 0.04,
            palm_mass: 0.8,
            motor_stiffness: 100.0,
            motor_damping: 0.2,
            link_damping: 0.1,
            hold_torque: 20.0,
        }
    }
}

/// Speeds and distances of the trial protocol.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProtocolSpec {
    /// Height of the hand's lowest point above the pile top at the start.
    pub approach_clearance: f64,
    pub descend_speed: f64,
    pub lift_height: f64,
    pub lift_speed: f64,
    /// Time held still after the lift before counting.
    pub hold_time: f64,
    /// Closest the hand's lowest point may come to the bin floor.
    pub floor_clearance: f64,
}

impl Default for ProtocolSpec {
    fn default() -> Self {
        ProtocolSpec {
            approach_clearance: 0.02,
            descend_speed: 0.4,
            lift_height: 0.20,
            lift_speed: 0.5,
            hold_time: 0.3,
            floor_clearance: 0.004,
        }
    }
}

/// The pile: what, how many, and how it is made.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PileSpec {
    pub object: ObjectSpec,
    pub count: usize,
    /// Longest settling time after the drop, s.
    pub max_settle_time: f64,
    /// Settled when every object moves slower than this, m/s.
    pub settle_speed: f64,
}

impl PileSpec {
    pub fn new(kind: ObjectKind, count: usize) -> Self {
        PileSpec {
            object: ObjectSpec::for_kind(kind),
            count,
            max_settle_time: 3.0,
            settle_speed: 0.005,
        }
    }
}

/// Objects in the default pile: 150 balls stand about three layers deep in
/// the 0.30 m bin, so the palm reaches the top layer while the fingertips
/// go down through the pile (60 make a single layer under the fingertips
/// alone; docs/simulator.md).
pub const DEFAULT_PILE_COUNT: usize = 150;

/// The whole simulator configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    pub bin: BinSpec,
    pub pile: PileSpec,
    pub physics: PhysicsSpec,
    pub drive: HandDriveSpec,
    pub protocol: ProtocolSpec,
    /// Arm joints the first inverse kinematics starts from (elbow up, hand
    /// down over the bin), rad.
    pub arm_home: [f64; 6],
}

impl SimConfig {
    /// Refuses a configuration the simulated hand could not obey: one
    /// that would let a joint be driven or pushed out of its range, or
    /// that makes no physical sense. The error names the field.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |field: &str, value: f64, must: &str| {
            Err(SimError::BadConfig(format!("{field} = {value}: {must}")))
        };
        let positive = |field: &str, value: f64, unit: &str| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                bad(field, value, &format!("must be a positive {unit}"))
            }
        };
        let (pile, o, b) = (&self.pile, &self.pile.object, &self.bin);
        positive("pile.object.size", o.size, "size (m)")?;
        positive("pile.object.mass", o.mass, "mass (kg)")?;
        positive("pile.max_settle_time", pile.max_settle_time, "time (s)")?;
        positive("pile.settle_speed", pile.settle_speed, "speed (m/s)")?;
        for (field, v) in [
            ("pile.object.friction", o.friction),
            ("bin.friction", b.friction),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(field, v, "must be zero or positive");
            }
        }
        if !(0.0..=1.0).contains(&o.restitution) {
            return bad(
                "pile.object.restitution",
                o.restitution,
                "must be between 0 and 1",
            );
        }
        for (axis, v) in ["x", "y", "z"].into_iter().zip(b.inner) {
            positive(&format!("bin.inner.{axis}"), v, "size (m)")?;
        }
        positive("bin.wall_thickness", b.wall_thickness, "thickness (m)")?;
        let d = &self.drive;
        positive("drive.close_speed", d.close_speed, "speed (rad/s)")?;
        positive("drive.stall_torque", d.stall_torque, "torque (N m)")?;
        positive("drive.hold_torque", d.hold_torque, "torque (N m)")?;
        positive("drive.max_close_time", d.max_close_time, "time (s)")?;
        positive("drive.inner_mass", d.inner_mass, "mass (kg)")?;
        positive("drive.outer_mass", d.outer_mass, "mass (kg)")?;
        positive("drive.palm_mass", d.palm_mass, "mass (kg)")?;
        positive(
            "drive.motor_stiffness",
            d.motor_stiffness,
            "stiffness (N m/rad)",
        )?;
        for (field, v) in [
            ("drive.motor_damping", d.motor_damping),
            ("drive.link_damping", d.link_damping),
            ("drive.friction", d.friction),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(field, v, "must be zero or positive");
            }
        }
        if d.hold_torque < d.stall_torque {
            return bad(
                "drive.hold_torque",
                d.hold_torque,
                &format!(
                    "a worm gear that holds less than the stall torque ({} N m) would let \
                     the load turn a stalled link back",
                    d.stall_torque
                ),
            );
        }
        let p = &self.physics;
        positive("physics.dt", p.dt, "time step (s)")?;
        positive(
            "physics.contact_frequency",
            p.contact_frequency,
            "frequency (Hz)",
        )?;
        positive("physics.freeze_radius", p.freeze_radius, "distance (m)")?;
        for (field, v) in [
            ("physics.solver_iterations", p.solver_iterations as u32),
            ("physics.pgs_iterations", p.pgs_iterations as u32),
            ("physics.arm_per_step", p.arm_per_step),
            ("physics.hand_every", p.hand_every),
            ("physics.scene_every", p.scene_every),
        ] {
            if v == 0 {
                return bad(field, 0.0, "must be at least 1");
            }
        }
        let pr = &self.protocol;
        positive("protocol.descend_speed", pr.descend_speed, "speed (m/s)")?;
        positive("protocol.lift_speed", pr.lift_speed, "speed (m/s)")?;
        positive("protocol.lift_height", pr.lift_height, "height (m)")?;
        if !(pr.hold_time.is_finite() && pr.hold_time >= 0.0) {
            return bad(
                "protocol.hold_time",
                pr.hold_time,
                "must be zero or positive",
            );
        }
        Ok(())
    }

    /// This configuration with a pile of `count` objects of `kind`: the
    /// configured object's properties if it is of that kind, the kind's
    /// defaults otherwise.
    pub fn with_pile(&self, kind: ObjectKind, count: usize) -> SimConfig {
        let mut pile = if self.pile.object.kind == kind {
            self.pile
        } else {
            PileSpec::new(kind, count)
        };
        pile.count = count;
        SimConfig {
            pile,
            ..self.clone()
        }
    }
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            bin: BinSpec::default(),
            pile: PileSpec::new(ObjectKind::Ball, DEFAULT_PILE_COUNT),
            physics: PhysicsSpec::default(),
            drive: HandDriveSpec::default(),
            protocol: ProtocolSpec::default(),
            arm_home: [90f64, -70.0, 100.0, -120.0, -90.0, 0.0].map(f64::to_radians),
        }
    }
}
