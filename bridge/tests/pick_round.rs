//! The pick protocols' rounds: carrying to a second bin, letting go over
//! the first, opening fingers while lifting, and the pile left behind.

use handful_bridge::sim::config::{BinSpec, PileSpec};
use handful_bridge::sim::trial::{Regrasp, RoundOutcome, RoundSpec, TrialPolicy};
use handful_bridge::sim::*;
use handful_core::hand::Finger;
use handful_core::msg::ObjectKind;

fn pile(count: usize, seed: u64) -> (Simulator, PileSnapshot) {
    let cfg = SimConfig {
        pile: PileSpec::new(ObjectKind::Ball, count),
        ..SimConfig::default()
    };
    let (_, snap) = SimWorld::drop_pile(cfg.bin, cfg.pile, cfg.physics, seed).unwrap();
    (Simulator::new(cfg), snap)
}

fn plan(sim: &Simulator) -> GraspPlan {
    GraspPlan {
        spread: 40f64.to_radians(),
        fingers: [60f64.to_radians(); 3],
        x: sim.config.bin.origin[0],
        y: sim.config.bin.origin[1],
        yaw: 0.0,
        depth: None,
    }
}

/// Lifts at once; carries or lets go as told.
struct Plain {
    carry: bool,
}

impl TrialPolicy for Plain {
    fn transfer(&mut self, _: u64, _: &[u32]) -> bool {
        self.carry
    }
}

fn round(
    sim: &Simulator,
    snap: &PileSnapshot,
    policy: &mut dyn TrialPolicy,
    spec: RoundSpec,
) -> RoundOutcome {
    sim.run_round(
        snap,
        &plan(sim),
        &SensorProfile::ideal(),
        TrialStart::new(0, 1, 0),
        &mut NullSink,
        policy,
        &spec,
    )
    .expect("the round runs")
}

#[test]
fn what_the_hand_holds_lands_in_the_second_bin_and_the_rest_stays_in_the_first() {
    let (sim, snap) = pile(60, 11);
    let to = sim.config.bin.beside();
    let spec = RoundSpec {
        transfer_to: Some(to),
        keep_pile: true,
    };
    let out = round(&sim, &snap, &mut Plain { carry: true }, spec);
    let d = out.delivery.expect("a delivery");
    assert!(d.carried);
    assert!(out.trial.label >= 1, "this grasp holds something");
    // Nothing is made or lost between the bins: what the hand held is in
    // the second bin or on the table, the rest in the first.
    let left = out.left.expect("the pile left");
    assert_eq!(
        left.objects.len() + d.transferred.len() + d.lost.len(),
        snap.objects.len()
    );
    assert_eq!(left.pile.count, left.objects.len());
    assert!(
        d.transferred.len() + d.lost.len() <= out.trial.label as usize,
        "only held objects leave the first bin: {d:?}, held {}",
        out.trial.label
    );
    assert!(!d.transferred.is_empty(), "{d:?}");
    for i in &d.transferred {
        assert!(out.trial.held_after_lift.contains(i), "{i} was not held");
    }
    // The pile left behind is at rest, inside the first bin.
    let size = snap.pile.object.size;
    for o in &left.objects {
        assert!(sim.config.bin.holds(o.position, size), "{o:?}");
    }
    assert!(left.settle_seconds > snap.settle_seconds);
}

#[test]
fn letting_go_over_the_first_bin_keeps_every_object() {
    let (sim, snap) = pile(60, 11);
    let spec = RoundSpec {
        transfer_to: Some(sim.config.bin.beside()),
        keep_pile: true,
    };
    let out = round(&sim, &snap, &mut Plain { carry: false }, spec);
    let d = out.delivery.expect("a delivery");
    assert!(!d.carried);
    assert!(d.transferred.is_empty());
    let left = out.left.expect("the pile left");
    assert_eq!(left.objects.len() + d.lost.len(), snap.objects.len());
    assert!(d.lost.len() <= 1, "let go over the bin: {d:?}");
}

/// Opens each finger in turn by a step, from a rise on, at most `most`
/// times.
struct OpenEach {
    from_rise: f64,
    most: u32,
    asked: u32,
}

impl TrialPolicy for OpenEach {
    fn while_lifting(&mut self, _: u64, rise: f64) -> Option<(Finger, f64)> {
        if rise < self.from_rise || self.asked >= self.most {
            return None;
        }
        self.asked += 1;
        Some((Finger::ALL[(self.asked as usize - 1) % 3], 0.4))
    }
}

#[test]
fn fingers_opened_while_lifting_let_go_of_what_they_held() {
    let (sim, snap) = pile(60, 11);
    let held = round(
        &sim,
        &snap,
        &mut Plain { carry: true },
        RoundSpec::default(),
    );
    assert!(held.trial.label >= 1);
    assert_eq!(held.trial.releases, 0);
    let mut open = OpenEach {
        from_rise: 0.01,
        most: 3,
        asked: 0,
    };
    let out = round(&sim, &snap, &mut open, RoundSpec::default());
    // One opening at a time, each asked once the last is done.
    assert_eq!(out.trial.releases, open.asked);
    assert!(open.asked >= 2, "{} openings fit the lift", open.asked);
    // The hand opened after the closed frame: the frame before the lift
    // is the same grasp as without releases.
    assert_eq!(out.trial.before_lift, held.trial.before_lift);
    let before = out.trial.joints_before_lift;
    let after = out.trial.joints_after_lift;
    for f in &Finger::ALL[..open.asked as usize] {
        let (inner, _) = f.joint_indices();
        assert!(
            after[inner] < before[inner] - 0.3,
            "{f:?} opened: {} -> {} rad",
            before[inner],
            after[inner]
        );
    }
    assert!(
        out.trial.label < held.trial.label,
        "opened fingers hold less: {} against {}",
        out.trial.label,
        held.trial.label
    );
    assert!(out.delivery.is_none() && out.left.is_none());
}

