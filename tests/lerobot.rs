//! `handful export --format lerobot`: a small collection as a LeRobot
//! v3.0 dataset, read back with pyarrow the way lerobot reads it (types,
//! indices, splits by pile, every frame against its trial log as float32,
//! the counts against the labels); and what it refuses, by name, leaving
//! nothing behind. Loading with lerobot's own `LeRobotDataset` is the
//! documented check in docs/datasets.md (lerobot needs PyTorch).

mod common;
use common::{handful, ok_json, python, refused, tmp};

const CHECK: &str = include_str!("py/lerobot_check.py");

/// `handful export --format FORMAT --data DATA --out OUT [--objects K]`.
fn export<'a>(
    format: &'a str,
    objects: Option<&'a str>,
    data: &'a str,
    out: &'a str,
) -> Vec<&'a str> {
    let mut a = vec!["export", "--format", format, "--data", data, "--out", out];
    if let Some(k) = objects {
        a.extend(["--objects", k]);
    }
    a
}

#[test]
fn a_collection_exports_as_a_lerobot_dataset_frame_for_frame() {
    let dir = tmp("lerobot");
    let data = dir.join("data");
    let data_s = data.to_str().unwrap();
    ok_json(&[
        "collect",
        "--objects",
        "ball",
        "--count",
        "30",
        "--grid",
        "quick",
        "--repeats",
        "2",
        "--trials-per-pile",
        "1",
        "--seed",
        "1",
        "--jobs",
        "1",
        "--out",
        data_s,
        "--json",
    ]);
    let ds = dir.join("ds");
    let ds_s = ds.to_str().unwrap();
    let mut args = export("lerobot", Some("ball"), data_s, ds_s);
    args.push("--json");
    let r = ok_json(&args);
    // The quick grid twice, each trial on its own pile.
    assert_eq!(r["episodes"], 18, "{r}");
    assert_eq!(r["piles"], 18);
    assert_eq!(r["fps"], 250);
    let splits = r["splits"].as_object().unwrap();
    let total: u64 = splits.values().map(|v| v.as_u64().unwrap()).sum();
    assert_eq!(total, 18);
    assert!(splits["train"].as_u64().unwrap() > 0 && splits["test"].as_u64().unwrap() > 0);

    let seen = python(CHECK, &[ds_s]);
    assert_eq!(seen["problems"], serde_json::json!([]), "{seen}");
    assert_eq!(seen["frames"], r["frames"]);
    assert_eq!(seen["frames_checked"], r["frames"], "every frame compared");
    assert_eq!(seen["episodes"], 18);
    // A trial is seconds at 250 Hz.
    assert!(r["frames"].as_u64().unwrap() > 18 * 250, "{r}");
    let labels: u64 = seen["counts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_u64().unwrap())
        .sum();
    let mut logs: Vec<String> = std::fs::read_dir(&data)
        .unwrap()
        .map(|e| e.unwrap().path().display().to_string())
        .filter(|p| p.ends_with(".mcap"))
        .collect();
    logs.sort();
    let mut args = vec!["inspect", "--json"];
    args.extend(logs.iter().map(String::as_str));
    let inspected = ok_json(&args);
    let logged: u64 = inspected
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|f| f["trials"].as_array().unwrap())
        .map(|t| t["label"].as_u64().unwrap())
        .sum();
    assert_eq!(labels, logged, "the episodes' counts are the logs' labels");

    // Refused by name, nothing written or left behind.
    refused(
        &export("lerobot", Some("ball"), data_s, ds_s),
        "exists: a dataset is written into a new directory",
    );
    let other = dir.join("cubes");
    let other_s = other.to_str().unwrap();
    refused(
        &export("lerobot", Some("cube"), data_s, other_s),
        "is of ball, not cube (--objects)",
    );
    assert!(!other.exists(), "a failed export leaves no directory");
    refused(&export("lerobot", None, data_s, other_s), "--objects");
    refused(
        &export("parquet", None, data_s, other_s),
        "invalid value 'parquet' for '--format",
    );
    let junk = dir.join("junk.mcap");
    std::fs::write(&junk, b"not a trial log").unwrap();
    let out = handful(&export(
        "lerobot",
        Some("ball"),
        junk.to_str().unwrap(),
        other_s,
    ));
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("junk.mcap"), "{err}");
    assert!(!other.exists());
}
