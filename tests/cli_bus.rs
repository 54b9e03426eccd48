//! Processes on the bus, for real: `handful record` and `handful bridge
//! sim` as separate processes over iceoryx2 on this host; the recording
//! holds every published message, each topic in order, checked by the
//! Python mcap reader; SIGINT finishes the file cleanly.

mod common;
use common::{free_port, handful, refused, signal, start_ready, tmp, Guard, Log};

use std::process::{Command, Stdio};

fn robot(name: &str) -> String {
    format!("e{}-{name}", std::process::id())
}

/// Starts `handful args`, its log discarded, killed if the test fails.
fn spawn(args: &[&str], stdout: Stdio) -> Guard {
    Guard(
        Some(
            Command::new(env!("CARGO_BIN_EXE_handful"))
                .args(args)
                .stdout(stdout)
                .stderr(Stdio::null())
                .spawn()
                .unwrap(),
        ),
        Log::default(),
    )
}

/// Starts `handful record` and waits until it has subscribed.
fn start_recorder(args: &[&str]) -> Guard {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_handful"));
    cmd.args(args);
    start_ready(cmd, Some("recording"))
}

const CHECK: &str = include_str!("py/cli_bus_check.py");

#[test]
fn bridge_to_recorder_over_iceoryx2_loses_nothing_and_sigint_finishes_the_file() {
    let dir = tmp("bus");
    let r = robot("rec");
    let file = dir.join("run.mcap");
    let mut rec = start_recorder(&[
        "record",
        "--robot",
        &r,
        "--out",
        file.to_str().unwrap(),
        "--json",
    ]);
    // echo and hz listen too.
    let listen = |args: &[&str], ready: &str| {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_handful"));
        cmd.args(args);
        start_ready(cmd, Some(ready))
    };
    let mut echo = listen(
        &["echo", "hand/state", "--robot", &r, "-n", "5", "--json"],
        "echoing",
    );
    let mut hz = listen(
        &[
            "hz",
            "arm/state",
            "--robot",
            &r,
            "--window",
            "3",
            "--windows",
            "1",
            "--json",
        ],
        "measuring",
    );
    let out = handful(&[
        "bridge", "sim", "--robot", &r, "--trials", "2", "--rate", "max", "--count", "60",
        "--seed", "3",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bridge: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(bridge["trials"], 2);
    let published = bridge["messages"].as_u64().unwrap();
    assert!(published > 1000);

    let echoed = echo.0.take().unwrap().wait_with_output().unwrap();
    let lines: Vec<serde_json::Value> = String::from_utf8(echoed.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 5);
    assert_eq!(lines[0]["tactile"]["palm"].as_array().unwrap().len(), 24);
    let rate = hz.0.take().unwrap().wait_with_output().unwrap();
    let rate: serde_json::Value = serde_json::from_slice(&rate.stdout).unwrap();
    let by_stamps = rate["stamp_hz"].as_f64().unwrap();
    assert!(
        (by_stamps - 500.0).abs() < 5.0,
        "arm state at 500 Hz by stamps: {rate}"
    );

    // A label for a trial the bus never saw, or for more objects than its
    // pile held, is refused (the recorder and the bridge answer for their
    // trials); nothing reaches the recorder.
    refused(
        &["label", "--robot", &r, "--trial", "99", "--count", "1"],
        "no trial 99 in robot",
    );
    refused(
        &["label", "--robot", &r, "--trial", "1", "--count", "61"],
        "--count 61: trial 1's pile held 60 objects",
    );
    // A second bridge run into the same recorder would use trial ids 0 and
    // 1 again and the recorder file it over the first: refused, naming
    // --resume.
    refused(
        &[
            "bridge", "sim", "--robot", &r, "--trials", "2", "--rate", "max", "--count", "60",
        ],
        "bus already holds trials 0 to 1",
    );
    // An operator's late label for trial 1 reaches the recorder.
    let labelled = handful(&["label", "--robot", &r, "--trial", "1", "--count", "4"]);
    assert!(
        labelled.status.success(),
        "{}",
        String::from_utf8_lossy(&labelled.stderr)
    );

    // SIGINT: the recorder drains, finishes and reports.
    rec.wait_line(&["trial recorded", "trial=1", "label=Some(4)"]);
    let rec = rec.0.take().unwrap();
    signal(rec.id(), 2);
    let done = rec.wait_with_output().unwrap();
    assert!(done.status.success(), "recorder: {:?}", done.status);
    let report: serde_json::Value = serde_json::from_slice(&done.stdout).unwrap();
    // Every published message, and the label event.
    assert_eq!(
        report["messages"],
        published + 1,
        "every published message recorded"
    );
    // Trial records: one at each end, one more at the label.
    assert_eq!(report["trials"], 3);
    let inspected = handful(&["inspect", file.to_str().unwrap(), "--json"]);
    let files: serde_json::Value = serde_json::from_slice(&inspected.stdout).unwrap();
    let trials = files[0]["trials"].as_array().unwrap();
    let t1 = trials.iter().find(|t| t["trial_id"] == 1).unwrap();
    assert_eq!(t1["label"], 4, "the operator's late label wins: {t1}");

    let py = Command::new("python3")
        .args(["-c", CHECK, file.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        py.status.success(),
        "{}",
        String::from_utf8_lossy(&py.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&py.stdout).unwrap();
    // Our channels (Foxglove's scene beside them is drawn from them).
    let total: u64 = v["counts"]
        .as_object()
        .unwrap()
        .iter()
        .filter(|(topic, _)| !topic.contains("/foxglove/"))
        .map(|(_, c)| c.as_u64().unwrap())
        .sum();
    assert_eq!(total, published + 1, "{v}");
    assert!(
        v["counts"][format!("handful/{r}/foxglove/transforms")].as_u64() > Some(0),
        "{v}"
    );
    assert_eq!(v["gaps"], 0, "each topic in publish order: {v}");
    assert_eq!(v["indexed"], true);
    assert!(
        v["counts"][format!("handful/{r}/hand/state")]
            .as_u64()
            .unwrap()
            > 100
    );
}

#[test]
fn bad_bus_arguments_are_refused_before_anything_runs() {
    let out = handful(&["bridge", "sim", "--hand-hz", "300", "--trials", "1"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--hand-hz 300"), "{err}");
    let out = handful(&["record", "--out", "/tmp/x.mcap", "--topics", "hand/nope"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown topic \"hand/nope\""));
    let out = handful(&["gateway", "-e", "tcp/nohost"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("tcp/nohost"));
    refused(
        &["hz", "hand/state", "--windows", "0"],
        "invalid value '0' for '--windows <WINDOWS>'",
    );
}

#[test]
fn a_second_gateway_for_one_host_and_robot_is_refused_and_a_killed_ones_place_is_free() {
    let r = robot("gwlock");
    let gateway = |port: u16| {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_handful"));
        cmd.args([
            "gateway",
            "--robot",
            &r,
            "-l",
            &format!("tcp/127.0.0.1:{port}"),
            "--no-multicast-scouting",
        ]);
        cmd
    };
    let mut first = start_ready(gateway(free_port()), Some("gateway up"));
    let pid = first.id();
    // The second ends by itself (without the lock it would run on).
    let mut second = Guard(
        Some(
            gateway(free_port())
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap(),
        ),
        Log::default(),
    );
    let start = std::time::Instant::now();
    while second.0.as_mut().unwrap().try_wait().unwrap().is_none() {
        assert!(
            start.elapsed() < std::time::Duration::from_secs(60),
            "a second gateway for robot {r} is running"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let out = second.take().wait_with_output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&format!("a gateway for robot {r} on host"))
            && err.contains(&format!("is already running (pid {pid})"))
            && err.contains("every message would cross twice"),
        "{err}"
    );
    // Another robot's gateway on this host is another gateway.
    let other = robot("gwlock2");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_handful"));
    cmd.args(["gateway", "--robot", &other, "--no-multicast-scouting"]);
    let _other = start_ready(cmd, Some("gateway up"));
    // Killed, its lock goes with it: the next one starts.
    let mut child = first.take();
    signal(pid, 9);
    child.wait().unwrap();
    let _next = start_ready(gateway(free_port()), Some("gateway up"));
}

#[test]
fn a_gateway_says_when_its_far_side_cannot_be_reached_and_when_it_can() {
    let r = robot("reach");
    let port = free_port();
    let far = format!("tcp/127.0.0.1:{port}");
    let pid = std::process::id();
    // The lab PC's gateway first, the robot PC's not up yet.
    let lab = start_ready(
        common::handful_on(
            &format!("reach-lab-{pid}"),
            &[
                "gateway",
                "--robot",
                &r,
                "-e",
                &far,
                "--no-multicast-scouting",
            ],
        ),
        None,
    );
    lab.1.wait_line(&["gateway up"]);
    lab.1.wait_line(&[
        &format!("cannot reach {far}: nothing listens at 127.0.0.1:{port} (connection refused)"),
        "Zenoh keeps trying",
    ]);
    let _robot_pc = start_ready(
        common::handful_on(
            &format!("reach-robot-{pid}"),
            &[
                "gateway",
                "--robot",
                &r,
                "-l",
                &far,
                "--no-multicast-scouting",
            ],
        ),
        Some("gateway up"),
    );
    lab.1.wait_line(&[&format!("{far} can be reached now")]);
    // A name that does not resolve is named.
    let typo = start_ready(
        common::handful_on(
            &format!("reach-typo-{pid}"),
            &[
                "gateway",
                "--robot",
                &r,
                "-e",
                "tcp/robot-pc.invalid:7447",
                "--no-multicast-scouting",
            ],
        ),
        None,
    );
    typo.1.wait_line(&[
        "cannot reach tcp/robot-pc.invalid:7447: robot-pc.invalid:7447 does not resolve",
    ]);
}

#[test]
fn ps_lists_live_processes_and_drops_a_killed_one() {
    let dir = tmp("ps");
    let r = robot("ps");
    let port = free_port();
    let meet = format!("tcp/127.0.0.1:{port}");
    // The gateway listens; the recorder and ps connect to it.
    let mut gateway = Command::new(env!("CARGO_BIN_EXE_handful"));
    gateway.args([
        "gateway",
        "--robot",
        &r,
        "-l",
        &meet,
        "--no-multicast-scouting",
    ]);
    let _gateway = start_ready(gateway, Some("gateway up"));
    let file = dir.join("ps.mcap");
    let mut rec = start_recorder(&[
        "record",
        "--robot",
        &r,
        "--out",
        file.to_str().unwrap(),
        "-e",
        &meet,
        "--no-multicast-scouting",
    ]);
    let pid = rec.0.as_ref().unwrap().id();
    // A bridge paced to wall time: ps shows its publish rates.
    let _bridge = spawn(
        &[
            "bridge",
            "sim",
            "--robot",
            &r,
            "--rate",
            "realtime",
            "--trials",
            "1000",
            "-e",
            &meet,
            "--no-multicast-scouting",
        ],
        Stdio::null(),
    );
    let ps = || -> Vec<serde_json::Value> {
        let out = handful(&[
            "ps",
            "-e",
            &meet,
            "--no-multicast-scouting",
            "--timeout",
            "0.3",
            "--window",
            "1",
            "--json",
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice::<Vec<serde_json::Value>>(&out.stdout)
            .unwrap()
            .into_iter()
            .filter(|p| p["robot"] == r.as_str())
            .collect()
    };
    let roles = |v: &[serde_json::Value]| -> Vec<String> {
        v.iter()
            .map(|p| p["role"].as_str().unwrap().to_string())
            .collect()
    };
    let start = std::time::Instant::now();
    let live = loop {
        let live = ps();
        // Each process reports its topics once it has moved something: wait
        // for the bridge's sending and the recorder's receiving alike.
        let moving = |role: &str, dir: &str| {
            live.iter().any(|p| {
                p["role"] == role
                    && p["topics"]["hand/state"][dir]
                        .as_f64()
                        .is_some_and(|hz| hz > 0.0)
            })
        };
        let flowing = moving("bridge-sim", "sent_hz") && moving("recorder", "received_hz");
        if (live.len() == 3 && flowing) || start.elapsed().as_secs() > 20 {
            break live;
        }
    };
    assert_eq!(
        roles(&live),
        ["bridge-sim", "gateway", "recorder"],
        "{live:?}"
    );
    assert!(live.iter().any(|p| p["pid"] == pid));
    // Rates are measured for what each process moves: the bridge sends
    // hand/state, the recorder receives it (their values are the machine's
    // business, not this test's).
    let rate = |role: &str, dir: &str| -> f64 {
        live.iter().find(|p| p["role"] == role).unwrap()["topics"]["hand/state"][dir]
            .as_f64()
            .unwrap_or(0.0)
    };
    let sent = rate("bridge-sim", "sent_hz");
    assert!(sent > 0.0, "bridge hand/state {sent}/s: {live:?}");
    let received = rate("recorder", "received_hz");
    assert!(received > 0.0, "recorder hand/state {received}/s: {live:?}");
    // The table, as a person reads it (asked until the bridge is in it:
    // a fresh session reaches the other peers through gossip).
    let start = std::time::Instant::now();
    loop {
        let text = handful(&[
            "ps",
            "-e",
            &meet,
            "--no-multicast-scouting",
            "--timeout",
            "0.3",
            "--window",
            "0.5",
        ]);
        let text = String::from_utf8_lossy(&text.stdout).to_string();
        if text.contains(" bridge-sim ") && text.contains("hand/state out ") {
            break;
        }
        assert!(start.elapsed().as_secs() < 20, "{text}");
    }
    drop(_bridge);

    // kill -9: the recorder's token goes with its transport (here the very
    // next ps no longer lists it; the bound is generous for loaded CI).
    signal(pid, 9);
    rec.0.take().unwrap().wait().unwrap();
    let gone = std::time::Instant::now();
    loop {
        let live = ps();
        if roles(&live) == ["gateway"] {
            break;
        }
        assert!(gone.elapsed().as_secs() < 10, "still listed: {live:?}");
    }
}

#[test]
fn the_bus_bench_runs_every_path_beside_its_reference() {
    let out = handful(&[
        "bench",
        "bus",
        "--messages",
        "50",
        "--rate",
        "500",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["cross_host"], "loopback", "{v}");
    assert_timed(&v, &["handful_ipc", "raw_iceoryx2"]);
    assert_timed(&v, &CROSS_HOST_PATHS);
    for ratio in [
        "ipc_ratio_p50",
        "ipc_ratio_p99",
        "zenoh_ratio_p50",
        "zenoh_ratio_p99",
        "zenoh_ratio_p50_sleeping",
        "zenoh_ratio_p99_sleeping",
    ] {
        assert!(v[ratio].as_f64().unwrap() > 0.0, "{ratio}: {v}");
    }
}

/// The bus bench's paths across hosts, each read polling then sleeping.
const CROSS_HOST_PATHS: [&str; 4] = [
    "through_gateways",
    "raw_zenoh",
    "through_gateways_sleeping",
    "raw_zenoh_sleeping",
];

/// Each of `paths` in the bus bench's JSON timed all 50 messages.
fn assert_timed(v: &serde_json::Value, paths: &[&str]) {
    for path in paths {
        assert_eq!(v[path]["messages"], 50, "{path}: {v}");
        assert!(v[path]["p50_us"].as_f64().unwrap() > 0.0, "{path}");
    }
}

/// The cross-host paths again with real gateway processes in two network
/// namespaces over a veth pair, and raw Zenoh between a process in each.
#[test]
fn the_bus_bench_runs_across_two_network_namespaces() {
    if !handful_bench::process::namespaces_allowed(
        "the_bus_bench_runs_across_two_network_namespaces",
    ) {
        return;
    }
    let bench = Command::new(env!("CARGO_BIN_EXE_handful"))
        .args(["bench", "bus", "--messages", "50", "--rate", "500"])
        .args(["--namespaces", "--json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pid = bench.id();
    let out = bench.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["cross_host"], "namespaces", "{v}");
    assert_timed(&v, &CROSS_HOST_PATHS);
    // Its namespaces are gone (named hfbb<pid>a/b).
    let list = namespaces();
    assert!(!list.contains(&format!("hfbb{pid}")), "left behind: {list}");
}

fn namespaces() -> String {
    let list = Command::new("ip").args(["netns", "list"]).output().unwrap();
    String::from_utf8_lossy(&list.stdout).into_owned()
}

/// The processes in network namespace `ns`.
fn pids_in(ns: &str) -> Vec<u32> {
    let out = Command::new("ip")
        .args(["netns", "pids", ns])
        .output()
        .unwrap();
    String::from_utf8_lossy(&out.stdout)
        .split_whitespace()
        .filter_map(|p| p.parse().ok())
        .collect()
}

/// A process by its pid and start time (field 22 of /proc/<pid>/stat), so
/// that a pid taken again by another process is not mistaken for it.
type ProcessId = (u32, u64);

/// Its state (field 3) and start time, while /proc has it.
fn state_and_start(pid: u32) -> Option<(String, u64)> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // After the name in parentheses: the state, then fields 4 on.
    let rest: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    Some((rest.first()?.to_string(), rest.get(19)?.parse().ok()?))
}

fn started(pid: u32) -> Option<ProcessId> {
    state_and_start(pid).map(|(_, start)| (pid, start))
}

/// Running, not a zombie waiting to be reaped.
fn alive(p: ProcessId) -> bool {
    state_and_start(p.0).is_some_and(|(state, start)| state != "Z" && start == p.1)
}

/// Ctrl-C in the middle of the namespaces' part: the bench exits with 130
/// and takes its namespaces (and so the veth pair) and its gateways with
/// it.
#[test]
fn an_interrupted_namespace_bench_leaves_nothing_behind() {
    if !handful_bench::process::namespaces_allowed(
        "an_interrupted_namespace_bench_leaves_nothing_behind",
    ) {
        return;
    }
    // 6 s per path: the on-host paths first, then the namespaces' four.
    let mut bench = spawn(
        &[
            "bench",
            "bus",
            "--messages",
            "600",
            "--rate",
            "100",
            "--namespaces",
        ],
        Stdio::null(),
    );
    let pid = bench.id();
    let (a, b) = (format!("hfbb{pid}a"), format!("hfbb{pid}b"));
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    // Both gateways up, one in each namespace.
    let inside = loop {
        let (in_a, in_b) = (pids_in(&a), pids_in(&b));
        if !in_a.is_empty() && !in_b.is_empty() {
            let both: Vec<ProcessId> = [in_a, in_b]
                .concat()
                .into_iter()
                .filter_map(started)
                .collect();
            break both;
        }
        assert!(
            std::time::Instant::now() < deadline,
            "no namespaces: {}",
            namespaces()
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    assert!(inside.len() >= 2, "{inside:?}");
    signal(pid, 2);
    let status = bench.take().wait().unwrap();
    assert_eq!(status.code(), Some(130), "{status}");
    let list = namespaces();
    assert!(
        !list.contains(&a) && !list.contains(&b),
        "left behind: {list}"
    );
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    while inside.iter().any(|&p| alive(p)) {
        assert!(
            std::time::Instant::now() < deadline,
            "still running: {inside:?}"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

#[test]
fn the_throughput_bench_counts_what_the_far_recorder_filed() {
    let dir = tmp("throughput");
    let out = handful(&[
        "bench",
        "throughput",
        "--rate",
        "1000",
        "--seconds",
        "1",
        "--ceiling-seconds",
        "1",
        "--out",
        dir.to_str().unwrap(),
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for run in ["at_rate", "ceiling"] {
        let r = &v[run];
        assert!(r["sent"].as_u64().unwrap() > 500, "{run}: {v}");
        assert_eq!(r["recorded"], r["sent"], "{run}: {v}");
        assert_eq!(r["lost"], 0, "{run}: {v}");
        assert!(r["file_bytes"].as_u64().unwrap() > 0);
    }
    // What it counted is in the file, by the Python reader.
    let py = Command::new("python3")
        .args([
            "-c",
            CHECK,
            dir.join("throughput-1000.mcap").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let c: serde_json::Value = serde_json::from_slice(&py.stdout).unwrap();
    let in_file: u64 = c["counts"]
        .as_object()
        .unwrap()
        .values()
        .map(|n| n.as_u64().unwrap())
        .sum();
    // The file also holds the probes sent before the path was up.
    assert!(in_file >= v["at_rate"]["sent"].as_u64().unwrap(), "{c}");
    let bad = handful(&["bench", "throughput", "--rate", "0"]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--rate 0: give a positive rate"));
}

#[test]
fn per_trial_split_writes_one_complete_file_per_trial() {
    let dir = tmp("split");
    let r = robot("split");
    let out_dir = dir.join("trials");
    let record = [
        "record",
        "--robot",
        &r,
        "--out",
        out_dir.to_str().unwrap(),
        "--split",
        "per-trial",
    ];
    let mut rec = start_recorder(&[&record[..], &["--json"]].concat());
    let out = handful(&[
        "bridge", "sim", "--robot", &r, "--trials", "2", "--rate", "max", "--count", "60",
        "--seed", "5",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let published = serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()["messages"]
        .as_u64()
        .unwrap();
    rec.wait_trial("trial recorded", 1);
    let rec = rec.0.take().unwrap();
    // A hangup (the ssh session the recorder ran in dropped) finishes
    // the recording as a stop does.
    signal(rec.id(), 1);
    let done = rec.wait_with_output().unwrap();
    assert!(done.status.success(), "SIGHUP finishes cleanly too");
    let report: serde_json::Value = serde_json::from_slice(&done.stdout).unwrap();
    assert_eq!(report["messages"], published);
    let mut files: Vec<_> = std::fs::read_dir(&out_dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    files.sort();
    assert_eq!(files, ["trial-000000.mcap", "trial-000001.mcap"]);
    for (i, f) in files.iter().enumerate() {
        let v = handful(&["inspect", out_dir.join(f).to_str().unwrap(), "--json"]);
        let v: serde_json::Value = serde_json::from_slice(&v.stdout).unwrap();
        let trials = v[0]["trials"].as_array().unwrap();
        assert_eq!(trials.len(), 1, "{f}: {trials:?}");
        assert_eq!(trials[0]["trial_id"], i as u64);
        assert_eq!(v[0]["complete"], true, "{f}");
    }
    // Another recording into the same directory is refused at its start,
    // not when its first trial would overwrite trial-000000.mcap.
    refused(
        &record,
        "holds 2 trial logs of an earlier recording (trial-000000.mcap, ...)",
    );
}

#[test]
fn a_recorder_killed_outright_leaves_a_file_that_recovers() {
    let dir = tmp("kill9");
    let r = robot("kill9");
    let file = dir.join("cut.mcap");
    let mut rec = start_recorder(&["record", "--robot", &r, "--out", file.to_str().unwrap()]);
    let out = handful(&[
        "bridge", "sim", "--robot", &r, "--trials", "3", "--rate", "max", "--count", "60",
        "--seed", "9",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    rec.wait_trial("trial recorded", 2);
    let rec = rec.0.take().unwrap();
    signal(rec.id(), 9);
    let _ = rec.wait_with_output();
    let fixed = dir.join("fixed.mcap");
    let v: serde_json::Value = serde_json::from_slice(
        &handful(&[
            "recover",
            file.to_str().unwrap(),
            fixed.to_str().unwrap(),
            "--json",
        ])
        .stdout,
    )
    .unwrap();
    assert_eq!(v["input_was_complete"], false);
    // Whole chunks survive: at least the first trial's messages.
    assert!(v["messages"].as_u64().unwrap() > 500, "{v}");
    let inspected = handful(&["inspect", fixed.to_str().unwrap(), "--json"]);
    let i: serde_json::Value = serde_json::from_slice(&inspected.stdout).unwrap();
    assert_eq!(i[0]["complete"], true);
    assert!(!i[0]["trials"].as_array().unwrap().is_empty());
}

#[test]
fn up_names_a_process_whose_ready_line_is_slow_to_come() {
    let dir = tmp("up-slow");
    let r = robot("upslow");
    let launch = dir.join("launch.toml");
    std::fs::write(
        &launch,
        r#"
[[process]]
name = "quiet"
args = ["echo", "hand/state"]
ready = "never said"

[[process]]
name = "bridge"
args = ["bridge", "sim", "--trials", "1", "--rate", "max"]
wait = true
"#,
    )
    .unwrap();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_handful"));
    cmd.args([
        "up",
        launch.to_str().unwrap(),
        "--robot",
        &r,
        "--no-multicast-scouting",
    ]);
    let mut up = start_ready(cmd, None);
    up.1.wait_line(&[r#"[up] waiting for quiet to log "never said" (at most 60 s)"#]);
    // Ctrl-C while it waits: the usual stop, the next process never started.
    let child = up.take();
    signal(child.id(), 2);
    let out = child.wait_with_output().unwrap();
    up.1.wait_end();
    let log = up.1.lines().join("");
    assert!(out.status.success(), "{:?}: {log}", out.status);
    assert!(!log.contains("[bridge]"), "{log}");
}

#[test]
fn up_runs_a_launch_file_and_reports_a_process_that_dies() {
    let dir = tmp("up");
    let r = robot("up");
    let file = dir.join("run.mcap");
    let launch = dir.join("launch.toml");
    std::fs::write(
        &launch,
        format!(
            r#"
[[process]]
name = "recorder"
args = ["record", "--out", "{}"]
ready = "recording"

[[process]]
name = "bridge"
args = ["bridge", "sim", "--trials", "2", "--rate", "max", "--count", "60"]
wait = true
"#,
            file.display()
        ),
    )
    .unwrap();
    let out = handful(&[
        "up",
        launch.to_str().unwrap(),
        "--robot",
        &r,
        "--no-multicast-scouting",
    ]);
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{log}");
    assert!(
        log.contains("[bridge]") && log.contains("[recorder]") && log.contains("[gateway]"),
        "{log}"
    );
    assert!(log.contains("[up] bridge finished"), "{log}");
    // The recorder was stopped cleanly: its file is complete.
    let v = handful(&["inspect", file.to_str().unwrap(), "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&v.stdout).unwrap();
    assert_eq!(v[0]["complete"], true);
    assert_eq!(v[0]["trials"].as_array().unwrap().len(), 2);

    // A process that dies: named, the others stopped, non-zero exit.
    std::fs::write(
        &launch,
        r#"
[[process]]
name = "bad-bridge"
args = ["bridge", "sim", "--hand-hz", "300"]
wait = true
"#,
    )
    .unwrap();
    let out = handful(&[
        "up",
        launch.to_str().unwrap(),
        "--robot",
        &r,
        "--no-multicast-scouting",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("process bad-bridge died"), "{err}");
    // The same with nobody reading its log any more (`2>&1 | head -1`):
    // the dying process still ends the run, non-zero, everything stopped.
    let mut up = Command::new(env!("CARGO_BIN_EXE_handful"))
        .args([
            "up",
            launch.to_str().unwrap(),
            "--robot",
            &r,
            "--no-multicast-scouting",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(up.stderr.take());
    let started = std::time::Instant::now();
    let status = loop {
        if let Some(s) = up.try_wait().unwrap() {
            break s;
        }
        if started.elapsed() > std::time::Duration::from_secs(60) {
            let _ = up.kill();
            panic!("up with its log pipe closed did not end");
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    assert_eq!(status.code(), Some(1), "{status:?}");
    // One that dies before it is ready (its output exists): the next is
    // never started.
    std::fs::write(
        &launch,
        format!(
            r#"
[[process]]
name = "late-recorder"
args = ["record", "--out", "{}"]
ready = "recording"

[[process]]
name = "bridge"
args = ["bridge", "sim", "--trials", "1", "--rate", "max"]
wait = true
"#,
            file.display()
        ),
    )
    .unwrap();
    let out = handful(&[
        "up",
        launch.to_str().unwrap(),
        "--robot",
        &r,
        "--no-multicast-scouting",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains("process late-recorder died"), "{err}");
    assert!(!err.contains("[bridge]"), "{err}");
    // A bad launch file is named with the problem.
    std::fs::write(&launch, "[[process]]\nname = \"x\"\nargz = []\n").unwrap();
    let out = handful(&["up", launch.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("launch.toml") && err.contains("argz"),
        "{err}"
    );
}
