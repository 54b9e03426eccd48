//! The UR5e arm model: forward kinematics on the vendor's (standard) DH
//! table, closed-form inverse kinematics with all solutions, and the hand's
//! mounting on the flange, the velocity of any point the arm carries, and
//! the joint torques that hold the arm's own weight and a load (the
//! link masses Universal Robots publishes for dynamics).
//!
//! Frames: the arm base frame as the controller reports poses in it (z up,
//! the DH base), the flange (tool0, DH frame 6), the TCP (what
//! `actual_TCP_pose` reports: flange * `tcp`), and the hand frame (flange *
//! `mount`, the hand model's base; see [`crate::hand`]).

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::{FRAC_PI_2, PI, TAU};

use crate::msg::ARM_JOINTS;
use crate::GRAVITY;

/// The hand frame over a point of the table, palm facing down, turned
/// `yaw` rad about the vertical: how every grasp holds the hand.
pub fn hand_down(x: f64, y: f64, z: f64, yaw: f64) -> Isometry3<f64> {
    let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), PI);
    Isometry3::from_parts(Translation3::new(x, y, z), rot)
}

/// A pose as UR reports it: x, y, z in m and a rotation vector in rad.
pub type UrPose = [f64; 6];

/// Converts a UR pose (position + rotation vector) to an isometry.
pub fn pose_to_iso(p: &UrPose) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::from_scaled_axis(Vector3::new(p[3], p[4], p[5])),
    )
}

/// Converts an isometry to a UR pose; the rotation vector's angle is in
/// [0, pi], as the controller reports it.
pub fn iso_to_pose(iso: &Isometry3<f64>) -> UrPose {
    let t = iso.translation.vector;
    let r = iso.rotation.scaled_axis();
    [t.x, t.y, t.z, r.x, r.y, r.z]
}

/// The UR5e's kinematic parameters and how the hand and TCP sit on it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmModel {
    /// Standard DH d, m.
    pub d: [f64; ARM_JOINTS],
    /// Standard DH a, m.
    pub a: [f64; ARM_JOINTS],
    /// Standard DH alpha, rad.
    pub alpha: [f64; ARM_JOINTS],
    /// Joint limits (symmetric), rad.
    pub joint_limit: f64,
    /// The hand frame in the flange frame (adapter plate and the hand's
    /// rotation on it). Unverified default: the hand base on the flange.
    pub mount: UrPose,
    /// The TCP the controller is configured with, in the flange frame. By
    /// default the hand frame, so `tcp_pose` is where the hand is.
    pub tcp: UrPose,
}

impl Default for ArmModel {
    fn default() -> Self {
        ArmModel {
            d: [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996],
            a: [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0],
            alpha: [FRAC_PI_2, 0.0, 0.0, FRAC_PI_2, -FRAC_PI_2, 0.0],
            joint_limit: TAU,
            mount: [0.0; 6],
            tcp: [0.0; 6],
        }
    }
}

/// Forward kinematics of one joint configuration, in the base frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmPose {
    /// Frame after each joint, DH frames 1..6 (the last is the flange).
    pub links: [Isometry3<f64>; ARM_JOINTS],
    pub flange: Isometry3<f64>,
    pub tcp: Isometry3<f64>,
    pub hand: Isometry3<f64>,
}

/// Why inverse kinematics found no configuration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IkError {
    #[error("pose ({x:.4}, {y:.4}, {z:.4}) m is out of the UR5e's reach")]
    Unreachable { x: f64, y: f64, z: f64 },
    #[error("pose has a non-finite value: {0:?}")]
    NotFinite(UrPose),
    #[error("no solution lies within the joint limits of +-{limit_deg:.0} deg")]
    OutOfLimits { limit_deg: f64 },
    #[error("q{joint} = {deg:.1} deg is outside the joint limits of +-{limit_deg:.0} deg")]
    JointOutOfLimits {
        joint: usize,
        deg: f64,
        limit_deg: f64,
    },
}

/// Standard DH step: RotZ(theta) TransZ(d) TransX(a) RotX(alpha).
fn dh(a: f64, alpha: f64, d: f64, theta: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_scaled_axis(Vector3::z() * theta),
    ) * Isometry3::translation(a, 0.0, d)
        * Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_scaled_axis(Vector3::x() * alpha),
        )
}

/// Wraps an angle to (-pi, pi].
pub fn wrap(a: f64) -> f64 {
    let w = a.rem_euclid(TAU);
    if w > PI {
        w - TAU
    } else {
        w
    }
}

impl ArmModel {
    fn joint(&self, i: usize, q: f64) -> Isometry3<f64> {
        dh(self.a[i], self.alpha[i], self.d[i], q)
    }

    pub fn mount_iso(&self) -> Isometry3<f64> {
        pose_to_iso(&self.mount)
    }

    pub fn tcp_iso(&self) -> Isometry3<f64> {
        pose_to_iso(&self.tcp)
    }

    /// The TCP pose that puts the hand frame at `hand`.
    pub fn tcp_for_hand(&self, hand: &Isometry3<f64>) -> Isometry3<f64> {
        hand * self.mount_iso().inverse() * self.tcp_iso()
    }

