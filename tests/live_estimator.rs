//! The live estimator as a process beside the sim bridge and the recorder
//! (real iceoryx2 services), and `handful reestimate` on what it recorded:
//! the same estimates bit for bit, a reload on SIGHUP that loses nothing,
//! a restart that resumes, a slow estimator that stalls nobody, and a
//! model for the wrong objects refused.

mod common;
use common::{finish, handful, ok_json, python, refused, signal, start_on as start, strings, tmp};

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

fn model(name: &str) -> String {
    format!("{}/models/{name}", env!("CARGO_MANIFEST_DIR"))
}

/// `handful reestimate` of `file` with the ball model into `out`; its
/// JSON report.
fn reestimate(
    file: &std::path::Path,
    out: &std::path::Path,
    methods: &str,
    report: bool,
) -> serde_json::Value {
    let (file, out) = (file.to_str().unwrap(), out.to_str().unwrap());
    let ball = model("ball");
    let mut args = vec![
        "reestimate",
        "--model",
        &ball,
        file,
        "--out",
        out,
        "--methods",
        methods,
        "--json",
    ];
    if report {
        args.push("--report");
    }
    let re = handful(&args);
    assert!(
        re.status.success(),
        "{}",
        String::from_utf8_lossy(&re.stderr)
    );
    serde_json::from_slice(&re.stdout).unwrap()
}

