//! Faults, for real: `kill -9` of each process of a demo run in turn (the
//! estimator, the recorder, the viewer, the gateway, the bridge). The
//! launcher reports each death and restarts the process, which goes on
//! from where its predecessor stopped; the others keep running. No label
//! of a trial that ended is lost (checked with the Python mcap reader over
//! every part the recorders left, cut ones included), every part
//! recovers, and the viewer's parts read in the rerun CLI. A recorder
//! that was down while trials ended fills their records in from the
//! bridge's history on the bus.

mod common;
use common::*;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

/// The pid of the one process with `HANDFUL_HOST=host` whose handful
/// subcommand is `sub`, read from /proc as a person would with ps.
fn pid_of(host: &str, sub: &str) -> Option<u32> {
    let mut found = Vec::new();
    for entry in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(cmdline) = std::fs::read(entry.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<&[u8]> = cmdline.split(|b| *b == 0).collect();
        if args.len() < 2 || !args[0].ends_with(b"handful") || args[1] != sub.as_bytes() {
            continue;
        }
        let Ok(env) = std::fs::read(entry.path().join("environ")) else {
            continue;
        };
        let want = format!("HANDFUL_HOST={host}");
        if env.split(|b| *b == 0).any(|v| v == want.as_bytes()) {
            found.push(pid);
        }
    }
    assert!(found.len() <= 1, "several {sub} processes: {found:?}");
    found.pop()
}

/// Trial records (id -> label) of every part, read as a stream so that a
/// cut part gives what it holds.
const LABELS: &str = include_str!("py/faults_labels.py");

#[test]
fn killing_each_process_of_a_demo_in_turn_loses_no_label() {
    let dir = tmp("faults-demo");
    let out = dir.join("run");
    let host = format!("faults{}", std::process::id());
    let trials = 16u64;
    let mut demo = handful_on(
        &host,
        &[
            "demo",
            "--trials",
            &trials.to_string(),
            "--out",
            out.to_str().unwrap(),
        ],
    )
    .stdout(Stdio::piped())
    .stderr(Stdio::null())
    .spawn()
    .unwrap();
    // The demo's own lines: one per trial that ended, with its label.
    let lines = Log::of(demo.stdout.take().unwrap());
    let wait_for = |n: usize| {
        lines.wait_until(
            &format!("of {n} trials ended"),
            Duration::from_secs(240),
            |all| trials_ended(all).len() >= n,
        )
    };
    let mut killed = Vec::new();
    for (after, sub) in [
        (1, "estimator"),
        (3, "record"),
        (5, "view"),
        (7, "gateway"),
        (9, "bridge"),
    ] {
        wait_for(after);
        let pid = pid_of(&host, sub).unwrap_or_else(|| panic!("no {sub} running"));
        signal(pid, 9);
        killed.push(sub);
    }
    let status = demo.wait().unwrap();
    lines.wait_end();
    assert!(status.success(), "the demo failed after the kills");

    // Reported and restarted, once each.
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("summary.json")).unwrap()).unwrap();
    for name in ["estimator", "recorder", "viewer", "gateway", "bridge"] {
        assert_eq!(
            summary["restarts"][name], 1,
            "{name}: {}",
            summary["restarts"]
        );
    }
    let log = std::fs::read_to_string(out.join("processes.log")).unwrap();
    for name in ["estimator", "recorder", "viewer", "gateway", "bridge"] {
        assert!(
            log.contains(&format!(
                "[up] {name} died: signal: 9 (SIGKILL); restarting it"
            )),
            "{name}'s death not reported"
        );
    }

    // Every trial that ended has its label in the recording; the bridge's
    // kill aborts at most the trial it was in.
    let ended = trials_ended(&lines.lines());
    assert!(ended.len() as u64 >= trials - 1, "ended: {ended:?}");
    let parts: Vec<String> = std::iter::once(out.join("trials.mcap"))
        .chain((2..10).map(|n| out.join(format!("trials.{n}.mcap"))))
        .filter(|p| p.exists())
        .map(|p| p.display().to_string())
        .collect();
    assert!(
        parts.len() >= 2,
        "the restarted recorder wrote a new part: {parts:?}"
    );
    let args: Vec<&str> = parts.iter().map(String::as_str).collect();
    let v = python(LABELS, &args);
    for (id, label) in &ended {
        assert_eq!(
            v["labels"][id.to_string()].as_str(),
            Some(label.as_str()),
            "trial {id}'s label: {v}"
        );
    }
    // The killed recorder's part was cut, and recovers.
    assert!(!v["cut"].as_array().unwrap().is_empty(), "{v}");
    for (i, part) in parts.iter().enumerate() {
        let fixed = dir.join(format!("recovered-{i}.mcap"));
        let r = ok_json(&["recover", part, fixed.to_str().unwrap(), "--json"]);
        assert!(r["messages"].as_u64().unwrap() > 0, "{part}: {r}");
    }
    // The viewer's parts, the cut one included, read in rerun.
    for rrd in ["session.rrd", "session.2.rrd"] {
        let path = out.join(rrd);
        let out = Command::new("rerun")
            .args(["rrd", "stats"])
            .arg(&path)
            .env("RERUN_ANALYTICS", "0")
            .output()
            .expect("the rerun CLI (scripts/test installs rerun-sdk)");
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success() && text.contains("num_rows"),
            "{rrd}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

/// The demo's lines of trials that ended: trial id and label.
fn trials_ended(lines: &[String]) -> BTreeMap<u64, String> {
    lines
        .iter()
        .filter_map(|line| {
            let w: Vec<&str> = line.split_whitespace().collect();
            if w.first() != Some(&"trial") {
                return None;
            }
            let label = w.iter().position(|x| *x == "label").map(|i| w[i + 1])?;
            Some((w[1].parse().ok()?, label.to_string()))
        })
        .collect()
}

/// Trial ends on the bus, as `handful echo` prints them.
fn ends(lines: &[String]) -> BTreeMap<u64, u64> {
    lines
        .iter()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|e| e["phase"] == "end")
        .map(|e| {
            (
                e["trial_id"].as_u64().unwrap(),
                e["label"].as_u64().unwrap(),
            )
        })
        .collect()
}

