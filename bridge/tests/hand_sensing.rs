//! Sensing checks on a hand held still, palm up, with one ball.

use handful_bridge::sim::config::{HandDriveSpec, PileSpec};
use handful_bridge::sim::hand::{pad_sum, preshape, LinkFace, SimHand};
use handful_bridge::sim::world::Tag;
use handful_bridge::sim::*;
use handful_core::hand::{HandModel, Pad};
use handful_core::msg::ObjectKind;
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rapier3d::prelude::*;

/// A palm-up hand 0.3 m above the bin centre with a ball on its palm.
fn hand_with_ball(fingers: f64) -> (SimWorld, SimHand, Isometry3<f64>) {
    let cfg = SimConfig::default();
    let mut w = SimWorld::new(cfg.bin, PileSpec::new(ObjectKind::Ball, 0), cfg.physics);
    let pose = Isometry3::from_parts(
        Translation3::new(cfg.bin.origin[0], cfg.bin.origin[1], 0.3),
        UnitQuaternion::identity(),
    );
    let model = HandModel::default();
    let joints = preshape(&model, 0.0, [fingers; 3]);
    let hand = SimHand::new(&mut w, model, HandDriveSpec::default(), pose, joints);
    let ball = ObjectSpec::ball();
    let body = RigidBodyBuilder::dynamic()
        .translation(Vector::new(
            cfg.bin.origin[0] as f32 + 0.011,
            cfg.bin.origin[1] as f32,
            0.3 + 0.08 + 0.0201,
        ))
        .build();
    let col = ColliderBuilder::ball(0.02)
        .mass(ball.mass as f32)
        .friction(ball.friction as f32)
        .user_data(Tag::Object(0).encode());
    w.world.insert(body, col);
    (w, hand, pose)
}

use handful_bridge::sim::config::ObjectSpec;
use handful_bridge::sim::hand::Readout;

/// Steps the world `steps` times with the palm held at `pose`; the
/// sensors as of the last step.
fn hold_still(w: &mut SimWorld, hand: &mut SimHand, pose: Isometry3<f64>, steps: usize) -> Readout {
    let mut r = hand.read(w, &pose);
    for _ in 0..steps {
        hand.move_palm(w, pose);
        w.world.step();
        hand.read_joints(w);
        r = hand.read(w, &pose);
    }
    r
}

/// The census holds one entry: object 0 on `link`'s `face`, pressing with
/// `weight` (within 5 %).
fn assert_only_contact(hand: &SimHand, w: &SimWorld, link: &str, face: LinkFace, weight: f64) {
    let c = hand.contacts(w);
    assert_eq!(c.len(), 1, "{c:?}");
    assert_eq!((c[0].object, c[0].link, c[0].face), (0, link, face));
    assert!((c[0].force - weight).abs() < 0.05 * weight, "{c:?}");
}

#[test]
fn a_ball_resting_on_the_palm_weighs_its_weight_on_the_cells_under_it() {
    let (mut w, mut hand, pose) = hand_with_ball(0.0);
    let mut support = 0.0;
    let mut last = None;
    for i in 0..500 {
        hand.move_palm(&mut w, pose);
        w.world.step();
        hand.read_joints(&w);
        let r = hand.read(&w, &pose);
        if i >= 400 {
            support += r.support / 100.0;
        }
        last = Some(r);
    }
    let weight = ObjectSpec::ball().weight();
    assert!(
        (support - weight).abs() < 0.1 * weight,
        "wrist support {support} N vs weight {weight} N"
    );
    let r = last.unwrap();
    assert_eq!(r.touching, [0]);
    // Only palm cells under the ball read, and they carry its weight.
    let palm = &r.tactile.palm;
    let pressed: Vec<usize> = (0..24).filter(|&i| palm[i] > 0.0).collect();
    assert!(!pressed.is_empty() && pressed.len() <= 2, "{pressed:?}");
    let force: f64 = pressed
        .iter()
        .map(|&i| palm[i] * hand.model.tactile.pad(Pad::Palm)[i].area_cm2())
        .sum();
    assert!(
        (force - weight).abs() < 0.05 * weight,
        "cells carry {force} N"
    );
    for pad in [&r.tactile.f1, &r.tactile.f2, &r.tactile.f3] {
        assert_eq!(pad_sum(pad), 0.0);
    }
    assert_eq!(r.strain, [0.0; 3]);
    // The contact census puts it on the palm's front, with its weight.
    assert_only_contact(&hand, &w, "palm", LinkFace::Front, weight);
}

#[test]
fn closing_on_a_ball_stalls_the_fingers_and_loads_the_outer_joints() {
    let (mut w, mut hand, pose) = hand_with_ball(0.6);
    let open = hand.joints;
    for _ in 0..100 {
        hand.move_palm(&mut w, pose);
        w.world.step();
        hand.read_joints(&w);
    }
    let mut steps = 0;
    while !hand.all_stalled() && steps < 1000 {
        let dt = w.physics.dt;
        hand.close_step(&mut w, dt);
        hand.move_palm(&mut w, pose);
        w.world.step();
        hand.read_joints(&w);
        steps += 1;
    }
    assert!(
        hand.all_stalled(),
        "fingers still closing after {steps} steps"
    );
    hand.hold(&mut w);
    let r = hold_still(&mut w, &mut hand, pose, 50);
    assert_eq!(r.touching, [0]);
    // Every finger closed past its pre-shape.
    for i in [1, 3, 5] {
        assert!(hand.joints[i] > open[i] + 0.3, "{:?}", hand.joints);
    }
    // The outer links that touch it are loaded against closing.
    assert!(
        r.strain.iter().filter(|s| **s > 0.01).count() >= 2,
        "{:?}",
        r.strain
    );
    assert!(r.strain.iter().all(|s| *s >= 0.0), "{:?}", r.strain);
    let finger_force: f64 = [&r.tactile.f1, &r.tactile.f2, &r.tactile.f3]
        .iter()
        .map(|p| pad_sum(p))
        .sum();
    assert!(finger_force > 0.0);
}

