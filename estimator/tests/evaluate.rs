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
        group: format!("trial {label}"),
        label,
        estimates,
    }
}

/// A trial of pile `pile` whose ensemble answers `ensemble` with
/// probabilities `probs`.
fn in_pile(pile: usize, label: u32, ensemble: u32, probs: [f64; 5]) -> TrialEstimates {
    let mut e = est(Method::Ensemble, ensemble, ensemble as f64, true);
    e.probs = probs;
    TrialEstimates {
        trial_id: 0,
        group: format!("p{pile}"),
        label,
        estimates: BTreeMap::from([("ensemble", e)]),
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

#[test]
fn intervals_resample_whole_piles_and_hold_the_score() {
    // 40 trials, wrong by 2 in every trial of piles 0 and 1 and right in
    // piles 2 to 9: each trial its own pile, the errors look independent;
    // grouped by pile, ten piles vary as ten draws, not forty.
    let one_hot = |k: usize| std::array::from_fn(|i| (i == k) as u8 as f64);
    let make = |grouped: bool| -> Vec<TrialEstimates> {
        (0..40)
            .map(|i| {
                let pile = i / 4;
                let answer = if pile < 2 { 2 } else { 0 };
                let mut t = in_pile(
                    if grouped { pile } else { i },
                    0,
                    answer,
                    one_hot(answer as usize),
                );
                t.trial_id = i as u64;
                t
            })
            .collect()
    };
    let apart = evaluate(&make(false)).unwrap();
    let grouped = evaluate(&make(true)).unwrap();
    assert_eq!((apart.piles, grouped.piles), (40, 10));
    let (a, g) = (&apart.methods["ensemble"], &grouped.methods["ensemble"]);
    // The same point scores: RMSE sqrt(8 * 4 / 40), accuracy 0.8.
    assert_eq!(a.rmse, g.rmse);
    assert!((g.rmse.unwrap() - 0.8f64.sqrt()).abs() < 1e-12);
    assert_eq!(g.accuracy, Some(0.8));
    for s in [a, g] {
        let [lo, hi] = s.ci95.rmse.unwrap();
        assert!(lo <= s.rmse.unwrap() && s.rmse.unwrap() <= hi, "{lo} {hi}");
        let [lo, hi] = s.ci95.accuracy.unwrap();
        assert!((lo..=hi).contains(&0.8) && hi <= 1.0, "{lo} {hi}");
    }
    let width = |s: &MethodScores| s.ci95.accuracy.unwrap()[1] - s.ci95.accuracy.unwrap()[0];
    assert!(
        width(g) > 1.4 * width(a),
        "grouped {:?} apart {:?}",
        g.ci95.accuracy,
        a.ci95.accuracy
    );
    // Seeded: the same trials give the same intervals.
    assert_eq!(
        evaluate(&make(true)).unwrap().methods["ensemble"].ci95,
        g.ci95
    );
    // A class that never occurs has no interval.
    assert_eq!(g.ci95.rmse_by_class[1], None);
}

#[test]
fn probabilistic_methods_are_scored_for_calibration_with_intervals_in_the_json() {
    // Always 0.9 on the answer: right in 6 of 10 trials.
    let probs = |k: usize| std::array::from_fn(|i| if i == k { 0.9 } else { 0.025 });
    let trials: Vec<TrialEstimates> = (0..10)
        .map(|i| {
            let label = if i < 6 { 1 } else { 2 };
            in_pile(i, label, 1, probs(1))
        })
        .collect();
    let ev = evaluate(&trials).unwrap();
    let e = &ev.methods["ensemble"];
    // Brier: right (0.1^2 + 4 * 0.025^2), wrong (0.9^2 + 0.975^2 + 3 * 0.025^2).
    let right = 0.01 + 4.0 * 0.000625;
    let wrong = 0.81 + 0.950625 + 3.0 * 0.000625;
    let brier = (6.0 * right + 4.0 * wrong) / 10.0;
    assert!((e.brier.unwrap() - brier).abs() < 1e-12, "{:?}", e.brier);
    // ECE: one bin, confidence 0.9 against accuracy 0.6.
    assert!((e.ece.unwrap() - 0.3).abs() < 1e-12, "{:?}", e.ece);
    let j = ev.to_json();
    let m = &j["methods"]["ensemble"];
    for k in ["0", "1", "2", "3", "4+", "overall"] {
        assert!(m["rmse_ci95"].get(k).is_some(), "{k} missing: {m}");
    }
    let [lo, hi] =
        [&m["rmse_ci95"]["overall"][0], &m["rmse_ci95"]["overall"][1]].map(|v| v.as_f64().unwrap());
    assert!(lo <= e.rmse.unwrap() && e.rmse.unwrap() <= hi);
    assert!(m["rmse_ci95"]["0"].is_null());
    assert_eq!(m["accuracy_ci95"].as_array().unwrap().len(), 2);
    for k in ["brier", "brier_ci95", "ece", "ece_ci95"] {
        assert!(!m[k].is_null(), "{k}: {m}");
    }
    assert_eq!(j["piles"], 10);
    // A point method is not scored for calibration.
    let point_only = evaluate(&[trial(1, 1, 3.0)]).unwrap().to_json();
    assert!(point_only["methods"]["volume"].get("brier").is_none());
    let md = ev.markdown();
    assert!(
        md.contains("10 trials from 10 piles") && md.contains("Brier"),
        "{md}"
    );
    // In the report every RMSE that was scored carries its interval: the
    // two classes that occur, the overall one, and the accuracy.
    let row = md
        .lines()
        .find(|l| l.starts_with("| ensemble |"))
        .expect("an ensemble row");
    assert_eq!(row.matches('[').count(), 4, "{row}");
    assert_eq!(row.matches("n/a").count(), 3, "{row}");
}
