//! `collect`: deterministic, shardable, resumable.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use handful_collect::*;
use handful_core::msg::{AnyMessage, ObjectKind};
use handful_recorder::*;

fn request(out: &Path, jobs: usize, shard: Shard) -> CollectRequest {
    CollectRequest {
        grid: Grid::Quick,
        repeats: 2,
        profile: "bh8-real".into(),
        seed: 11,
        jobs,
        shard,
        per_file: 4,
        ..CollectRequest::new(ObjectKind::Ball, 60, out.to_path_buf())
    }
}

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("handful-collect-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Every trial's messages (as JSON lines) and label, by trial id.
fn trials(dir: &Path) -> BTreeMap<u64, (Option<u32>, Vec<String>)> {
    let mut out: BTreeMap<u64, (Option<u32>, Vec<String>)> = BTreeMap::new();
    let mut files: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    files.sort();
    for f in files {
        let mut current = None;
        let mut msgs: Vec<(u64, String)> = Vec::new();
        let scan = scan_file(&f, &mut |r| {
            let text = String::from_utf8(r.msg.to_json()).unwrap();
            let id = match &r.msg {
                AnyMessage::Event(e) => {
                    current = Some(e.trial_id);
                    e.trial_id
                }
                AnyMessage::Estimate(..) => unreachable!(),
                _ => current.unwrap(),
            };
            msgs.push((id, text));
        })
        .unwrap();
        assert!(scan.complete, "{}", f.display());
        for (id, text) in msgs {
            out.entry(id).or_default().1.push(text);
        }
        for t in scan.trials.values() {
            out.entry(t.trial_id).or_default().0 = t.label;
        }
    }
    out
}

#[test]
fn the_same_seed_gives_the_same_trials_whatever_the_jobs() {
    let (a, b) = (dir("a"), dir("b"));
    let ma = collect(&request(&a, 1, Shard::default()), &|_, _| {}).unwrap();
    let mb = collect(&request(&b, 2, Shard::default()), &|_, _| {}).unwrap();
    assert_eq!(ma.trials, 18);
    assert_eq!(ma.label_histogram, mb.label_histogram);
    assert_eq!(ma.files.len(), 5);
    let (ta, tb) = (trials(&a), trials(&b));
    assert_eq!(ta.len(), 18);
    assert_eq!(ta, tb);
    assert!(a.join("manifest.json").exists());
    let m: Manifest =
        serde_json::from_str(&std::fs::read_to_string(a.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(m.trials, 18);
    for d in [a, b] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn two_shards_together_are_the_whole_run() {
    let (whole, split) = (dir("whole"), dir("split"));
    collect(&request(&whole, 2, Shard::default()), &|_, _| {}).unwrap();
    let s1 = collect(&request(&split, 2, "1/2".parse().unwrap()), &|_, _| {}).unwrap();
    let s2 = collect(&request(&split, 2, "2/2".parse().unwrap()), &|_, _| {}).unwrap();
    assert_eq!(s1.trials + s2.trials, 18);
    assert!(split.join("manifest-1of2.json").exists() && split.join("manifest-2of2.json").exists());
    assert_eq!(trials(&whole), trials(&split));
    for d in [whole, split] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn an_interrupted_run_resumes_without_losing_or_repeating_trials() {
    let (whole, broken) = (dir("ref"), dir("broken"));
    collect(&request(&whole, 2, Shard::default()), &|_, _| {}).unwrap();
    collect(&request(&broken, 2, Shard::default()), &|_, _| {}).unwrap();
    // The run "died": its last file is gone and the one before is cut short.
    let mut files: Vec<_> = std::fs::read_dir(&broken)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    files.sort();
    std::fs::remove_file(files.last().unwrap()).unwrap();
    let cut = &files[files.len() - 2];
    let bytes = std::fs::read(cut).unwrap();
    std::fs::write(cut, &bytes[..bytes.len() / 2]).unwrap();
    let m = collect(&request(&broken, 2, Shard::default()), &|_, _| {}).unwrap();
    assert_eq!(m.resumed, 12, "three complete files of four trials");
    assert_eq!(m.trials, 18);
    assert!(
        cut.with_extension("mcap.partial").exists(),
        "the cut file is kept aside"
    );
    assert_eq!(trials(&whole), trials(&broken));
    for d in [whole, broken] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn bad_requests_are_refused() {
    for bad in ["0/2", "3/2", "1", "a/b"] {
        assert!(bad.parse::<Shard>().unwrap_err().contains(bad));
    }
    assert!("huge".parse::<Grid>().unwrap_err().contains("huge"));
    let d = dir("bad");
    let mut r = request(&d, 1, Shard::default());
    r.repeats = 0;
    assert!(collect(&r, &|_, _| {}).is_err());
    let mut r = request(&d, 1, Shard::default());
    r.profile = "noisy".into();
    assert!(collect(&r, &|_, _| {})
        .unwrap_err()
        .to_string()
        .contains("noisy"));
    let _ = std::fs::remove_dir_all(d);
    assert_eq!(Grid::Paper.pre_shapes().len(), 7260);
}

#[test]
fn the_second_pass_collects_on_the_most_successful_pre_grasps() {
    let (first, second) = (dir("pass1"), dir("pass2"));
    let pass1 = collect(&request(&first, 2, Shard::default()), &|_, _| {}).unwrap();
    let chosen = select_pre_grasps(&first, 3).unwrap();
    assert_eq!(chosen.len(), 3);
    assert!(chosen
        .windows(2)
        .all(|w| w[0].success_rate >= w[1].success_rate));
    assert!(chosen.iter().all(|c| c.trials == 2));
    // No pre-grasp left out did better than the last one chosen.
    let all = select_pre_grasps(&first, 100).unwrap();
    assert_eq!(all.len(), 9);
    assert!(all[3..]
        .iter()
        .all(|c| c.success_rate <= chosen[2].success_rate));
    // The statistics behind the choice: every trial counted once, under
    // the count it held (the manifest's histogram, ">= 4" last), and the
    // choice's figures follow from them.
    let stats = pre_grasp_stats(&first).unwrap();
    assert_eq!(stats.len(), 9);
    assert_eq!(stats.iter().map(|p| p.trials()).sum::<u64>(), 18);
    let mut histogram = [0u64; 5];
    for p in &stats {
        for (n, &c) in p.held.iter().enumerate() {
            histogram[n.min(4)] += c;
        }
    }
    assert_eq!(histogram, pass1.label_histogram);
    for p in &stats {
        let shares: f64 = (0..p.held.len() as u32).map(|n| p.share_exactly(n)).sum();
        assert!((shares - 1.0).abs() < 1e-12, "{p:?}");
        assert_eq!(p.share_exactly(1000), 0.0);
        let c = all.iter().find(|c| c.shape == p.shape).unwrap();
        assert_eq!((c.trials, c.successes), (p.trials(), p.successes()));
    }
    assert!(pre_grasp_stats(&second.join("nothing")).is_err());
    let shapes: Vec<PreShape> = Grid::Quick.pre_shapes();
    assert!(
        chosen.iter().all(|c| shapes.contains(&c.shape)),
        "{chosen:?}"
    );
    let mut req = request(&second, 2, Shard::default());
    req.selected = Some(chosen.clone());
    req.repeats = 1;
    let m = collect(&req, &|_, _| {}).unwrap();
    assert_eq!((m.pre_grasps, m.trials), (3, 3));
    assert_eq!(m.selected.as_ref().unwrap(), &chosen);
    assert!(select_pre_grasps(&second.join("nothing"), 3).is_err());
    for d in [first, second] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn a_collections_closed_frames_keep_every_link_within_its_range() {
    // Balls and cubes on nine piles each: the manifest counts the links'
    // true angles at every closed frame against the BH8-282's ranges.
    for (kind, count) in [(ObjectKind::Ball, 150), (ObjectKind::Cube, 250)] {
        let out = dir(&format!("range-{}", kind.name()));
        let req = CollectRequest {
            grid: Grid::Quick,
            repeats: 2,
            trials_per_pile: 2,
            seed: 5,
            jobs: 2,
            ..CollectRequest::new(kind, count, out.clone())
        };
        let m = collect(&req, &|_, _| {}).unwrap();
        assert_eq!(m.piles, 9);
        assert_eq!(m.closed_range.frames, m.trials, "{kind:?}");
        assert!(m.trials >= 16, "{kind:?}: {}", m.trials);
        assert!(
            m.closed_range.within_1deg() >= 0.995 && m.closed_range.worst_deg < 3.0,
            "{kind:?}: {}",
            m.closed_range
        );
        // And the manifest on disk says the same.
        let back: Manifest =
            serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap())
                .unwrap();
        assert_eq!(back.closed_range, m.closed_range);
        std::fs::remove_dir_all(out).unwrap();
    }
}