    /// Forward kinematics: every link frame, the flange, TCP and hand.
    pub fn forward(&self, q: &[f64; ARM_JOINTS]) -> ArmPose {
        let mut t = Isometry3::identity();
        let links = std::array::from_fn(|i| {
            t *= self.joint(i, q[i]);
            t
        });
        let flange = links[ARM_JOINTS - 1];
        ArmPose {
            links,
            flange,
            tcp: flange * self.tcp_iso(),
            hand: flange * self.mount_iso(),
        }
    }

    /// All closed-form solutions (up to 8) that put the flange at `flange`,
    /// each joint wrapped to (-pi, pi]. At a wrist singularity (q5 = 0)
    /// q6 is not determined and takes `q6_hint`.
    pub fn inverse_flange(
        &self,
        flange: &Isometry3<f64>,
        q6_hint: f64,
    ) -> Result<Vec<[f64; ARM_JOINTS]>, IkError> {
        let (d, a) = (&self.d, &self.a);
        let r = flange.rotation.to_rotation_matrix();
        let r = r.matrix();
        let p = flange.translation.vector;
        if !(p.iter().chain(r.iter()).all(|v| v.is_finite())) {
            return Err(IkError::NotFinite(iso_to_pose(flange)));
        }
        let unreachable = IkError::Unreachable {
            x: p.x,
            y: p.y,
            z: p.z,
        };
        // Wrist centre (origin of frame 5): back from the flange along z6.
        let p05 = p - d[5] * r.column(2);
        let rho = p05.x.hypot(p05.y);
        if rho < d[3].abs() {
            return Err(unreachable);
        }
        let psi = p05.y.atan2(p05.x);
        let phi = (d[3] / rho).clamp(-1.0, 1.0).acos();
        let mut out = Vec::with_capacity(8);
        for q1 in [psi + phi + FRAC_PI_2, psi - phi + FRAC_PI_2] {
            let (s1, c1) = q1.sin_cos();
            let c5 = (p.x * s1 - p.y * c1 - d[3]) / d[5];
            if c5.abs() > 1.0 + 1e-9 {
                continue;
            }
            let q5a = c5.clamp(-1.0, 1.0).acos();
            for q5 in [q5a, -q5a] {
                let s5 = q5.sin();
                let q6 = if s5.abs() < 1e-10 {
                    q6_hint
                } else {
                    ((-r[(0, 1)] * s1 + r[(1, 1)] * c1) / s5)
                        .atan2((r[(0, 0)] * s1 - r[(1, 0)] * c1) / s5)
                };
                // Frame 4 in frame 1: the planar shoulder-elbow-wrist chain.
                let t14 = self.joint(0, q1).inverse()
                    * flange
                    * self.joint(5, q6).inverse()
                    * self.joint(4, q5).inverse();
                let p14 = t14.translation.vector;
                let len2 = p14.x * p14.x + p14.y * p14.y;
                let c3 = (len2 - a[1] * a[1] - a[2] * a[2]) / (2.0 * a[1] * a[2]);
                if c3.abs() > 1.0 + 1e-9 {
                    continue;
                }
                let q3a = c3.clamp(-1.0, 1.0).acos();
                let r14 = t14.rotation.to_rotation_matrix();
                let q234 = r14[(1, 0)].atan2(r14[(0, 0)]);
                for q3 in [q3a, -q3a] {
                    let q2 = p14.y.atan2(p14.x) - (a[2] * q3.sin()).atan2(a[1] + a[2] * q3.cos());
                    let q4 = q234 - q2 - q3;
                    out.push([q1, q2, q3, q4, q5, q6].map(wrap));
                }
            }
        }
        if out.is_empty() {
            return Err(unreachable);
        }
        Ok(out)
    }

    /// All solutions that put the TCP at `tcp` (base frame).
    pub fn inverse_tcp(
        &self,
        tcp: &Isometry3<f64>,
        q6_hint: f64,
    ) -> Result<Vec<[f64; ARM_JOINTS]>, IkError> {
        self.inverse_flange(&(tcp * self.tcp_iso().inverse()), q6_hint)
    }

    /// Each joint of `q` moved by whole turns to lie nearest `seed`, within
    /// the joint limits.
    pub fn unwrap_near(
        &self,
        q: &[f64; ARM_JOINTS],
        seed: &[f64; ARM_JOINTS],
    ) -> [f64; ARM_JOINTS] {
        std::array::from_fn(|i| {
            [-TAU, 0.0, TAU]
                .iter()
                .map(|k| q[i] + k)
                .filter(|v| v.abs() <= self.joint_limit + 1e-12)
                .min_by(|x, y| (x - seed[i]).abs().total_cmp(&(y - seed[i]).abs()))
                .unwrap_or(q[i])
        })
    }

