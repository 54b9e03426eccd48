//! The candle classifier learns, reproducibly.

use handful_estimator::mlp::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Three classes by the sum of two inputs, with noise.
fn data(n: usize, seed: u64) -> (Vec<Vec<f32>>, Vec<u32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut x = Vec::new();
    let mut y = Vec::new();
    for _ in 0..n {
        let a: f32 = rng.random_range(-1.0..1.0);
        let b: f32 = rng.random_range(-1.0..1.0);
        let s = a + b;
        y.push(if s < -0.5 {
            0
        } else if s < 0.5 {
            1
        } else {
            2
        });
        x.push(vec![a, b, rng.random_range(-0.1..0.1)]);
    }
    (x, y)
}

fn accuracy(model: &Mlp, x: &[Vec<f32>], y: &[u32]) -> f64 {
    let p = predict(model, x).unwrap();
    let right = p
        .iter()
        .zip(y)
        .filter(|(p, y)| {
            let best = (0..p.len()).max_by(|&a, &b| p[a].total_cmp(&p[b])).unwrap();
            best as u32 == **y
        })
        .count();
    right as f64 / y.len() as f64
}

#[test]
fn it_learns_held_out_classes_and_reproduces_itself() {
    let (x, y) = data(2000, 1);
    let (xt, yt) = data(500, 2);
    let cfg = TrainConfig {
        epochs: 60,
        dropout: 0.1,
        ..TrainConfig::default()
    };
    let a = train_classifier(&x, &y, 3, &cfg).unwrap();
    assert!(
        a.losses.last().unwrap() < &(a.losses[0] * 0.5),
        "{:?}",
        a.losses
    );
    let acc = accuracy(&a.model, &xt, &yt);
    assert!(acc > 0.9, "held-out accuracy {acc}");
    // Same seed, same losses and predictions.
    let b = train_classifier(&x, &y, 3, &cfg).unwrap();
    assert_eq!(a.losses, b.losses);
    assert_eq!(
        predict(&a.model, &xt[..5]).unwrap(),
        predict(&b.model, &xt[..5]).unwrap()
    );
    // Probabilities are distributions.
    for p in predict(&a.model, &xt[..20]).unwrap() {
        assert!((p.iter().sum::<f32>() - 1.0).abs() < 1e-4);
    }
    assert!(train_classifier(&[], &[], 3, &cfg).is_err());
    assert!(train_classifier(&x[..3], &y[..2], 3, &cfg).is_err());
}
