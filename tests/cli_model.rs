//! End-to-end: the real `handful` binary's model and schema commands, good
//! input and bad.

mod common;
use common::*;

use std::process::Command;

use serde_json::Value;

fn close(v: &Value, want: [f64; 3]) {
    for i in 0..3 {
        let got = v[i].as_f64().unwrap();
        assert!((got - want[i]).abs() < 1e-9, "{v} vs {want:?}");
    }
}

#[test]
fn help_lists_only_working_commands() {
    let out = handful(&["--help"]);
    let text = String::from_utf8_lossy(&out.stdout);
    let commands: Vec<&str> = text
        .lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .map(|l| l.split_whitespace().next().unwrap())
        .collect();
    assert_eq!(
        commands,
        [
            "demo",
            "model",
            "schema",
            "sim",
            "inspect",
            "recover",
            "collect",
            "pick",
            "bridge",
            "record",
            "gateway",
            "ros2",
            "up",
            "echo",
            "hz",
            "label",
            "ps",
            "estimator",
            "reestimate",
            "train",
            "evaluate",
            "export",
            "view",
            "hand",
            "trials",
            "plot",
            "bench",
            "help"
        ]
    );
    for sub in [
        &["model", "hand"][..],
        &["model", "arm"],
        &["schema"],
        &["sim", "trial"],
        &["sim", "pile"],
        &["sim", "sweep"],
        &["sim", "config"],
        &["inspect"],
        &["recover"],
        &["collect"],
        &["pick"],
        &["bridge", "sim"],
        &["bridge", "ur"],
        &["bridge", "barrett"],
        &["record"],
        &["gateway"],
        &["ros2"],
        &["up"],
        &["echo"],
        &["hz"],
        &["label"],
        &["ps"],
        &["estimator"],
        &["reestimate"],
        &["train"],
        &["evaluate"],
        &["export"],
        &["demo"],
        &["view"],
        &["hand"],
        &["hand", "close"],
        &["hand", "open"],
        &["hand", "preshape"],
        &["hand", "tare"],
        &["trials", "run"],
        &["plot", "trial"],
        &["bench", "trial-log"],
        &["bench", "estimator"],
        &["bench", "bus"],
        &["bench", "throughput"],
        &["bench", "live"],
        &["bench", "load"],
        &["bench", "view"],
    ] {
        let mut args = sub.to_vec();
        args.push("--help");
        assert!(handful(&args).status.success(), "{args:?}");
    }
}

#[test]
fn model_hand_gives_points_and_cells() {
    let v = ok_json(&[
        "model",
        "hand",
        "--joints",
        "0,90,0,90,0,90,0",
        "--deg",
        "--json",
    ]);
    close(&v["fingers"][2]["m"], [0.0, 0.05, 0.084]);
    close(&v["fingers"][2]["d"], [0.0, 0.05, 0.154]);
    close(&v["fingers"][0]["d"], [-0.025, -0.05, 0.154]);
    let cells = v["cells"].as_array().unwrap();
    assert_eq!(cells.len(), 96);
    assert_eq!(cells[0]["pad"], "palm");
    assert_eq!(cells[95]["pad"], "f3");
    // Radians by default: the same reading gives the same answer.
    let r = ok_json(&[
        "model",
        "hand",
        "--joints",
        "0,1.5707963267948966,0,1.5707963267948966,0,1.5707963267948966,0",
        "--json",
    ]);
    close(&r["fingers"][2]["d"], [0.0, 0.05, 0.154]);
    let text = handful(&["model", "hand", "--joints", "0,0,0,0,0,0,0", "--cells"]);
    assert!(String::from_utf8_lossy(&text.stdout).lines().count() > 96);
}

