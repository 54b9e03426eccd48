//! The dataset reader over a real collection.

use std::path::PathBuf;

use handful_collect::*;
use handful_core::msg::ObjectKind;
use handful_recorder::dataset::*;
use handful_recorder::Compression;

fn collection(name: &str) -> (PathBuf, Manifest, Vec<PathBuf>) {
    let out = std::env::temp_dir().join(format!("handful-dataset-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let req = CollectRequest {
        grid: Grid::Quick,
        repeats: 1,
        profile: "bh8-real".into(),
        seed: 5,
        jobs: 2,
        per_file: 4,
        compression: Compression::Lz4,
        ..CollectRequest::new(ObjectKind::Ball, 60, out.clone())
    };
    let m = collect(&req, &|_, _| {}).unwrap();
    let files = m.files.iter().map(|f| out.join(&f.name)).collect();
    (out, m, files)
}

#[test]
fn every_labelled_trial_becomes_a_row_with_the_papers_inputs() {
    let (dir, manifest, files) = collection("rows");
    let mut rows = Vec::new();
    let stats = read_trials(
        &files,
        DatasetOptions {
            closing: true,
            ..Default::default()
        },
        &mut |r| rows.push(r),
    )
    .unwrap();
    assert_eq!(stats.rows, manifest.trials);
    assert_eq!(stats.skipped, 0);
    assert!(stats.problems.is_empty(), "{:?}", stats.problems);
    let mut hist = [0u64; 5];
    for r in &rows {
        hist[(r.label as usize).min(4)] += 1;
        let row = r.paper_row();
        assert_eq!(row.len(), 107);
        assert_eq!(row[106], r.label as f64);
        assert_eq!(&row[..7], &r.before_lift.hand.joints[..]);
        assert_eq!(&row[7..31], &r.before_lift.hand.tactile.palm[..]);
        assert_eq!(&row[103..106], &r.before_lift.hand.strain[..]);
        let after = r.after_lift.expect("after-lift frame");
        assert!(after.hand.stamp_ns > r.before_lift.hand.stamp_ns);
        // The arm state of the frame is the latest at that moment.
        assert!(r.before_lift.arm.stamp_ns <= r.before_lift.hand.stamp_ns);
        assert!(r.before_lift.hand.stamp_ns - r.before_lift.arm.stamp_ns <= 4_000_000);
        assert!(!r.closing.is_empty());
        assert!(r.closing.windows(2).all(|w| w[0].stamp_ns < w[1].stamp_ns));
        assert!(r.closing.last().unwrap().stamp_ns <= r.before_lift.hand.stamp_ns);
    }
    assert_eq!(hist, manifest.label_histogram);
    // Trial order and content are the same on every read; without the
    // closing phase rows are smaller but otherwise the same.
    let mut again = Vec::new();
    read_trials(&files, DatasetOptions::default(), &mut |r| again.push(r)).unwrap();
    assert_eq!(again.len(), rows.len());
    for (a, b) in rows.iter().zip(&again) {
        assert_eq!(
            (a.trial_id, a.label, a.before_lift),
            (b.trial_id, b.label, b.before_lift)
        );
        assert!(b.closing.is_empty());
    }
    let ids: Vec<u64> = rows.iter().map(|r| r.trial_id).collect();
    let mut sorted = ids.clone();
    sorted.sort();
    assert_eq!(
        ids, sorted,
        "one file after another, trials in the order they ended"
    );
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn splits_are_stable_and_proportional() {
    let mut counts = [0usize; 3];
    for id in 0..20_000u64 {
        let s = Split::of("sim", id, SplitFractions::SIM);
        assert_eq!(s, Split::of("sim", id, SplitFractions::SIM));
        counts[s as usize] += 1;
    }
    let share = |c: usize| c as f64 / 20_000.0;
    assert!((share(counts[0]) - 0.6).abs() < 0.02, "{counts:?}");
    assert!((share(counts[1]) - 0.2).abs() < 0.02, "{counts:?}");
    assert!((share(counts[2]) - 0.2).abs() < 0.02, "{counts:?}");
    let differ = (0..1000u64)
        .filter(|&id| {
            Split::of("a", id, SplitFractions::SIM) != Split::of("b", id, SplitFractions::SIM)
        })
        .count();
    assert!(differ > 300, "robots should not share splits: {differ}");
    // Pinned: a change of the hash would silently reshuffle every dataset.
    let pinned: Vec<Split> = (0..6)
        .map(|id| Split::of("sim", id, SplitFractions::SIM))
        .collect();
    assert_eq!(pinned, PINNED);
}

const PINNED: [Split; 6] = [
    Split::Train,
    Split::Train,
    Split::Train,
    Split::Train,
    Split::Test,
    Split::Validation,
];

#[test]
fn unreadable_files_are_named() {
    let e = read_trials(
        &[PathBuf::from("/no/such/file.mcap")],
        DatasetOptions::default(),
        &mut |_| {},
    )
    .unwrap_err();
    assert!(e.to_string().contains("/no/such/file.mcap"));
}

#[test]
fn trials_name_their_piles_and_no_pile_is_in_two_splits() {
    use std::collections::{BTreeMap, BTreeSet};
    let rows_of = |seed: u64| {
        let out = std::env::temp_dir().join(format!("handful-piles-{}-{seed}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        let req = CollectRequest {
            grid: Grid::Quick,
            repeats: 3,
            trials_per_pile: 2,
            seed,
            jobs: 2,
            ..CollectRequest::new(ObjectKind::Ball, 60, out.clone())
        };
        let m = collect(&req, &|_, _| {}).unwrap();
        assert_eq!((m.trials, m.run.piles), (27, 14));
        let files: Vec<PathBuf> = m.files.iter().map(|f| out.join(&f.name)).collect();
        let mut rows = Vec::new();
        read_trials(&files, DatasetOptions::default(), &mut |r| rows.push(r)).unwrap();
        std::fs::remove_dir_all(&out).unwrap();
        rows
    };
    let rows = rows_of(11);
    assert_eq!(rows.len(), 27);
    let mut per_pile: BTreeMap<String, Vec<&TrialRow>> = BTreeMap::new();
    for r in &rows {
        per_pile
            .entry(r.pile.clone().expect("named"))
            .or_default()
            .push(r);
    }
    assert_eq!(per_pile.len(), 14);
    for (pile, trials) in &per_pile {
        assert!(pile.starts_with("s11-p"), "{pile}");
        assert!(trials.len() <= 2, "{pile}: {}", trials.len());
        // A pile's trials are of different pre-grasps, and all in one split.
        let shapes: BTreeSet<u64> = trials.iter().map(|t| t.trial_id / 3).collect();
        assert_eq!(shapes.len(), trials.len(), "{pile}");
        let splits: BTreeSet<_> = trials
            .iter()
            .map(|t| t.split(SplitFractions::SIM))
            .collect();
        assert_eq!(splits.len(), 1, "{pile} in {splits:?}");
    }
    // The repeats of one pre-grasp grasp in three different piles.
    for shape in 0..9u64 {
        let piles: BTreeSet<&str> = rows
            .iter()
            .filter(|r| r.trial_id / 3 == shape)
            .map(|r| r.pile.as_deref().unwrap())
            .collect();
        assert_eq!(piles.len(), 3, "pre-grasp {shape}: {piles:?}");
    }
    let splits: BTreeSet<_> = rows.iter().map(|r| r.split(SplitFractions::SIM)).collect();
    assert!(splits.len() >= 2, "{splits:?}");
    // Another seed, other piles.
    let other: BTreeSet<String> = rows_of(12).into_iter().filter_map(|r| r.pile).collect();
    assert!(per_pile.keys().all(|p| !other.contains(p)));
}

#[test]
fn repeats_outnumbering_the_piles_a_run_would_drop_get_piles_of_their_own() {
    // One pre-grasp three times: three trials make a single pile at ten
    // trials a pile, but the simulator is deterministic, so the three
    // repeats would be one trial recorded three times. Each gets its own.
    let out = std::env::temp_dir().join(format!("handful-repeats-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let shape = Grid::Quick.pre_shapes()[4];
    let req = CollectRequest {
        repeats: 3,
        seed: 13,
        jobs: 2,
        selected: Some(vec![SelectedPreGrasp {
            shape,
            trials: 1,
            successes: 1,
            success_rate: 1.0,
        }]),
        ..CollectRequest::new(ObjectKind::Ball, 60, out.clone())
    };
    let m = collect(&req, &|_, _| {}).unwrap();
    assert_eq!((m.trials, m.run.piles), (3, 3));
    let files: Vec<PathBuf> = m.files.iter().map(|f| out.join(&f.name)).collect();
    let mut rows = Vec::new();
    read_trials(&files, DatasetOptions::default(), &mut |r| rows.push(r)).unwrap();
    std::fs::remove_dir_all(&out).unwrap();
    let piles: std::collections::BTreeSet<_> = rows.iter().map(|r| r.pile.clone()).collect();
    assert_eq!(piles.len(), 3, "{piles:?}");
    // Other piles, other grasps: no two repeats closed on the same joints.
    let closed: Vec<String> = rows
        .iter()
        .map(|r| format!("{:?}", r.paper_inputs()))
        .collect();
    for (a, b) in [(0, 1), (0, 2), (1, 2)] {
        assert_ne!(closed[a], closed[b], "trials {a} and {b}");
    }
}
