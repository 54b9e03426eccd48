//! The UR5e over RTDE end to end: the SDU `ur_rtde` Python client (PyPI
//! ur-rtde 1.6.5, RTDEReceiveInterface built with the host alone, so with
//! its whole default recipe) reads the virtual controller of a sim bridge;
//! `handful bridge ur` against it publishes the sim's arm states; both
//! recordings read by the Python mcap reader.

mod common;

use common::*;

/// The last arm state of a recording, and what ur_rtde reads from the
/// controller that stays on after the trials (port 30004: the client takes
/// a host name only).
const READ_BACK: &str = include_str!("py/ur_rtde_read_back.py");

/// Arm states of one robot's channel.
const ARMS: &str = include_str!("py/ur_rtde_arms.py");

#[test]
fn ur_rtde_reads_the_simulated_arm_from_the_virtual_controller() {
    let dir = tmp("ur-rtde");
    let host = format!("ur{}", std::process::id());
    let robot = format!("ur{}", std::process::id());
    let file = dir.join("sim.mcap");
    let rec = start_ready(
        handful_on(
            &host,
            &[
                "record",
                "--robot",
                &robot,
                "--out",
                file.to_str().unwrap(),
                "--json",
            ],
        ),
        Some("recording"),
    );
    let bridge = start_ready(
        handful_on(
            &host,
            &[
                "bridge",
                "sim",
                "--robot",
                &robot,
                "--trials",
                "1",
                "--rate",
                "max",
                "--count",
                "30",
                "--rtde-listen",
                "127.0.0.1:30004",
            ],
        ),
        Some("trials done; serving RTDE until stopped"),
    );
    // The last state is recorded before the recorder is stopped.
    rec.wait_trial("trial recorded", 0);
    finish(rec);
    let v = python(READ_BACK, &[file.to_str().unwrap(), &robot]);
    let r = &v["read"];
    assert_eq!(r["isConnected"], true, "{v}");
    let last = &v["last"];
    assert!(last.is_object(), "no arm state recorded: {v}");
    // Bit for bit: RTDE carries the doubles as they are.
    assert_eq!(r["getActualQ"], last["q"], "{v}");
    assert_eq!(r["getActualQd"], last["qd"], "{v}");
    assert_eq!(r["getActualTCPPose"], last["tcp_pose"], "{v}");
    assert_eq!(r["getActualTCPForce"], last["wrench"], "{v}");
    assert_eq!(r["getTargetQ"], last["q"], "{v}");
    assert_eq!(r["getTargetTCPPose"], last["tcp_pose"], "{v}");
    assert!(r["getTimestamp"].as_f64().unwrap() >= 0.0);
    // What a running, normal arm reports.
    assert_eq!(r["getRobotMode"], 7, "{v}");
    assert_eq!(r["getSafetyMode"], 1, "{v}");
    assert_eq!(r["getRuntimeState"], 2, "{v}");
    assert_eq!(r["getRobotStatus"], 3, "{v}");
    assert_eq!(r["getSafetyStatusBits"], 1, "{v}");
    assert_eq!(r["isProtectiveStopped"], false, "{v}");
    assert_eq!(r["isEmergencyStopped"], false, "{v}");
    assert_eq!(
        r["getJointMode"],
        serde_json::json!([253, 253, 253, 253, 253, 253]),
        "{v}"
    );
    assert_eq!(
        r["getJointTemperatures"],
        serde_json::json!([30.0, 30.0, 30.0, 30.0, 30.0, 30.0]),
        "{v}"
    );
    assert_eq!(r["getActualMainVoltage"], 48.0, "{v}");
    assert_eq!(r["getOutputIntRegister12"], 0, "{v}");
    assert_eq!(r["getOutputDoubleRegister19"], 0.0, "{v}");
    // The hand as the payload: its mass as the simulator builds it.
    let model = handful_bridge::sim::trial::Simulator::new(Default::default()).controller_model();
    assert_eq!(r["getPayload"], model.payload.mass, "{v}");
    // The motors hold the arm and hand: currents are the torques through
    // the documented constants; the shoulder's is the largest.
    let moment: Vec<f64> = serde_json::from_value(r["getTargetMoment"].clone()).unwrap();
    let current: Vec<f64> = serde_json::from_value(r["getActualCurrent"].clone()).unwrap();
    for i in 0..6 {
        let k = handful_bridge::ur::outputs::constants::TORQUE_PER_AMP[i];
        assert!((current[i] * k - moment[i]).abs() < 1e-9, "{v}");
    }
    assert!(moment[1].abs() > 10.0, "{v}");
    // The arm is still after the trial: the accelerometer reads g.
    let acc: Vec<f64> = serde_json::from_value(r["getActualToolAccelerometer"].clone()).unwrap();
    let g = acc.iter().map(|a| a * a).sum::<f64>().sqrt();
    assert!((g - 9.81).abs() < 0.5, "{v}");
    let out = finish_output(bridge);
    assert!(out.status.success());
}

