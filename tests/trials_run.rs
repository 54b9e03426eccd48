//! `handful trials run` against the simulated commanded cell: the runner
//! drives the arm by URScript and reads it over RTDE, drives the hand by
//! its pucks on the socket and watches it on the bus, labels by weighing;
//! the recorder writes the trials (checked with the Python mcap reader:
//! events, labels, the weighing against the wrist states recorded); a
//! resumed run goes on after the last trial; every refusal named.

mod common;

use common::*;

const CHECK: &str = include_str!("py/trials_run_check.py");

/// The cell's RTDE and script ports are fixed (ur_rtde and the manuals'
/// ports): one cell at a time.
static CELL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// A commanded cell of its own robot name (the host's), its pucks on a
/// free port, held alone until dropped.
struct Cell {
    host: String,
    pucks: String,
    guard: Guard,
    // Last: the cell is gone before the next test may start one.
    _one: std::sync::MutexGuard<'static, ()>,
}

impl Cell {
    fn up(tag: &str) -> Cell {
        let one = CELL.lock().unwrap_or_else(|e| e.into_inner());
        let host = format!("{tag}{}", std::process::id());
        let pucks = format!("127.0.0.1:{}", free_port());
        let guard = start_ready(
            handful_on(
                &host,
                &[
                    "bridge",
                    "sim",
                    "--robot",
                    &host,
                    "--rtde-listen",
                    "127.0.0.1:30004",
                    "--script-listen",
                    "127.0.0.1:30002",
                    "--pucks-listen",
                    &pucks,
                ],
            ),
            Some("commanded cell"),
        );
        Cell {
            host,
            pucks,
            guard,
            _one: one,
        }
    }
}

fn run_args<'a>(host: &'a str, pucks: &'a str, repeats: &'a str) -> Vec<&'a str> {
    vec![
        "trials",
        "run",
        "--robot",
        host,
        "--arm",
        "127.0.0.1",
        "--hand",
        pucks,
        "--objects",
        "ball",
        "--count",
        "150",
        "--pre-grasp",
        "40,60,60,60",
        "--repeats",
        repeats,
        "--label",
        "weigh",
        "--json",
    ]
}

#[test]
fn trials_run_through_the_virtual_devices_are_recorded_labelled_and_resumed() {
    let cell = Cell::up("trun");
    let (host, pucks) = (cell.host.clone(), cell.pucks.clone());
    let dir = tmp("trials-run");
    let file = dir.join("real.mcap");
    // The resumed run learns the history from the recorder: over a
    // known endpoint, not multicast scouting.
    let listen = format!("tcp/127.0.0.1:{}", free_port());
    let rec = start_on(
        &host,
        &[
            "record",
            "--robot",
            &host,
            "--out",
            file.to_str().unwrap(),
            "--no-multicast-scouting",
            "-l",
            &listen,
            "--json",
        ],
        "recording",
    );

    let out = handful_on(&host, &run_args(&host, &pucks, "2"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let first: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(first["trials"].as_array().unwrap().len(), 2, "{first}");
    assert!(first["stopped"].is_null());

    // Resumed with one more repeat: only trial 2 runs.
    let mut args = run_args(&host, &pucks, "3");
    args.extend(["--resume", "--no-multicast-scouting", "-e", &listen]);
    let out = handful_on(&host, &args).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let second: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let ids: Vec<u64> = second["trials"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["trial_id"].as_u64().unwrap())
        .collect();
    assert_eq!(ids, vec![2], "{second}");

    rec.wait_trial("trial recorded", 2);
    finish(rec);
    let _ = finish_output(cell.guard);
    let v = python(CHECK, &[file.to_str().unwrap(), &host]);
    let done: Vec<&serde_json::Value> = first["trials"]
        .as_array()
        .unwrap()
        .iter()
        .chain(second["trials"].as_array().unwrap())
        .collect();
    for t in done {
        let id = t["trial_id"].to_string();
        let meta = &v["trials"][&id];
        assert_eq!(meta["label"], t["label"].to_string(), "trial {id}: {v}");
        assert_eq!(meta["label_source"], "weighed", "trial {id}: {v}");
        assert_eq!(meta["pile_count"], "150", "trial {id}: {v}");
        assert_eq!(
            v["phases"][&id],
            serde_json::json!(["start", "approach", "closed", "lift", "settled", "end"]),
            "trial {id}: {v}"
        );
        // The label is the weighing: the wrist's vertical force before the
        // grasp less after the lift, in objects' weights; the runner's two
        // forces are the means of what the arm states recorded over its
        // windows (within half an object, or the readings' own spread: a
        // pinched ball chatters, and the runner's 0.5 s windows start a
        // few states from the recorded ones).
        let weight = handful_bridge::sim::config::ObjectSpec::ball().weight();
        let (before, after) = (
            t["force_before"].as_f64().unwrap(),
            t["force_after"].as_f64().unwrap(),
        );
        let label = t["label"].as_u64().unwrap();
        assert_eq!(t["weighed"].as_u64(), Some(label), "trial {id}: {t}");
        assert_eq!(
            ((before - after) / weight).round().max(0.0) as u64,
            label,
            "trial {id}: {t}"
        );
        for (key, runner) in [("before", before), ("after", after)] {
            let log = &v["force"][&id][key];
            let (mean, sd) = (log["mean"].as_f64().unwrap(), log["sd"].as_f64().unwrap());
            assert!(
                (runner - mean).abs() <= weight / 2.0 + sd,
                "trial {id}, {key}: runner {runner} N, recorded {mean} +- {sd} N: {v}"
            );
        }
    }
}

#[test]
fn a_stop_request_halts_the_arm_and_keeps_the_trials_done() {
    let cell = Cell::up("tstop");
    let (host, pucks) = (cell.host.clone(), cell.pucks.clone());
    let dir = tmp("trials-stop");
    let file = dir.join("cut.mcap");
    let rec = recorder_on(&host, &host, &file);
    let mut run = start_ready(
        handful_on(&host, &run_args(&host, &pucks, "3")),
        Some("running trials"),
    );
    run.wait_line(&["trial labelled", "trial=0"]);
    let child = run.take();
    signal(child.id(), 2);
    let out = child.wait_with_output().unwrap();
    assert!(!out.status.success(), "a stopped run exits non-zero");
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["trials"].as_array().unwrap().len(), 1, "{report}");
    // Stopped as trial 0 lets go, or in trial 1.
    let why = report["stopped"].as_str().unwrap();
    assert!(
        why.contains("after trial 0, letting go: stopped") || why.contains("trial 1: stopped"),
        "{report}"
    );
    rec.wait_trial("trial recorded", 0);
    finish(rec);
    let _ = finish_output(cell.guard);
    let v = python(CHECK, &[file.to_str().unwrap(), &host]);
    assert_eq!(
        v["trials"]["0"]["label"],
        report["trials"][0]["label"].to_string(),
        "{v}"
    );
    // Trial 1 was cut: started, never ended, no label.
    let phases = v["phases"]["1"].as_array().cloned().unwrap_or_default();
    assert!(!phases.contains(&serde_json::json!("end")), "{v}");
}

#[test]
fn devices_that_stop_answering_end_the_run_with_what_was_done() {
    let mut cell = Cell::up("tgone");
    let (host, pucks) = (cell.host.clone(), cell.pucks.clone());
    let mut run = start_ready(
        handful_on(&host, &run_args(&host, &pucks, "3")),
        Some("running trials"),
    );
    run.wait_line(&["trial labelled", "trial=0"]);
    // The controller and the hand go down together (power lost).
    let mut gone = cell.guard.take();
    gone.kill().unwrap();
    let _ = gone.wait();
    let child = run.take();
    let out = child.wait_with_output().unwrap();
    assert!(!out.status.success());
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["trials"].as_array().unwrap().len(), 1, "{report}");
    let why = report["stopped"].as_str().unwrap();
    assert!(
        (why.contains("after trial 0, letting go") || why.contains("trial 1"))
            && why.contains("stopped answering"),
        "{why}"
    );
}

