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

/// RMSE of `model`'s likeliest class on rows `x` against classes `y`.
fn class_rmse_of(model: &Mlp, x: &[Vec<f32>], y: &[u32]) -> f32 {
    let p = predict(model, x).unwrap();
    let se: f32 = p
        .iter()
        .zip(y)
        .map(|(p, y)| {
            let best = (0..p.len()).max_by(|&a, &b| p[a].total_cmp(&p[b])).unwrap();
            (best as f32 - *y as f32).powi(2)
        })
        .sum();
    (se / y.len() as f32).sqrt()
}

/// Given a validation split, training scores every epoch there by the
/// RMSE of its classes and, asked to, keeps the best: on few noisy rows
/// trained long that is not the last epoch, and the model returned scores
/// exactly that.
#[test]
fn with_a_validation_split_it_keeps_the_epoch_that_scores_best_there() {
    let (x, mut y) = data(60, 3);
    // A third of the labels wrong: plenty to overfit.
    for (i, l) in y.iter_mut().enumerate() {
        if i % 3 == 0 {
            *l = (*l + 1) % 3;
        }
    }
    let (xv, yv) = data(400, 4);
    let cfg = TrainConfig {
        epochs: 300,
        batch: 20,
        dropout: 0.0,
        keep_best: true,
        ..TrainConfig::default()
    };
    let val = Validation { x: &xv, y: &yv };
    let t = train_classifier_from(&x, &y, 3, &cfg, None, Some(val), &mut |_, _| {}).unwrap();
    assert_eq!(t.validation.len(), 300);
    let best = t.best_epoch.expect("an epoch kept");
    let lowest = t.validation.iter().copied().fold(f32::INFINITY, f32::min);
    assert_eq!(t.validation[best], lowest);
    assert_eq!(t.validation.iter().position(|v| *v == lowest), Some(best));
    assert!(t.validation[299] > lowest, "{:?}", &t.validation[290..]);
    assert_eq!(class_rmse_of(&t.model, &xv, &yv), lowest);
    // Not asked to keep it, training tells the same best epoch and keeps
    // the last; without the split there is no best epoch.
    let told = TrainConfig {
        keep_best: false,
        ..cfg.clone()
    };
    let last = train_classifier_from(&x, &y, 3, &told, None, Some(val), &mut |_, _| {}).unwrap();
    assert_eq!(
        (last.best_epoch, &last.validation),
        (Some(best), &t.validation)
    );
    assert_eq!(last.losses, t.losses);
    assert_eq!(class_rmse_of(&last.model, &xv, &yv), t.validation[299]);
    let none = train_classifier_from(&x, &y, 3, &cfg, None, None, &mut |_, _| {}).unwrap();
    assert_eq!((none.best_epoch, none.validation.len()), (None, 0));
    // An empty split is no split.
    let none = Validation { x: &[], y: &[] };
    let e = train_classifier_from(&x, &y, 3, &cfg, None, Some(none), &mut |_, _| {}).unwrap();
    assert_eq!(e.best_epoch, None);
}

#[test]
fn the_class_rmse_scores_the_likeliest_class() {
    let logits = candle_core::Tensor::new(
        &[[0.1f32, 2.0, 0.3], [5.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        &candle_core::Device::Cpu,
    )
    .unwrap();
    // Classes 1, 0, 2 against 1, 2, 0: errors 0, 2, 2.
    let r = class_rmse(&logits, &[1.0, 2.0, 0.0]).unwrap();
    assert!((r - (8.0f32 / 3.0).sqrt()).abs() < 1e-6, "{r}");
}

/// The kept weights are a copy, not the variables the optimiser goes on
/// changing; a loss that is not finite is never kept.
#[test]
fn best_weights_copy_the_lowest_finite_epoch_and_put_it_back() {
    use candle_core::{DType, Device, Tensor};
    use candle_nn::{VarBuilder, VarMap};
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
    let w = vb.get(2, "w").unwrap();
    let var = |v: f32| {
        let data = varmap.data().lock().unwrap();
        data["w"]
            .set(&Tensor::new(&[v, v], &Device::Cpu).unwrap())
            .unwrap();
    };
    let mut best = BestWeights::new(true);
    for (epoch, (value, loss)) in [(1.0, 3.0), (2.0, 1.0), (3.0, f32::NAN), (4.0, 2.0)]
        .into_iter()
        .enumerate()
    {
        var(value);
        best.offer(epoch, loss, &varmap).unwrap();
    }
    let (losses, epoch) = best.restore(&varmap).unwrap();
    assert_eq!(epoch, Some(1));
    assert_eq!(losses.len(), 4);
    assert_eq!(w.to_vec1::<f32>().unwrap(), vec![2.0, 2.0]);
    // Nothing finite offered: nothing restored.
    var(5.0);
    let mut nan = BestWeights::new(true);
    nan.offer(0, f32::NAN, &varmap).unwrap();
    assert_eq!(nan.restore(&varmap).unwrap().1, None);
    assert_eq!(w.to_vec1::<f32>().unwrap(), vec![5.0, 5.0]);
    // Not kept: the best epoch is told, the weights stay the last ones.
    let mut told = BestWeights::new(false);
    for (epoch, loss) in [2.0, 1.0, 3.0].into_iter().enumerate() {
        var(epoch as f32);
        told.offer(epoch, loss, &varmap).unwrap();
    }
    assert_eq!(
        told.restore(&varmap).unwrap(),
        (vec![2.0, 1.0, 3.0], Some(1))
    );
    assert_eq!(w.to_vec1::<f32>().unwrap(), vec![2.0, 2.0]);
}