/// How long each RTDE session goes on once it runs: the test is about the
/// arm states of both sessions (about 1,000 each at 500 Hz), a duration it
/// measures, not a stand-in for a condition.
const SESSION: std::time::Duration = std::time::Duration::from_secs(2);

#[test]
fn bridge_ur_publishes_the_arm_states_the_sim_bridge_serves() {
    let dir = tmp("bridge-ur");
    let host = format!("bu{}", std::process::id());
    let sim_robot = format!("bus{}", std::process::id());
    let ur_robot = format!("buu{}", std::process::id());
    let port = free_port().to_string();
    let listen = format!("127.0.0.1:{port}");
    let sim_file = dir.join("sim.mcap");
    let ur_file = dir.join("ur.mcap");
    let rec_sim = start_ready(
        handful_on(
            &host,
            &[
                "record",
                "--robot",
                &sim_robot,
                "--out",
                sim_file.to_str().unwrap(),
                "--json",
            ],
        ),
        Some("recording"),
    );
    let rec_ur = start_ready(
        handful_on(
            &host,
            &[
                "record",
                "--robot",
                &ur_robot,
                "--out",
                ur_file.to_str().unwrap(),
                "--json",
            ],
        ),
        Some("recording"),
    );
    let sim_args = [
        "bridge",
        "sim",
        "--robot",
        &sim_robot,
        "--trials",
        "1",
        "--rate",
        "realtime",
        "--count",
        "30",
        "--rtde-listen",
        &listen,
    ];
    let sim = start_ready(
        handful_on(&host, &sim_args),
        Some("virtual UR controller serving RTDE"),
    );
    let ur = start_ready(
        handful_on(
            &host,
            &[
                "bridge",
                "ur",
                "--robot",
                &ur_robot,
                "--host",
                "127.0.0.1",
                "--port",
                &port,
                "--json",
            ],
        ),
        Some("bridge ur publishing"),
    );
    // Until the sim's trial is over; then the controller goes down and
    // comes back: the ur bridge reconnects.
    sim.wait_line(&["trials done; serving RTDE until stopped"]);
    std::thread::sleep(SESSION);
    let first = finish_output(sim);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    ur.wait_line(&["RTDE link:", "reconnecting"]);
    // The sim bridge back into the recorder that holds its trial 0: it
    // goes on with trial 1 (--trials counts ids with --resume).
    let mut again = sim_args.to_vec();
    again[5] = "2";
    again.push("--resume");
    let sim2 = start_ready(
        handful_on(&host, &again),
        Some("virtual UR controller serving RTDE"),
    );
    // Its next session.
    ur.wait_line(&["bridge ur publishing"]);
    std::thread::sleep(SESSION);
    let report = finish(ur);
    let _ = finish_output(sim2);
    finish(rec_sim);
    finish(rec_ur);
    assert!(report["sessions"].as_u64().unwrap() >= 2, "{report}");
    assert!(report["reconnects"].as_u64().unwrap() >= 1, "{report}");
    assert_eq!(report["controller_version"], "5.11.0.108000");

    let sim_arms = python(ARMS, &[sim_file.to_str().unwrap(), &sim_robot]);
    let ur_arms = python(ARMS, &[ur_file.to_str().unwrap(), &ur_robot]);
    let sim_arms = sim_arms.as_array().unwrap();
    let ur_arms = ur_arms.as_array().unwrap();
    assert!(
        ur_arms.len() > 500,
        "{} arm states through RTDE",
        ur_arms.len()
    );
    // Every arm state the ur bridge published is one the sim published
    // (sampled at the controller's rate), values bit for bit.
    let known: std::collections::HashSet<String> = sim_arms
        .iter()
        .map(|a| serde_json::to_string(&a.as_array().unwrap()[..4]).unwrap())
        .collect();
    for a in ur_arms {
        let key = serde_json::to_string(&a.as_array().unwrap()[..4]).unwrap();
        assert!(
            known.contains(&key),
            "an arm state the sim never published: {key}"
        );
    }
    // Its own sequence, counting up across the reconnect.
    let seqs: Vec<u64> = ur_arms.iter().map(|a| a[4].as_u64().unwrap()).collect();
    assert!(seqs.windows(2).all(|w| w[1] == w[0] + 1));
}

#[test]
fn bridge_ur_and_rtde_listen_refuse_bad_flags() {
    // The Barrett bridge too: no CAN here, so the error says how to bring
    // an interface up.
    refused(
        &["bridge", "barrett", "--can", "nocan0"],
        "ip link set nocan0 up type can bitrate 1000000",
    );
    refused(
        &["bridge", "barrett", "--can", "can0", "--hz", "0"],
        "--hz 0",
    );
    refused(
        &["bridge", "ur", "--host", "127.0.0.1", "--hz", "900"],
        "--hz 900",
    );
    refused(
        &["bridge", "sim", "--rtde-listen", "not-an-address"],
        "--rtde-listen not-an-address",
    );
}