#[test]
fn a_resumed_recorder_fills_in_the_trials_that_ended_while_it_was_down() {
    let dir = tmp("faults-resume");
    let host = format!("fr{}", std::process::id());
    let robot = format!("fr{}", std::process::id());
    let file = dir.join("trials.mcap");
    let port = free_port();
    let listen = format!("tcp/127.0.0.1:{port}");
    let bus = |cmd: &[&str], gateway: bool| -> Vec<String> {
        let mut v: Vec<String> = cmd.iter().map(|s| s.to_string()).collect();
        v.extend(["--robot", &robot, "--no-multicast-scouting"].map(String::from));
        v.extend([if gateway { "-l" } else { "-e" }, &listen].map(String::from));
        v
    };
    let refs = |v: &[String]| v.iter().map(String::clone).collect::<Vec<_>>();
    let run = |args: Vec<String>, ready: Option<&str>| {
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        start_ready(handful_on(&host, &a), ready)
    };
    let gw = run(refs(&bus(&["gateway", "--json"], true)), Some("gateway up"));
    // The earlier part: a recorder that ran before the trials.
    let first = run(
        refs(&bus(
            &["record", "--out", file.to_str().unwrap(), "--json"],
            false,
        )),
        Some("recording"),
    );
    finish(first);
    let mut echo = run(
        refs(&bus(&["echo", "trial/event", "--json"], false)),
        Some("echoing"),
    );
    let lines = Log::of(echo.0.as_mut().unwrap().stdout.take().unwrap());
    // Trials run with no recorder up ...
    let bridge = run(
        refs(&bus(
            &[
                "bridge", "sim", "--trials", "100", "--rate", "realtime", "--count", "30",
            ],
            false,
        )),
        Some("bridge sim publishing"),
    );
    lines.wait_until("of two trials' ends", Duration::from_secs(60), |all| {
        ends(all).len() >= 2
    });
    // An operator labels the first of them, with no recorder up: the
    // bridge keeps it in its history.
    let relabelled = *ends(&lines.lines()).keys().next().unwrap();
    let label = handful_on(
        &host,
        &bus(
            &["label", "--trial", &relabelled.to_string(), "--count", "7"],
            false,
        )
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>(),
    )
    .output()
    .unwrap();
    assert!(
        label.status.success(),
        "{}",
        String::from_utf8_lossy(&label.stderr)
    );
    bridge.wait_line(&["operator's label noted", &format!("trial={relabelled}")]);
    // ... then a recorder resumes: it writes the next part, with the
    // records of the trials it missed (before it says it is recording).
    let rec = run(
        refs(&bus(
            &[
                "record",
                "--out",
                file.to_str().unwrap(),
                "--resume",
                "--json",
            ],
            false,
        )),
        Some("recording"),
    );
    let report = finish(rec);
    let _ = finish_output(bridge);
    let _ = finish_output(echo);
    lines.wait_end();
    finish(gw);
    let missed = ends(&lines.lines());
    assert!(
        report["trials_filled_in"].as_u64().unwrap() >= 2,
        "{report}"
    );
    let second = dir.join("trials.2.mcap");
    assert!(Path::new(&second).exists(), "{report}");
    let v = python(LABELS, &[second.to_str().unwrap()]);
    for (id, label) in missed.iter().take(2) {
        let label = if *id == relabelled { 7 } else { *label };
        assert_eq!(
            v["labels"][id.to_string()].as_str(),
            Some(label.to_string().as_str()),
            "trial {id}: {v}"
        );
    }
    // The earlier part is as it was.
    let earlier = python(LABELS, &[file.to_str().unwrap()]);
    assert_eq!(earlier["labels"], serde_json::json!({}), "{earlier}");
}