#[test]
fn model_arm_forward_then_inverse_returns_q() {
    let q = "0.3,-1.2,1.5,-1.9,-1.6,0.4";
    let fk = ok_json(&["model", "arm", "--q", q, "--json"]);
    let tcp: Vec<String> = fk["tcp"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| format!("{:.17}", v.as_f64().unwrap()))
        .collect();
    let ik = ok_json(&[
        "model",
        "arm",
        "--pose",
        &tcp.join(","),
        "--seed",
        q,
        "--json",
    ]);
    let want: Vec<f64> = q.split(',').map(|s| s.parse().unwrap()).collect();
    for (i, w) in want.iter().enumerate() {
        let got = ik["nearest"][i].as_f64().unwrap();
        assert!((got - w).abs() < 1e-6, "joint {i}: {got} vs {w}");
    }
    assert!(ik["solutions"].as_array().unwrap().len() >= 2);
    // A mount moves the hand, not the flange.
    let m = ok_json(&[
        "model",
        "arm",
        "--q",
        q,
        "--mount",
        "0,0,0.05,0,0,0",
        "--json",
    ]);
    assert_eq!(m["flange"], fk["flange"]);
    assert_ne!(m["hand"], fk["hand"]);
}

#[test]
fn bad_model_input_is_refused_with_a_clear_error() {
    refused(&["model", "hand", "--joints", "0,1,2"], "expected 7");
    refused(&["model", "hand", "--joints", "0,0,0,0,0,x,0"], "value 6");
    refused(&["model", "hand", "--joints", "0,0,0,0,0,3,0"], "f3_inner");
    refused(
        &[
            "model",
            "hand",
            "--joints",
            "0,0,0,0,0,0,0",
            "--model",
            "/no/such.json",
        ],
        "/no/such.json",
    );
    let dir = tmp("badmodel");
    let bad = dir.join("hand.json");
    std::fs::write(&bad, "{\"geometry\": {\"aw\": \"wide\"}}").unwrap();
    refused(
        &[
            "model",
            "hand",
            "--joints",
            "0,0,0,0,0,0,0",
            "--model",
            bad.to_str().unwrap(),
        ],
        "line 1",
    );
    refused(&["model", "arm"], "--q");
    refused(
        &[
            "model",
            "arm",
            "--q",
            "0,0,0,0,0,0",
            "--pose",
            "0,0,0,0,0,0",
        ],
        "cannot be used",
    );
    refused(
        &["model", "arm", "--pose", "3,0,0.3,0,0,0"],
        "out of the UR5e's reach",
    );
    refused(
        &["model", "arm", "--q", "100,0,0,0,0,0"],
        "q1 = 5729.6 deg is outside the joint limits of +-360 deg",
    );
    refused(
        &[
            "model",
            "arm",
            "--q",
            "0,0,0,0,0,0",
            "--seed",
            "0,0,0,0,0,0",
        ],
        "--seed",
    );
    refused(&["schema", "--topic", "hand/nothing"], "hand/nothing");
    std::fs::remove_dir_all(dir).unwrap();
}

/// The schemas we write are valid Draft 2020-12 for an independent
/// implementation (Python jsonschema), and it accepts our JSON.
#[test]
fn schemas_check_out_in_python_jsonschema() {
    let dir = tmp("schemas");
    let out = handful(&["schema", "--out", dir.to_str().unwrap()]);
    assert!(out.status.success());
    let listed = String::from_utf8_lossy(&out.stdout);
    assert_eq!(listed.lines().count(), handful_core::msg::MESSAGE_TYPES);
    let hand = ok_json(&["schema", "--topic", "hand-state"]);
    assert_eq!(hand["$id"], "urn:handful:HandState:v1");
    let script = include_str!("py/cli_model_schemas.py");
    let py = Command::new("python3")
        .args(["-c", script, dir.to_str().unwrap()])
        .output()
        .expect("python3 (scripts/test installs jsonschema)");
    assert!(
        py.status.success(),
        "python jsonschema: {}",
        String::from_utf8_lossy(&py.stderr)
    );
    std::fs::remove_dir_all(dir).unwrap();
}
