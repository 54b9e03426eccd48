//! A whole model through the library: trained by `train`, loaded by
//! `Model::load`, every method flagged invalid on NaN input.

use handful_collect::{collect, CollectRequest, Grid};
use handful_core::msg::ObjectKind;
use handful_estimator::model::Model;
use handful_estimator::samples::load_samples;
use handful_estimator::train::{train, TrainRequest};

#[test]
fn a_trained_model_loads_predicts_alike_and_flags_nan_inputs() {
    let root = std::env::temp_dir().join(format!("handful-model-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    let data = root.join("data");
    let req = CollectRequest {
        grid: Grid::Quick,
        trials_per_pile: 1,
        repeats: 2,
        seed: 3,
        jobs: 2,
        ..CollectRequest::new(ObjectKind::Ball, 60, data.clone())
    };
    collect(&req, &|_, _| {}).unwrap();
    let mut t = TrainRequest::new(ObjectKind::Ball, vec![data.clone()], root.join("m"));
    t.epochs = 3;
    t.autoencoder_epochs = 2;
    t.batch = 8;
    let trained = train(&t, &|_| {}).unwrap();

    let samples = load_samples(&[data], ObjectKind::Ball, &mut |_, _, _| {})
        .unwrap()
        .samples;
    assert_eq!(samples.len(), 18);
    let loaded = Model::load(&root.join("m"), ObjectKind::Ball).unwrap();
    let a = trained.model.estimate_samples(&samples).unwrap();
    let b = loaded.estimate_samples(&samples).unwrap();
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.estimates.len(), 9);
        for (m, e) in &x.estimates {
            let f = &y.estimates[m];
            assert!(e.valid, "{m}");
            assert_eq!(
                (e.count, e.expected.to_bits()),
                (f.count, f.expected.to_bits()),
                "{m}"
            );
        }
    }
    // A NaN joint reading: every method says invalid, none gives a number.
    let mut bad = samples[0].clone();
    bad.before.0.joints[2] = f64::NAN;
    bad.after = None;
    let e = &loaded.estimate_samples(&[bad]).unwrap()[0];
    for (m, est) in &e.estimates {
        assert!(!est.valid, "{m} gave {est:?}");
        assert_eq!(est.expected, 0.0, "{m}: 0 when not valid");
    }
    // A model for balls refuses to load for cubes.
    let err = Model::load(&root.join("m"), ObjectKind::Cube)
        .err()
        .unwrap();
    assert!(err.to_string().contains("Ball"), "{err}");
}
