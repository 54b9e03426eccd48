//! The analytical baselines and the tables.

use handful_core::arm::{pose_to_iso, ArmModel};
use handful_core::hand::HandModel;
use handful_core::msg::{ArmState, HandState, Method, ObjectKind};
use handful_estimator::evaluate::score;
use handful_estimator::features::vertical_tactile_force;
use handful_estimator::force::{least_squares, FitError, ForceRegression};
use handful_estimator::volume::{hull_volume, max_packing_density, VolumeBound};
use handful_estimator::{Estimator, TrialInput};

/// Arm joints that put the hand at `pose` (x, y, z, rotation vector).
fn arm_at(pose: [f64; 6]) -> ArmState {
    let arm = ArmModel::default();
    let seed = [90f64, -70.0, 100.0, -120.0, -90.0, 0.0].map(f64::to_radians);
    let q = arm.inverse_nearest(&pose_to_iso(&pose), &seed).unwrap();
    ArmState {
        q,
        ..Default::default()
    }
}

fn input(hand: HandState, arm: ArmState) -> TrialInput {
    TrialInput {
        trial_id: 1,
        object_kind: ObjectKind::Ball,
        hand,
        arm,
    }
}

#[test]
fn vertical_force_follows_the_hands_orientation() {
    let model = HandModel::default();
    let mut hand = HandState::default();
    hand.tactile.palm[3] = 2.0; // N/cm^2
    let area = model.tactile.palm[3].area_cm2();
    let (h, a) = (&model, &ArmModel::default());
    // Palm up: an object lying on it presses down, carrying load.
    let up = input(hand, arm_at([0.1, -0.5, 0.4, 0.0, 0.0, 0.0]));
    let f = vertical_tactile_force(h, a, &up);
    assert!((f - 2.0 * area).abs() < 1e-9, "{f}");
    // Palm down (as over the bin): the same press pushes the hand up.
    let down = input(
        hand,
        arm_at([0.1, -0.5, 0.4, 0.0, std::f64::consts::PI, 0.0]),
    );
    assert!((vertical_tactile_force(h, a, &down) + 2.0 * area).abs() < 1e-9);
    // Palm sideways: no vertical component.
    let side = input(
        hand,
        arm_at([0.1, -0.5, 0.4, std::f64::consts::FRAC_PI_2, 0.0, 0.0]),
    );
    assert!(vertical_tactile_force(h, a, &side).abs() < 1e-9);
}

#[test]
fn least_squares_finds_the_line_and_names_what_it_cannot() {
    let pts: Vec<(f64, f64)> = (0..10).map(|i| (i as f64, 3.0 + 0.5 * i as f64)).collect();
    let (a, b) = least_squares(&pts).unwrap();
    assert!((a - 3.0).abs() < 1e-12 && (b - 0.5).abs() < 1e-12);
    assert_eq!(least_squares(&[]), Err(FitError::Empty));
    assert!(matches!(
        least_squares(&[(1.0, 2.0), (1.0, 3.0)]),
        Err(FitError::Degenerate(_))
    ));
}

#[test]
fn hull_volumes() {
    let cube: Vec<[f64; 3]> = (0..8)
        .map(|i| [(i & 1) as f64, ((i >> 1) & 1) as f64, ((i >> 2) & 1) as f64])
        .collect();
    assert!((hull_volume(&cube) - 1.0).abs() < 1e-5);
    let mut with_inner = cube.clone();
    with_inner.push([0.5, 0.5, 0.5]);
    assert!((hull_volume(&with_inner) - 1.0).abs() < 1e-5);
    let flat: Vec<[f64; 3]> = (0..6).map(|i| [i as f64, (i * i) as f64, 0.0]).collect();
    assert!(hull_volume(&flat) < 1e-9);
    assert_eq!(hull_volume(&cube[..3]), 0.0);
    assert!((max_packing_density(ObjectKind::Ball) - 0.7405).abs() < 1e-4);
}

