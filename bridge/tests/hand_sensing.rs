//! Sensing checks on a hand held still, palm up, with one ball.

use handful_bridge::sim::config::{HandDriveSpec, PileSpec};
use handful_bridge::sim::hand::{pad_sum, preshape, LinkFace, SimHand};
use handful_bridge::sim::world::Tag;
use handful_bridge::sim::*;
use handful_core::hand::{Clutch, Finger, HandModel, Pad};
use handful_core::msg::ObjectKind;
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rapier3d::prelude::*;

/// A palm-up hand 0.3 m above the bin centre, pre-shaped at `fingers`
/// rad, with a ball of `radius` m, `mass` kg and `friction` resting on its
/// palm `dx` m off centre.
fn hand_with(
    fingers: f64,
    radius: f64,
    mass: f64,
    friction: f64,
    dx: f64,
) -> (SimWorld, SimHand, Isometry3<f64>) {
    let cfg = SimConfig::default();
    let mut w = SimWorld::new(cfg.bin, PileSpec::new(ObjectKind::Ball, 0), cfg.physics);
    let pose = Isometry3::from_parts(
        Translation3::new(cfg.bin.origin[0], cfg.bin.origin[1], 0.3),
        UnitQuaternion::identity(),
    );
    let model = HandModel::default();
    let joints = preshape(&model, 0.0, [fingers; 3]);
    let hand = SimHand::new(&mut w, model, HandDriveSpec::default(), pose, joints);
    let body = RigidBodyBuilder::dynamic()
        .translation(Vector::new(
            (cfg.bin.origin[0] + dx) as f32,
            cfg.bin.origin[1] as f32,
            (0.3 + 0.08 + radius + 1e-4) as f32,
        ))
        .build();
    let col = ColliderBuilder::ball(radius as f32)
        .mass(mass as f32)
        .friction(friction as f32)
        .user_data(Tag::Object(0).encode());
    w.world.insert(body, col);
    (w, hand, pose)
}

/// The pile's ping-pong ball, a little off the palm's centre.
fn hand_with_ball(fingers: f64) -> (SimWorld, SimHand, Isometry3<f64>) {
    let ball = ObjectSpec::ball();
    hand_with(fingers, 0.02, ball.mass, ball.friction, 0.011)
}

use handful_bridge::sim::config::ObjectSpec;
use handful_bridge::sim::hand::Readout;

/// Steps the world `steps` times with the palm held at `pose`; the
/// sensors as of the last step.
fn hold_still(w: &mut SimWorld, hand: &mut SimHand, pose: Isometry3<f64>, steps: usize) -> Readout {
    let mut r = hand.read(w, &pose);
    for _ in 0..steps {
        hand.drive_step(w);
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

/// A palm-up hand pre-shaped at `fingers` rad with a 50 g ball of radius
/// `radius` m on its palm.
fn hand_with_large_ball(fingers: f64, radius: f64) -> (SimWorld, SimHand, Isometry3<f64>) {
    hand_with(fingers, radius, 0.05, 0.8, 0.0)
}

/// Closes until every finger stalls (at most 1000 steps), as a trial does.
fn close(w: &mut SimWorld, hand: &mut SimHand, pose: Isometry3<f64>) -> usize {
    let mut steps = 0;
    hand.close();
    while !hand.all_stalled() && steps < 1000 {
        hand.drive_step(w);
        hand.move_palm(w, pose);
        w.world.step();
        hand.read_joints(w);
        steps += 1;
    }
    assert!(
        hand.all_stalled(),
        "fingers still closing after {steps} steps"
    );
    steps
}

#[test]
fn fingers_stalled_on_an_object_keep_their_grip_and_hold_still() {
    // A 100 mm ball on the palm: every fingertip meets it before the stops.
    let (mut w, mut hand, pose) = hand_with_large_ball(0.6, 0.05);
    hold_still(&mut w, &mut hand, pose, 100);
    let open = hand.joints;
    close(&mut w, &mut hand, pose);
    let lim = hand.model.limits;
    for i in [1, 3, 5] {
        assert!(hand.joints[i] > open[i] + 0.3, "{:?}", hand.joints);
        assert!(hand.joints[i] < lim.inner.max - 0.1, "{:?}", hand.joints);
    }
    hand.hold();
    let stalled = hold_still(&mut w, &mut hand, pose, 2).strain;
    let closed = hand.joints;
    let r = hold_still(&mut w, &mut hand, pose, 150);
    assert_eq!(r.touching, [0]);
    // The worms hold: no link moves while held.
    for i in 1..7 {
        assert!(
            (hand.joints[i] - closed[i]).abs() < 0.5f64.to_radians(),
            "joint {i}: {:?} then {:?}",
            closed,
            hand.joints
        );
    }
    // The drive trains' deflection keeps each finger pressing the ball
    // about as hard as the motor could (the stall torque, 0.25 N m), where
    // a rigid hold would let the squeeze go.
    let stall = HandDriveSpec::default().stall_torque;
    for (f, (s0, s)) in stalled.iter().zip(r.strain).enumerate() {
        assert!(*s0 > 0.5 * stall, "F{}: {stalled:?}", f + 1);
        assert!(
            s > 0.4 * stall,
            "F{} let go: {:?} after {stalled:?}",
            f + 1,
            r.strain
        );
    }
    let finger_force: f64 = [&r.tactile.f1, &r.tactile.f2, &r.tactile.f3]
        .iter()
        .map(|p| pad_sum(p))
        .sum();
    assert!(finger_force > 0.0);
}

#[test]
fn an_inner_link_blocked_early_slips_its_clutch_and_the_outer_link_closes_on() {
    // A fixed post in F3's path, against the middle of its inner link at
    // 45 deg: the inner link stops there, the outer link wraps on.
    let (mut w, mut hand, pose) = hand_with_large_ball(0.0, 0.01);
    let model = hand.model.clone();
    let at = model
        .finger_pose(Finger::F3, 0.0, 45f64.to_radians(), 0.0)
        .inner;
    let radius = 0.008;
    let centre = pose
        * at
        * nalgebra::Point3::new(
            model.geometry.a2 / 2.0,
            model.geometry.link_half_thickness + radius + 2e-3,
            0.0,
        );
    w.world.insert_collider(
        ColliderBuilder::ball(radius as f32)
            .translation(Vector::new(
                centre.x as f32,
                centre.y as f32,
                centre.z as f32,
            ))
            .user_data(Tag::Static.encode()),
        None,
    );
    close(&mut w, &mut hand, pose);
    let (ii, oi) = Finger::F3.joint_indices();
    let inner = hand.joints[ii].to_degrees();
    assert!(
        matches!(hand.motors[2].clutch, Clutch::BrokenAway { .. }),
        "{:?}",
        hand.motors[2]
    );
    assert!((40.0..50.0).contains(&inner), "F3 inner {inner:.1} deg");
    // Engaged, the outer link would be at a third of the inner's 45 deg;
    // after the slip it closed on alone.
    let outer = hand.joints[oi].to_degrees();
    assert!(outer > inner / 3.0 + 10.0, "F3 outer {outer:.1} deg");
    // The other fingers, unblocked, closed to their stops.
    for f in [Finger::F1, Finger::F2] {
        let (i, o) = f.joint_indices();
        assert!(
            hand.joints[i] > 139f64.to_radians() || hand.joints[o] > 47f64.to_radians(),
            "{f:?}: {:?}",
            hand.joints
        );
    }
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
