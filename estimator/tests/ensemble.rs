//! The ensemble end to end on simulated trials.

use handful_collect::*;
use handful_core::msg::ObjectKind;
use handful_estimator::ensemble::*;
use handful_estimator::mlp::{TrainConfig, Validation};
use handful_recorder::dataset::*;

#[test]
fn the_regression_becomes_a_distribution_with_its_mean() {
    assert_eq!(regression_distribution(1.25), [0.0, 0.75, 0.25, 0.0, 0.0]);
    assert_eq!(regression_distribution(-3.0), [1.0, 0.0, 0.0, 0.0, 0.0]);
    assert_eq!(regression_distribution(9.0), [0.0, 0.0, 0.0, 0.0, 1.0]);
    assert_eq!(regression_distribution(f32::NAN), [1.0, 0.0, 0.0, 0.0, 0.0]);
    let p = regression_distribution(2.6);
    let mean: f32 = p.iter().enumerate().map(|(k, v)| k as f32 * v).sum();
    assert!((mean - 2.6).abs() < 1e-6);
}

#[test]
fn normalising_centres_and_scales_and_leaves_constants_alone() {
    let rows = vec![vec![1.0, 5.0], vec![3.0, 5.0]];
    let n = Normaliser::fit(&rows);
    assert_eq!(n.apply(&[1.0, 5.0]), vec![-1.0, 0.0]);
    assert_eq!(n.apply(&[3.0, 7.0]), vec![1.0, 2.0]);
}

#[test]
fn the_ensemble_trains_on_trials_and_gives_distributions() {
    let out = std::env::temp_dir().join(format!("handful-ensemble-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let req = CollectRequest {
        grid: Grid::Quick,
        trials_per_pile: 1,
        repeats: 3,
        profile: "bh8-real".into(),
        seed: 21,
        jobs: 2,
        per_file: 100,
        ..CollectRequest::new(ObjectKind::Ball, 150, out.clone())
    };
    let m = collect(&req, &|_, _| {}).unwrap();
    let files: Vec<_> = m.files.iter().map(|f| out.join(&f.name)).collect();
    let (mut hands, mut labels) = (Vec::new(), Vec::new());
    read_trials(&files, DatasetOptions::default(), &mut |r| {
        hands.push(r.before_lift.hand);
        labels.push(r.label);
    })
    .unwrap();
    assert_eq!(hands.len(), 27);
    let cfg = EnsembleConfig {
        classifier: TrainConfig {
            epochs: 30,
            batch: 16,
            ..TrainConfig::default()
        },
        autoencoder_epochs: 5,
    };
    let ens = train_ensemble(&hands, &labels, &cfg).unwrap();
    let p = ens.predict(&hands).unwrap();
    assert_eq!(p.len(), 27);
    for d in &p {
        assert!((d.iter().sum::<f32>() - 1.0).abs() < 1e-4, "{d:?}");
        assert!(d.iter().all(|v| *v >= 0.0));
    }
    assert_eq!(ens.coded_inputs(&hands[..1]).unwrap()[0].len(), 34);
    // Trained on these trials, it beats always answering "0".
    let right = p
        .iter()
        .zip(&labels)
        .filter(|(d, l)| {
            (0..5).max_by(|&a, &b| d[a].total_cmp(&d[b])).unwrap() as u32 == (**l).min(4)
        })
        .count();
    let zeros = labels.iter().filter(|l| **l == 0).count();
    assert!(right >= zeros, "{right} right vs {zeros} zeros");
    // Same seeds, same ensemble.
    let again = train_ensemble(&hands, &labels, &cfg).unwrap();
    assert_eq!(
        again.predict(&hands[..3]).unwrap(),
        ens.predict(&hands[..3]).unwrap()
    );
    assert!(train_ensemble(&[], &[], &cfg).is_err());
    // With a validation split every part is scored on it after each epoch:
    // its best epoch told, its validation curve shown.
    let val = Validation {
        x: &hands[18..],
        y: &labels[18..],
    };
    let train_held = |cfg: &EnsembleConfig| {
        train_ensemble_from(
            &hands[..18],
            &labels[..18],
            cfg,
            None,
            Some(val),
            &|_, _, _| {},
        )
        .unwrap()
    };
    let held = train_held(&cfg);
    let kept = train_held(&EnsembleConfig {
        classifier: TrainConfig {
            keep_best: true,
            ..cfg.classifier.clone()
        },
        ..cfg.clone()
    });
    // The autoencoders and the naive classifier train the same way and
    // keep their best epochs' weights: where an autoencoder's best was not
    // its last, the codes (and what is trained on them) differ.
    assert_eq!(kept.best_epochs[..4], held.best_epochs[..4]);
    assert_eq!(kept.losses[..4], held.losses[..4]);
    let ae_best_is_last = held.best_epochs[..3].iter().all(|(_, e)| *e == 4);
    assert_eq!(
        kept.coded_inputs(&hands[..3]).unwrap() == held.coded_inputs(&hands[..3]).unwrap(),
        ae_best_is_last,
        "{:?}",
        held.best_epochs
    );
    let naive = |e: &Ensemble| -> Vec<[f32; 5]> {
        let parts = e.predict_parts(&hands[..6]).unwrap();
        parts.iter().map(|p| p.naive).collect()
    };
    let naive_best = held.best_epochs[3].1;
    assert!(naive_best < 29, "the naive classifier's best is its last");
    assert_ne!(naive(&kept), naive(&held));
    assert!(ens.best_epochs.is_empty());

    // Saved and loaded, it predicts the same; bad model files are named.
    let dir = out.join("model");
    ens.save(&dir, ObjectKind::Ball).unwrap();
    let (loaded, card) = Ensemble::load(&dir, ObjectKind::Ball).unwrap();
    assert_eq!(card.raw_inputs, 106);
    assert_eq!(
        loaded.predict(&hands[..5]).unwrap(),
        ens.predict(&hands[..5]).unwrap()
    );
    let e = Ensemble::load(&dir, ObjectKind::Cube)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("Ball") && e.contains("Cube"), "{e}");
    std::fs::write(dir.join("encoder.safetensors"), b"not tensors").unwrap();
    let e = Ensemble::load(&dir, ObjectKind::Ball)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("encoder.safetensors"), "{e}");
    std::fs::remove_file(dir.join("encoder.safetensors")).unwrap();
    let e = Ensemble::load(&dir, ObjectKind::Ball)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("encoder.safetensors") && e.contains("missing"),
        "{e}"
    );
    let card_text = std::fs::read_to_string(dir.join("ensemble.json")).unwrap();
    std::fs::write(
        dir.join("ensemble.json"),
        card_text.replace("\"version\": 1", "\"version\": 9"),
    )
    .unwrap();
    let e = Ensemble::load(&dir, ObjectKind::Ball)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("ensemble.json") && e.contains("v9"), "{e}");
    std::fs::remove_dir_all(out).unwrap();
}