/// A recorder of several robots answers each robot's trial history: a
/// bridge of the extra robot that restarts with `--resume` (its first run
/// gone, with that run's own history) learns from the recorder alone
/// where to go on.
#[test]
fn a_recorder_of_several_robots_answers_every_robots_trial_history() {
    let dir = tmp("faults-more-history");
    let pid = std::process::id();
    let (host, main, extra) = (format!("fm{pid}"), format!("fm{pid}"), format!("fx{pid}"));
    let listen = format!("tcp/127.0.0.1:{}", free_port());
    let file = dir.join("trials.mcap");
    let rec = start_ready(
        handful_on(
            &host,
            &[
                "record",
                "--out",
                file.to_str().unwrap(),
                "--robot",
                &main,
                "--more-robots",
                &extra,
                "--no-multicast-scouting",
                "-l",
                &listen,
                "--json",
            ],
        ),
        Some("recording"),
    );
    let bridge = |more: &[&str]| {
        let mut args = vec![
            "bridge",
            "sim",
            "--robot",
            &extra,
            "--rate",
            "max",
            "--count",
            "30",
            "--no-multicast-scouting",
            "-e",
            &listen,
            "--log-format",
            "json",
        ];
        args.extend(more);
        let out = handful_on(&host, &args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        assert!(out.status.success(), "bridge {more:?}: {err}");
        err
    };
    bridge(&["--trials", "2"]);
    // --trials counts by id: the resumed bridge runs trial 2 only.
    let resumed = bridge(&["--trials", "3", "--resume"]);
    let report = finish(rec);
    let resuming = resumed
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|l| l["fields"]["message"] == "resuming")
        .unwrap_or_else(|| panic!("no resuming line: {resumed}"));
    assert_eq!(
        (
            resuming["fields"]["known"].as_u64(),
            resuming["fields"]["first_trial"].as_u64()
        ),
        (Some(2), Some(2)),
        "the resumed bridge did not learn of trials 0 and 1: {resuming}"
    );
    assert_eq!(report["trials"], 3, "{report}");
    assert_eq!(report["gaps"], 0, "{report}");
}

#[test]
fn a_process_that_keeps_dying_at_start_is_given_up() {
    let dir = tmp("faults-giveup");
    let launch = dir.join("launch.toml");
    // A process that dies at once, every time (a file that is not there).
    std::fs::write(
        &launch,
        "gateway = false\n[[process]]\nname = \"recorder\"\nargs = [\"inspect\", \"/nonexistent/x.mcap\"]\nrestart = true\nwait = true\n",
    )
    .unwrap();
    let out = handful_on(
        &format!("fg{}", std::process::id()),
        &["up", launch.to_str().unwrap(), "--no-multicast-scouting"],
    )
    .output()
    .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("restarting it (restart 2)")
            && err.contains("process recorder died 3 times within 3 s of starting"),
        "{err}"
    );
}
