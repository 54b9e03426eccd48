//! The trial-log format: what goes in comes out, and damaged files give
//! their readable part and a problem, never a panic.

use std::io::Cursor;

use handful_bridge::sim::*;
use handful_core::msg::{AnyMessage, LabelSource, TrialPhase};
use handful_core::sink::{CollectSink, MessageSink};
use handful_recorder::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Runs one simulated trial into both a trial log and a collector.
fn trial_log(compression: Compression) -> (Vec<u8>, CollectSink, u32) {
    let cfg = SimConfig::default().with_pile(handful_core::msg::ObjectKind::Ball, 60);
    let (_, pile) = SimWorld::drop_pile(cfg.bin, cfg.pile, cfg.physics, 3).unwrap();
    let sim = Simulator::new(cfg.clone());
    let plan = GraspPlan {
        spread: 0.7,
        fingers: [1.0; 3],
        x: cfg.bin.origin[0],
        y: cfg.bin.origin[1],
        yaw: 0.0,
        depth: None,
    };
    struct Both<'a, W: std::io::Write + std::io::Seek>(
        &'a mut TrialLogWriter<W>,
        &'a mut CollectSink,
    );
    impl<W: std::io::Write + std::io::Seek> MessageSink for Both<'_, W> {
        fn hand_state(&mut self, m: &handful_core::msg::HandState) {
            self.0.hand_state(m);
            self.1.hand_state(m);
        }
        fn arm_state(&mut self, m: &handful_core::msg::ArmState) {
            self.0.arm_state(m);
            self.1.arm_state(m);
        }
        fn trial_event(&mut self, m: &handful_core::msg::TrialEvent) {
            self.0.trial_event(m);
            self.1.trial_event(m);
        }
        fn scene_state(&mut self, m: &handful_core::msg::SceneState) {
            self.0.scene_state(m);
            self.1.scene_state(m);
        }
    }
    let session = SessionInfo::new("lab1".parse().unwrap(), "bh8-real", Some(3));
    let mut buf = Cursor::new(Vec::new());
    let mut w = TrialLogWriter::new(&mut buf, session, compression).unwrap();
    let mut c = CollectSink::default();
    let out = sim
        .run_trial(
            &pile,
            &plan,
            &SensorProfile::bh8_real(),
            TrialStart::new(9, 3, 5_000),
            &mut Both(&mut w, &mut c),
        )
        .unwrap();
    let stats = w.finish().unwrap();
    assert_eq!(stats.trials, 1);
    (buf.into_inner(), c, out.label)
}

fn read_all(bytes: &[u8]) -> (LogScan, Vec<Record>) {
    let mut recs = Vec::new();
    let scan = scan(bytes, "test", &mut |r| recs.push(r)).unwrap();
    (scan, recs)
}

#[test]
fn every_message_and_the_ground_truth_come_back() {
    for compression in [Compression::Zstd, Compression::Lz4, Compression::None] {
        let (bytes, c, label) = trial_log(compression);
        let (scan, recs) = read_all(&bytes);
        assert!(
            scan.complete && scan.problems.is_empty(),
            "{:?}",
            scan.problems
        );
        let hands: Vec<_> = recs
            .iter()
            .filter_map(|r| {
                if let AnyMessage::Hand(m) = &r.msg {
                    Some(*m)
                } else {
                    None
                }
            })
            .collect();
        let arms: Vec<_> = recs
            .iter()
            .filter_map(|r| {
                if let AnyMessage::Arm(m) = &r.msg {
                    Some(*m)
                } else {
                    None
                }
            })
            .collect();
        let events: Vec<_> = recs
            .iter()
            .filter_map(|r| {
                if let AnyMessage::Event(m) = &r.msg {
                    Some(*m)
                } else {
                    None
                }
            })
            .collect();
        let scenes = recs
            .iter()
            .filter(|r| matches!(r.msg, AnyMessage::Scene(_)))
            .count();
        assert_eq!(hands, c.hands, "bit-for-bit hand states ({compression:?})");
        assert_eq!(arms, c.arms);
        assert_eq!(events, c.events);
        assert_eq!(scenes, c.scenes.len());
        assert!(recs.iter().all(|r| match r.msg {
            AnyMessage::Hand(_) | AnyMessage::Arm(_) | AnyMessage::Event(_) =>
                r.robot.as_str() == "lab1",
            _ => true,
        }));
        let session = scan.session.unwrap();
        // The session alone, no chunk opened: the same record.
        let path = std::env::temp_dir().join(format!(
            "hf-session-{}-{compression:?}.mcap",
            std::process::id()
        ));
        std::fs::write(&path, &bytes).unwrap();
        let alone = handful_recorder::reader::read_session(&path);
        std::fs::remove_file(&path).unwrap();
        assert_eq!(alone.unwrap().as_ref(), Some(&session), "{compression:?}");
        assert_eq!(session.robot.as_str(), "lab1");
        assert_eq!(session.sensor_profile, "bh8-real");
        assert_eq!(session.seed, Some(3));
        let trial = &scan.trials[&("lab1".to_string(), 9)];
        assert_eq!(trial.label, Some(label));
        assert_eq!(trial.pile_count, 60);
        assert_eq!(trial.start_ns, 5_000);
        assert_eq!(trial.end_ns, c.events.last().unwrap().stamp_ns);
        assert_eq!(trial.pre_grasp, c.events[0].pre_grasp);
        let counts: u64 = scan.channels.values().map(|ch| ch.messages).sum();
        assert_eq!(counts, scan.messages);
    }
}