fn as_str(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

fn bridge(host: &str, robot: &str, trials: &str, rate: &str) -> serde_json::Value {
    bridge_with(host, robot, trials, rate, &[])
}

/// `extra`: `--resume` for a run into a recorder that holds earlier runs'
/// trials (`trials` then counts trial ids, going on after theirs).
fn bridge_with(
    host: &str,
    robot: &str,
    trials: &str,
    rate: &str,
    extra: &[&str],
) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_handful"))
        .args([
            "bridge", "sim", "--robot", robot, "--trials", trials, "--rate", rate, "--count", "60",
            "--seed", "4",
        ])
        .args(extra)
        .env("HANDFUL_HOST", host)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// Estimates of a file by channel kind ("live" on estimate/count, "new"
/// on estimate/count/<version>), keyed by trial, hand seq, method and
/// decision, without the latency (a measurement, not an estimate).
const ESTIMATES: &str = include_str!("py/live_estimator_estimates.py");

fn estimates(file: &std::path::Path) -> serde_json::Value {
    let py = Command::new("python3")
        .args(["-c", ESTIMATES, file.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        py.status.success(),
        "{}",
        String::from_utf8_lossy(&py.stderr)
    );
    serde_json::from_slice(&py.stdout).unwrap()
}

fn decisions(v: &serde_json::Value) -> Vec<(String, serde_json::Value)> {
    v.as_object()
        .unwrap()
        .iter()
        .filter(|(k, _)| k.ends_with("/True"))
        .map(|(k, e)| (k.clone(), e.clone()))
        .collect()
}

#[test]
fn live_and_offline_estimates_agree_bit_for_bit_and_a_reload_loses_nothing() {
    live_against_offline("le", &[]);
}

/// The same with the estimator polling instead of sleeping (one thread
/// receives and estimates): the same estimates, the same reload.
#[test]
fn a_polling_estimator_agrees_bit_for_bit_and_reloads_too() {
    live_against_offline("lp", &["--busy-poll", "10000"]);
}

fn live_against_offline(name: &str, estimator_flags: &[&str]) {
    let dir = tmp(&format!("live-estimator-{name}"));
    let host = format!("{name}{}", std::process::id());
    let robot = format!("{name}{}", std::process::id());
    let file = dir.join("run.mcap");
    let rec = start(
        &host,
        &[
            "record",
            "--robot",
            &robot,
            "--out",
            file.to_str().unwrap(),
            "--json",
        ],
        "recording",
    );
    let ball = model("ball");
    let mut args = vec![
        "estimator",
        "--robot",
        &robot,
        "--model",
        &ball,
        "--methods",
        "ensemble,closing,force,volume",
        "--json",
    ];
    args.extend(estimator_flags);
    let est = start(&host, &args, "estimating");
    let pid = est.0.as_ref().unwrap().id();
    // A reload in the middle of the run: once trial 0 is decided.
    let log = est.1.clone();
    let reloader = std::thread::spawn(move || {
        log.wait_line(&["decision published", "trial=0"]);
        signal(pid, 1);
    });
    let b = bridge(&host, &robot, "3", "max");
    reloader.join().unwrap();
    est.wait_line(&["model reloaded"]);
    est.wait_trial("decision published", 2);
    let report = finish(est);
    let recorded = finish(rec);
    assert_eq!(report["reloads"], 1, "{report}");
    assert_eq!(report["dropped"], 0, "{report}");
    assert_eq!(report["decisions"], 3, "one per trial: {report}");
    // Every hand state but the very first (no arm state before it yet).
    assert_eq!(
        report["estimated_frames"].as_u64().unwrap(),
        report["hand_states"].as_u64().unwrap() - 1,
        "{report}"
    );
    assert!(report["latency_p50_us"].as_f64().unwrap() > 0.0);
    let frames = report["estimated_frames"].as_u64().unwrap() + 3;
    assert_eq!(
        recorded["messages"].as_u64().unwrap(),
        b["messages"].as_u64().unwrap() + frames * 4,
        "the bridge's messages and four estimates per frame: {recorded} {b}"
    );

    // Offline, the same recording through the same model.
    let out = dir.join("re");
    let re = reestimate(&file, &out, "ensemble,closing,force,volume", true);
    assert_eq!(re["frames"].as_u64().unwrap(), frames, "{re}");
    // Re-estimation streams in windows of 1024 frames: this run spans more
    // than one, so a window's edge is inside what is compared.
    assert!(frames > 1024, "{frames} frames: too few to cross a window");
    let v = estimates(&out.join("run.mcap"));
    let (live, new) = (&v["live"], &v["new"]);
    assert_eq!(live.as_object().unwrap().len() as u64, frames * 4);
    let differ: Vec<_> = live
        .as_object()
        .unwrap()
        .iter()
        .filter(|(k, e)| new.get(k.as_str()) != Some(e))
        .take(3)
        .map(|(k, e)| format!("{k}: live {e} offline {}", new[k.as_str()]))
        .collect();
    assert!(
        differ.is_empty(),
        "live and offline estimates differ: {differ:#?}"
    );
    assert_eq!(live, new);
    let version = re["model"].as_str().unwrap();
    assert!(version.starts_with("ball@"), "{version}");
    assert!(
        v["channels"].as_array().unwrap().iter().any(|c| c
            .as_str()
            .unwrap()
            .ends_with(&format!("estimate/count/{version}"))),
        "{v}"
    );
    assert_eq!(decisions(new).len(), 12, "3 decisions x 4 methods");
    // A model for other objects: refused, naming both, and no half copy
    // is left in --out.
    let wrong = dir.join("re-cube");
    let (f, w) = (file.to_str().unwrap(), wrong.to_str().unwrap());
    let cube = model("cube");
    let bad = handful(&["reestimate", "--model", &cube, f, "--out", w]);
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("ball") && err.contains("cube"), "{err}");
    assert!(!wrong.join("run.mcap").exists(), "a half copy was left");
    // The report's tables: the recorded decisions and the new ones, both
    // scored on the 3 labelled trials.
    assert_eq!(re["recorded"]["n"], 3, "{re}");
    assert_eq!(
        re["new"], re["recorded"],
        "the same estimates, the same scores"
    );
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        md.contains("## Decisions: recorded") && md.contains(version),
        "{md}"
    );
    // The copy keeps every original message.
    let copy = handful(&["inspect", out.join("run.mcap").to_str().unwrap(), "--json"]);
    let copy: serde_json::Value = serde_json::from_slice(&copy.stdout).unwrap();
    assert_eq!(copy[0]["trials"].as_array().unwrap().len(), 3, "{copy}");
}

