//! Physics and protocol checks of the embedded simulator.

use handful_bridge::sim::config::{self, BinSpec, PhysicsSpec, PileSpec};
use handful_bridge::sim::hand::pad_sum;
use handful_bridge::sim::*;
use handful_core::msg::{ObjectKind, TrialPhase};

fn small_pile(count: usize, seed: u64) -> (SimConfig, PileSnapshot) {
    let cfg = SimConfig {
        pile: PileSpec::new(ObjectKind::Ball, count),
        ..SimConfig::default()
    };
    let (_, snap) = SimWorld::drop_pile(cfg.bin, cfg.pile, cfg.physics, seed).unwrap();
    (cfg, snap)
}

fn plan(cfg: &SimConfig) -> GraspPlan {
    GraspPlan {
        spread: 40f64.to_radians(),
        fingers: [60f64.to_radians(); 3],
        x: cfg.bin.origin[0],
        y: cfg.bin.origin[1],
        yaw: 0.0,
        depth: None,
    }
}

/// One ideal trial of the default plan on a 60-ball pile, with everything
/// it published.
fn recorded_trial(
    pile_seed: u64,
    start: TrialStart,
) -> (SimConfig, Simulator, TrialOutcome, CollectSink) {
    let (cfg, snap) = small_pile(60, pile_seed);
    let sim = Simulator::new(cfg.clone());
    let mut sink = CollectSink::default();
    let out = sim
        .run_trial(
            &snap,
            &plan(&cfg),
            &SensorProfile::ideal(),
            start,
            &mut sink,
        )
        .unwrap();
    (cfg, sim, out, sink)
}

#[test]
fn a_dropped_object_rests_at_its_half_size_above_the_table() {
    for kind in ObjectKind::ALL {
        let cfg = SimConfig::default();
        let pile = PileSpec::new(kind, 1);
        let (w, snap) = SimWorld::drop_pile(cfg.bin, pile, cfg.physics, 3).unwrap();
        let z = snap.objects[0].position[2] - cfg.bin.floor_z();
        let half = pile.object.size / 2.0;
        assert!(
            (z - half).abs() < 0.001,
            "{kind:?} rests at {z} m, half size {half} m"
        );
        assert_eq!(w.objects.len(), 1);
    }
}

#[test]
fn a_settled_ball_pile_packs_like_a_random_packing() {
    // A deep pile in a narrow bin, so that its bulk is away from walls
    // and the surface.
    let bin = BinSpec {
        inner: [0.16, 0.16, 0.30],
        ..BinSpec::default()
    };
    let pile = PileSpec::new(ObjectKind::Ball, 120);
    let (_, snap) = SimWorld::drop_pile(bin, pile, PhysicsSpec::default(), 11).unwrap();
    let r = pile.object.size / 2.0;
    let top = snap.top_z();
    // Count ball volume inside a core region one radius from the walls and
    // floor and two radii below the top, by sampling points.
    let (x0, y0, z0) = (bin.origin[0], bin.origin[1], bin.floor_z());
    let (hx, hy) = (bin.inner[0] / 2.0 - r, bin.inner[1] / 2.0 - r);
    let (zlo, zhi) = (z0 + r, top - 2.0 * r);
    assert!(zhi - zlo > 4.0 * r, "pile too shallow: top {top}");
    let n = 40;
    let (mut inside, mut total) = (0usize, 0usize);
    for i in 0..n {
        for j in 0..n {
            for k in 0..n {
                let p = [
                    x0 - hx + 2.0 * hx * (i as f64 + 0.5) / n as f64,
                    y0 - hy + 2.0 * hy * (j as f64 + 0.5) / n as f64,
                    zlo + (zhi - zlo) * (k as f64 + 0.5) / n as f64,
                ];
                total += 1;
                if snap.objects.iter().any(|o| {
                    let d: f64 = (0..3).map(|a| (o.position[a] - p[a]).powi(2)).sum();
                    d < r * r
                }) {
                    inside += 1;
                }
            }
        }
    }
    let fraction = inside as f64 / total as f64;
    println!("packing fraction {fraction:.3} (core of a 120-ball pile, top at {top:.3} m)");
    assert!(
        (0.55..=0.64).contains(&fraction),
        "packing fraction {fraction:.3}"
    );
}