#[test]
fn a_later_label_event_overrides_the_trial_record() {
    let session = SessionInfo::new("r".parse().unwrap(), "ideal", None);
    let mut buf = Cursor::new(Vec::new());
    let mut w = TrialLogWriter::new(&mut buf, session, Compression::Zstd).unwrap();
    let robot: handful_core::topic::RobotName = "r".parse().unwrap();
    let mut e = handful_core::msg::TrialEvent {
        stamp_ns: 10,
        trial_id: 1,
        phase: TrialPhase::Start,
        ..Default::default()
    };
    w.write_event(&robot, &e).unwrap();
    e.phase = TrialPhase::End;
    e.stamp_ns = 20;
    e.label = Some(2).into();
    w.write_event(&robot, &e).unwrap();
    e.phase = TrialPhase::Label;
    e.stamp_ns = 30;
    e.label = Some(3).into();
    e.source = LabelSource::Operator;
    w.write_event(&robot, &e).unwrap();
    w.finish().unwrap();
    let (scan, recs) = read_all(&buf.into_inner());
    assert_eq!(recs.len(), 3);
    let t = &scan.trials[&("r".to_string(), 1)];
    assert_eq!(
        (t.label, t.label_source, t.start_ns, t.end_ns),
        (Some(3), LabelSource::Operator, 10, 30)
    );
}

#[test]
fn bad_files_give_a_clear_error() {
    assert!(matches!(
        scan(b"", "x", &mut |_| {}),
        Err(ReadError::Empty(_))
    ));
    let e = scan(b"PK\x03\x04 a zip file", "x.zip", &mut |_| {}).unwrap_err();
    assert!(e.to_string().contains("not an MCAP file"), "{e}");
    let zip = std::env::temp_dir().join(format!("hf-notmcap-{}.zip", std::process::id()));
    std::fs::write(&zip, b"PK\x03\x04 a zip file").unwrap();
    let e = handful_recorder::reader::read_session(&zip).unwrap_err();
    std::fs::remove_file(&zip).unwrap();
    assert!(e.to_string().contains("not an MCAP file"), "{e}");
    let missing = std::env::temp_dir().join("hf-no-such-file.mcap");
    let e = handful_recorder::reader::read_session(&missing).unwrap_err();
    assert!(e.to_string().contains("hf-no-such-file.mcap"), "{e}");
}

/// Cut anywhere: what is read is a prefix of what was written, and a
/// problem is named; flipped bytes never panic.
#[test]
fn truncated_and_damaged_files_give_their_readable_part() {
    let (bytes, _, _) = trial_log(Compression::Zstd);
    let (_, full) = read_all(&bytes);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut partial_reads = 0;
    for _ in 0..60 {
        let cut = rng.random_range(8..bytes.len() - 1);
        let (scan, recs) = read_all(&bytes[..cut]);
        assert!(!scan.complete);
        assert!(
            !scan.problems.is_empty(),
            "cut at {cut}: no problem reported"
        );
        assert!(recs.len() <= full.len());
        assert_eq!(recs[..], full[..recs.len()], "cut at {cut}: not a prefix");
        partial_reads += (!recs.is_empty()) as usize;
    }
    assert!(partial_reads > 30, "{partial_reads}");
    for _ in 0..60 {
        let mut damaged = bytes.clone();
        for _ in 0..rng.random_range(1..10) {
            let i = rng.random_range(8..damaged.len());
            damaged[i] ^= 1 << rng.random_range(0..8);
        }
        let _ = scan(&damaged, "damaged", &mut |_| {});
    }
}

#[test]
fn recovery_of_a_cut_file_keeps_every_message_before_the_cut_chunk() {
    let (bytes, _, label) = trial_log(Compression::Zstd);
    let (_, full) = read_all(&bytes);
    let dir = std::env::temp_dir().join(format!("handful-recover-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for frac in [0.3, 0.6, 0.95] {
        let cut = dir.join(format!("cut-{frac}.mcap"));
        std::fs::write(&cut, &bytes[..(bytes.len() as f64 * frac) as usize]).unwrap();
        let (_, readable) = read_all(&std::fs::read(&cut).unwrap());
        let out = dir.join(format!("recovered-{frac}.mcap"));
        let rep = recover::recover(&cut, &out).unwrap();
        assert!(!rep.input_was_complete && !rep.problems.is_empty());
        let (scan, recs) = read_all(&std::fs::read(&out).unwrap());
        assert!(
            scan.complete && scan.problems.is_empty(),
            "{:?}",
            scan.problems
        );
        assert_eq!(recs, readable, "at {frac}");
        assert_eq!(recs[..], full[..recs.len()]);
        assert_eq!(rep.messages as usize, recs.len());
        assert_eq!(scan.session.unwrap().robot.as_str(), "lab1");
    }
    // A complete file recovers to the same content, trial record included.
    let whole = dir.join("whole.mcap");
    std::fs::write(&whole, &bytes).unwrap();
    let out = dir.join("again.mcap");
    let rep = recover::recover(&whole, &out).unwrap();
    assert!(rep.input_was_complete);
    let (scan, recs) = read_all(&std::fs::read(&out).unwrap());
    assert_eq!(recs, full);
    assert_eq!(scan.trials.values().next().unwrap().label, Some(label));
    assert!(matches!(
        recover::recover(&whole, &whole),
        Err(recover::RecoverError::SameFile(_))
    ));
    std::fs::remove_dir_all(dir).unwrap();
}