#[test]
fn a_restarted_estimator_resumes_and_a_slow_one_stalls_nobody() {
    let dir = tmp("estimator-restart");
    let host = format!("lr{}", std::process::id());
    let robot = format!("lr{}", std::process::id());
    let file = dir.join("run.mcap");
    let ball = model("ball");
    let est_args = |extra: &[&str]| {
        strings(
            &[
                "estimator",
                "--robot",
                &robot,
                "--model",
                &ball,
                "--methods",
                "ensemble",
                "--json",
            ],
            extra,
        )
    };
    let rec = start(
        &host,
        &[
            "record",
            "--robot",
            &robot,
            "--out",
            file.to_str().unwrap(),
            "--json",
        ],
        "recording",
    );
    // The first estimator is killed outright while trial 0 runs; a second
    // one starts; the bridge never waits for either.
    let mut first = start(&host, &as_str(&est_args(&[])), "estimating");
    let (h, r) = (host.clone(), robot.clone());
    let bridge_run = std::thread::spawn(move || bridge(&h, &r, "4", "realtime"));
    // Killed once it decided trial 0, before that trial's lift.
    first.wait_trial("decision published", 0);
    let mut c = first.take();
    c.kill().unwrap();
    c.wait().unwrap();
    let second = start(&host, &as_str(&est_args(&[])), "estimating");
    let b = bridge_run.join().unwrap();
    second.wait_trial("decision published", 3);
    let resumed = finish(second);
    assert!(
        resumed["estimated_frames"].as_u64().unwrap() > 100,
        "{resumed}"
    );
    // Trials 2 and 3 at least: trial 1 may have begun before the second
    // estimator was up (its start, loading the model, takes a moment on a
    // loaded machine), and a trial is decided only from its start.
    assert!(resumed["decisions"].as_u64().unwrap() >= 2, "{resumed}");

    // A slow estimator (100 ms per frame: 10 frames/s against a bridge at
    // full speed, which even a loaded machine outruns) drops frames rather
    // than hold anyone up, and still gives every trial's decision.
    let slow = start(
        &host,
        &as_str(&est_args(&["--extra-delay-us", "100000", "--queue", "16"])),
        "estimating",
    );
    // Into the same recorder: going on after the first run's trials 0-3
    // (once it has them all: it answers for them).
    rec.wait_trial("trial recorded", 3);
    let b2 = bridge_with(&host, &robot, "6", "max", &["--resume"]);
    assert_eq!(b2["trials"], 2, "{b2}");
    slow.wait_trial("decision published", 5);
    let slow = finish(slow);
    assert!(
        slow["dropped"].as_u64().unwrap() > 0,
        "it fell behind: {slow}"
    );
    assert_eq!(slow["decisions"], 2, "{slow}");
    // The same polling (one thread receives and estimates): the messages
    // that came during an estimate are queued by the same rule.
    let slow_polling = start(
        &host,
        &as_str(&est_args(&[
            "--extra-delay-us",
            "5000",
            "--queue",
            "64",
            "--busy-poll",
            "10000",
        ])),
        "estimating",
    );
    rec.wait_trial("trial recorded", 5);
    let b3 = bridge_with(&host, &robot, "8", "max", &["--resume"]);
    assert_eq!(b3["trials"], 2, "{b3}");
    slow_polling.wait_trial("decision published", 7);
    let slow_polling = finish(slow_polling);
    let recorded = finish(rec);
    assert!(
        slow_polling["dropped"].as_u64().unwrap() > 0,
        "it fell behind: {slow_polling}"
    );
    assert_eq!(slow_polling["decisions"], 2, "{slow_polling}");
    // The recorder got every bridge message of the three runs, and every
    // estimate the estimators published.
    let published = [&b, &b2, &b3]
        .iter()
        .map(|b| b["messages"].as_u64().unwrap())
        .sum::<u64>();
    let published_estimates = [&resumed, &slow, &slow_polling]
        .iter()
        .map(|r| r["estimates"].as_u64().unwrap())
        .sum::<u64>();
    let total = recorded["messages"].as_u64().unwrap();
    assert!(
        total >= published + published_estimates,
        "recorded {total}, published {published} + estimates {published_estimates}"
    );

    // The decisions of the trials the second estimator saw whole are the
    // offline ones.
    let out = dir.join("re");
    reestimate(&file, &out, "ensemble", false);
    let v = estimates(&out.join("run.mcap"));
    let live = decisions(&v["live"]);
    let new: std::collections::BTreeMap<_, _> = decisions(&v["new"]).into_iter().collect();
    // Trials 1..3 of the first run and 4..7 of the later ones.
    let whole: Vec<_> = live.iter().filter(|(k, _)| !k.starts_with("0/")).collect();
    assert!(whole.len() >= 3, "{live:?}");
    for (k, e) in whole {
        if k.starts_with("1/") || k.starts_with("2/") || k.starts_with("3/") {
            assert_eq!(Some(e), new.get(k), "decision {k}");
        }
    }
}