#[test]
fn the_same_seed_gives_the_same_trial_bit_for_bit() {
    let (cfg, snap) = small_pile(60, 7);
    let (_, again) = SimWorld::drop_pile(cfg.bin, cfg.pile, cfg.physics, 7).unwrap();
    assert_eq!(snap, again, "same seed, same pile");
    let sim = Simulator::new(cfg.clone());
    let profile = SensorProfile::bh8_real();
    let mut a = CollectSink::default();
    let mut b = CollectSink::default();
    let oa = sim
        .run_trial(
            &snap,
            &plan(&cfg),
            &profile,
            TrialStart::new(1, 5, 0),
            &mut a,
        )
        .unwrap();
    let ob = sim
        .run_trial(
            &snap,
            &plan(&cfg),
            &profile,
            TrialStart::new(1, 5, 0),
            &mut b,
        )
        .unwrap();
    assert_eq!(oa.label, ob.label);
    assert_eq!(oa.before_lift, ob.before_lift);
    assert_eq!(a.hands, b.hands);
    assert_eq!(a.arms, b.arms);
    assert_eq!(a.events, b.events);
    assert_eq!(a.scenes, b.scenes);
    // Another sensor seed gives other noise on the same physics.
    let mut c = CollectSink::default();
    let oc = sim
        .run_trial(
            &snap,
            &plan(&cfg),
            &profile,
            TrialStart::new(1, 6, 0),
            &mut c,
        )
        .unwrap();
    assert_ne!(oc.before_lift.hand.tactile, oa.before_lift.hand.tactile);
}

#[test]
fn a_trial_walks_through_the_phases_and_the_arm_agrees_with_the_hand() {
    let (cfg, sim, out, sink) = recorded_trial(8, TrialStart::new(4, 1, 1_000));
    let phases: Vec<TrialPhase> = sink.events.iter().map(|e| e.phase).collect();
    use TrialPhase::*;
    assert_eq!(phases, [Start, Approach, Closed, Lift, Settled, End]);
    let end = sink.events.last().unwrap();
    assert_eq!(end.label.get(), Some(out.label));
    assert!(sink.events[..5].iter().all(|e| e.label.get().is_none()));
    assert!(sink
        .events
        .iter()
        .all(|e| e.trial_id == 4 && e.pile_count == 60));
    // Sensor rates: two arm states per 4 ms step (500 Hz), a hand state
    // every step (250 Hz).
    assert_eq!(sink.arms.len() as u64, 2 * out.steps);
    assert!(sink.hands.len() as u64 >= out.steps);
    assert!(sink
        .hands
        .windows(2)
        .all(|w| w[1].seq == w[0].seq + 1 && w[1].stamp_ns >= w[0].stamp_ns));
    assert!(sink.arms.windows(2).all(|w| w[1].stamp_ns > w[0].stamp_ns));
    assert_eq!(sink.arms[0].stamp_ns, 1_000 + 2_000_000);
    // ArmState's TCP pose is the forward kinematics of its q, and the
    // wrist goes down, then up by the lift height.
    for a in &sink.arms {
        let fk = handful_core::arm::iso_to_pose(&sim.arm.forward(&a.q).tcp);
        for (want, got) in fk.iter().zip(a.tcp_pose).take(3) {
            assert!((want - got).abs() < 1e-9);
        }
    }
    let z: Vec<f64> = sink.arms.iter().map(|a| a.tcp_pose[2]).collect();
    let lowest = z.iter().cloned().fold(f64::INFINITY, f64::min);
    let last = *z.last().unwrap();
    assert!(
        (last - lowest - cfg.protocol.lift_height).abs() < 1e-6,
        "lift {last} from {lowest}"
    );
    assert!(z[0] > lowest);
    // Scenes carry every object.
    assert!(!sink.scenes.is_empty());
    assert!(sink.scenes.iter().all(|s| s.objects.len() == 60));
    let held = sink
        .scenes
        .last()
        .unwrap()
        .objects
        .as_slice()
        .iter()
        .filter(|o| o.held)
        .count();
    assert_eq!(held as u32, out.label);
}

