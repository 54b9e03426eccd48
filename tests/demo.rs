//! `handful demo` end to end: five real processes through the launcher;
//! its outputs checked by independent readers (the Python mcap reader, the
//! rerun CLI) and summary.json against the labels in the MCAP.

mod common;

use std::process::Command;

use common::*;
use serde_json::Value;

/// Labels per trial and the decisions per trial and method, from the
/// recording, by the Python mcap reader.
const RECORDED: &str = include_str!("py/demo_recorded.py");

#[test]
fn demo_runs_three_trials_and_leaves_checkable_outputs() {
    let dir = tmp("demo");
    let run = dir.join("run");
    let out = Command::new(env!("CARGO_BIN_EXE_handful"))
        .args([
            "demo",
            "--trials",
            "3",
            "--seed",
            "5",
            "--out",
            run.to_str().unwrap(),
            "--json",
        ])
        .env("HANDFUL_HOST", format!("demo{}", std::process::id()))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "demo failed: {stderr}");
    let summary: Value = serde_json::from_slice(&out.stdout).unwrap();
    // One line per trial as it ended.
    let lines: Vec<&str> = stderr.lines().filter(|l| l.starts_with("trial ")).collect();
    assert_eq!(lines.len(), 3, "{stderr}");
    assert!(lines.iter().all(|l| l.contains("ensemble")), "{stderr}");

    for f in [
        "trials.mcap",
        "session.rrd",
        "summary.json",
        "launch.toml",
        "report.md",
        "processes.log",
    ] {
        assert!(run.join(f).exists(), "{f} missing");
    }
    let on_disk: Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    assert_eq!(on_disk["trials"], summary["trials"]);
    assert_eq!(summary["complete"], true);

    // The recording, read by the Python mcap reader.
    let py = Command::new("python3")
        .args(["-c", RECORDED, run.join("trials.mcap").to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        py.status.success(),
        "{}",
        String::from_utf8_lossy(&py.stderr)
    );
    let rec: Value = serde_json::from_slice(&py.stdout).unwrap();
    assert!(
        rec["counts"]["handful/sim/hand/state"].as_u64().unwrap() > 100,
        "{rec}"
    );
    let trials = summary["trials"].as_array().unwrap();
    assert_eq!(trials.len(), 3);
    for t in trials {
        let id = t["trial_id"].to_string();
        assert_eq!(t["label"], rec["labels"][&id], "trial {id}");
        for m in ["force", "volume", "ensemble", "closing"] {
            assert_eq!(t["counts"][m], rec["decisions"][&id][m], "trial {id} {m}");
        }
    }
    // The scores follow from the trials.
    let ens = &summary["methods"]["ensemble"];
    assert_eq!(ens["n"], 3);
    let right = trials
        .iter()
        .filter(|t| t["counts"]["ensemble"] == t["label"].as_u64().unwrap().min(4))
        .count();
    let acc = ens["accuracy"].as_f64().unwrap();
    assert!((acc - right as f64 / 3.0).abs() < 1e-9, "{ens}");
    assert!(summary["latency_p50_us"].as_f64().unwrap() > 0.0);

    // The session, read by the rerun CLI.
    let v = Command::new("rerun")
        .args(["rrd", "verify", run.join("session.rrd").to_str().unwrap()])
        .env("RERUN_ANALYTICS", "0")
        .output()
        .expect("the rerun CLI (rerun-sdk)");
    assert!(v.status.success(), "{}", String::from_utf8_lossy(&v.stderr));
    let p = Command::new("rerun")
        .args(["rrd", "print", run.join("session.rrd").to_str().unwrap()])
        .env("RERUN_ANALYTICS", "0")
        .output()
        .unwrap();
    let printed = String::from_utf8_lossy(&p.stdout);
    for e in [
        "/world/hand/palm/cells",
        "/pads/palm",
        "/plots/count/ensemble",
        "/log/trials",
    ] {
        assert!(
            printed.contains(&format!(" - {e} - ")),
            "{e} not in the .rrd"
        );
    }

    // The report shows its plots; the launch file parses as one.
    let report = std::fs::read_to_string(run.join("report.md")).unwrap();
    assert!(report.contains("| ensemble |"), "{report}");
    assert!(report.contains("![plots/trial-"), "{report}");
    let launch = std::fs::read_to_string(run.join("launch.toml")).unwrap();
    for name in ["viewer", "recorder", "estimator", "bridge"] {
        assert!(launch.contains(&format!("name = \"{name}\"")), "{launch}");
    }

    // A second demo into the same directory is refused, the first kept.
    let again = handful(&["demo", "--trials", "1", "--out", run.to_str().unwrap()]);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("exists"));
    assert!(run.join("trials.mcap").exists());
}

