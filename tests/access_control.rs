//! Zenoh with mutual TLS and an access-control list (docs/security.md), as
//! a lab would run it: certificates made by scripts/lab-certs.sh, the lab
//! gateway as the router with config/zenoh/lab-router.json5, the robot's
//! processes and the lab's as clients with their own certificates. Only
//! the robot's identity may publish hand/state and arm/state: a lab member
//! putting hand states (also on a wildcard key) is ignored, while its label
//! is stored; a peer without a certificate, or with a "robot" certificate
//! from another CA, is refused at connect.

mod common;
use common::*;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn config(name: &str) -> String {
    repo()
        .join("config/zenoh")
        .join(name)
        .to_str()
        .unwrap()
        .to_string()
}

fn certs(dir: &Path, names: &str, ids: &[&str]) {
    let out = Command::new("bash")
        .arg(repo().join("scripts/lab-certs.sh"))
        .arg(dir)
        .arg(names)
        .args(ids)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `handful args` on `host`, working in `dir` (where certs/ is).
fn at(dir: &Path, host: &str, args: &[&str]) -> Command {
    let mut c = handful_on(host, args);
    c.current_dir(dir);
    c
}

/// What peers of the Python eclipse-zenoh client manage: open a session
/// with the lab client configuration plus overrides, and as the lab member
/// put hand states on the robot's key and on a wildcard.
const PEER: &str = include_str!("py/access_control_peer.py");

/// Hand-state seqs and the messages per topic of a recording.
const READ: &str = include_str!("py/access_control_read.py");

fn peer(
    dir: &Path,
    endpoint: &str,
    robot: &str,
    overrides: serde_json::Value,
) -> serde_json::Value {
    let out = Command::new("python3")
        .current_dir(dir)
        .args([
            "-c",
            PEER,
            &config("lab-client.json5"),
            endpoint,
            robot,
            &overrides.to_string(),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn refs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

#[test]
fn only_the_robot_identity_publishes_sensor_topics_over_mutual_tls() {
    let dir = tmp("acl");
    certs(
        &dir.join("certs"),
        "IP:127.0.0.1,DNS:localhost",
        &["robot", "lab"],
    );
    // Someone else's CA, with a certificate that claims to be the robot.
    certs(&dir.join("rogue"), "IP:127.0.0.1", &["robot"]);
    let pid = std::process::id();
    let robot = format!("acl{pid}");
    let (lab, robot_pc) = (format!("acl-lab-{pid}"), format!("acl-robot-{pid}"));
    let endpoint = format!("tls/127.0.0.1:{}", free_port());
    let (router_cfg, lab_cfg, robot_cfg) = (
        config("lab-router.json5"),
        config("lab-client.json5"),
        config("robot-client.json5"),
    );
    let lab_args = |cmd: &[&str]| -> Vec<String> {
        let mut v: Vec<String> = cmd.iter().map(|s| s.to_string()).collect();
        v.extend(["--robot", &robot, "-e", &endpoint, "-c", &lab_cfg].map(String::from));
        v
    };

    let router = start_ready(
        at(
            &dir,
            &lab,
            &[
                "gateway",
                "--robot",
                &robot,
                "-m",
                "router",
                "-l",
                &endpoint,
                "-c",
                &router_cfg,
                "--json",
            ],
        ),
        Some("gateway up"),
    );
    let file = dir.join("lab.mcap");
    let rec_args = lab_args(&["record", "--out", file.to_str().unwrap(), "--json"]);
    let rec = start_ready(at(&dir, &lab, &refs(&rec_args)), Some("recording"));
    let robot_gw = start_ready(
        at(
            &dir,
            &robot_pc,
            &[
                "gateway", "--robot", &robot, "-e", &endpoint, "-c", &robot_cfg, "--json",
            ],
        ),
        Some("gateway up"),
    );
    // The recorder's subscription has reached the robot's gateway.
    let start = Instant::now();
    loop {
        let ps = lab_args(&["ps", "--timeout", "0.5", "--window", "0.1", "--json"]);
        let out = at(&dir, &lab, &refs(&ps)).output().unwrap();
        let live: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap_or_default();
        let roles: Vec<&str> = live.iter().filter_map(|p| p["role"].as_str()).collect();
        if roles.iter().filter(|r| **r == "gateway").count() == 2 && roles.contains(&"recorder") {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "waiting for both gateways and the recorder, have {roles:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        std::thread::sleep(Duration::from_millis(200));
    }

    // Refused at connect: no certificate, and a robot certificate the lab
    // CA did not sign.
    let no_cert = peer(
        &dir,
        &endpoint,
        &robot,
        serde_json::json!({"transport/link/tls/enable_mtls": false}),
    );
    assert_eq!(no_cert["opened"], false, "{no_cert}");
    let rogue = peer(
        &dir,
        &endpoint,
        &robot,
        serde_json::json!({
            "transport/link/tls/connect_certificate": "rogue/robot.pem",
            "transport/link/tls/connect_private_key": "rogue/robot-key.pem",
        }),
    );
    assert_eq!(rogue["opened"], false, "{rogue}");

    let bridge = at(
        &dir,
        &robot_pc,
        &[
            "bridge", "sim", "--robot", &robot, "--trials", "1", "--rate", "realtime", "--count",
            "30", "-e", &endpoint, "-c", &robot_cfg,
        ],
    )
    .stdout(std::process::Stdio::piped())
    .stderr(std::process::Stdio::piped())
    .spawn()
    .unwrap();
    // Meanwhile a lab member, authenticated, puts hand states: ignored.
    let member = peer(&dir, &endpoint, &robot, serde_json::json!({}));
    assert_eq!(member["opened"], true, "{member}");
    let bridge = bridge.wait_with_output().unwrap();
    assert!(
        bridge.status.success(),
        "{}",
        String::from_utf8_lossy(&bridge.stderr)
    );
    let published: serde_json::Value = serde_json::from_slice(&bridge.stdout).unwrap();
    // The lab member's operator label is a topic it may publish.
    let label = lab_args(&["label", "--trial", "0", "--count", "2"]);
    let out = at(&dir, &lab, &refs(&label)).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    rec.wait_line(&["trial recorded", "trial=0", "label=Some(2)"]);
    let report = finish(rec);
    finish(robot_gw);
    finish(router);

    let v = python(READ, &[file.to_str().unwrap()]);
    let seqs: Vec<u64> = v["seqs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_u64().unwrap())
        .collect();
    assert!(seqs.len() > 200, "{} hand states", seqs.len());
    assert!(
        seqs.iter().all(|s| *s < 900000),
        "a lab member's hand state was recorded"
    );
    assert!(
        seqs.windows(2).all(|w| w[1] == w[0] + 1),
        "hand states lost"
    );
    // Everything the robot published, once, and the label.
    assert_eq!(
        report["messages"].as_u64().unwrap(),
        published["messages"].as_u64().unwrap() + 1,
        "{report} vs {published}"
    );
    let inspected = ok_json(&["inspect", file.to_str().unwrap(), "--json"]);
    assert_eq!(inspected[0]["trials"][0]["label"], 2, "{inspected}");
}