#[test]
fn a_model_for_other_objects_or_bad_flags_are_refused() {
    let host = format!("lm{}", std::process::id());
    let robot = format!("lm{}", std::process::id());
    // A cube model against a ball bridge: the estimator stops and says so.
    let mut est = Command::new(env!("CARGO_BIN_EXE_handful"))
        .args(["estimator", "--robot", &robot, "--model", &model("cube")])
        .env("HANDFUL_HOST", &host)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut err = BufReader::new(est.stderr.take().unwrap());
    let mut line = String::new();
    while err.read_line(&mut line).unwrap() > 0 && !line.contains("estimating") {}
    let _ = bridge(&host, &robot, "1", "max");
    let status = est.wait().unwrap();
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut err, &mut rest).unwrap();
    assert!(!status.success());
    assert!(
        rest.contains("ball objects, the model is for cube"),
        "{rest}"
    );
    for (args, needle) in [
        (
            vec!["estimator", "--model", "/nonexistent/model"],
            "/nonexistent/model",
        ),
        (
            vec![
                "estimator",
                "--model",
                &model("ball"),
                "--methods",
                "ensemble,forse",
            ],
            "unknown method \"forse\"",
        ),
        (
            vec!["estimator", "--model", &model("ball"), "--every", "0"],
            "--every 0",
        ),
        (
            vec!["estimator", "--model", &model("ball"), "--queue", "0"],
            "invalid value '0' for '--queue <QUEUE>'",
        ),
        (
            vec![
                "estimator",
                "--model",
                &model("ball"),
                "--more-robots",
                "other",
                "--busy-poll",
                "5000",
            ],
            "--busy-poll serves one robot",
        ),
        (vec!["bench", "live", "--busy-poll", "0"], "--busy-poll 0"),
        (
            vec![
                "reestimate",
                "--model",
                &model("ball"),
                "/nonexistent.mcap",
                "--out",
                "/tmp/x",
            ],
            "/nonexistent.mcap",
        ),
    ] {
        let out = handful(&args);
        assert!(!out.status.success(), "{args:?}");
        let e = String::from_utf8_lossy(&out.stderr);
        assert!(e.contains(needle), "{args:?}: {e}");
    }
}

