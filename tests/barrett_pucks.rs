//! The Barrett bridge's reading of the hand as a process: `bridge sim
//! --barrett-pucks` reads the simulated hand through virtual pucks on an
//! in-process CAN bus (no vcan here) and publishes what the puck protocol
//! gives; its recording, read by the Python mcap reader, holds the sim
//! bridge's hand states to the encoders' and cells' resolution. The `hand`
//! commands refuse bad input before they touch a bus.

mod common;

use common::*;

/// Hand states and trial events of one robot's recording.
const READ: &str = include_str!("py/barrett_pucks_read.py");

fn record_run(host: &str, robot: &str, file: &std::path::Path, pucks: bool) {
    let rec = recorder_on(host, robot, file);
    let mut args = vec![
        "bridge", "sim", "--robot", robot, "--trials", "1", "--rate", "max", "--count", "30",
        "--seed", "11",
    ];
    if pucks {
        args.push("--barrett-pucks");
    }
    let mut bridge = start_ready(handful_on(host, &args), Some("bridge sim publishing"));
    let out = bridge.take().wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    rec.wait_trial("trial recorded", 0);
    finish(rec);
}

#[test]
fn the_hand_through_virtual_pucks_is_the_sim_hand_to_the_encoders_resolution() {
    let dir = tmp("barrett-pucks");
    let host = format!("bp{}", std::process::id());
    let (sim_robot, puck_robot) = (
        format!("bps{}", std::process::id()),
        format!("bpp{}", std::process::id()),
    );
    let (sim_file, puck_file) = (dir.join("sim.mcap"), dir.join("pucks.mcap"));
    record_run(&host, &sim_robot, &sim_file, false);
    record_run(&host, &puck_robot, &puck_file, true);
    let sim = python(READ, &[sim_file.to_str().unwrap()]);
    let via = python(READ, &[puck_file.to_str().unwrap()]);
    let (sh, vh) = (
        sim["hands"].as_array().unwrap(),
        via["hands"].as_array().unwrap(),
    );
    assert!(sh.len() > 200, "{} hand states", sh.len());
    assert_eq!(
        sh.len(),
        vh.len(),
        "every hand state read through the pucks"
    );
    // The trial itself does not change: the pucks only read the hand.
    // Sensor time starts at each run's wall clock: compare from there.
    let t0 = |v: &serde_json::Value| v["hands"][0][1].as_u64().unwrap();
    let (s0, v0) = (t0(&sim), t0(&via));
    let events = |v: &serde_json::Value, t0: u64| -> Vec<serde_json::Value> {
        let mut out = v["events"].as_array().unwrap().clone();
        for e in &mut out {
            e["stamp_ns"] = (e["stamp_ns"].as_u64().unwrap() - t0).into();
        }
        out
    };
    assert_eq!(events(&sim, s0), events(&via, v0));
    let f = |v: &serde_json::Value| v.as_f64().unwrap();
    let (mut touched, mut off_grid) = (0, 0);
    for (s, v) in sh.iter().zip(vh) {
        assert_eq!(s[0], v[0], "seq");
        assert_eq!(
            s[1].as_u64().unwrap() - s0,
            v[1].as_u64().unwrap() - v0,
            "stamp"
        );
        for (a, b) in s[2]
            .as_array()
            .unwrap()
            .iter()
            .zip(v[2].as_array().unwrap())
        {
            // One motor count is 1.3e-4 rad of the outer link.
            assert!((f(a) - f(b)).abs() < 2e-4, "joint {a} vs {b}");
        }
        for (a, b) in s[3]
            .as_array()
            .unwrap()
            .iter()
            .zip(v[3].as_array().unwrap())
        {
            assert!(
                (f(a) - f(b)).abs() <= 0.5 / 2000.0 + 1e-12,
                "strain {a} vs {b}"
            );
        }
        for (a, b) in s[4]
            .as_array()
            .unwrap()
            .iter()
            .zip(v[4].as_array().unwrap())
        {
            let (a, b) = (f(a), f(b));
            assert!(
                (a.min(4095.0 / 256.0) - b).abs() <= 0.5 / 256.0 + 1e-12,
                "cell {a} vs {b}"
            );
            touched += (a > 0.0) as usize;
            off_grid += ((b * 256.0).fract() != 0.0) as usize;
        }
    }
    assert!(touched > 0, "the trial touched nothing: a weak test");
    assert_eq!(
        off_grid, 0,
        "cells not on the 12-bit grid: not read through the pucks"
    );
}

#[test]
fn hand_commands_refuse_bad_input_before_the_bus() {
    refused(
        &[
            "hand",
            "preshape",
            "--spread",
            "40",
            "--fingers",
            "60,150,60",
        ],
        "f2_inner",
    );
    refused(
        &[
            "hand",
            "preshape",
            "--spread",
            "200",
            "--fingers",
            "60,60,60",
        ],
        "spread",
    );
    refused(
        &["hand", "preshape", "--spread", "40", "--fingers", "60,60"],
        "expected 3",
    );
    refused(
        &["hand", "close", "--only", "1,4"],
        "--only: \"4\" is not a finger",
    );
    // No CAN here: the error says how to bring an interface up.
    refused(
        &["hand", "tare", "--can", "nocan3"],
        "ip link set nocan3 up type can bitrate 1000000",
    );
    refused(
        &["hand", "open", "--can", "nocan3"],
        "ip link set nocan3 up type can bitrate 1000000",
    );
}
