//! `handful pick --live`: the protocol's rounds on the bus beside real
//! estimator and recorder processes (iceoryx2 services), the policy's
//! decisions coming from the estimator process; the same outcomes as the
//! same policy in one process; a decision that never comes holds the hand
//! and aborts the round, recorded as such; the refusals.

mod common;
use common::{finish, handful, handful_on, python, recorder_on, refused, start_on, strings, tmp};

fn model(name: &str) -> String {
    format!("{}/models/{name}", env!("CARGO_MANIFEST_DIR"))
}

const ROUNDS: &str = include_str!("py/pick_live_rounds.py");

/// `handful pick` (live on `host`'s bus when `live` names the robot).
fn pick(host: &str, live: Option<&str>, args: &[&str]) -> serde_json::Value {
    let ball = model("ball");
    let mut all = vec!["pick", "--model", &ball, "--json"];
    all.extend_from_slice(args);
    let out = match live {
        Some(robot) => {
            all.extend_from_slice(&["--live", "--robot", robot, "--rate", "max"]);
            handful_on(host, &all).output().unwrap()
        }
        None => {
            all.extend_from_slice(&["--jobs", "1"]);
            handful(&all)
        }
    };
    assert!(
        out.status.success(),
        "{all:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

const APT: [&str; 14] = [
    "--protocol",
    "apt",
    "--goal",
    "3",
    "--per-round",
    "2",
    "--policy",
    "closed-loop",
    "--count",
    "40",
    "--trials",
    "2",
    "--seed",
    "11",
];

#[test]
fn live_the_estimator_process_decides_as_the_model_does_in_one_process_and_every_round_is_recorded()
{
    let dir = tmp("pick-live");
    let host = format!("pl{}", std::process::id());
    let robot = format!("pl{}", std::process::id());
    let file = dir.join("live.mcap");
    let rec = recorder_on(&host, &robot, &file);
    let ball = model("ball");
    let est = start_on(
        &host,
        &[
            "estimator",
            "--robot",
            &robot,
            "--model",
            &ball,
            "--methods",
            "closing,ensemble",
            "--every",
            "1",
            "--json",
        ],
        "estimating",
    );
    let live = pick(&host, Some(&robot), &APT);
    let estimated = finish(est);
    let recorded = finish(rec);
    let offline = pick(&host, None, &APT);
    // The same decisions, so the same rounds, counts and times.
    assert_eq!(live["policies"], offline["policies"]);
    let p = &live["policies"]["closed-loop"];
    assert_eq!(p["aborted"], 0, "{p}");
    assert_eq!(p["late_decisions"], 0, "{p}");
    assert!(
        p["regrasps"].as_u64().unwrap() + p["releases"].as_u64().unwrap() > 0,
        "{p}"
    );
    // One decision per grasp closed: the first of each round and each
    // re-grasp.
    let lifts = p["lifts"].as_u64().unwrap();
    assert_eq!(
        estimated["decisions"].as_u64().unwrap(),
        lifts + p["regrasps"].as_u64().unwrap(),
        "{estimated}"
    );
    assert!(recorded["messages"].as_u64().unwrap() > 0, "{recorded}");

    // Every round a message and a record, in the recording, each trial's
    // last one done with the trial's count.
    let v = python(ROUNDS, &[file.to_str().unwrap()]);
    let rounds = v["rounds"].as_array().unwrap();
    let records = v["records"].as_array().unwrap();
    assert_eq!(rounds.len() as u64, lifts, "{v}");
    assert_eq!(records.len(), rounds.len(), "{v}");
    let mut counts = std::collections::BTreeMap::new();
    for (m, r) in rounds.iter().zip(records) {
        assert_eq!(m["protocol"], "apt");
        assert_eq!(m["policy"], "closed-loop");
        assert_eq!(r["trial_id"], m["trial_id"].to_string(), "{r}");
        assert_eq!(r["trial_count"], m["trial_count"].to_string(), "{r}");
        assert_eq!(r["robot"], robot.as_str(), "{r}");
        let phases = &v["phases"][m["trial_id"].to_string()];
        assert!(
            phases.as_array().unwrap().contains(&"lift".into()),
            "{phases}"
        );
        if m["trial_done"] == true {
            *counts.entry(m["trial_count"].to_string()).or_insert(0u64) += 1;
        }
    }
    let want: std::collections::BTreeMap<String, u64> =
        serde_json::from_value(p["counts"].clone()).unwrap();
    assert_eq!(counts, want, "{v}");
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn a_decision_that_never_comes_holds_the_hand_and_aborts_the_round_recorded_as_such() {
    let dir = tmp("pick-late");
    let host = format!("pk{}", std::process::id());
    let robot = format!("pk{}", std::process::id());
    let file = dir.join("late.mcap");
    let rec = recorder_on(&host, &robot, &file);
    let late = [
        "--protocol",
        "opo",
        "--goal",
        "1",
        "--policy",
        "regrasp",
        "--count",
        "40",
        "--trials",
        "2",
        "--decision-timeout",
        "0.2",
    ];
    // No estimator on this bus.
    let r = pick(&host, Some(&robot), &late);
    let p = &r["policies"]["regrasp"];
    assert_eq!(p["aborted"], 2, "{p}");
    assert_eq!(
        p["late_decisions"], 4,
        "late once, retried, late again: {p}"
    );
    assert_eq!(p["lifts"], 0, "{p}");
    assert_eq!(p["stopped"]["no decision"], 2, "{p}");
    assert_eq!(p["successes"], 0, "{p}");
    // A policy that reads no estimate does not wait for one.
    let mut table = late;
    table[5] = "table";
    let t = pick(&host, Some(&robot), &table);
    assert_eq!(t["policies"]["table"]["lifts"], 2, "{t}");
    assert_eq!(t["policies"]["table"]["aborted"], 0, "{t}");
    finish(rec);
    let v = python(ROUNDS, &[file.to_str().unwrap()]);
    let records = v["records"].as_array().unwrap();
    assert_eq!(records.len(), 4, "{v}");
    for r in &records[..2] {
        assert_eq!(r["aborted"], "true", "{r}");
        assert_eq!(r["late_decisions"], "2", "{r}");
        assert_eq!(r["trial_stopped"], "no decision", "{r}");
        assert_eq!(r["trial_done"], "true", "{r}");
        // The hand never lifted in an aborted round.
        let phases = &v["phases"][r["trial_id"].as_str().unwrap()];
        assert!(
            !phases.as_array().unwrap().contains(&"lift".into()),
            "{phases}"
        );
        assert_eq!(
            phases.as_array().unwrap().last().unwrap(),
            "end",
            "{phases}"
        );
    }
    for r in &records[2..] {
        assert_eq!(r["aborted"], "false", "{r}");
    }
    // The aborted rounds' trials are there, unlabelled; the lifted ones
    // labelled.
    let inspected = common::ok_json(&["inspect", file.to_str().unwrap(), "--json"]);
    assert_eq!(inspected[0]["unlabelled"], 2, "{inspected}");
    assert_eq!(inspected[0]["trials"].as_array().unwrap().len(), 4);
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn live_refuses_what_it_cannot_run() {
    let ball = model("ball");
    let base = |extra: &[&str]| {
        strings(
            &[
                "pick",
                "--live",
                "--protocol",
                "opo",
                "--goal",
                "1",
                "--model",
                &ball,
                "--trials",
                "1",
            ],
            extra,
        )
    };
    for (extra, says) in [
        (vec![], "one policy"),
        (vec!["--policy", "lift", "--policy", "table"], "one policy"),
        (
            vec!["--policy", "closed-loop", "--track-with", "force_after"],
            "does not publish",
        ),
        (
            vec!["--policy", "lift", "--decision-timeout", "0"],
            "--decision-timeout 0",
        ),
        (vec!["--policy", "lift", "--record", "/tmp/x"], "--record"),
        (vec!["--policy", "lift", "--goal", "0"], "--goal"),
    ] {
        let args = base(&extra);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        refused(&args, says);
    }
}

/// The shipped launch file, with its outputs in a test directory and two
/// trials as fast as the processes keep up: `handful up` runs the whole
/// live pick (viewer, recorder, estimator, the protocol) and stops it.
#[test]
fn the_shipped_pick_launch_file_runs_under_up() {
    use handful_bus::launch::LaunchFile;
    let dir = tmp("pick-up");
    let robot = format!("pu{}", std::process::id());
    let shipped = concat!(env!("CARGO_MANIFEST_DIR"), "/launch/pick.toml");
    let mut file = LaunchFile::load(std::path::Path::new(shipped)).unwrap();
    let (mcap, rrd) = (dir.join("pick.mcap"), dir.join("pick.rrd"));
    for p in &mut file.process {
        for a in p.args.iter_mut() {
            match a.as_str() {
                "pick-trials.mcap" => *a = mcap.display().to_string(),
                "pick-session.rrd" => *a = rrd.display().to_string(),
                "20" if p.name == "pick" => *a = "2".into(),
                _ => {}
            }
        }
        if p.name == "pick" {
            p.args
                .extend(["--rate".into(), "max".into(), "--count".into(), "40".into()]);
        }
    }
    let launch = dir.join("pick.toml");
    std::fs::write(&launch, toml::to_string(&file).unwrap()).unwrap();
    let out = handful_on(
        &robot,
        &[
            "up",
            launch.to_str().unwrap(),
            "--robot",
            &robot,
            "--no-multicast-scouting",
        ],
    )
    .output()
    .unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{log}");
    assert!(log.contains("[up] pick finished"), "{log}");
    assert!(
        log.contains("decision published"),
        "the estimator decided: {log}"
    );
    let v = python(ROUNDS, &[mcap.to_str().unwrap()]);
    let rounds = v["rounds"].as_array().unwrap();
    assert_eq!(rounds.len(), 2, "OPO: one round a trial: {v}");
    assert!(rounds
        .iter()
        .all(|r| r["policy"] == "closed-loop" && r["aborted"] == false));
    let viewed = common::ok_json(&[
        "view",
        "--from",
        mcap.to_str().unwrap(),
        "--out",
        dir.join("again.rrd").to_str().unwrap(),
        "--robot",
        &robot,
        "--json",
    ]);
    assert_eq!(viewed["counts"]["pick_rounds"], 2, "{viewed}");
    std::fs::remove_dir_all(dir).unwrap();
}
