//! Foxglove's 3D scene in every trial log: each Foxglove message checked
//! against Foxglove's published JSON Schemas (the copies pinned in
//! recorder/schemas/, from `@foxglove/schemas` 2.1.0) by the Python
//! `jsonschema` package, the files read by `rerun mcap` (rerun-sdk
//! 0.36.3), and our own channels the same with the scene or without.

mod common;

use common::*;
use std::process::Command;

const CHECK: &str = include_str!("py/foxglove_check.py");
const OURS: &str = include_str!("py/foxglove_ours.py");

fn schema(name: &str) -> String {
    format!(
        "{}/recorder/schemas/{name}.json",
        env!("CARGO_MANIFEST_DIR")
    )
}

fn check(file: &str) -> serde_json::Value {
    python(
        CHECK,
        &[
            file,
            &schema("foxglove.FrameTransforms"),
            &schema("foxglove.SceneUpdate"),
        ],
    )
}

fn rerun_reads(file: &str) {
    for args in [vec!["mcap", "check", file], vec!["mcap", "info", file]] {
        let out = Command::new("rerun")
            .args(&args)
            .env("RERUN_ANALYTICS", "0")
            .output()
            .expect("rerun (rerun-sdk, installed by scripts/test)");
        assert!(
            out.status.success(),
            "rerun {args:?}: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

#[test]
fn a_trial_log_carries_foxgloves_scene_and_our_channels_unchanged() {
    let dir = tmp("foxglove");
    let with = dir.join("with.mcap");
    let without = dir.join("without.mcap");
    let trial = |file: &std::path::Path, extra: &[&str]| {
        let mut args = vec![
            "sim",
            "trial",
            "--seed",
            "5",
            "--record",
            file.to_str().unwrap(),
            "--json",
        ];
        args.extend(extra);
        let out = handful(&args);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    let report = trial(&with, &[]);
    trial(&without, &["--no-foxglove"]);

    let v = check(with.to_str().unwrap());
    assert_eq!(v["schemas_as_pinned"], true, "{v}");
    assert!(
        v["messages"]["foxglove.FrameTransforms"].as_u64().unwrap() > 100,
        "{v}"
    );
    assert!(
        v["messages"]["foxglove.SceneUpdate"].as_u64().unwrap() > 10,
        "{v}"
    );
    // The frames hang together: world, the UR5e's links, flange, palm,
    // finger links.
    let parent = |child: &str| v["children"][child].as_str().unwrap_or("none").to_string();
    let mut chain = vec!["hand/f2/outer".to_string()];
    while chain.last().unwrap() != "world" {
        let next = parent(chain.last().unwrap());
        assert_ne!(next, "none", "{chain:?} does not reach the world: {v}");
        chain.push(next);
    }
    assert_eq!(
        chain,
        [
            "hand/f2/outer",
            "hand/f2/inner",
            "hand/palm",
            "ur5e/flange",
            "ur5e/link5",
            "ur5e/link4",
            "ur5e/link3",
            "ur5e/link2",
            "ur5e/link1",
            "ur5e/base",
            "world"
        ]
    );
    for (id, frame) in [
        ("bin", "world"),
        ("objects", "world"),
        ("tactile/palm", "hand/palm"),
        ("tactile/f1", "hand/f1/outer"),
        ("tactile/f3", "hand/f3/outer"),
        ("grasp_volume", "hand/palm"),
    ] {
        assert_eq!(v["entities"][id], frame, "{id}: {v}");
    }
    assert_eq!(v["tactile_cubes"], 96, "{v}");
    assert!(v["hull_triangles"].as_u64().unwrap() >= 4, "{v}");
    assert_eq!(v["objects"], report["pile_count"], "{v}");
    // At the last scene the held ones are what the lift kept.
    assert_eq!(v["held_objects"], report["label"], "{v} vs {report}");
    rerun_reads(with.to_str().unwrap());

    // Our channels are the same message for message; --no-foxglove leaves
    // the scene out.
    let a = python(OURS, &[with.to_str().unwrap()]);
    let b = python(OURS, &[without.to_str().unwrap()]);
    assert_eq!(a["ours"], b["ours"]);
    assert_eq!(
        a["foxglove"],
        serde_json::json!([
            "handful/sim/foxglove/scene",
            "handful/sim/foxglove/transforms"
        ])
    );
    assert_eq!(b["foxglove"], serde_json::json!([]));

    // A re-estimated copy keeps the recording's scene as stored, draws the
    // same scene for a recording without one, and leaves it out with
    // --no-foxglove.
    let model = format!("{}/models/ball", env!("CARGO_MANIFEST_DIR"));
    for (out, input, extra, want) in [
        ("copy", &with, None, 2),
        ("copy-drawn", &without, None, 2),
        ("copy-bare", &with, Some("--no-foxglove"), 0),
    ] {
        let out_dir = dir.join(out);
        let mut args = vec![
            "reestimate",
            "--model",
            &model,
            input.to_str().unwrap(),
            "--out",
            out_dir.to_str().unwrap(),
            "--json",
        ];
        args.extend(extra);
        let r = handful(&args);
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        let copy = std::fs::read_dir(&out_dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .find(|p| p.extension().is_some_and(|x| x == "mcap"))
            .expect("a copy");
        let c = python(OURS, &[copy.to_str().unwrap()]);
        assert_eq!(c["foxglove"].as_array().unwrap().len(), want, "{c}");
        if want > 0 {
            let cv = check(copy.to_str().unwrap());
            assert_eq!(cv["tactile_cubes"], 96, "{cv}");
            assert_eq!(cv["messages"], v["messages"], "the copy's scene differs");
            // Message for message the recording's scene: topic, time, bytes.
            assert_eq!(c["scene"], a["scene"], "{out}: the copy's scene differs");
        }
    }
}

#[test]
fn no_foxglove_needs_a_trial_log() {
    refused(&["sim", "trial", "--no-foxglove"], "--record");
}