/// A cube resting on F3's outer link, on its pad (`up` = 1) or on its
/// back (`up` = -1), the hand turned so that that face looks up and its
/// fingers straight out.
fn cube_on_f3_outer(up: f64) -> (SimWorld, SimHand, Isometry3<f64>) {
    let cfg = SimConfig::default();
    let mut w = SimWorld::new(cfg.bin, PileSpec::new(ObjectKind::Cube, 0), cfg.physics);
    let model = HandModel::default();
    let joints = preshape(&model, 0.0, [0.0; 3]);
    // Turn the hand so that F3's pad (or its back) faces up.
    let level = SimHand::link_frames(&model, &Isometry3::identity(), &joints)[6];
    let pad_normal = level.rotation * nalgebra::Vector3::y() * up;
    let tilt = UnitQuaternion::rotation_between(&pad_normal, &nalgebra::Vector3::z())
        .expect("not opposite");
    let pose = Isometry3::from_parts(
        Translation3::new(cfg.bin.origin[0], cfg.bin.origin[1], 0.3),
        tilt,
    );
    let outer = SimHand::link_frames(&model, &pose, &joints)[6];
    // That face looks up: the cube can rest on it.
    let facing = outer.rotation * nalgebra::Vector3::y() * up;
    assert!(facing.z > 0.99, "F3's face looks {facing}");
    let hand = SimHand::new(&mut w, model, HandDriveSpec::default(), pose, joints);
    let cube = ObjectSpec::cube();
    let half = cube.size / 2.0;
    let centre = outer * nalgebra::Point3::new(0.037, (0.0095 + half + 1e-4) * up, 0.0);
    let q = outer.rotation;
    let body = RigidBodyBuilder::dynamic()
        .translation(Vector::new(
            centre.x as f32,
            centre.y as f32,
            centre.z as f32,
        ))
        .rotation(Vector::new(
            (q.scaled_axis().x) as f32,
            (q.scaled_axis().y) as f32,
            (q.scaled_axis().z) as f32,
        ))
        .build();
    let h = half as f32;
    let col = ColliderBuilder::cuboid(h, h, h)
        .mass(cube.mass as f32)
        .friction(cube.friction as f32)
        .user_data(Tag::Object(0).encode());
    w.world.insert(body, col);
    (w, hand, pose)
}

/// A cube lying flat on F3's fingertip pad, the hand palm up with its
/// fingers straight out: the cube's face covers the whole width of the
/// link, so rapier's contact points are its corners on the link's edges,
/// beyond every cell's reach. Its weight must still reach the cells under
/// the face (before the contact patch was spread over the cells it read
/// nothing).
#[test]
fn a_cube_lying_on_a_fingertip_presses_the_cells_under_its_face() {
    let (mut w, mut hand, pose) = cube_on_f3_outer(1.0);
    let cube = ObjectSpec::cube();
    let r = hold_still(&mut w, &mut hand, pose, 300);
    assert_eq!(r.touching, [0]);
    let cells = hand.model.tactile.pad(Pad::F3);
    let pressed = (0..24).filter(|&i| r.tactile.f3[i] > 0.0).count();
    let force: f64 = (0..24).map(|i| r.tactile.f3[i] * cells[i].area_cm2()).sum();
    let weight = cube.weight();
    // Under the face: most of the pad's 8 x 3 cells; the face's outer
    // millimetres on the link's edges land on uninstrumented surface.
    assert!(pressed >= 12, "{pressed} cells pressed: {:?}", r.tactile.f3);
    assert!(
        force > 0.75 * weight && force < 1.05 * weight,
        "cells carry {force} N of {weight} N"
    );
    for pad in [&r.tactile.palm, &r.tactile.f1, &r.tactile.f2] {
        assert_eq!(pad_sum(pad), 0.0);
    }
    // The census: the whole weight on F3's outer front.
    assert_only_contact(&hand, &w, "f3_outer", LinkFace::Front, weight);
}

/// On the outer link's back the same cube presses no cell at all: the
/// census is where such an object shows.
#[test]
fn a_cube_on_a_fingers_back_reads_nothing_and_shows_in_the_census() {
    let (mut w, mut hand, pose) = cube_on_f3_outer(-1.0);
    let r = hold_still(&mut w, &mut hand, pose, 300);
    assert_eq!(r.touching, [0]);
    for pad in [&r.tactile.palm, &r.tactile.f1, &r.tactile.f2, &r.tactile.f3] {
        assert_eq!(pad_sum(pad), 0.0);
    }
    let weight = ObjectSpec::cube().weight();
    assert_only_contact(&hand, &w, "f3_outer", LinkFace::Back, weight);
}