#[test]
fn the_live_bench_times_both_paths_and_reestimation() {
    if !handful_bench::process::namespaces_allowed(
        "the_live_bench_times_both_paths_and_reestimation",
    ) {
        return;
    }
    let dir = tmp("bench-live");
    // A short recording to time re-estimation on.
    let rec_dir = dir.join("data");
    let out = handful(&[
        "collect",
        "--objects",
        "ball",
        "--count",
        "40",
        "--grid",
        "quick",
        "--repeats",
        "1",
        "--seed",
        "3",
        "--out",
        rec_dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let files: Vec<String> = std::fs::read_dir(&rec_dir)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .map(|p| p.display().to_string())
        .collect();
    assert!(!files.is_empty());
    let mut args = vec![
        "bench".to_string(),
        "live".into(),
        "--model".into(),
        model("ball"),
        "--frames".into(),
        "100".into(),
        "--out".into(),
        dir.join("scratch").display().to_string(),
        // The two hosts as two network namespaces (CI runs as root).
        "--namespaces".into(),
        "--json".into(),
        "--recordings".into(),
    ];
    args.extend(files);
    let out = handful(&as_str(&args));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for path in ["one_host", "one_host_busy_poll", "two_hosts"] {
        // An estimator that falls behind drops frames by design (tested on
        // its own above); a loaded machine running a debug build does.
        let got = v[path]["received"].as_u64().unwrap();
        assert!(got > 0 && got <= 100, "{path}: {v}");
        assert!(v[path]["p50_us"].as_f64().unwrap() > 0.0);
        assert!(v[path]["estimator_p50_us"].as_f64().unwrap() > 0.0);
    }
    for raw in ["raw_iceoryx2", "raw_iceoryx2_busy_poll"] {
        assert_eq!(v[raw]["received"], 100, "{raw}: {v}");
    }
    assert_eq!(v["busy_poll_us"], 10_000, "{v}");
    assert_eq!(v["two_hosts_across"], "namespaces", "{v}");
    let re = &v["reestimate"];
    assert!(re["frames"].as_u64().unwrap() > 1000, "{re}");
    assert!(re["frames_per_second"].as_f64().unwrap() > 0.0);
    // Its scratch copies are gone.
    assert!(
        !dir.join("scratch").exists()
            || std::fs::read_dir(dir.join("scratch"))
                .unwrap()
                .next()
                .is_none()
    );
}

#[test]
fn the_goal_seeking_grasp_regrasps_on_the_decision_and_refuses_bad_goals() {
    let host = format!("lg{}", std::process::id());
    let robot = format!("lg{}", std::process::id());
    let run = |extra: &[&str]| {
        let mut args = vec![
            "bridge", "sim", "--robot", &robot, "--trials", "4", "--rate", "max", "--count", "60",
            "--seed", "100",
        ];
        args.extend_from_slice(extra);
        Command::new(env!("CARGO_BIN_EXE_handful"))
            .args(&args)
            .env("HANDFUL_HOST", &host)
            .output()
            .unwrap()
    };
    let ball = model("ball");
    let out = run(&["--goal", "2", "--model", &ball, "--max-regrasps", "2"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let regrasps: Vec<u64> = v["regrasps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r.as_u64().unwrap())
        .collect();
    assert_eq!(regrasps.len(), 4);
    assert!(regrasps.iter().all(|r| *r <= 2), "{regrasps:?}");
    // Lifting at once is the same run without a goal: no re-grasps.
    let plain = run(&[]);
    let p: serde_json::Value = serde_json::from_slice(&plain.stdout).unwrap();
    assert!(p["regrasps"].as_array().unwrap().iter().all(|r| r == 0));
    // Each re-grasp is one more decision: the log says so per attempt.
    let log = String::from_utf8_lossy(&out.stderr);
    let decisions = log.matches("decision").count() as u64;
    assert_eq!(
        decisions,
        regrasps.iter().map(|r| r + 1).sum::<u64>(),
        "{log}"
    );
    for (args, needle) in [
        (vec!["--goal", "7", "--model", ball.as_str()], "--goal 7"),
        (vec!["--goal", "1"], "--model"),
        (
            vec!["--goal", "1", "--model", ball.as_str(), "--objects", "cube"],
            "is for ball objects",
        ),
        (
            vec![
                "--goal",
                "1",
                "--model",
                ball.as_str(),
                "--goal-method",
                "ensemble,force",
            ],
            "one method",
        ),
    ] {
        let out = run(&args);
        assert!(!out.status.success(), "{args:?}");
        let e = String::from_utf8_lossy(&out.stderr);
        assert!(e.contains(needle), "{args:?}: {e}");
    }
}

/// Per robot and topic, the messages of a recording and whether each
/// sensor topic's seq runs on without a break, by the Python mcap reader.
const PER_ROBOT: &str = include_str!("py/live_estimator_per_robot.py");

/// Three robots into one recorder and one estimator (`bench load`, short):
/// every message each source sent is in the one file on its robot's
/// channels, each robot's hand states got estimates on its own
/// estimate/count and each trial its decision.
#[test]
fn several_robots_go_into_one_recorder_and_one_estimator() {
    let dir = tmp("load");
    let v = ok_json(&[
        "bench",
        "load",
        "--model",
        &model("ball"),
        "--robots",
        "3",
        "--hz",
        "200",
        "--seconds",
        "3",
        "--trial-seconds",
        "1",
        "--out",
        dir.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(v["lost"], 0, "{v}");
    assert_eq!(v["recorder_gaps"], 0, "{v}");
    let robots = v["per_robot"].as_array().unwrap();
    assert_eq!(robots.len(), 3);
    for r in robots {
        assert_eq!(r["hand_sent"], 600, "{r}");
        assert_eq!(r["hand_recorded"], r["hand_sent"], "{r}");
        assert_eq!(r["arm_recorded"], r["arm_sent"], "{r}");
        // Three trials of five events.
        assert_eq!(r["events_sent"], 15, "{r}");
        assert_eq!(r["events_recorded"], 15, "{r}");
        assert_eq!(r["seq_breaks"], 0, "{r}");
        // The first hand state has no arm state before it; some frames may
        // be dropped by a busy estimator, never a decision.
        assert!(r["estimates_received"].as_u64().unwrap() > 100, "{r}");
        assert_eq!(r["decisions_received"], 3, "{r}");
    }
    assert!(v["estimate_p99_us"].as_f64().unwrap() > 0.0, "{v}");
    let file = v["file"].as_str().unwrap();
    let c = python(PER_ROBOT, &[file]);
    assert_eq!(c["breaks"], 0, "{c}");
    for r in robots {
        let name = r["robot"].as_str().unwrap();
        for (topic, n) in [("hand/state", 600), ("arm/state", 600), ("trial/event", 15)] {
            assert_eq!(c["counts"][format!("handful/{name}/{topic}")], n, "{c}");
        }
        // Its estimates were recorded too, on its own channel.
        assert!(
            c["counts"][format!("handful/{name}/estimate/count")]
                .as_u64()
                .is_some_and(|n| n > 100),
            "{c}"
        );
    }
    refused(
        &["bench", "load", "--robots", "0"],
        "--robots 0: give 1 to 64",
    );
}

#[test]
fn a_recorder_of_several_robots_refuses_what_takes_one() {
    let dir = tmp("more-robots");
    for (extra, why) in [
        (
            &["--split", "per-trial"][..],
            "--split per-trial takes one robot",
        ),
        (&["--resume"][..], "--resume takes one robot"),
    ] {
        let mut args = vec![
            "record",
            "--out",
            dir.to_str().unwrap(),
            "--robot",
            "a1",
            "--more-robots",
            "a2,a3",
            "--no-multicast-scouting",
        ];
        args.extend(extra);
        refused(&args, why);
    }
    let bad = handful(&["record", "--out", "x.mcap", "--more-robots", "a b"]);
    assert!(!bad.status.success());
}
