//! The rapier world: table, bin and pile. Piles are dropped from random
//! poses and settled, or restored from a snapshot of a settled pile.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

use handful_core::msg::MAX_SCENE_OBJECTS;

use super::config::{BinSpec, PhysicsSpec, PileSpec, GRAVITY};
use super::SimError;

/// What a collider is, kept in its user data.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tag {
    Static,
    Object(usize),
    HandLink(usize),
}

impl Tag {
    pub fn encode(self) -> u128 {
        match self {
            Tag::Static => 1 << 32,
            Tag::Object(i) => (2 << 32) | i as u128,
            Tag::HandLink(i) => (3 << 32) | i as u128,
        }
    }
    pub fn decode(v: u128) -> Tag {
        let i = (v & 0xffff_ffff) as usize;
        match v >> 32 {
            2 => Tag::Object(i),
            3 => Tag::HandLink(i),
            _ => Tag::Static,
        }
    }
}

/// Converts our f64 poses to rapier's f32 ones (plain numbers between the
/// two math libraries).
pub fn to_pose(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.quaternion();
    Pose::from_parts(
        Vector::new(t.x as f32, t.y as f32, t.z as f32),
        Rotation::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32).normalize(),
    )
}

pub fn from_pose(p: &Pose) -> Isometry3<f64> {
    let t = p.translation;
    let q = p.rotation;
    Isometry3::from_parts(
        Translation3::new(t.x as f64, t.y as f64, t.z as f64),
        UnitQuaternion::new_normalize(nalgebra::Quaternion::new(
            q.w as f64, q.x as f64, q.y as f64, q.z as f64,
        )),
    )
}

pub fn v3(v: Vector) -> Vector3<f64> {
    Vector3::new(v.x as f64, v.y as f64, v.z as f64)
}

/// One object's pose in a settled pile.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectPose {
    pub position: [f64; 3],
    /// Quaternion x, y, z, w.
    pub orientation: [f64; 4],
}

/// A settled pile that can be restored: the same snapshot always gives
/// the same world.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PileSnapshot {
    pub pile: PileSpec,
    pub bin: BinSpec,
    pub seed: u64,
    /// Simulated time the pile took to settle.
    pub settle_seconds: f64,
    pub objects: Vec<ObjectPose>,
}

impl PileSnapshot {
    /// Height of the pile's top surface: the 90th percentile of the
    /// objects' tops (a lone object perched on top does not count).
    pub fn top_z(&self) -> f64 {
        let half = self.pile.object.half_height();
        let mut tops: Vec<f64> = self.objects.iter().map(|o| o.position[2] + half).collect();
        if tops.is_empty() {
            return self.bin.floor_z();
        }
        tops.sort_by(f64::total_cmp);
        tops[((tops.len() - 1) as f64 * 0.9).round() as usize]
    }
}

pub struct SimObject {
    pub body: RigidBodyHandle,
    pub collider: ColliderHandle,
}

/// The physics world with its table, bin and objects.
pub struct SimWorld {
    pub world: PhysicsWorld,
    pub bin: BinSpec,
    pub pile: PileSpec,
    pub physics: PhysicsSpec,
    pub objects: Vec<SimObject>,
}

const LENGTH_UNIT: f64 = 0.02;

fn integration(physics: &PhysicsSpec) -> IntegrationParameters {
    IntegrationParameters {
        dt: physics.dt as f32,
        // Lengths are cm-scale: errors and prediction distances scale with it.
        length_unit: LENGTH_UNIT as f32,
        num_solver_iterations: physics.solver_iterations,
        num_internal_pgs_iterations: physics.pgs_iterations,
        // Plain manifolds carry the per-point impulses the tactile model reads.
        contact_clustering: false,
        // Recycled pairs (rapier's default) keep their normals and points
        // while the bodies move less than a millimetre: good enough for the
        // tactile cells (4.7 mm), and it halves the narrow phase's cost.
        contact_recycling: true,
        // Stiff contacts: rapier scales contact springs with mass, and a
        // 2.7 g ball at the default 30 Hz would let a finger squeeze
        // centimetres into it.
        contact_softness: SpringCoefficients {
            natural_frequency: physics.contact_frequency as f32,
            damping_ratio: 5.0,
        },
        static_contact_softness: SpringCoefficients {
            natural_frequency: physics.contact_frequency as f32,
            damping_ratio: 5.0,
        },
        ..IntegrationParameters::default()
    }
}