#[test]
fn an_empty_hand_closed_in_the_air_reads_no_force_under_ideal() {
    let (cfg, snap) = small_pile(0, 1);
    let sim = Simulator::new(cfg.clone());
    let mut p = plan(&cfg);
    // The lowest point stays 6 cm above the (empty) floor.
    p.depth = Some(-0.06);
    let mut sink = CollectSink::default();
    let out = sim
        .run_trial(
            &snap,
            &p,
            &SensorProfile::ideal(),
            TrialStart::new(0, 1, 0),
            &mut sink,
        )
        .unwrap();
    assert_eq!(out.label, 0);
    assert_eq!(out.in_contact_before_lift, 0);
    for h in &sink.hands {
        let t = &h.tactile;
        let total = pad_sum(&t.palm) + pad_sum(&t.f1) + pad_sum(&t.f2) + pad_sum(&t.f3);
        assert_eq!(total, 0.0, "seq {}", h.seq);
        assert_eq!(h.strain, [0.0; 3]);
    }
    // The fingers closed all the way.
    let j = out.before_lift.hand.joints;
    for i in [1, 3, 5] {
        assert!(j[i] > 130f64.to_radians(), "{j:?}");
    }
    // Under bh8-real the same empty hand reads noise and offsets.
    let noisy = sim
        .run_trial(
            &snap,
            &p,
            &SensorProfile::bh8_real(),
            TrialStart::new(0, 1, 0),
            &mut NullSink,
        )
        .unwrap();
    assert!(pad_sum(&noisy.before_lift.hand.tactile.f1) > 0.0);
}

#[test]
fn objects_touch_the_hand_and_some_stay_after_the_lift() {
    // Over a few seeds the closed hand touches objects, and the labels
    // never exceed the objects touched or supported.
    let mut touched = 0;
    let mut held = 0;
    for seed in 1..=4 {
        let (cfg, snap) = small_pile(60, seed);
        let sim = Simulator::new(cfg.clone());
        let out = sim
            .run_trial(
                &snap,
                &plan(&cfg),
                &SensorProfile::ideal(),
                TrialStart::new(0, seed, 0),
                &mut NullSink,
            )
            .unwrap();
        touched += out.in_contact_before_lift;
        held += out.label;
        // The census names the same objects as the count of those
        // touching, and the held ones are the label.
        let mut census: Vec<u32> = out.contacts_before_lift.iter().map(|c| c.object).collect();
        census.sort_unstable();
        census.dedup();
        assert_eq!(census.len() as u32, out.in_contact_before_lift);
        assert!(out.contacts_before_lift.iter().all(|c| c.force > 0.0));
        assert_eq!(out.held_after_lift.len() as u32, out.label);
        assert!(out.held_after_lift.windows(2).all(|w| w[0] < w[1]));
    }
    assert!(touched > 0, "no trial touched anything");
    assert!(held > 0, "no trial held anything");
}

