//! `handful pick` end to end: a first pass collected, its statistics
//! saved and read back, the JSON report's shape, the refusals.

mod common;
use common::{handful, ok_json, refused, tmp};

#[test]
fn pick_reports_every_policy_from_a_collection_or_its_saved_statistics() {
    let dir = tmp("pick");
    let first = dir.join("first");
    let first_s = first.to_str().unwrap();
    let out = handful(&[
        "collect",
        "--grid",
        "quick",
        "--count",
        "30",
        "--repeats",
        "3",
        "--seed",
        "3",
        "--out",
        first_s,
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stats = dir.join("stats.json");
    let stats_s = stats.to_str().unwrap();
    fn args(from: &str) -> Vec<&str> {
        vec![
            "pick",
            "--protocol",
            "opo",
            "--goal",
            "2",
            "--count",
            "30",
            "--trials",
            "2",
            "--seed",
            "9",
            "--policy",
            "lift",
            "--policy",
            "table",
            "--policy",
            "lift",
            "--from",
            from,
            "--json",
        ]
    }
    let rec = dir.join("rec");
    let mut with_save = args(first_s);
    with_save.extend(["--save-stats", stats_s, "--record", rec.to_str().unwrap()]);
    let a = ok_json(&with_save);
    // Exactly one object with the protocol's keys and one entry per policy.
    let keys: Vec<&str> = a.as_object().unwrap().keys().map(|k| k.as_str()).collect();
    for k in ["protocol", "goal", "objects", "trials", "seed", "policies"] {
        assert!(keys.contains(&k), "{k} missing from {keys:?}");
    }
    assert_eq!(a["protocol"], "opo");
    assert_eq!(a["goal"], 2);
    assert_eq!(a["objects"], "ball");
    assert_eq!(
        (a["trials"].as_u64(), a["seed"].as_u64()),
        (Some(2), Some(9))
    );
    let policies = a["policies"].as_object().unwrap();
    assert_eq!(policies.len(), 2, "a repeated --policy runs once");
    for (_, p) in policies {
        for k in [
            "success_rate",
            "ci95",
            "picking_accuracy",
            "lifts",
            "transfers",
            "sim_seconds",
        ] {
            assert!(p.get(k).is_some(), "{k} missing from {p}");
        }
        let ci = p["ci95"].as_array().unwrap();
        let rate = p["success_rate"].as_f64().unwrap();
        assert!(ci[0].as_f64().unwrap() <= rate && rate <= ci[1].as_f64().unwrap());
        assert_eq!(p["lifts"], 2);
    }
    // The saved statistics choose the same pre-grasps on the same piles.
    let text = std::fs::read_to_string(&stats).unwrap();
    let saved: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(
        saved.as_array().unwrap().len(),
        9,
        "the quick grid's nine pre-grasps"
    );
    let b = ok_json(&args(stats_s));
    assert_eq!(a["policies"], b["policies"]);

    // Every round is a labelled trial of its policy's recording, with
    // its pick record beside the trial record.
    for name in ["lift", "table"] {
        let file = rec.join(format!("{name}.mcap"));
        let inspected = ok_json(&["inspect", file.to_str().unwrap(), "--json"]);
        let r = &inspected[0];
        assert_eq!(r["trials"].as_array().unwrap().len(), 2, "{name}: {r}");
        assert_eq!(r["unlabelled"], 0, "{name}: {r}");
        assert_eq!(r["complete"], true, "{name}: {r}");
        let bytes = std::fs::read(&file).unwrap();
        // (The record's name is in the summary's index too; its keys only
        // in the record.)
        let n = bytes.windows(13).filter(|w| w == b"trial_success").count();
        assert_eq!(n, 2, "{name}: one pick record per round");
    }
    // The viewer notes each round on its log, at its trial's end.
    let rrd = dir.join("lift.rrd");
    let viewed = ok_json(&[
        "view",
        "--from",
        rec.join("lift.mcap").to_str().unwrap(),
        "--out",
        rrd.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(viewed["counts"]["pick_rounds"], 2, "{viewed}");
    assert_eq!(viewed["counts"]["trials_ended"], 2, "{viewed}");
    // A second run does not write over the first.
    refused(&with_save, "exists already");

    // The table in words.
    let mut plain = args(stats_s);
    plain.retain(|a| *a != "--json");
    let out = handful(&plain);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("OPO goal 2") && text.contains("table"),
        "{text}"
    );
}

/// `pick` of one object in one lift, choosing from `from`.
fn opo_one_from(from: &str) -> [&str; 7] {
    ["pick", "--protocol", "opo", "--goal", "1", "--from", from]
}

#[test]
fn pick_refuses_what_cannot_be_run_by_name() {
    let dir = tmp("pick-bad");
    let stats = dir.join("stats.json");
    std::fs::write(
        &stats,
        r#"[{"shape": [0.0, 45.0, 45.0, 45.0], "held": [1, 2, 3]}]"#,
    )
    .unwrap();
    let s = stats.to_str().unwrap();
    let base = |extra: &[&'static str]| {
        let mut v = vec![
            "pick",
            "--protocol",
            "opo",
            "--count",
            "30",
            "--trials",
            "1",
            "--from",
            s,
        ];
        v.extend_from_slice(extra);
        v
    };
    refused(&base(&["--goal", "0"]), "--goal 0");
    refused(&base(&["--goal", "5"]), "1 to 4");
    refused(
        &base(&["--goal", "1", "--policy", "grab"]),
        "unknown policy \"grab\"",
    );
    refused(
        &base(&["--goal", "1", "--policy", "closed-loop"]),
        "need a model",
    );
    refused(
        &base(&["--goal", "1", "--objects", "cube", "--model", "models/ball"]),
        "is for Ball",
    );
    // A first pass too thin to choose from.
    let thin = dir.join("thin.json");
    std::fs::write(
        &thin,
        r#"[{"shape": [0.0, 45.0, 45.0, 45.0], "held": [0, 1, 1]}]"#,
    )
    .unwrap();
    refused(&opo_one_from(thin.to_str().unwrap()), "3 trials or more");
    refused(
        &["pick", "--protocol", "sort", "--goal", "1", "--from", s],
        "unknown protocol \"sort\"",
    );
    refused(
        &opo_one_from("/nonexistent/first-pass.json"),
        "/nonexistent/first-pass.json",
    );
    let junk = dir.join("junk.json");
    std::fs::write(&junk, "{\"not\": \"a list\"}").unwrap();
    refused(
        &opo_one_from(junk.to_str().unwrap()),
        "not a JSON list of pre-grasps",
    );
    refused(
        &[
            "pick",
            "--protocol",
            "apt",
            "--goal",
            "2",
            "--per-round",
            "3",
            "--count",
            "30",
            "--from",
            s,
        ],
        "more than the goal",
    );
}