/// The bin's walls (and, for the first bin, the table under it).
fn insert_walls(world: &mut PhysicsWorld, bin: &BinSpec, table: bool) {
    let static_collider = |hx: f64, hy: f64, hz: f64, c: [f64; 3]| {
        ColliderBuilder::cuboid(hx as f32, hy as f32, hz as f32)
            .translation(Vector::new(c[0] as f32, c[1] as f32, c[2] as f32))
            .friction(bin.friction as f32)
            .restitution(0.2)
            .user_data(Tag::Static.encode())
    };
    let [ox, oy, oz] = bin.origin;
    let [ix, iy, iz] = bin.inner;
    let t = bin.wall_thickness;
    // The table is the bin's floor.
    if table {
        world.insert_collider(static_collider(1.0, 1.0, 0.05, [ox, oy, oz - 0.05]), None);
    }
    let walls = [
        (
            t / 2.0,
            iy / 2.0 + t,
            iz / 2.0,
            [ox - ix / 2.0 - t / 2.0, oy, oz + iz / 2.0],
        ),
        (
            t / 2.0,
            iy / 2.0 + t,
            iz / 2.0,
            [ox + ix / 2.0 + t / 2.0, oy, oz + iz / 2.0],
        ),
        (
            ix / 2.0,
            t / 2.0,
            iz / 2.0,
            [ox, oy - iy / 2.0 - t / 2.0, oz + iz / 2.0],
        ),
        (
            ix / 2.0,
            t / 2.0,
            iz / 2.0,
            [ox, oy + iy / 2.0 + t / 2.0, oz + iz / 2.0],
        ),
    ];
    for (hx, hy, hz, c) in walls {
        world.insert_collider(static_collider(hx, hy, hz, c), None);
    }
}

impl SimWorld {
    /// An empty bin on the table.
    pub fn new(bin: BinSpec, pile: PileSpec, physics: PhysicsSpec) -> Self {
        let mut world = PhysicsWorld {
            gravity: Vector::new(0.0, 0.0, -GRAVITY as f32),
            integration_parameters: integration(&physics),
            ..PhysicsWorld::default()
        };
        insert_walls(&mut world, &bin, true);
        SimWorld {
            world,
            bin,
            pile,
            physics,
            objects: Vec::new(),
        }
    }

    /// Checks that `pile` fits `bin` before anything is simulated.
    pub fn check_fits(bin: &BinSpec, pile: &PileSpec) -> Result<(), SimError> {
        let o = &pile.object;
        if pile.count > MAX_SCENE_OBJECTS {
            return Err(SimError::PileTooLarge(format!(
                "{} objects exceed the scene's maximum of {MAX_SCENE_OBJECTS}",
                pile.count
            )));
        }
        if !(o.size > 0.0 && o.mass > 0.0) {
            return Err(SimError::BadConfig(format!(
                "object size {} m and mass {} kg must be positive",
                o.size, o.mass
            )));
        }
        if bin.inner.iter().any(|v| *v < 2.0 * o.size) {
            return Err(SimError::PileTooLarge(format!(
                "bin {:?} m is smaller than two objects of {} m",
                bin.inner, o.size
            )));
        }
        // A random pile fills at most about 55% of its volume; it must stay
        // below the rim.
        let height = pile.count as f64 * o.volume() / (0.55 * bin.inner[0] * bin.inner[1]);
        if height > bin.inner[2] {
            return Err(SimError::PileTooLarge(format!(
                "{} objects of {} m would pile {:.3} m high in a bin {:.3} m deep",
                pile.count, o.size, height, bin.inner[2]
            )));
        }
        Ok(())
    }

    fn insert_object(&mut self, pose: &Isometry3<f64>, linvel: Vector3<f64>) {
        let o = self.pile.object;
        let index = self.objects.len();
        let body = RigidBodyBuilder::dynamic()
            .pose(to_pose(pose))
            .linvel(Vector::new(
                linvel.x as f32,
                linvel.y as f32,
                linvel.z as f32,
            ))
            .linear_damping(self.physics.linear_damping as f32)
            .angular_damping(self.physics.angular_damping as f32)
            .build();
        let h = (o.size / 2.0) as f32;
        let shape = if o.kind.is_sphere() {
            ColliderBuilder::ball(h)
        } else {
            ColliderBuilder::cuboid(h, h, h)
        };
        let collider = shape
            .mass(o.mass as f32)
            .friction(o.friction as f32)
            .restitution(o.restitution as f32)
            .user_data(Tag::Object(index).encode());
        let (body, collider) = self.world.insert(body, collider);
        self.objects.push(SimObject { body, collider });
    }

