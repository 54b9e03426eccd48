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
    assert_eq!(saved["objects"], "ball");
    assert_eq!(
        saved["pre_grasps"].as_array().unwrap().len(),
        9,
        "the quick grid's nine pre-grasps"
    );
    let b = ok_json(&args(stats_s));
    assert_eq!(a["policies"], b["policies"]);
    // So does the table the collection wrote beside its manifest.
    let written = first.join("pre-grasps.json");
    let c = ok_json(&args(written.to_str().unwrap()));
    assert_eq!(a["policies"], c["policies"]);

    // Every round is a labelled trial of its policy's recording, with
    // its pick record beside the trial record.
    for name in ["lift", "table"] {
        let file = rec.join(format!("{name}.mcap"));
        let inspected = ok_json(&["inspect", file.to_str().unwrap(), "--json"]);
        let r = &inspected[0];
        assert_eq!(r["trials"].as_array().unwrap().len(), 2, "{name}: {r}");
        assert_eq!(r["unlabelled"], 0, "{name}: {r}");
        assert_eq!(r["complete"], true, "{name}: {r}");
        let picks = r["picks"].as_array().unwrap();
        assert_eq!(picks.len(), 2, "{name}: one pick record per round: {r}");
        for (t, p) in picks.iter().enumerate() {
            assert_eq!(p["policy"], name, "{p}");
            assert_eq!(p["protocol"], "opo", "{p}");
            assert_eq!(p["trial"], t.to_string(), "{p}");
            assert_eq!(p["trial_done"], "true", "{p}");
            assert_eq!(p["aborted"], "false", "{p}");
            assert_eq!(p["trial_count"], p["held"], "{p}");
            assert!(!p["pile"].as_str().unwrap().is_empty(), "{p}");
        }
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
        r#"{"objects": "ball", "pre_grasps": [{"shape": [0.0, 45.0, 45.0, 45.0], "held": [1, 2, 3]}]}"#,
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
    refused(&base(&["--goal", "1", "--no-foxglove"]), "--record");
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
        &base(&["--goal", "1", "--regrasp-gate", "always"]),
        "re-grasp gate \"always\": give class, or below:P",
    );
    refused(
        &base(&[
            "--goal",
            "1",
            "--regrasp-gate",
            "below:0.3",
            "--decide-with",
            "force_before",
        ]),
        "--decide-with force_before gives no probabilities",
    );
    refused(
        &base(&["--goal", "1", "--objects", "cube", "--model", "models/ball"]),
        "is for Ball",
    );
    // A first pass too thin to choose from.
    let thin = dir.join("thin.json");
    std::fs::write(
        &thin,
        r#"{"objects": "ball", "pre_grasps": [{"shape": [0.0, 45.0, 45.0, 45.0], "held": [0, 1, 1]}]}"#,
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
        "not a table of pre-grasps",
    );
    // A table of cubes for a pile of balls, and a table mixed of both.
    let cubes = dir.join("cubes.json");
    std::fs::write(
        &cubes,
        r#"{"objects": "cube", "pre_grasps": [{"shape": [0.0, 45.0, 45.0, 45.0], "held": [0, 5, 5]}]}"#,
    )
    .unwrap();
    let cubes = cubes.to_str().unwrap();
    refused(
        &opo_one_from(cubes),
        "the pre-grasps are of cubes, not balls",
    );
    refused(
        &[
            "pick",
            "--protocol",
            "opo",
            "--goal",
            "1",
            "--from",
            s,
            cubes,
        ],
        "one table is of one object kind",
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

/// `handful bench pick`, small: every OPO goal on balls, one trial a
/// case, the report, its JSON and plots written; a kind without a
/// first pass and a report already there refused by name.
#[test]
fn bench_pick_writes_a_report_with_plots_and_refuses_what_it_lacks() {
    let dir = tmp("bench-pick");
    let out = dir.join("report");
    let out_s = out.to_str().unwrap();
    let models = concat!(env!("CARGO_MANIFEST_DIR"), "/models");
    let run = [
        "bench",
        "pick",
        "--objects",
        "ball",
        "--protocols",
        "opo",
        "--trials",
        "1",
        "--models",
        models,
        "--out",
        out_s,
        "--json",
    ];
    let v = ok_json(&run);
    let cases = v["cases"].as_array().unwrap();
    let labels: Vec<&str> = cases.iter().map(|c| c["label"].as_str().unwrap()).collect();
    assert_eq!(
        labels,
        ["OPO 1 ball", "OPO 2 ball", "OPO 3 ball", "OPO 4 ball"]
    );
    for c in cases {
        let policies = c["report"]["policies"].as_object().unwrap();
        assert_eq!(policies.len(), 5, "every policy: {c}");
        assert_eq!(c["report"]["trials"], 1, "{c}");
    }
    // The cases run on piles apart from each other.
    let seeds: std::collections::BTreeSet<u64> = cases
        .iter()
        .map(|c| c["report"]["seed"].as_u64().unwrap())
        .collect();
    assert_eq!(seeds.len(), cases.len());
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        md.contains("| OPO 3 ball |") && md.contains("closed-loop"),
        "{md}"
    );
    for png in ["success.png", "lifts.png"] {
        let bytes = std::fs::read(out.join(png)).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{png}");
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(json["cases"], v["cases"]);
    // Not over a report.
    refused(&run, "a report is there already");
    // Resumed: the cases there are kept, only the missing ones run (the
    // same piles give the same results), the report written again.
    let report_json = out.join("report.json");
    let mut part = json.clone();
    part["cases"]
        .as_array_mut()
        .unwrap()
        .retain(|c| c["label"] == "OPO 1 ball" || c["label"] == "OPO 3 ball");
    std::fs::write(&report_json, part.to_string()).unwrap();
    std::fs::remove_file(out.join("report.md")).unwrap();
    let resume: Vec<&str> = run.iter().copied().chain(["--resume"]).collect();
    let again = ok_json(&resume);
    let policies = |v: &serde_json::Value| -> Vec<serde_json::Value> {
        v["cases"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c["report"]["policies"].clone())
            .collect()
    };
    assert_eq!(policies(&again), policies(&v));
    // The kept ones were not run again: their wall times are the first run's.
    for (c, first) in again["cases"].as_array().unwrap().iter().zip(cases) {
        let kept = c["label"] == "OPO 1 ball" || c["label"] == "OPO 3 ball";
        let same = c["report"]["wall_seconds"] == first["report"]["wall_seconds"];
        assert_eq!(kept, same, "{}", c["label"]);
    }
    assert!(out.join("report.md").exists());
    // Nothing left to run: the same report.
    assert_eq!(policies(&ok_json(&resume)), policies(&v));
    // Run otherwise than the report's cases: refused by name, the report
    // kept as it was.
    let before = std::fs::read(&report_json).unwrap();
    let two: Vec<&str> = resume
        .iter()
        .map(|a| if *a == "1" { "2" } else { a })
        .collect();
    refused(&two, "OPO 1 ball");
    refused(&two, "ran with --trials 1");
    let other_seed: Vec<&str> = resume.iter().copied().chain(["--seed", "7"]).collect();
    refused(&other_seed, "piles of seed");
    std::fs::write(&report_json, "{\"cases\": 3}").unwrap();
    refused(&resume, "not a `handful bench pick` report");
    assert_eq!(std::fs::read(&report_json).unwrap(), b"{\"cases\": 3}");
    std::fs::write(&report_json, &before).unwrap();
    // A kind whose model carries no first pass, and a kind with no model.
    let bare = dir.join("models");
    std::fs::create_dir_all(bare.join("ball")).unwrap();
    for f in std::fs::read_dir(format!("{models}/ball")).unwrap() {
        let f = f.unwrap().path();
        if f.is_file() && !f.ends_with("first-pass.json") {
            std::fs::copy(&f, bare.join("ball").join(f.file_name().unwrap())).unwrap();
        }
    }
    let other = dir.join("other");
    let bare_s = bare.to_str().unwrap();
    let other_s = other.to_str().unwrap();
    for (kind, says) in [("ball", "first-pass.json"), ("cube", "the cube model")] {
        refused(
            &[
                "bench",
                "pick",
                "--objects",
                kind,
                "--models",
                bare_s,
                "--out",
                other_s,
            ],
            says,
        );
    }
    assert!(!other.exists(), "nothing written by a refused run");
    refused(
        &[
            "bench",
            "pick",
            "--objects",
            "cube",
            "--protocols",
            "apt",
            "--out",
            other.to_str().unwrap(),
        ],
        "no case to run",
    );
    std::fs::remove_dir_all(dir).unwrap();
}
