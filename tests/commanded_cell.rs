//! The sim bridge as a commanded cell (`--pucks-listen`, `--script-listen`,
//! `--rtde-listen`): its arm driven by plain URScript written to the
//! script port and read back with ur_rtde (a client no one here wrote),
//! its hand driven by `handful hand --can ADDR` and read through the
//! virtual pucks on the socket; the physics answers at real time.

mod common;

use std::time::{Duration, Instant};

use common::*;
use handful_bridge::barrett::hand::{PuckHost, Scales};
use handful_bridge::barrett::tcp::open_bus;
use handful_core::hand::{joint, FingerDrive};

const ARM: &str = include_str!("py/commanded_cell_arm.py");

/// Reads the hand through the pucks until its joints stop changing.
fn hand_at_rest(addr: &str) -> [f64; 7] {
    let mut host = PuckHost::connect(
        open_bus(addr).unwrap(),
        Scales::default(),
        FingerDrive::default(),
    )
    .unwrap();
    let t = Instant::now();
    let mut last = host.read().unwrap().joints;
    let mut same = 0;
    while t.elapsed() < Duration::from_secs(20) && same < 10 {
        std::thread::sleep(Duration::from_millis(50));
        let now = host.read().unwrap().joints;
        let moved = (0..7).map(|k| (now[k] - last[k]).abs()).fold(0.0, f64::max);
        same = if moved < 1e-4 { same + 1 } else { 0 };
        last = now;
    }
    last
}

fn hand(addr: &str, args: &[&str]) {
    let mut all = vec!["hand", "--can", addr];
    all.extend_from_slice(args);
    let out = handful(&all);
    assert!(
        out.status.success(),
        "handful {all:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn urscript_and_puck_commands_move_the_simulated_cell() {
    let cell = CommandedCell::up("cell", &["--count", "60"]);
    let (pucks, bridge) = (cell.pucks.clone(), cell.guard);

    // The arm: up 15 cm by movel, a refused line, a descent braked by stopl.
    let v = python(ARM, &["up"]);
    let z = |k: &str| v[k][2].as_f64().unwrap();
    assert!((z("at") - z("target")).abs() < 1e-4, "{v}");
    // The target as sent (6 decimals); the rotation vector of a hand
    // facing down is (0, +-pi, 0), either sign the same rotation.
    for i in 0..6 {
        let (a, b) = (
            v["at"][i].as_f64().unwrap(),
            v["target"][i].as_f64().unwrap(),
        );
        let (a, b) = if i >= 3 { (a.abs(), b.abs()) } else { (a, b) };
        assert!((a - b).abs() < 1e-4, "pose element {i}: {v}");
    }
    // 0.15 m at 0.25 m/s, accelerating at 1.2 m/s^2: 0.81 s of motion.
    assert!(v["took"].as_f64().unwrap() > 0.7, "{v}");
    assert_eq!(
        v["after_refused"], v["at"],
        "a refused program moved the arm: {v}"
    );
    // The bridge names what it refused.
    bridge.wait_line(&["set_digital_out", "not accepted by the virtual controller"]);
    let stopped = z("stopped");
    assert!(
        stopped < z("at") - 0.02 && stopped > z("down") + 0.02,
        "stopl left the TCP at z = {stopped}: {v}"
    );

    // The hand, clear of the bin: close until the fingers stall (in free
    // air each at its stops), open, pre-shape.
    hand(&pucks, &["close"]);
    let closed = hand_at_rest(&pucks);
    for k in [1, 3, 5] {
        assert!(closed[k] > 2.3, "inner link {k} closed to {closed:?}");
    }
    hand(&pucks, &["open"]);
    let open = hand_at_rest(&pucks);
    for k in 1..7 {
        assert!(open[k] < 0.02, "link {k} opened to {open:?}");
    }
    hand(
        &pucks,
        &["preshape", "--spread", "30", "--fingers", "20,40,60"],
    );
    let pre = hand_at_rest(&pucks);
    assert!(
        (pre[joint::SPREAD].to_degrees() - 30.0).abs() < 0.1,
        "{pre:?}"
    );
    for (k, want) in [(1, 20.0), (3, 40.0), (5, 60.0)] {
        assert!(
            (pre[k].to_degrees() - want).abs() < 0.5,
            "link {k}: {pre:?}"
        );
    }

    // Back up to where the movel ended, by a def block of one movej (in
    // free air: lower down, the pre-shaped fingers would meet the bin).
    let q_at = serde_json::to_string(&v["q_at"]).unwrap();
    let back = python(ARM, &["back", &q_at]);
    for i in 0..6 {
        let (a, b) = (
            back["q"][i].as_f64().unwrap(),
            v["q_at"][i].as_f64().unwrap(),
        );
        assert!((a - b).abs() < 1e-6, "joint {i}: {back}");
    }

    let out = finish_output(bridge);
    assert!(out.status.success(), "{out:?}");
}

#[test]
fn a_commanded_cell_needs_its_arms_interfaces() {
    let refused = |extra: &[&str], want: &str| {
        let mut args = vec![
            "bridge",
            "sim",
            "--pucks-listen",
            "127.0.0.1:0",
            "--rtde-listen",
            "127.0.0.1:0",
        ];
        args.extend_from_slice(extra);
        let out = handful(&args);
        assert!(!out.status.success(), "{args:?} was taken");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(want), "{args:?}: {err}");
    };
    refused(&[], "--script-listen");
    refused(
        &["--script-listen", "127.0.0.1:0", "--trials", "3"],
        "--trials",
    );
}
