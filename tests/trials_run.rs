//! `handful trials run` against the simulated commanded cell: the runner
//! drives the arm by URScript and reads it over RTDE, drives the hand by
//! its pucks on the socket and watches it on the bus, labels by weighing;
//! the recorder writes the trials (checked with the Python mcap reader:
//! events, labels, the weighing against the wrist states recorded); a
//! resumed run goes on after the last trial; a hand weighed as still
//! holding is freed over the bin, or the run stops; every refusal named.

mod common;

use common::*;
use std::io::{Read, Write};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering::SeqCst};
use std::sync::{Arc, Mutex};

const CHECK: &str = include_str!("py/trials_run_check.py");

/// A run through the cell's devices, of ball trials in its 150-ball pile.
fn cell_args<'a>(host: &'a str, pucks: &'a str) -> Vec<&'a str> {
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
        "--label",
        "weigh",
        "--json",
    ]
}

fn run_args<'a>(host: &'a str, pucks: &'a str, repeats: &'a str) -> Vec<&'a str> {
    let mut args = cell_args(host, pucks);
    args.extend(["--pre-grasp", "40,60,60,60", "--repeats", repeats]);
    args
}

#[test]
fn trials_run_through_the_virtual_devices_are_recorded_labelled_and_resumed() {
    let cell = CommandedCell::up("trun", &[]);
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

    let first = ok_json_on(&host, &run_args(&host, &pucks, "2"));
    assert_eq!(first["trials"].as_array().unwrap().len(), 2, "{first}");
    assert!(first["stopped"].is_null());

    // Resumed with one more repeat: only trial 2 runs.
    let mut args = run_args(&host, &pucks, "3");
    args.extend(["--resume", "--no-multicast-scouting", "-e", &listen]);
    let second = ok_json_on(&host, &args);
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

fn goal_args<'a>(host: &'a str, pucks: &'a str, model: &'a str, timeout: &'a str) -> Vec<&'a str> {
    let mut args = cell_args(host, pucks);
    args.extend([
        "--goal",
        "1",
        "--model",
        model,
        "--decision-timeout",
        timeout,
        "--repeats",
        "2",
    ]);
    args
}

fn ball_model() -> String {
    format!("{}/models/ball", env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn a_goal_waits_for_each_decision_and_grasps_again_until_it_says_k() {
    let cell = CommandedCell::up("tgoal", &[]);
    let (host, pucks) = (cell.host.clone(), cell.pucks.clone());
    let dir = tmp("trials-goal");
    let file = dir.join("goal.mcap");
    let rec = recorder_on(&host, &host, &file);
    let model = ball_model();
    // Decisions only: a hand state's estimate is asked for once a day.
    let est = start_on(
        &host,
        &[
            "estimator",
            "--robot",
            &host,
            "--model",
            &model,
            "--methods",
            "closing",
            "--every",
            "100000000",
            "--json",
        ],
        "estimating",
    );
    let report = ok_json_on(&host, &goal_args(&host, &pucks, &model, "5"));
    let trials = report["trials"].as_array().unwrap();
    assert_eq!(trials.len(), 2, "{report}");
    rec.wait_trial("trial recorded", 1);
    finish(rec);
    finish(est);
    let _ = finish_output(cell.guard);
    let v = python(CHECK, &[file.to_str().unwrap(), &host]);
    for t in trials {
        let id = t["trial_id"].to_string();
        let regrasps = t["regrasps"].as_u64().unwrap() as usize;
        assert!(regrasps <= 3, "{t}");
        // Every grasp is an approach and a closed phase, then the lift.
        let mut phases = vec!["start"];
        for _ in 0..=regrasps {
            phases.extend(["approach", "closed"]);
        }
        phases.extend(["lift", "settled", "end"]);
        assert_eq!(
            v["phases"][&id],
            serde_json::json!(phases),
            "trial {id}: {v}"
        );
        // One decision per grasp, each of a hand state the runner had seen
        // by that grasp's closed phase and after the one before; the hand
        // grasped again on every count but the goal, and lifted on the
        // goal or with the re-grasps used up.
        let decisions = v["decisions"][&id].as_array().unwrap();
        assert_eq!(decisions.len(), regrasps + 1, "trial {id}: {v}");
        let stamps: Vec<u64> = v["event_stamps"][&id]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_u64().unwrap())
            .collect();
        let closed: Vec<u64> = phases
            .iter()
            .zip(&stamps)
            .filter(|(p, _)| **p == "closed")
            .map(|(_, s)| *s)
            .collect();
        // `closing` is scored, and acted on, by its expected count.
        let class = |d: &serde_json::Value| {
            handful_estimator::class_of(d["expected"].as_f64().unwrap()) as u64
        };
        for (k, d) in decisions.iter().enumerate() {
            let at = d["stamp_ns"].as_u64().unwrap();
            assert!(at <= closed[k], "trial {id}, grasp {k}: {v}");
            assert!(k == 0 || at > closed[k - 1], "trial {id}, grasp {k}: {v}");
            if k < regrasps {
                assert_ne!(class(d), 1, "trial {id}, grasp {k}: {v}");
            }
        }
        let last = class(&decisions[regrasps]);
        assert!(last == 1 || regrasps == 3, "trial {id}: {v}");
        assert_eq!(t["decided"].as_u64(), Some(last), "trial {id}: {t} {v}");
        assert_eq!(v["trials"][&id]["label"], t["label"].to_string(), "{v}");
    }
}

#[test]
fn a_goal_without_decisions_lifts_nothing_and_stops_the_run() {
    let cell = CommandedCell::up("tnodec", &[]);
    let (host, pucks) = (cell.host.clone(), cell.pucks.clone());
    let dir = tmp("trials-nodec");
    let file = dir.join("nodec.mcap");
    let rec = recorder_on(&host, &host, &file);
    let model = ball_model();
    // No estimator runs.
    let report = failed_json_on(&host, &goal_args(&host, &pucks, &model, "0.5"));
    assert!(report["trials"].as_array().unwrap().is_empty(), "{report}");
    let why = report["stopped"].as_str().unwrap();
    assert!(
        why.contains("trial 0")
            && why.contains("no decision came")
            && why.contains("without lifting"),
        "{why}"
    );
    finish(rec);
    let _ = finish_output(cell.guard);
    let v = python(CHECK, &[file.to_str().unwrap(), &host]);
    // The hand grasped once more where it was, then opened and rose: no
    // lift, no label.
    assert_eq!(
        v["phases"]["0"],
        serde_json::json!(["start", "approach", "closed", "approach", "closed"]),
        "{v}"
    );
    assert!(v["trials"]["0"].is_null(), "{v}");
}

#[test]
fn a_stop_request_halts_the_arm_and_keeps_the_trials_done() {
    let cell = CommandedCell::up("tstop", &[]);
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
    let mut cell = CommandedCell::up("tgone", &[]);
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
    let cell = CommandedCell::up("tprot", &[]);
    let (host, pucks) = (cell.host.clone(), cell.pucks.clone());
    // The floor declared 3 cm below the real one: the hand is driven into it.
    let mut args = run_args(&host, &pucks, "2");
    args.extend(["--bin", "0.1,-0.5,-0.03,0.3,0.3"]);
    let report = failed_json_on(&host, &args);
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
    let plan = [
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
    ];
    let out = handful(&plan);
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
    // The same plan as JSON: each trial's poses and its steps.
    let v = ok_json(&[&plan[..], &["--json"]].concat());
    let trials = v.as_array().unwrap();
    assert_eq!(trials.len(), 4, "{v}");
    assert_eq!(trials[3]["trial_id"], 3);
    assert_eq!(
        trials[3]["plan"]["grasp"].as_array().unwrap().len(),
        6,
        "{v}"
    );
    let steps: Vec<&str> = trials
        .iter()
        .flat_map(|t| t["steps"].as_array().unwrap())
        .map(|l| l.as_str().unwrap())
        .collect();
    assert_eq!(steps.join("\n") + "\n", text);

    // With a goal and no pre-grasp: the model's first pass gives it, and
    // every trial says what the closed hand waits for.
    let model = ball_model();
    let out = handful(&[
        "trials",
        "run",
        "--objects",
        "ball",
        "--count",
        "150",
        "--goal",
        "2",
        "--model",
        &model,
        "--dry-run",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.starts_with("trial 0: pre-grasp "), "{text}");
    assert_eq!(text.matches("  decide: ").count(), 1, "{text}");
    assert!(text.contains("`closing` decision; 2: lift"), "{text}");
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
    let model = ball_model();
    refused(&["--goal", "1"], "--model");
    refused(&["--goal", "0", "--model", &model], "--goal 0");
    refused(&["--goal", "5", "--model", &model], "1 to 4");
    refused(
        &["--goal", "1", "--model", &model, "--decision-timeout", "0"],
        "--decision-timeout",
    );
    let cube = base.iter().map(|a| if *a == "ball" { "cube" } else { a });
    let args: Vec<&str> = cube.chain(["--goal", "1", "--model", &model]).collect();
    let out = handful(&args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("balls, not cubes"),
        "{err}"
    );
    refused(
        &["--goal", "1", "--model", "datasets/ball-pass2"],
        "no first-pass.json",
    );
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
    let cell = CommandedCell::up("tbad", &[]);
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

/// Between the runner and the cell's RTDE port: while `heavy` is set,
/// every data package's `actual_TCP_force` reads `extra` newtons less
/// vertical force, as an object left in the hand pulls the wrist down
/// (in the simulated cell a ball stays in the hand only by chance).
/// Returns the port to give the runner as --rtde-port.
fn heavy_wrist(controller: &str, extra: f64) -> (u16, Arc<AtomicBool>) {
    use handful_bridge::ur::rtde::{decode_fields, FieldType, Framer, Reply, Request, Value};
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let heavy = Arc::new(AtomicBool::new(false));
    let (h, controller) = (heavy.clone(), controller.to_string());
    std::thread::spawn(move || {
        for runner in listener.incoming() {
            let Ok(runner) = runner else { return };
            let Ok(cell) = TcpStream::connect(&controller) else {
                return;
            };
            // The output recipe's names, as the runner asked for them.
            let names = Arc::new(Mutex::new(Vec::<String>::new()));
            let (mut from_runner, mut to_cell) =
                (runner.try_clone().unwrap(), cell.try_clone().unwrap());
            let asked = names.clone();
            std::thread::spawn(move || {
                let (mut framer, mut buf) = (Framer::default(), [0u8; 4096]);
                while let Ok(n @ 1..) = from_runner.read(&mut buf) {
                    framer.push(&buf[..n]);
                    while let Ok(Some(p)) = framer.next_package() {
                        if let Ok(Request::SetupOutputs { names, .. }) = Request::decode(&p) {
                            *asked.lock().unwrap() = names;
                        }
                    }
                    if to_cell.write_all(&buf[..n]).is_err() {
                        break;
                    }
                }
                let _ = to_cell.shutdown(Shutdown::Both);
            });
            let (h, mut from_cell, mut to_runner) = (h.clone(), cell, runner);
            std::thread::spawn(move || {
                let (mut framer, mut buf) = (Framer::default(), [0u8; 4096]);
                let (mut recipe, mut types, mut force) = (None, Vec::new(), None);
                while let Ok(n @ 1..) = from_cell.read(&mut buf) {
                    framer.push(&buf[..n]);
                    while let Ok(Some(mut p)) = framer.next_package() {
                        match Reply::decode(&p) {
                            Ok(Reply::SetupOutputs {
                                recipe: r,
                                types: t,
                            }) => {
                                recipe = Some(r);
                                types = t.iter().map(|s| FieldType::parse(s).unwrap()).collect();
                                force = names
                                    .lock()
                                    .unwrap()
                                    .iter()
                                    .position(|n| n == "actual_TCP_force");
                            }
                            Ok(Reply::Data { recipe: r, payload })
                                if Some(r) == recipe && h.load(SeqCst) =>
                            {
                                let mut fields = decode_fields(&types, &payload).unwrap();
                                let Value::Vector6d(f) = &mut fields[force.unwrap()] else {
                                    panic!("actual_TCP_force is not a VECTOR6D: {types:?}");
                                };
                                f[2] -= extra;
                                let mut payload = Vec::new();
                                fields.iter().for_each(|v| v.write(&mut payload));
                                p = Reply::Data { recipe: r, payload }.package();
                            }
                            _ => {}
                        }
                        if to_runner.write_all(&p.encode().unwrap()).is_err() {
                            return;
                        }
                    }
                }
                let _ = to_runner.shutdown(Shutdown::Both);
            });
        }
    });
    (port, heavy)
}

#[test]
fn a_hand_weighed_as_still_holding_is_freed_over_the_bin_or_the_run_stops() {
    let cell = CommandedCell::up("tfree", &[]);
    let (host, pucks) = (cell.host.clone(), cell.pucks.clone());
    let weight = handful_bridge::sim::config::ObjectSpec::ball().weight();
    let (port, heavy) = heavy_wrist("127.0.0.1:30004", weight);
    let dir = tmp("trials-free");
    let file = dir.join("freed.mcap");
    let rec = recorder_on(&host, &host, &file);
    let port = port.to_string();
    let mut args = run_args(&host, &pucks, "3");
    args.extend(["--rtde-port", &port]);
    let mut run = start_ready(handful_on(&host, &args), Some("running trials"));
    // A ball stays in the hand after trial 0 and falls out as trial 1's
    // hand is closed and opened over the bin...
    run.wait_line(&["trial labelled", "trial=0"]);
    heavy.store(true, SeqCst);
    run.wait_line(&["closing and opening it over the bin", "trial=1"]);
    heavy.store(false, SeqCst);
    // ...and after trial 1 one stays for good.
    run.wait_line(&["trial labelled", "trial=1"]);
    heavy.store(true, SeqCst);
    run.wait_line(&["run stopped"]);
    let freeing = |trial: &str| {
        run.1
            .lines()
            .iter()
            .filter(|l| l.contains("closing and opening it over the bin") && l.contains(trial))
            .count()
    };
    assert_eq!((freeing("trial=1"), freeing("trial=2")), (1, 2));
    let out = run.take().wait_with_output().unwrap();
    assert!(!out.status.success(), "a stopped run exits non-zero");
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let trials = report["trials"].as_array().unwrap();
    assert_eq!(trials.len(), 2, "{report}");
    assert!(trials[0]["freed"].is_null(), "{report}");
    assert_eq!(trials[1]["freed"], 1, "{report}");
    // Trial 1 weighed its hand again once freed: as empty as trial 0's.
    let before = |t: &serde_json::Value| t["force_before"].as_f64().unwrap();
    assert!(
        (before(&trials[1]) - before(&trials[0])).abs() < weight / 2.0,
        "{report}"
    );
    let why = report["stopped"].as_str().unwrap();
    for part in [
        "trial 2:",
        "the hand still holds about 1 objects",
        "trial 0's empty hand",
        "closed and opened 2 times over the bin",
        "--resume",
    ] {
        assert!(why.contains(part), "{part:?} not in {why:?}");
    }
    rec.wait_trial("trial recorded", 1);
    finish(rec);
    let _ = finish_output(cell.guard);
    // Nothing done is lost: trials 0 and 1 recorded with their labels;
    // trial 2 never started.
    let v = python(CHECK, &[file.to_str().unwrap(), &host]);
    for (i, t) in trials.iter().enumerate() {
        let id = i.to_string();
        assert_eq!(v["trials"][&id]["label"], t["label"].to_string(), "{v}");
        assert_eq!(
            v["phases"][&id],
            serde_json::json!(["start", "approach", "closed", "lift", "settled", "end"]),
            "{v}"
        );
    }
    assert!(v["phases"]["2"].is_null(), "{v}");
    // The hand was closed (and opened) over the bin once before trial 1
    // and twice after it, and at no other time between trials.
    let stamps = |id: &str| -> Vec<u64> {
        v["event_stamps"][id]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s.as_u64().unwrap())
            .collect()
    };
    let (start1, end0, end1) = (
        stamps("1")[0],
        *stamps("0").last().unwrap(),
        *stamps("1").last().unwrap(),
    );
    let closed = |from: u64, to: u64| {
        v["closings"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|c| (from..to).contains(&c.as_u64().unwrap()))
            .count()
    };
    assert_eq!(
        (closed(end0, start1), closed(end1, u64::MAX)),
        (1, 2),
        "{v}"
    );
}
