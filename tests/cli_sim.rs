//! End-to-end: `handful sim trial` and `handful sim pile` as a user runs them.

mod common;
use common::*;

use serde_json::Value;

#[test]
fn sim_trial_prints_the_outcome_as_json() {
    let args = [
        "sim",
        "trial",
        "--objects",
        "ball",
        "--count",
        "60",
        "--seed",
        "7",
        "--spread",
        "40",
        "--fingers",
        "60,60,60",
        "--profile",
        "bh8-real",
    ];
    let out = handful(&[&args[..], &["--json"]].concat());
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    for key in [
        "label",
        "in_contact_before_lift",
        "sim_seconds",
        "wall_seconds",
    ] {
        assert!(v.get(key).is_some(), "missing {key}: {v}");
    }
    assert!(v["sim_seconds"].as_f64().unwrap() > 1.0);
    assert_eq!(v["pile_count"], 60);
    assert_eq!(v["profile"], "bh8-real");
    // The contact census: each entry an object on a link face, and the
    // held objects as many as the label.
    let census = v["contacts_before_lift"].as_array().unwrap();
    assert_eq!(census.is_empty(), v["in_contact_before_lift"] == 0, "{v}");
    for c in census {
        assert!(c["object"].as_u64().unwrap() < 60, "{c}");
        assert!(c["link"].as_str().unwrap().starts_with(['p', 'f']), "{c}");
        let face = c["face"].as_str().unwrap();
        assert!(
            ["front", "back", "side", "tip", "base"].contains(&face),
            "{c}"
        );
        assert!(c["force"].as_f64().unwrap() > 0.0, "{c}");
    }
    assert_eq!(
        v["held_after_lift"].as_array().unwrap().len() as u64,
        v["label"].as_u64().unwrap()
    );
    // The text form says the same.
    let text = handful(&args);
    let text = String::from_utf8_lossy(&text.stdout);
    assert!(
        text.contains(&format!("label (held after lift)   {}", v["label"])),
        "{text}"
    );
}

#[test]
fn a_saved_pile_gives_the_same_trial_as_a_fresh_drop() {
    let dir = std::env::temp_dir().join(format!("handful-e2e-pile-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let pile = dir.join("pile.json");
    let out = handful(&[
        "sim",
        "pile",
        "--count",
        "40",
        "--seed",
        "3",
        "--out",
        pile.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let fresh = handful(&["sim", "trial", "--count", "40", "--seed", "3", "--json"]);
    let saved = handful(&[
        "sim",
        "trial",
        "--pile",
        pile.to_str().unwrap(),
        "--seed",
        "3",
        "--json",
    ]);
    let a: Value = serde_json::from_slice(&fresh.stdout).unwrap();
    let b: Value = serde_json::from_slice(&saved.stdout).unwrap();
    assert_eq!(a["label"], b["label"]);
    assert_eq!(a["before_lift"], b["before_lift"]);
    let bad = dir.join("bad.json");
    std::fs::write(&bad, "{\"objects\": []}").unwrap();
    refused(
        &["sim", "trial", "--pile", bad.to_str().unwrap()],
        "bad.json",
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn bad_trial_input_is_refused_before_simulating() {
    refused(&["sim", "trial", "--spread", "200"], "spread 200.0 deg");
    refused(&["sim", "trial", "--fingers", "60,60"], "expected 3");
    refused(&["sim", "trial", "--fingers", "60,150,60"], "F2");
    refused(
        &["sim", "trial", "--objects", "marble"],
        "unknown object kind \"marble\"",
    );
    refused(
        &["sim", "trial", "--profile", "perfect"],
        "unknown sensor profile \"perfect\"",
    );
    refused(&["sim", "trial", "--count", "1000"], "1000 objects");
    refused(&["sim", "trial", "--offset", "0.4,0"], "not over the bin");
    refused(&["sim", "trial", "--depth", "0.5"], "depth 0.500");
    refused(
        &["sim", "sweep", "--piles", "0"],
        "at least one pile (--piles 0)",
    );
    refused(&["sim", "sweep", "--threads", "0"], "thread (--threads 0)");
}

#[test]
fn sim_sweep_reports_a_histogram_and_throughput() {
    let out = handful(&["sim", "sweep", "--piles", "1", "--count", "60", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let h: u64 = v["histogram"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_u64().unwrap())
        .sum();
    assert_eq!(h, v["trials"].as_u64().unwrap());
    assert_eq!(
        v["trials"].as_u64().unwrap() + v["refused"].as_u64().unwrap(),
        25
    );
    assert!(v["trials_per_second"].as_f64().unwrap() > 0.0);
    // Every trial's closed frame, against the hand's ranges.
    let range = &v["closed_range"];
    assert_eq!(range["frames"], v["trials"], "{range}");
    assert_eq!(range["beyond_3deg"], 0, "{range}");
    // The one pre-grasp of the grid that does not fit, named.
    assert!(
        v["first_refusal"]
            .as_str()
            .unwrap()
            .contains("reaches outside the bin's walls"),
        "{v}"
    );
    // An empty bin is grasped down to the floor clearance, holding nothing.
    let empty = ok_json(&["sim", "sweep", "--piles", "1", "--count", "0", "--json"]);
    assert_eq!(empty["trials"], 24, "{empty}");
    assert_eq!(empty["histogram"][0], 24, "{empty}");
    refused(&["sim", "sweep", "--threads", "0"], "at least one");
    refused(&["sim", "sweep", "--count", "5000"], "5000 objects");
}