    /// Drops `pile.count` objects from random poses over the bin and lets
    /// them settle. The same seed gives the same pile.
    pub fn drop_pile(
        bin: BinSpec,
        pile: PileSpec,
        physics: PhysicsSpec,
        seed: u64,
    ) -> Result<(SimWorld, PileSnapshot), SimError> {
        Self::check_fits(&bin, &pile)?;
        let mut w = SimWorld::new(bin, pile, physics);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let size = pile.object.size;
        let pitch = size * 1.25;
        let nx = ((bin.inner[0] - size) / pitch).floor().max(1.0) as usize;
        let ny = ((bin.inner[1] - size) / pitch).floor().max(1.0) as usize;
        let x0 = bin.origin[0] - (nx as f64 - 1.0) * pitch / 2.0;
        let y0 = bin.origin[1] - (ny as f64 - 1.0) * pitch / 2.0;
        let jitter = (pitch - size) / 2.0 * 0.9;
        for i in 0..pile.count {
            let layer = i / (nx * ny);
            let cell = i % (nx * ny);
            let p = Vector3::new(
                x0 + (cell % nx) as f64 * pitch + rng.random_range(-jitter..=jitter),
                y0 + (cell / nx) as f64 * pitch + rng.random_range(-jitter..=jitter),
                bin.floor_z() + size + layer as f64 * pitch + rng.random_range(0.0..=size),
            );
            let axis = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            let rot = UnitQuaternion::from_scaled_axis(axis * std::f64::consts::PI);
            let v = Vector3::new(
                rng.random_range(-0.1..0.1),
                rng.random_range(-0.1..0.1),
                rng.random_range(-0.2..0.0),
            );
            w.insert_object(&Isometry3::from_parts(p.into(), rot), v);
        }
        let t = w.settle();
        let snapshot = w.snapshot(seed, t);
        Ok((w, snapshot))
    }

    /// Steps until every object moves slower than the pile's settle speed
    /// (after at least 0.3 s) or its longest settling time is up; returns
    /// the time taken.
    pub fn settle(&mut self) -> f64 {
        let mut t = 0.0;
        let check_every = 25;
        loop {
            for _ in 0..check_every {
                self.world.step();
            }
            t += self.physics.dt * check_every as f64;
            let max_speed = self
                .objects
                .iter()
                .map(|o| self.world.bodies[o.body].linvel().length() as f64)
                .fold(0.0, f64::max);
            if (t > 0.3 && max_speed < self.pile.settle_speed) || t >= self.pile.max_settle_time {
                break;
            }
        }
        t
    }

    /// A second bin's walls on the table (the pick protocols' transfers).
    pub fn add_bin(&mut self, bin: &BinSpec) {
        insert_walls(&mut self.world, bin, false);
    }

    /// The poses of every object now.
    pub fn snapshot(&self, seed: u64, settle_seconds: f64) -> PileSnapshot {
        PileSnapshot {
            pile: self.pile,
            bin: self.bin,
            seed,
            settle_seconds,
            objects: self
                .objects
                .iter()
                .map(|o| {
                    let iso = from_pose(self.world.bodies[o.body].position());
                    let q = iso.rotation.quaternion();
                    ObjectPose {
                        position: iso.translation.vector.into(),
                        orientation: [q.i, q.j, q.k, q.w],
                    }
                })
                .collect(),
        }
    }

    /// A fresh world holding the snapshot's pile at rest.
    pub fn restore(snapshot: &PileSnapshot, physics: PhysicsSpec) -> SimWorld {
        let mut w = SimWorld::new(snapshot.bin, snapshot.pile, physics);
        for o in &snapshot.objects {
            let [x, y, z, qw] = [
                o.orientation[0],
                o.orientation[1],
                o.orientation[2],
                o.orientation[3],
            ];
            let rot = UnitQuaternion::new_normalize(nalgebra::Quaternion::new(qw, x, y, z));
            w.insert_object(
                &Isometry3::from_parts(Vector3::from(o.position).into(), rot),
                Vector3::zeros(),
            );
        }
        w
    }

    pub fn object_pose(&self, i: usize) -> Isometry3<f64> {
        from_pose(self.world.bodies[self.objects[i].body].position())
    }

    /// Freezes every object whose centre is below `z`.
    pub fn freeze_below(&mut self, z: f64) {
        for o in &self.objects {
            let b = &mut self.world.bodies[o.body];
            if (b.translation().z as f64) < z && b.body_type() == RigidBodyType::Dynamic {
                b.set_body_type(RigidBodyType::Fixed, false);
            }
        }
    }

    /// Lets every frozen object within `radius` horizontally of `(x, y)`
    /// move again (a hand that moved to another place in the pile).
    pub fn thaw_within(&mut self, x: f64, y: f64, radius: f64) {
        for o in &self.objects {
            let b = &mut self.world.bodies[o.body];
            let p = b.translation();
            let d = ((p.x as f64 - x).powi(2) + (p.y as f64 - y).powi(2)).sqrt();
            if d <= radius && b.body_type() == RigidBodyType::Fixed {
                b.set_body_type(RigidBodyType::Dynamic, true);
            }
        }
    }

    /// Freezes every object further than `radius` horizontally from
    /// `(x, y)`; returns how many stay dynamic.
    pub fn freeze_outside(&mut self, x: f64, y: f64, radius: f64) -> usize {
        let mut live = 0;
        for o in &self.objects {
            let b = &mut self.world.bodies[o.body];
            let p = b.translation();
            let d = ((p.x as f64 - x).powi(2) + (p.y as f64 - y).powi(2)).sqrt();
            if d > radius {
                b.set_body_type(RigidBodyType::Fixed, false);
            } else {
                live += 1;
            }
        }
        live
    }
}
