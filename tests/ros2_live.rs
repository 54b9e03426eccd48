//! `handful ros2`: the hand and arm of a sim bridge, and the live
//! estimator's estimates, mirrored onto Zenoh as rmw_zenoh publishes a
//! ROS 2 node's topics, seen by an eclipse-zenoh Python session with its
//! default configuration: the node's and publishers' liveliness tokens
//! (gone when the mirror stops), each key's type hash as rosbags computes
//! it for ROS 2 Jazzy, every sample's CDR decoded by rosbags, the
//! attachment by Zenoh's deserialiser. Domains ROS 2 does not take are
//! refused by value.

mod common;
use common::{finish, free_port, refused, start_on, Log};

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

const CHECK: &str = include_str!("py/ros2_live_check.py");

#[test]
fn a_ros_2_session_sees_the_node_its_topics_and_every_message() {
    let id = std::process::id();
    let (host, robot) = (format!("rl{id}"), format!("rl-{id}"));
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mirror = start_on(
        &host,
        &[
            "ros2",
            "--robot",
            &robot,
            "--ros-domain",
            "17",
            "-l",
            &endpoint,
            "--no-multicast-scouting",
            "--json",
        ],
        "mirroring",
    );
    let ball = format!("{}/models/ball", env!("CARGO_MANIFEST_DIR"));
    let estimator = start_on(
        &host,
        &["estimator", "--robot", &robot, "--model", &ball, "--json"],
        "estimating",
    );
    let msgs = format!("{}/ros2/handful_msgs/msg", env!("CARGO_MANIFEST_DIR"));
    let mut py = Command::new("python3")
        .args(["-c", CHECK, &endpoint, "17", &robot, &msgs])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3 (scripts/test installs eclipse-zenoh and rosbags)");
    let py_err = Log::of(py.stderr.take().unwrap());
    let mut py_out = BufReader::new(py.stdout.take().unwrap());
    let mut line = String::new();
    py_out.read_line(&mut line).unwrap();
    assert_eq!(line.trim(), "subscribed", "{:?}", py_err.lines());

    // One trial at real time: what a mirror of a running robot sees.
    let out = common::handful_on(
        &host,
        &[
            "bridge", "sim", "--robot", &robot, "--trials", "1", "--count", "20", "--seed", "5",
        ],
    )
    .output()
    .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The trial's decision, and the estimates before it, have been made.
    estimator.wait_trial("decision published", 0);
    let estimates = finish(estimator);
    let hand_states = estimates["hand_states"].as_u64().unwrap();
    let report = finish(mirror);

    // Stdin closed: the checker waits for the tokens to go, and reports.
    drop(py.stdin.take());
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut py_out, &mut rest).unwrap();
    let status = py.wait().unwrap();
    assert!(status.success(), "{:?}", py_err.lines());
    let seen: serde_json::Value = serde_json::from_str(&rest).unwrap();
    assert_eq!(seen["errors"], serde_json::json!([]), "{seen}");

    // The graph: one node in the robot's namespace, nine publishers.
    let token = robot.replace('-', "_");
    assert_eq!(
        seen["nodes"],
        serde_json::json!([{"namespace": format!("/handful/{token}"), "name": "handful_ros2"}])
    );
    let pubs = seen["publishers"].as_object().unwrap();
    let ns = format!("/handful/{token}");
    let want = [
        ("hand/joint_states", "sensor_msgs/msg/JointState"),
        ("hand/f1/strain", "geometry_msgs/msg/WrenchStamped"),
        ("hand/f2/strain", "geometry_msgs/msg/WrenchStamped"),
        ("hand/f3/strain", "geometry_msgs/msg/WrenchStamped"),
        ("hand/tactile", "sensor_msgs/msg/Image"),
        ("arm/joint_states", "sensor_msgs/msg/JointState"),
        ("arm/wrench", "geometry_msgs/msg/WrenchStamped"),
        ("trial/event", "handful_msgs/msg/TrialEvent"),
        ("estimate/count", "handful_msgs/msg/CountEstimate"),
    ];
    assert_eq!(pubs.len(), want.len(), "{pubs:?}");
    for (rel, ty) in want {
        let p = &pubs[&format!("{ns}/{rel}")];
        assert_eq!(p["type"], ty, "{rel}");
        assert_eq!(p["qos"], "::,10:,:,:,,", "{rel}");
    }
    // Every token went when the mirror stopped.
    assert_eq!(seen["tokens"], 10);
    assert_eq!(seen["deleted"], 10);

    // Everything the mirror published arrived, and nothing else.
    let counts = seen["counts"].as_object().unwrap();
    for t in report["topics"].as_array().unwrap() {
        let topic = t["topic"].as_str().unwrap();
        let n = t["published"].as_u64().unwrap();
        assert!(n > 0, "{topic}: nothing published");
        assert_eq!(counts[topic].as_u64(), Some(n), "{topic}");
    }
    assert_eq!(report["domain"], 17);
    let hands = counts[&format!("{ns}/hand/joint_states")].as_u64().unwrap();
    assert!(
        hands > 250,
        "a trial is seconds of 250 Hz hand states: {hands}"
    );
    for f in 1..=3 {
        assert_eq!(
            counts[&format!("{ns}/hand/f{f}/strain")].as_u64(),
            Some(hands)
        );
    }
    assert_eq!(counts[&format!("{ns}/hand/tactile")].as_u64(), Some(hands));
    // The estimator, a reader of the same bus, saw as many hand states.
    assert_eq!(hands, hand_states);
    assert_eq!(
        counts[&format!("{ns}/estimate/count")],
        estimates["estimates"],
        "every estimate of the estimator: {estimates}"
    );
    assert_eq!(seen["distinct_gids"], true);
    assert_eq!(seen["unordered"], serde_json::json!([]));

    let v = &seen["values"];
    assert_eq!(
        v["hand_names"],
        serde_json::json!([
            "spread", "f1_inner", "f1_outer", "f2_inner", "f2_outer", "f3_inner", "f3_outer"
        ])
    );
    assert_eq!(v["arm_names"][0], "shoulder_pan_joint");
    assert_eq!(v["tactile"], serde_json::json!([4, 24, "32FC1", 384, 96]));
    assert_eq!(
        v["strain_frames"],
        serde_json::json!([
            "hand/f1/outer",
            "hand/f2/outer",
            "hand/f3/outer",
            "ur5e/flange"
        ])
    );
    assert_eq!(v["nonfinite"], 0);
    let phases: Vec<&str> = v["phases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_str().unwrap())
        .collect();
    assert_eq!(phases.first(), Some(&"start"), "{phases:?}");
    assert_eq!(phases.last(), Some(&"end"), "{phases:?}");
    assert_eq!(v["labels"].as_array().unwrap().len(), 1);
    // The trial's decision: one estimate per method, marked.
    assert_eq!(estimates["decisions"], 1, "{estimates}");
    assert!(v["decisions"].as_u64().unwrap() >= 1, "{v}");
}

#[test]
fn domains_ros_2_does_not_take_are_refused_by_value() {
    refused(
        &["ros2", "--ros-domain", "233"],
        "ROS domain ID 233 is out of range",
    );
    let out = Command::new(env!("CARGO_BIN_EXE_handful"))
        .args(["ros2"])
        .env("ROS_DOMAIN_ID", "lab")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("\"lab\" is not a number"), "{err}");
}