#[test]
fn a_second_bin_that_overlaps_is_not_on_the_table_or_out_of_reach_is_refused() {
    let (sim, snap) = pile(20, 3);
    let bin = sim.config.bin;
    let cases = [
        (
            BinSpec {
                origin: [bin.origin[0] + 0.1, bin.origin[1], 0.0],
                ..bin.beside()
            },
            "overlaps the first",
        ),
        (
            BinSpec {
                origin: [bin.origin[0] + 0.4, bin.origin[1], 0.2],
                ..bin.beside()
            },
            "stands on the table",
        ),
        (
            BinSpec {
                origin: [2.0, bin.origin[1], 0.0],
                ..bin.beside()
            },
            "over the second bin",
        ),
        (
            BinSpec {
                inner: [0.05, 0.25, 0.15],
                ..bin.beside()
            },
            "two objects",
        ),
    ];
    for (to, says) in cases {
        let err = sim
            .check_transfer(&plan(&sim), &snap, &to)
            .expect_err("refused");
        assert!(err.to_string().contains(says), "{err} (wanted {says:?})");
    }
    sim.check_transfer(&plan(&sim), &snap, &bin.beside())
        .expect("the default second bin is fine");
}

/// Grasps once more, moved by `shift`.
struct MoveOnce {
    shift: [f64; 2],
}

impl TrialPolicy for MoveOnce {
    fn at_closed(&mut self, _: u64, attempt: u32) -> Option<Regrasp> {
        (attempt == 0).then_some(Regrasp {
            deeper: 0.0,
            shift: self.shift,
        })
    }
}

#[test]
fn a_regrasp_elsewhere_moves_the_hand_over_the_pile_and_a_place_outside_the_bin_is_not_gone_to() {
    let (sim, snap) = pile(60, 11);
    let stay = round(
        &sim,
        &snap,
        &mut Plain { carry: true },
        RoundSpec::default(),
    );
    let moved = round(
        &sim,
        &snap,
        &mut MoveOnce { shift: [0.04, 0.0] },
        RoundSpec::default(),
    );
    assert_eq!(moved.trial.regrasps, 1);
    let x = |o: &RoundOutcome| o.trial.after_lift.arm.tcp_pose[0];
    let y = |o: &RoundOutcome| o.trial.after_lift.arm.tcp_pose[1];
    assert!(
        (x(&moved) - x(&stay) - 0.04).abs() < 1e-3,
        "{} {}",
        x(&moved),
        x(&stay)
    );
    assert!((y(&moved) - y(&stay)).abs() < 1e-3);
    // The second grasp is its own closed frame.
    assert_ne!(moved.trial.before_lift, stay.trial.before_lift);
    let outside = round(
        &sim,
        &snap,
        &mut MoveOnce { shift: [1.0, 0.0] },
        RoundSpec::default(),
    );
    assert_eq!(outside.trial.regrasps, 1);
    assert!((x(&outside) - x(&stay)).abs() < 1e-3, "stayed in the bin");
}

/// Will not lift: its decision never came.
struct NoDecision;

impl TrialPolicy for NoDecision {
    fn may_lift(&mut self, _: u64) -> bool {
        false
    }
}

#[test]
fn a_round_that_may_not_lift_opens_rises_out_empty_and_ends_unlabelled() {
    let (sim, snap) = pile(60, 11);
    let spec = RoundSpec {
        transfer_to: Some(sim.config.bin.beside()),
        keep_pile: true,
    };
    let mut seen = CollectSink::default();
    let out = sim
        .run_round(
            &snap,
            &plan(&sim),
            &SensorProfile::ideal(),
            TrialStart::new(0, 1, 0),
            &mut seen,
            &mut NoDecision,
            &spec,
        )
        .expect("the round runs");
    assert!(out.trial.aborted);
    assert_eq!(out.trial.label, 0);
    assert!(out.trial.live_objects > 0);
    let phases: Vec<_> = seen.events.iter().map(|e| e.phase).collect();
    use handful_core::msg::TrialPhase::*;
    assert_eq!(phases, [Start, Approach, Closed, End], "no lift");
    assert!(seen.events.last().unwrap().label.get().is_none());
    // Nothing carried, nothing made or lost: the pile is all still there
    // (what the rising hand dragged fell back into the bin).
    let d = out.delivery.expect("the objects' whereabouts");
    assert!(!d.carried && d.transferred.is_empty());
    let left = out.left.expect("the pile left");
    assert_eq!(left.objects.len() + d.lost.len(), snap.objects.len());
    // The hand ended where the approach started, or above.
    let last = seen.arms.last().unwrap();
    let first = seen.arms.first().unwrap();
    assert!(last.tcp_pose[2] >= first.tcp_pose[2] - 1e-6);
}