#[test]
fn a_bin_given_too_low_ends_in_a_protective_stop_and_the_run_halts() {
    let cell = Cell::up("tprot");
    let (host, pucks) = (cell.host.clone(), cell.pucks.clone());
    // The floor declared 3 cm below the real one: the hand is driven into it.
    let mut args = run_args(&host, &pucks, "2");
    args.extend(["--bin", "0.1,-0.5,-0.03,0.3,0.3"]);
    let out = handful_on(&host, &args).output().unwrap();
    assert!(!out.status.success());
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(report["trials"].as_array().unwrap().is_empty(), "{report}");
    let why = report["stopped"].as_str().unwrap();
    assert!(
        why.contains("trial 0") && why.contains("safety_mode 3 (protective stop)"),
        "{why}"
    );
    let _ = finish_output(cell.guard);
}

#[test]
fn a_dry_run_prints_every_motion_and_sends_nothing() {
    let out = handful(&[
        "trials",
        "run",
        "--objects",
        "ball",
        "--count",
        "150",
        "--pre-grasp",
        "40,60,60,60",
        "--pre-grasp",
        "0,30,66,90",
        "--repeats",
        "2",
        "--dry-run",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    // Each trial: a movej to the clear pose, three movels, a movej back
    // to it to let go.
    assert_eq!(text.matches("movej(").count(), 8, "{text}");
    assert_eq!(text.matches("movel(p[").count(), 12, "{text}");
    assert!(text.contains("trial 3: pre-grasp 0,30,66,90"), "{text}");
}

#[test]
fn bad_requests_are_refused_naming_what_is_wrong() {
    let base = [
        "trials",
        "run",
        "--objects",
        "ball",
        "--count",
        "150",
        "--dry-run",
    ];
    let refused = |extra: &[&str], want: &str| {
        let args: Vec<&str> = base.iter().chain(extra).copied().collect();
        let out = handful(&args);
        assert!(!out.status.success(), "{args:?} was taken");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(want), "{args:?}: {err}");
    };
    refused(&["--pre-grasp", "40,160,60,60"], "f1_inner");
    refused(&["--pre-grasp", "40,60"], "four numbers");
    refused(&[], "--select");
    refused(
        &["--pre-grasp", "40,60,60,60", "--bin", "0.1,-0.5,0"],
        "five numbers",
    );
    refused(&["--pre-grasp", "40,60,60,60", "--speed", "2"], "--speed 2");
    refused(
        &["--select", "datasets/ball-pass1/manifest.json"],
        "no `selected` list",
    );
    // A bin the pre-shaped hand does not fit in.
    refused(
        &[
            "--pre-grasp",
            "40,60,60,60",
            "--bin",
            "0.1,-0.5,0,0.08,0.08",
        ],
        "outside the bin's walls",
    );
    // Nothing on the hand's socket: named, before anything moves.
    let cell = Cell::up("tbad");
    let host = cell.host.clone();
    let gone = format!("127.0.0.1:{}", free_port());
    let out = handful_on(&host, &run_args(&host, &gone, "1"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--pucks-listen"), "{err}");
    let _ = finish_output(cell.guard);
}