#[test]
fn bad_plans_are_refused_before_simulating() {
    let (cfg, snap) = small_pile(30, 2);
    let sim = Simulator::new(cfg.clone());
    let run = |p: GraspPlan| {
        sim.run_trial(
            &snap,
            &p,
            &SensorProfile::ideal(),
            TrialStart::new(0, 0, 0),
            &mut NullSink,
        )
    };
    let base = plan(&cfg);
    let e = run(GraspPlan {
        spread: 200f64.to_radians(),
        ..base
    })
    .unwrap_err();
    assert!(e.to_string().contains("spread 200.0 deg"), "{e}");
    let e = run(GraspPlan {
        fingers: [0.5, -0.2, 0.5],
        ..base
    })
    .unwrap_err();
    assert!(e.to_string().contains("F2"), "{e}");
    let e = run(GraspPlan {
        x: base.x + 0.5,
        ..base
    })
    .unwrap_err();
    assert!(e.to_string().contains("not over the bin"), "{e}");
    let e = run(GraspPlan {
        depth: Some(0.5),
        ..base
    })
    .unwrap_err();
    assert!(e.to_string().contains("depth 0.500"), "{e}");
    // A bin far out of reach.
    let mut far = cfg.clone();
    far.bin.origin = [1.5, 0.0, 0.0];
    let (_, far_snap) = SimWorld::drop_pile(far.bin, far.pile, far.physics, 1).unwrap();
    let far_sim = Simulator::new(far.clone());
    let p = GraspPlan {
        x: 1.5,
        y: 0.0,
        ..base
    };
    let e = far_sim
        .run_trial(
            &far_snap,
            &p,
            &SensorProfile::ideal(),
            TrialStart::new(0, 0, 0),
            &mut NullSink,
        )
        .unwrap_err();
    assert!(matches!(e, SimError::Unreachable(_)), "{e}");
    // Piles that cannot fit.
    let e = SimWorld::check_fits(&cfg.bin, &PileSpec::new(ObjectKind::Ball, 400)).unwrap_err();
    assert!(e.to_string().contains("400 objects"), "{e}");
    let tiny = BinSpec {
        inner: [0.3, 0.3, 0.09],
        ..cfg.bin
    };
    let e = SimWorld::check_fits(&tiny, &PileSpec::new(ObjectKind::Ball, 200)).unwrap_err();
    assert!(e.to_string().contains("deep"), "{e}");
    assert!(SensorProfile::by_name("perfect")
        .unwrap_err()
        .to_string()
        .contains("perfect"));
}

/// The paper's picture on a small default sweep: most grasps hold 0 or 1,
/// a fair share hold some, objects that touched the hand fall out during
/// the lift, and the wrist weighs what stays.
#[test]
fn a_sweep_of_the_default_grid_looks_like_the_papers() {
    use handful_bridge::sim::sweep::{run_sweep, SweepRequest};
    let req = SweepRequest::default_grid(ObjectKind::Ball, config::DEFAULT_PILE_COUNT, 1, 100, 2);
    let r = run_sweep(&req, &|_, _| {}).unwrap();
    assert!(r.trials >= 20, "{r:?}");
    let h = r.histogram;
    assert!(h[0] + h[1] > r.trials / 2, "{h:?}");
    assert!((0.2..=0.8).contains(&r.held_share), "{h:?}");
    assert!(h[2] + h[3] + h[4] > 0, "no tail: {h:?}");
    assert!(r.fell_out > 0);
    assert!(r.support_error_median.abs() < 0.1, "{r:?}");
    assert!(r.support_within_10pct >= 0.5, "{r:?}");
}

#[test]
fn no_two_hand_states_share_a_stamp() {
    let (_, _, out, sink) = recorded_trial(9, TrialStart::new(0, 1, 0));
    assert!(sink.hands.windows(2).all(|w| w[0].stamp_ns < w[1].stamp_ns));
    // The before-lift frame is the hand state published at the close.
    let closed = sink
        .events
        .iter()
        .find(|e| e.phase == TrialPhase::Closed)
        .unwrap();
    assert_eq!(out.before_lift.hand.stamp_ns, closed.stamp_ns);
    assert!(sink.hands.contains(&out.before_lift.hand));
}

/// Degrees the furthest joint of `joints` lies outside its range.
fn beyond_range(joints: &[f64; 7]) -> f64 {
    handful_core::hand::JointLimits::default()
        .beyond(joints)
        .to_degrees()
}

