//! End-to-end: a simulated trial recorded to MCAP, read back by
//! `handful inspect` and by the Python `mcap` reader with `jsonschema`.

mod common;
use common::*;

use std::process::Command;

use serde_json::Value;

const PY_READ: &str = include_str!("py/cli_record_py_read.py");

#[test]
fn a_recorded_trial_reads_the_same_in_handful_and_in_python() {
    let dir = tmp("trial");
    let log = dir.join("trial.mcap");
    let log_s = log.to_str().unwrap();
    let sim = handful(&[
        "sim",
        "trial",
        "--count",
        "60",
        "--seed",
        "4",
        "--profile",
        "bh8-real",
        "--record",
        log_s,
        "--json",
    ]);
    assert!(
        sim.status.success(),
        "{}",
        String::from_utf8_lossy(&sim.stderr)
    );
    let sim: Value = serde_json::from_slice(&sim.stdout).unwrap();

    let inspect = handful(&["inspect", log_s, "--json"]);
    assert!(
        inspect.status.success(),
        "{}",
        String::from_utf8_lossy(&inspect.stderr)
    );
    let reports: Value = serde_json::from_slice(&inspect.stdout).unwrap();
    let r = &reports[0];
    assert_eq!(r["complete"], true);
    assert_eq!(r["problems"].as_array().unwrap().len(), 0, "{r}");
    assert_eq!(r["trials"][0]["label"], sim["label"]);
    assert_eq!(r["session"]["sensor_profile"], "bh8-real");

    let py = Command::new("python3")
        .args(["-c", PY_READ, log_s])
        .output()
        .expect("python3");
    assert!(
        py.status.success(),
        "python mcap: {}",
        String::from_utf8_lossy(&py.stderr)
    );
    let py: Value = serde_json::from_slice(&py.stdout).unwrap();
    for c in r["channels"].as_array().unwrap() {
        let topic = c["topic"].as_str().unwrap();
        assert_eq!(py["counts"][topic], c["messages"], "{topic}");
    }
    // Our four topics, and Foxglove's scene beside them.
    let topics: Vec<&String> = py["counts"].as_object().unwrap().keys().collect();
    assert_eq!(
        topics.iter().filter(|t| !t.contains("/foxglove/")).count(),
        4,
        "{topics:?}"
    );
    assert_eq!(topics.len(), 6, "{topics:?}");
    assert_eq!(py["trials"].as_array().unwrap().len(), 1);
    assert_eq!(py["trials"][0]["label"], sim["label"].to_string());
    assert_eq!(py["session"][0]["robot"], "sim");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn inspect_names_bad_files_and_reads_truncated_ones() {
    let dir = tmp("bad");
    let empty = dir.join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    let text = dir.join("notes.mcap");
    std::fs::write(&text, b"these are not the bytes you are looking for").unwrap();
    for (f, says) in [(&empty, "empty file"), (&text, "not an MCAP file")] {
        let out = handful(&["inspect", f.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(says) && !err.contains("panicked"),
            "{err}"
        );
    }
    let missing = handful(&["inspect", dir.join("nope.mcap").to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&missing.stderr).contains("nope.mcap"));
    // A recording cut short still shows what it holds.
    let log = dir.join("cut.mcap");
    let ok = handful(&[
        "sim",
        "trial",
        "--count",
        "60",
        "--record",
        log.to_str().unwrap(),
    ]);
    assert!(ok.status.success());
    let bytes = std::fs::read(&log).unwrap();
    std::fs::write(&log, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let out = handful(&["inspect", log.to_str().unwrap(), "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(r[0]["complete"], false);
    assert!(r[0]["messages"].as_u64().unwrap() > 100);
    assert!(!r[0]["problems"].as_array().unwrap().is_empty());
    // `handful recover` makes it whole again with the same messages.
    let fixed = dir.join("fixed.mcap");
    let rec = handful(&[
        "recover",
        log.to_str().unwrap(),
        fixed.to_str().unwrap(),
        "--json",
    ]);
    assert!(
        rec.status.success(),
        "{}",
        String::from_utf8_lossy(&rec.stderr)
    );
    let rec: Value = serde_json::from_slice(&rec.stdout).unwrap();
    assert_eq!(rec["messages"], ours(&r[0]));
    let out = handful(&["inspect", fixed.to_str().unwrap(), "--json"]);
    let f: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(f[0]["complete"], true);
    assert_eq!(ours(&f[0]), ours(&r[0]));
    assert_eq!(f[0]["problems"].as_array().unwrap().len(), 0);
    let bad = handful(&["recover", text.to_str().unwrap(), fixed.to_str().unwrap()]);
    assert!(
        !bad.status.success() && String::from_utf8_lossy(&bad.stderr).contains("not an MCAP file")
    );
    // The first bytes of a log only: nothing to recover, said so, nothing
    // written.
    let stub = dir.join("stub.mcap");
    std::fs::write(&stub, &std::fs::read(&fixed).unwrap()[..20]).unwrap();
    let nothing = dir.join("nothing.mcap");
    refused(
        &["recover", stub.to_str().unwrap(), nothing.to_str().unwrap()],
        "stub.mcap: nothing in it is readable",
    );
    assert!(!nothing.exists());
    std::fs::remove_dir_all(dir).unwrap();
}

/// Messages of our own channels in a file of `inspect --json` (the
/// Foxglove scene beside them, drawn again by a copy, left out).
fn ours(file: &Value) -> u64 {
    file["channels"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| !c["topic"].as_str().unwrap().contains("/foxglove/"))
        .map(|c| c["messages"].as_u64().unwrap())
        .sum()
}

const PY_COLLECTION: &str = include_str!("py/cli_record_py_collection.py");

#[test]
fn a_collection_reads_the_same_in_python_as_in_inspect() {
    let dir = tmp("collect");
    let out = dir.join("run");
    let c = handful(&[
        "collect",
        "--out",
        out.to_str().unwrap(),
        "--grid",
        "quick",
        "--repeats",
        "1",
        "--count",
        "60",
        "--per-file",
        "4",
        "--jobs",
        "2",
        "--json",
    ]);
    assert!(c.status.success(), "{}", String::from_utf8_lossy(&c.stderr));
    let manifest: Value = serde_json::from_slice(&c.stdout).unwrap();
    assert_eq!(manifest["trials"], 9);
    let files: Vec<String> = manifest["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| out.join(f["name"].as_str().unwrap()).display().to_string())
        .collect();
    let mut args = vec!["inspect", "--json"];
    args.extend(files.iter().map(String::as_str));
    let inspect: Value = serde_json::from_slice(&handful(&args).stdout).unwrap();
    let mut labels = serde_json::Map::new();
    let mut messages = 0;
    for r in inspect.as_array().unwrap() {
        messages += r["messages"].as_u64().unwrap();
        for t in r["trials"].as_array().unwrap() {
            labels.insert(t["trial_id"].to_string(), t["label"].clone());
        }
    }
    let py = Command::new("python3")
        .args(["-c", PY_COLLECTION, out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        py.status.success(),
        "{}",
        String::from_utf8_lossy(&py.stderr)
    );
    let py: Value = serde_json::from_slice(&py.stdout).unwrap();
    assert_eq!(py["trials"], Value::Object(labels));
    assert_eq!(py["messages"], messages);
    // Running it again resumes: nothing new to do.
    let again = handful(&[
        "collect",
        "--out",
        out.to_str().unwrap(),
        "--grid",
        "quick",
        "--repeats",
        "1",
        "--count",
        "60",
        "--json",
    ]);
    let again: Value = serde_json::from_slice(&again.stdout).unwrap();
    // The manifest stays the account of the run that wrote the trials.
    assert_eq!(again, manifest);
    assert_eq!(again["closed_range"]["frames"], 9);
    let bad = handful(&["collect", "--out", out.to_str().unwrap(), "--shard", "3/2"]);
    assert!(String::from_utf8_lossy(&bad.stderr).contains("shard \"3/2\""));
    // The second pass: the 2 best pre-grasps of the first.
    let second = dir.join("second");
    let sel = handful(&[
        "collect",
        "--out",
        second.to_str().unwrap(),
        "--select",
        "2",
        "--from",
        out.to_str().unwrap(),
        "--repeats",
        "1",
        "--count",
        "60",
        "--json",
    ]);
    assert!(
        sel.status.success(),
        "{}",
        String::from_utf8_lossy(&sel.stderr)
    );
    let sel: Value = serde_json::from_slice(&sel.stdout).unwrap();
    assert_eq!(sel["pre_grasps"], 2);
    assert_eq!(sel["selected"].as_array().unwrap().len(), 2);
    let lone = handful(&[
        "collect",
        "--out",
        second.to_str().unwrap(),
        "--select",
        "2",
    ]);
    assert!(String::from_utf8_lossy(&lone.stderr).contains("--from"));
    // The first pass's table chooses the same two; a table of balls is no
    // first pass of cubes.
    let table = out.join("pre-grasps.json");
    let third = dir.join("third");
    let base = |objects: &'static str, to: &std::path::Path| -> Vec<String> {
        [
            "collect",
            "--objects",
            objects,
            "--select",
            "2",
            "--from",
            table.to_str().unwrap(),
            "--repeats",
            "1",
            "--count",
            "60",
            "--json",
            "--out",
            to.to_str().unwrap(),
        ]
        .map(String::from)
        .to_vec()
    };
    let args = base("ball", &third);
    let from_table: Value = ok_json(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(from_table["selected"], sel["selected"]);
    let args = base("cube", &dir.join("fourth"));
    common::refused(
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
        "the pre-grasps are of balls, not cubes",
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn the_trial_log_bench_runs_and_compares_with_raw_mcap() {
    let out = handful(&[
        "bench",
        "trial-log",
        "--trials",
        "2",
        "--repeats",
        "1",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    for key in [
        "write_mb_s",
        "raw_mcap_write_mb_s",
        "write_ratio",
        "read_messages_per_s",
        "dataset_rows_per_s",
    ] {
        assert!(v[key].as_f64().unwrap() > 0.0, "{key}: {v}");
    }
    assert!(v["messages"].as_u64().unwrap() > 1000);
    let bad = handful(&["bench", "trial-log", "--trials", "0"]);
    assert!(String::from_utf8_lossy(&bad.stderr).contains("at least 1"));
}

#[test]
fn file_errors_say_it_once() {
    let dir = tmp("errors");
    let file = dir.join("afile");
    std::fs::write(&file, b"x").unwrap();
    let out = handful(&["collect", "--out", file.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("afile"), "{err}");
    assert_eq!(err.matches("os error").count(), 1, "{err}");
    let out = handful(&[
        "sim",
        "trial",
        "--count",
        "60",
        "--record",
        "/no/such/dir/x.mcap",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("/no/such/dir/x.mcap") && err.matches("os error").count() == 1,
        "{err}"
    );
    // An existing recording is never overwritten.
    let log = dir.join("kept.mcap");
    std::fs::write(&log, b"precious").unwrap();
    refused(
        &[
            "sim",
            "trial",
            "--count",
            "60",
            "--record",
            log.to_str().unwrap(),
        ],
        "exists already",
    );
    let src = dir.join("src.mcap");
    assert!(handful(&[
        "sim",
        "trial",
        "--count",
        "60",
        "--record",
        src.to_str().unwrap()
    ])
    .status
    .success());
    refused(
        &["recover", src.to_str().unwrap(), log.to_str().unwrap()],
        "exists already",
    );
    assert_eq!(std::fs::read(&log).unwrap(), b"precious");
    let bad = dir.join("cfg.json");
    std::fs::write(&bad, "{\"bin\": 3}").unwrap();
    refused(
        &["sim", "trial", "--sim-config", bad.to_str().unwrap()],
        "cfg.json, line 1",
    );
    std::fs::remove_dir_all(dir).unwrap();
}
