//! `handful export --format ros2bag`: a trial log with every kind of our
//! messages (a simulated trial, re-estimated so that it carries estimates)
//! as a rosbag2 bag, read by the ROS 2 readers a lab has without ROS 2:
//! `rosbags` (its rosbag2 reader and CDR deserialiser, the standard types
//! by its own ROS 2 Jazzy definitions) and `mcap-ros2-support` (decoding
//! from the bag's schemas), every value compared with the log.

mod common;

use common::*;

const CHECK: &str = include_str!("py/ros2bag_check.py");

#[test]
fn a_trial_log_becomes_a_bag_that_ros2_readers_decode_value_for_value() {
    let dir = tmp("ros2bag");
    let log = dir.join("trial.mcap");
    let (log_s, dir_s) = (log.to_str().unwrap(), dir.to_str().unwrap());
    let sim = handful(&["sim", "trial", "--seed", "3", "--record", log_s]);
    assert!(
        sim.status.success(),
        "{}",
        String::from_utf8_lossy(&sim.stderr)
    );
    let model = format!("{}/models/ball", env!("CARGO_MANIFEST_DIR"));
    let re = dir.join("re");
    let out = handful(&[
        "reestimate",
        "--model",
        &model,
        log_s,
        "--out",
        re.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let copy = re.join("trial.mcap");
    let bags = dir.join("bags");
    let report = ok_json(&[
        "export",
        "--format",
        "ros2bag",
        "--data",
        copy.to_str().unwrap(),
        "--out",
        bags.to_str().unwrap(),
        "--json",
    ]);
    let b = &report[0];
    assert_eq!(b["problems"].as_array().unwrap().len(), 0, "{b}");
    let bag = bags.join("trial");
    assert!(bag.join("metadata.yaml").is_file() && bag.join("trial_0.mcap").is_file());

    let v = python(CHECK, &[bag.to_str().unwrap(), copy.to_str().unwrap()]);
    assert_eq!(v["profile"], "ros2", "{v}");
    assert_eq!(v["problems"].as_array().unwrap().len(), 0, "{v}");
    let counts = v["counts"].as_object().unwrap();
    let ours = &v["ours"];
    let hands = ours["sim/hand/state"].as_u64().unwrap();
    let arms = ours["sim/arm/state"].as_u64().unwrap();
    let events = ours["sim/trial/event"].as_u64().unwrap();
    let estimates = ours["sim/estimate/count"].as_u64().unwrap();
    assert!(
        hands > 100 && arms > 100 && events >= 6 && estimates > 100,
        "{v}"
    );
    let want = [
        ("hand/joint_states", hands),
        ("hand/f1/strain", hands),
        ("hand/f2/strain", hands),
        ("hand/f3/strain", hands),
        ("hand/tactile", hands),
        ("arm/joint_states", arms),
        ("arm/wrench", arms),
        ("trial/event", events),
        ("estimate/count", estimates),
    ];
    assert_eq!(counts.len(), want.len(), "{v}");
    for (topic, n) in want {
        let c = &counts[&format!("/handful/sim/{topic}")];
        assert_eq!(c["rosbags"], n, "{topic}: {v}");
        assert_eq!(c["mcap_ros2"], n, "{topic}: {v}");
        assert_eq!(b["topics"][&format!("/handful/sim/{topic}")]["messages"], n);
    }
    // The scene has no ROS 2 type: left out, and counted.
    assert_eq!(b["left_out"], ours["sim/sim/scene"], "{b}");
    assert_eq!(b["messages"], want.iter().map(|w| w.1).sum::<u64>());

    // Bad input: a bag is never written over, a file that is not a trial
    // log is named and leaves no bag, an unknown format is named, and the
    // CSV still needs its object kind.
    let (copy_s, bags_s) = (copy.to_str().unwrap(), bags.to_str().unwrap());
    let again = [
        "export", "--format", "ros2bag", "--data", copy_s, "--out", bags_s,
    ];
    refused(&again, "exists");
    let bad = dir.join("notes.mcap");
    std::fs::write(&bad, "not a log").unwrap();
    let other = dir.join("other");
    refused(
        &[
            "export",
            "--format",
            "ros2bag",
            "--data",
            bad.to_str().unwrap(),
            "--out",
            other.to_str().unwrap(),
        ],
        "notes.mcap: not an MCAP file",
    );
    assert!(!other.join("notes").exists(), "a half bag was left");
    refused(
        &[
            "export", "--format", "rosbag1", "--data", copy_s, "--out", dir_s,
        ],
        "invalid value 'rosbag1'",
    );
    refused(
        &[
            "export",
            "--data",
            copy_s,
            "--out",
            dir.join("t.csv").to_str().unwrap(),
        ],
        "--format csv needs --objects",
    );
}