#[test]
fn on_many_piles_no_link_leaves_its_range_under_the_piles_load() {
    // Balls and cubes, six fresh piles each, five pre-grasps of the paper's
    // grid on each pile. The readings are the links' true angles and the
    // sensed ones (whole encoder counts), nothing clamped: the
    // articulation's limits and the worm drives keep every link within its
    // range at the closed frame,
    // where the pile presses hardest, and after the lift.
    let shapes = handful_bridge::sim::grid::Grid::Paper.pre_shapes();
    let mut trials = 0;
    let mut worst: f64 = 0.0;
    for (kind, count) in [(ObjectKind::Ball, 150), (ObjectKind::Cube, 250)] {
        let cfg = SimConfig::default().with_pile(kind, count);
        let sim = Simulator::new(cfg.clone());
        for pile_seed in 1..=6u64 {
            let (_, snap) = SimWorld::drop_pile(cfg.bin, cfg.pile, cfg.physics, pile_seed).unwrap();
            for k in 0..5 {
                let shape = shapes[(pile_seed as usize * 977 + k * 1451) % shapes.len()];
                let plan = GraspPlan {
                    spread: shape[0].to_radians(),
                    fingers: [shape[1], shape[2], shape[3]].map(f64::to_radians),
                    ..plan(&cfg)
                };
                let Ok(out) = sim.run_trial(
                    &snap,
                    &plan,
                    &SensorProfile::ideal(),
                    TrialStart::new(k as u64, pile_seed, 0),
                    &mut NullSink,
                ) else {
                    continue;
                };
                for joints in [
                    &out.joints_before_lift,
                    &out.joints_after_lift,
                    &out.before_lift.hand.joints,
                    &out.after_lift.hand.joints,
                ] {
                    let b = beyond_range(joints);
                    assert!(
                        b < 1.0,
                        "{kind:?} pile {pile_seed} pre-grasp {shape:?}: a link {b:.2} deg out of range: {joints:?}"
                    );
                    worst = worst.max(b);
                }
                trials += 1;
            }
        }
    }
    assert!(trials >= 50, "only {trials} trials ran");
    assert!(worst < 1.0, "{worst}");
}

#[test]
fn a_configuration_the_hand_cannot_obey_is_refused_naming_the_field() {
    let refused = |edit: &dyn Fn(&mut SimConfig), field: &str| {
        let mut cfg = SimConfig::default();
        edit(&mut cfg);
        let e = cfg.validate().unwrap_err().to_string();
        assert!(e.contains(field), "{field}: {e}");
        // A trial refuses it too, before simulating anything.
        let (_, snap) = small_pile(10, 1);
        let err = Simulator::new(cfg.clone())
            .run_trial(
                &snap,
                &plan(&cfg),
                &SensorProfile::ideal(),
                TrialStart::new(0, 1, 0),
                &mut NullSink,
            )
            .unwrap_err()
            .to_string();
        assert!(err.contains(field), "{field}: {err}");
    };
    refused(&|c| c.drive.stall_torque = -0.25, "drive.stall_torque");
    refused(&|c| c.drive.hold_torque = 0.1, "drive.hold_torque");
    refused(&|c| c.drive.close_speed = f64::NAN, "drive.close_speed");
    refused(&|c| c.drive.motor_stiffness = 0.0, "drive.motor_stiffness");
    refused(&|c| c.drive.link_damping = -1.0, "drive.link_damping");
    refused(
        &|c| c.physics.solver_iterations = 0,
        "physics.solver_iterations",
    );
    refused(&|c| c.protocol.lift_speed = 0.0, "protocol.lift_speed");
    refused(&|c| c.pile.object.mass = 0.0, "pile.object.mass");
    refused(
        &|c| c.pile.object.restitution = 1.5,
        "pile.object.restitution",
    );
    refused(&|c| c.pile.object.friction = -0.1, "pile.object.friction");
    refused(&|c| c.bin.inner[2] = 0.0, "bin.inner.z");
    assert!(SimConfig::default().validate().is_ok());
}
