//! The boosted trees: they learn, stop early, continue from a source model
//! and give the same model from the same rows.

use handful_estimator::gbdt::*;
use rand::{Rng, SeedableRng};

/// y = 2 [x0 > 0.5] + x1, with an irrelevant x2.
fn rows(n: usize, seed: u64) -> (Vec<Vec<f32>>, Vec<f64>) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let x: Vec<Vec<f32>> = (0..n)
        .map(|_| (0..3).map(|_| rng.random::<f32>()).collect())
        .collect();
    let y = x
        .iter()
        .map(|r| 2.0 * (r[0] > 0.5) as u8 as f64 + r[1] as f64)
        .collect();
    (x, y)
}

fn rmse(m: &Gbdt, x: &[Vec<f32>], y: &[f64]) -> f64 {
    (x.iter()
        .zip(y)
        .map(|(r, y)| (m.predict(r)[0] - y).powi(2))
        .sum::<f64>()
        / y.len() as f64)
        .sqrt()
}

#[test]
fn a_regressor_learns_a_step_and_a_slope_and_stops_early() {
    let (x, y) = rows(2000, 1);
    let (vx, vy) = rows(500, 2);
    let cfg = GbdtConfig::default();
    let mut losses = Vec::new();
    let m = Gbdt::fit(
        Loss::Squared,
        &x,
        &y,
        (&vx, &vy),
        &cfg,
        None,
        &mut |_, l| losses.push(l),
    )
    .unwrap();
    assert!(rmse(&m, &vx, &vy) < 0.08, "{}", rmse(&m, &vx, &vy));
    assert!(losses.last().unwrap() < &losses[0]);
    assert!(
        m.trees.len() < cfg.rounds,
        "early stopping kept {} rounds",
        m.trees.len()
    );
    // Deterministic.
    let again = Gbdt::fit(
        Loss::Squared,
        &x,
        &y,
        (&vx, &vy),
        &cfg,
        None,
        &mut |_, _| {},
    )
    .unwrap();
    assert_eq!(again, m);
    // NaN goes right and still gives a number.
    assert!(m.predict(&[f32::NAN, 0.5, 0.5])[0].is_finite());
}

#[test]
fn continued_boosting_fits_the_new_data_and_keeps_the_old_trees() {
    let (x, y) = rows(1000, 3);
    let cfg = GbdtConfig {
        rounds: 60,
        ..GbdtConfig::default()
    };
    let src = Gbdt::fit(
        Loss::Squared,
        &x,
        &y,
        (&[], &[]),
        &cfg,
        None,
        &mut |_, _| {},
    )
    .unwrap();
    // The target domain: everything shifted up by one.
    let y2: Vec<f64> = y.iter().map(|v| v + 1.0).collect();
    assert!(rmse(&src, &x, &y2) > 0.9);
    let tuned = Gbdt::fit(
        Loss::Squared,
        &x,
        &y2,
        (&[], &[]),
        &cfg,
        Some(&src),
        &mut |_, _| {},
    )
    .unwrap();
    assert_eq!(tuned.trees[..60], src.trees[..]);
    assert!(rmse(&tuned, &x, &y2) < 0.1, "{}", rmse(&tuned, &x, &y2));
    let wrong = vec![vec![0.0f32; 5]; 10];
    let err = Gbdt::fit(
        Loss::Squared,
        &wrong,
        &[0.0; 10],
        (&[], &[]),
        &cfg,
        Some(&src),
        &mut |_, _| {},
    )
    .unwrap_err();
    assert!(err.contains("3 inputs"), "{err}");
}

#[test]
fn a_softmax_model_gives_probabilities_that_follow_the_classes() {
    let (x, y) = rows(3000, 4);
    // Class: 0 below the step, 1 above it with x1 < 0.5, 2 otherwise.
    let c: Vec<f64> = x
        .iter()
        .zip(&y)
        .map(|(r, _)| {
            if r[0] <= 0.5 {
                0.0
            } else if r[1] < 0.5 {
                1.0
            } else {
                2.0
            }
        })
        .collect();
    let m = Gbdt::fit(
        Loss::Softmax(3),
        &x,
        &c,
        (&[], &[]),
        &GbdtConfig {
            rounds: 80,
            ..GbdtConfig::default()
        },
        None,
        &mut |_, _| {},
    )
    .unwrap();
    let p = m.predict(&[0.9, 0.1, 0.3]);
    assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-9);
    assert!(p[1] > 0.9, "{p:?}");
    let p = m.predict(&[0.1, 0.9, 0.3]);
    assert!(p[0] > 0.9, "{p:?}");
}