    /// The solution nearest to `seed` (least sum of squared joint moves),
    /// with every joint unwrapped towards the seed.
    pub fn inverse_nearest(
        &self,
        tcp: &Isometry3<f64>,
        seed: &[f64; ARM_JOINTS],
    ) -> Result<[f64; ARM_JOINTS], IkError> {
        let cost = |q: &[f64; ARM_JOINTS]| {
            (0..ARM_JOINTS)
                .map(|i| (q[i] - seed[i]).powi(2))
                .sum::<f64>()
        };
        self.inverse_tcp(tcp, seed[5])?
            .iter()
            .map(|q| self.unwrap_near(q, seed))
            .filter(|q| q.iter().all(|v| v.abs() <= self.joint_limit + 1e-12))
            .min_by(|x, y| cost(x).total_cmp(&cost(y)))
            .ok_or(IkError::OutOfLimits {
                limit_deg: self.joint_limit.to_degrees(),
            })
    }
}

/// One UR5e link's mass (kg) and centre of mass in the link's own DH frame
/// (frame i after joint i), m.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinkMass {
    pub mass: f64,
    pub com: [f64; 3],
}

/// The UR5e's links as Universal Robots publishes them for dynamics
/// calculations (base, shoulder, elbow, wrist 1, wrist 2, wrist 3).
pub const UR5E_LINKS: [LinkMass; ARM_JOINTS] = [
    LinkMass {
        mass: 3.761,
        com: [0.0, -0.02561, 0.00193],
    },
    LinkMass {
        mass: 8.058,
        com: [0.2125, 0.0, 0.11336],
    },
    LinkMass {
        mass: 2.846,
        com: [0.15, 0.0, 0.0265],
    },
    LinkMass {
        mass: 1.37,
        com: [0.0, -0.0018, 0.01634],
    },
    LinkMass {
        mass: 1.3,
        com: [0.0, 0.0018, 0.01634],
    },
    LinkMass {
        mass: 0.365,
        com: [0.0, 0.0, -0.001159],
    },
];

/// What hangs on the flange (the hand): its mass, kg, and centre of
/// gravity in the flange frame, m, as a controller's payload setting.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Payload {
    pub mass: f64,
    pub cog: [f64; 3],
}

/// A load on one link of the arm: a force (N) acting at a point and a
/// couple (N m), all in the base frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Load {
    /// The link it acts on, 0 (base) to 5 (wrist 3, which carries the
    /// flange): only joints up to it feel the load.
    pub link: usize,
    pub point: Vector3<f64>,
    pub force: Vector3<f64>,
    pub couple: Vector3<f64>,
}

impl ArmPose {
    /// Joint i's axis (unit, base frame) and a point on it: joint i turns
    /// about z of DH frame i-1 (the base frame for joint 0).
    pub fn joint_axis(&self, i: usize) -> (Vector3<f64>, Vector3<f64>) {
        match i {
            0 => (Vector3::z(), Vector3::zeros()),
            _ => (
                self.links[i - 1].rotation * Vector3::z(),
                self.links[i - 1].translation.vector,
            ),
        }
    }

    /// Linear and angular velocity of a point carried by `link`, at joint
    /// velocities `qd`: every joint up to the link turns it.
    pub fn point_velocity(
        &self,
        link: usize,
        point: &Vector3<f64>,
        qd: &[f64; ARM_JOINTS],
    ) -> (Vector3<f64>, Vector3<f64>) {
        (0..=link.min(ARM_JOINTS - 1)).fold((Vector3::zeros(), Vector3::zeros()), |(v, w), i| {
            let (z, o) = self.joint_axis(i);
            (v + z.cross(&(point - o)) * qd[i], w + z * qd[i])
        })
    }

    /// Link i's centre of mass in the base frame.
    pub fn link_com(&self, i: usize) -> Vector3<f64> {
        (self.links[i] * Point3::from(UR5E_LINKS[i].com)).coords
    }

    /// The torque each joint's motor gives to hold `loads` still: minus
    /// the moment of the loads about the joint's axis (the transpose of the
    /// point's Jacobian applied to the load). Quasi-static: no inertia.
    pub fn holding_torques(&self, loads: &[Load]) -> [f64; ARM_JOINTS] {
        std::array::from_fn(|i| {
            let (z, o) = self.joint_axis(i);
            -loads
                .iter()
                .filter(|l| l.link >= i)
                .map(|l| z.dot(&((l.point - o).cross(&l.force) + l.couple)))
                .sum::<f64>()
        })
    }

    /// The gravity load of every link of the arm.
    pub fn link_weights(&self) -> [Load; ARM_JOINTS] {
        std::array::from_fn(|i| Load {
            link: i,
            point: self.link_com(i),
            force: Vector3::new(0.0, 0.0, -UR5E_LINKS[i].mass * GRAVITY),
            couple: Vector3::zeros(),
        })
    }

    /// The payload's gravity load, at its centre of gravity on the flange.
    pub fn payload_weight(&self, payload: &Payload) -> Load {
        Load {
            link: ARM_JOINTS - 1,
            point: (self.flange * Point3::from(payload.cog)).coords,
            force: Vector3::new(0.0, 0.0, -payload.mass * GRAVITY),
            couple: Vector3::zeros(),
        }
    }
}

#[cfg(test)]
mod tests;
