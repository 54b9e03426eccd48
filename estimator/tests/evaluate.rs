//! The evaluation tables and their JSON shape.

use std::collections::BTreeMap;

use handful_core::msg::{CountEstimate, Method};
use handful_estimator::evaluate::*;

fn est(method: Method, count: u32, expected: f64, valid: bool) -> CountEstimate {
    CountEstimate {
        method,
        count,
        expected,
        valid,
        ..Default::default()
    }
}

fn trial(label: u32, ensemble: u32, volume: f64) -> TrialEstimates {
    let mut estimates = BTreeMap::new();
    estimates.insert("ensemble", est(Method::Ensemble, ensemble, 9.0, true));
    estimates.insert("volume", est(Method::Volume, 4, volume, true));
    TrialEstimates {
        trial_id: label as u64,
        label,
        estimates,
    }
}

#[test]
fn classifiers_are_scored_by_class_and_bounds_by_violations() {
    let trials = [
        trial(0, 0, 3.0),
        trial(1, 2, 3.0),
        trial(1, 1, 0.0),
        trial(3, 3, 5.0),
    ];
    let ev = evaluate(&trials).unwrap();
    let e = &ev.methods["ensemble"];
    // Scored by the class, not the expectation (9.0).
    assert_eq!(e.rmse_by_class[0], Some(0.0));
    assert_eq!(e.rmse_by_class[1], Some((0.5f64).sqrt()));
    assert_eq!(e.rmse_by_class[2], None);
    assert_eq!(e.accuracy, Some(0.75));
    assert_eq!(e.confusion[1][2], 1);
    // One of four trials holds more than its bound.
    assert_eq!(ev.methods["volume"].exceeded, Some(0.25));

    let j = ev.to_json();
    assert_eq!(j["n"], 4);
    let r = &j["methods"]["ensemble"]["rmse"];
    for k in ["0", "1", "2", "3", "4+", "overall"] {
        assert!(r.get(k).is_some(), "{k} missing: {r}");
    }
    assert!(r["2"].is_null() && r["4+"].is_null());
    assert_eq!(j["methods"]["ensemble"]["accuracy"], 0.75);
    assert_eq!(j["methods"]["volume"]["upper_bound_violations"], 0.25);
    assert!(j["methods"]["ensemble"]
        .get("upper_bound_violations")
        .is_none());
}

#[test]
fn invalid_estimates_are_counted_not_scored_and_no_trials_is_an_error() {
    let mut t = trial(2, 2, 3.0);
    t.estimates
        .insert("ensemble", est(Method::Ensemble, 0, f64::NAN, false));
    let ev = evaluate(&[t, trial(1, 1, 3.0)]).unwrap();
    assert_eq!(ev.methods["ensemble"].invalid, 1);
    assert_eq!(ev.methods["ensemble"].n, 1);
    assert_eq!(evaluate(&[]).unwrap_err(), EvalError::NoTrials);
    assert!(EvalError::NoTrials
        .to_string()
        .contains("no labelled trials"));
}
