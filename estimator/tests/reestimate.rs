//! A re-estimated copy keeps a recording's Foxglove scene as it was
//! stored, draws one only for a recording without it, and leaves it out
//! when asked.

use std::path::{Path, PathBuf};

use handful_core::msg::HandState;
use handful_core::topic::RobotName;
use handful_estimator::model::Model;
use handful_estimator::reestimate::reestimate;
use handful_recorder::format::{Compression, SessionInfo};
use handful_recorder::reader::{scan_file_raw_with_foxglove, AnyRaw};
use handful_recorder::TrialLogWriter;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("handful-reest-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Five hand states of robot `sim`; with `marked`, each followed by a
/// scene message that is not what the writer draws (a marker).
fn recording(path: &Path, marked: bool) {
    let robot: RobotName = "sim".parse().unwrap();
    let session = SessionInfo::new(robot.clone(), "ideal", Some(1));
    let mut w = TrialLogWriter::create(path, session, Compression::Zstd).unwrap();
    w.set_foxglove(false);
    for i in 0..5u64 {
        let h = HandState {
            stamp_ns: 1_000 + i,
            seq: i,
            ..Default::default()
        };
        w.write(&robot, &h).unwrap();
        if marked {
            let marker = format!("{{\"marker\":{i}}}");
            w.write_foxglove_encoded(&robot, true, 1_000 + i, marker.as_bytes())
                .unwrap();
        }
    }
    w.finish().unwrap();
}

/// The Foxglove messages of a trial log: (scene?, time, text).
fn foxglove_of(path: &Path) -> Vec<(bool, u64, String)> {
    let mut out = Vec::new();
    scan_file_raw_with_foxglove(path, &mut |m| {
        if let AnyRaw::Foxglove(f) = m {
            out.push((
                f.scene,
                f.log_time,
                String::from_utf8_lossy(f.data).into_owned(),
            ));
        }
        true
    })
    .unwrap();
    out
}

#[test]
fn a_copy_keeps_the_recordings_scene_as_stored_and_draws_one_only_where_there_is_none() {
    let dir = tmp("scene");
    let model = Model::open(Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../models/ball"
    )))
    .unwrap();
    let methods = handful_estimator::live::parse_methods("ensemble").unwrap();
    let (marked, bare) = (dir.join("marked.mcap"), dir.join("bare.mcap"));
    recording(&marked, true);
    recording(&bare, false);
    let copy = |input: &Path, out: &str, foxglove: bool| {
        let out = dir.join(out);
        reestimate(
            &model,
            &[input.to_path_buf()],
            &out,
            &methods,
            foxglove,
            &mut |_, _, _| {},
        )
        .unwrap();
        out.join(input.file_name().unwrap())
    };
    // As stored: the markers, nothing drawn beside them.
    let kept = foxglove_of(&copy(&marked, "kept", true));
    let markers: Vec<_> = (0..5u64)
        .map(|i| (true, 1_000 + i, format!("{{\"marker\":{i}}}")))
        .collect();
    let short = |v: &[(bool, u64, String)]| -> Vec<(bool, u64, String)> {
        v.iter()
            .map(|(s, t, d)| (*s, *t, d.chars().take(40).collect()))
            .collect()
    };
    assert!(kept == markers, "kept {:?}", short(&kept));
    assert_eq!(foxglove_of(&marked), markers);
    // A recording without a scene gets one drawn: the hand's transforms
    // for each hand state.
    let drawn = foxglove_of(&copy(&bare, "drawn", true));
    assert_eq!(
        drawn.iter().filter(|(scene, _, _)| !scene).count(),
        5,
        "{drawn:?}"
    );
    // Left out when asked, stored or not.
    assert!(foxglove_of(&copy(&marked, "none", false)).is_empty());
    assert!(foxglove_of(&copy(&bare, "none-bare", false)).is_empty());
    std::fs::remove_dir_all(&dir).unwrap();
}