#[test]
fn demo_refuses_bad_options() {
    let dir = tmp("demo-bad");
    refused(
        &[
            "demo",
            "--profile",
            "nope",
            "--out",
            dir.join("a").to_str().unwrap(),
        ],
        "--profile \"nope\": choose ideal or bh8-real",
    );
    refused(
        &[
            "demo",
            "--trials",
            "0",
            "--out",
            dir.join("b").to_str().unwrap(),
        ],
        "--trials must be at least 1",
    );
    refused(
        &[
            "demo",
            "--models",
            dir.to_str().unwrap(),
            "--out",
            dir.join("c").to_str().unwrap(),
        ],
        "no model at",
    );
    assert!(!dir.join("c").exists());
    // A goal the bridge would refuse: refused before any process starts,
    // nothing written.
    refused(
        &[
            "demo",
            "--goal",
            "99",
            "--out",
            dir.join("d").to_str().unwrap(),
        ],
        "--goal 99: give 1 to 4 objects",
    );
    assert!(!dir.join("d").exists());
}

/// Starts a long demo into `run` and returns it once its first trial line
/// is out, with the rest of its stderr collected on a thread.
fn long_demo(
    run: &std::path::Path,
    host: &str,
) -> (std::process::Child, std::thread::JoinHandle<String>) {
    use std::io::{BufRead, BufReader};
    let mut child = Command::new(env!("CARGO_BIN_EXE_handful"))
        .args([
            "demo",
            "--trials",
            "200",
            "--out",
            run.to_str().unwrap(),
            "--json",
        ])
        .env("HANDFUL_HOST", host)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut err = BufReader::new(child.stderr.take().unwrap());
    let mut seen = String::new();
    loop {
        let mut line = String::new();
        assert!(
            err.read_line(&mut line).unwrap() > 0,
            "demo ended early: {seen}"
        );
        seen += &line;
        if line.starts_with("trial ") {
            break;
        }
    }
    let rest = std::thread::spawn(move || {
        let mut all = seen;
        for l in err.lines().map_while(Result::ok) {
            all += &l;
            all += "\n";
        }
        all
    });
    (child, rest)
}

fn running(pattern: &str) -> bool {
    Command::new("pgrep")
        .args(["-f", pattern])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false)
}

#[test]
fn ctrl_c_stops_every_process_cleanly() {
    // (A process killed outright is restarted instead: tests/faults.rs.)
    let dir = tmp("demo-stop");
    let run = dir.join("stopped");
    let (child, rest) = long_demo(&run, &format!("dstop{}", std::process::id()));
    signal(child.id(), 2);
    let out = child.wait_with_output().unwrap();
    let err = rest.join().unwrap();
    assert!(out.status.success(), "{err}");
    let summary: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["complete"], false);
    assert!(!summary["trials"].as_array().unwrap().is_empty());
    // No process of the run is left, and its recording was finished.
    assert!(
        !running(run.to_str().unwrap()),
        "processes of {} remain",
        run.display()
    );
    let v = handful(&[
        "inspect",
        run.join("trials.mcap").to_str().unwrap(),
        "--json",
    ]);
    let v: Value = serde_json::from_slice(&v.stdout).unwrap();
    assert_eq!(v[0]["complete"], true, "{v}");
}