#[test]
fn the_volume_bound_shrinks_as_the_hand_closes_and_flags_bad_input() {
    let ball = std::f64::consts::PI / 6.0 * 0.04f64.powi(3);
    let v = VolumeBound::new(ObjectKind::Ball, ball);
    let deg = |a: [f64; 7]| a.map(f64::to_radians);
    let open = v.bound(&deg([40.0, 40.0, 13.0, 40.0, 13.0, 40.0, 13.0]));
    let half = v.bound(&deg([40.0, 90.0, 30.0, 90.0, 30.0, 90.0, 30.0]));
    let closed = v.bound(&deg([40.0, 140.0, 47.0, 140.0, 47.0, 140.0, 47.0]));
    assert!(open > half && half > closed, "{open} {half} {closed}");
    let mut h = HandState {
        joints: deg([40.0, 90.0, 30.0, 90.0, 30.0, 90.0, 30.0]),
        ..Default::default()
    };
    let e = v.estimate(&input(h, ArmState::default()));
    assert!(e.valid && e.method == Method::Volume);
    assert_eq!(e.expected, half.floor());
    assert_eq!(e.volume_bound.get(), Some(half));
    h.joints[3] = f64::NAN;
    let bad = v.estimate(&input(h, ArmState::default()));
    assert!(!bad.valid && bad.expected == 0.0 && bad.probs == [0.0; 5]);
    let mut cube_trial = input(HandState::default(), ArmState::default());
    cube_trial.object_kind = ObjectKind::Cube;
    assert!(
        !v.estimate(&cube_trial).valid,
        "a ball bound on a cube trial"
    );
}

#[test]
fn scores_by_class() {
    // Truth 0 estimated 0 and 1; truth 2 estimated 3; truth 5 estimated 4.
    let s = score(&[(0, 0.0), (0, 1.0), (2, 3.0), (5, 4.0)]);
    assert_eq!(s.n, 4);
    assert!((s.rmse_by_class[0].unwrap() - (0.5f64).sqrt()).abs() < 1e-12);
    assert_eq!(s.rmse_by_class[1], None);
    assert_eq!(s.rmse_by_class[2], Some(1.0));
    assert_eq!(s.rmse_by_class[4], Some(1.0));
    assert!((s.rmse.unwrap() - (3.0f64 / 4.0).sqrt()).abs() < 1e-12);
    assert_eq!(s.accuracy, Some(0.5));
    assert_eq!(s.exceeded, Some(0.25));
    assert_eq!(score(&[]).rmse, None);
}

#[test]
fn force_regression_fits_simulated_trials() {
    use handful_collect::*;
    use handful_recorder::dataset::*;
    let out = std::env::temp_dir().join(format!("handful-force-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let req = CollectRequest {
        grid: Grid::Quick,
        trials_per_pile: 1,
        repeats: 2,
        seed: 3,
        jobs: 2,
        per_file: 100,
        ..CollectRequest::new(ObjectKind::Ball, 150, out.clone())
    };
    let m = collect(&req, &|_, _| {}).unwrap();
    let files: Vec<_> = m.files.iter().map(|f| out.join(&f.name)).collect();
    let mut before = Vec::new();
    let mut after = Vec::new();
    read_trials(&files, DatasetOptions::default(), &mut |r| {
        let mk = |f: Frame| TrialInput {
            trial_id: r.trial_id,
            object_kind: r.object_kind,
            hand: f.hand,
            arm: f.arm,
        };
        before.push((mk(r.before_lift), r.label));
        after.push((mk(r.after_lift.unwrap()), r.label));
    })
    .unwrap();
    assert_eq!(before.len(), 18);
    for (samples, moment) in [(&before, "before_lift"), (&after, "after_lift")] {
        let fit = ForceRegression::fit(samples, moment).unwrap();
        let pairs: Vec<(u32, f64)> = samples
            .iter()
            .map(|(i, l)| (*l, fit.estimate(i).expected))
            .collect();
        let s = score(&pairs);
        // A fitted line never does worse than the mean count.
        let mean = pairs.iter().map(|p| p.0 as f64).sum::<f64>() / pairs.len() as f64;
        let base = score(&pairs.iter().map(|p| (p.0, mean)).collect::<Vec<_>>());
        assert!(
            s.rmse.unwrap() <= base.rmse.unwrap() + 1e-9,
            "{moment}: {s:?}"
        );
    }
    // Both lines are finite. (Their slopes' signs are not asserted: the
    // stalled fingers keep squeezing through the lift, and on 18 grasps the
    // squeeze's vertical part outweighs the held balls' 0.026 N each.)
    for (samples, moment) in [(&before, "before_lift"), (&after, "after_lift")] {
        let fit = ForceRegression::fit(samples, moment).unwrap();
        assert!(
            fit.slope.is_finite() && fit.intercept.is_finite(),
            "{fit:?}"
        );
    }
    std::fs::remove_dir_all(out).unwrap();
}
