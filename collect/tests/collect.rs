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
    // Each shard's table of pre-grasps, summed, is the whole run's; the
    // trial logs read as one are too.
    let table = |d: &Path, f: &str| PreGraspTable::read(&d.join(f)).unwrap();
    let one = table(&whole, "pre-grasps.json");
    assert_eq!(one.trials(), 18);
    let (t1, t2) = (
        table(&split, "pre-grasps-1of2.json"),
        table(&split, "pre-grasps-2of2.json"),
    );
    assert_eq!((t1.trials(), t2.trials()), (s1.trials, s2.trials));
    let summed = PreGraspTable::load(&[
        split.join("pre-grasps-1of2.json"),
        split.join("pre-grasps-2of2.json"),
    ])
    .unwrap();
    assert_eq!(summed, one);
    assert_eq!(
        PreGraspTable::load(std::slice::from_ref(&split)).unwrap(),
        one
    );
    for d in [whole, split] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn an_interrupted_run_resumes_without_losing_or_repeating_trials() {
    let (whole, broken) = (dir("ref"), dir("broken"));
    let first = collect(&request(&whole, 2, Shard::default()), &|_, _| {}).unwrap();
    assert_eq!(first.closed_range.frames, first.trials);
    // A finished run run again runs nothing and keeps its manifest: the
    // joint-range tally, wall time and rate of the run that wrote it.
    let manifest = std::fs::read_to_string(whole.join("manifest.json")).unwrap();
    let again = collect(&request(&whole, 2, Shard::default()), &|_, _| {}).unwrap();
    assert_eq!(again, first);
    assert_eq!(
        std::fs::read_to_string(whole.join("manifest.json")).unwrap(),
        manifest
    );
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
    // No pre-grasps to run: refused, and no empty output left behind.
    let mut r = request(&d, 1, Shard::default());
    r.selected = Some(Vec::new());
    assert!(collect(&r, &|_, _| {})
        .unwrap_err()
        .to_string()
        .contains("no pre-grasps selected"));
    assert!(!d.exists());
    let _ = std::fs::remove_dir_all(d);
    assert_eq!(Grid::Paper.pre_shapes().len(), 7260);
}

#[test]
fn the_second_pass_collects_on_the_most_successful_pre_grasps() {
    let (first, second) = (dir("pass1"), dir("pass2"));
    let pass1 = collect(&request(&first, 2, Shard::default()), &|_, _| {}).unwrap();
    let table = PreGraspTable::load(std::slice::from_ref(&first)).unwrap();
    assert_eq!(table.objects, ObjectKind::Ball);
    // Its shares are of the collection's 60-ball piles.
    assert_eq!(table.pile_count, Some(60));
    let chosen = table.select(3);
    assert_eq!(chosen.len(), 3);
    assert!(chosen
        .windows(2)
        .all(|w| w[0].success_rate >= w[1].success_rate));
    assert!(chosen.iter().all(|c| c.trials == 2));
    // No pre-grasp left out did better than the last one chosen.
    let all = table.select(100);
    assert_eq!(all.len(), 9);
    assert!(all[3..]
        .iter()
        .all(|c| c.success_rate <= chosen[2].success_rate));
    // The statistics behind the choice: every trial counted once, under
    // the count it held (the manifest's histogram, ">= 4" last), and the
    // choice's figures follow from them; the table the collection wrote
    // says the same.
    let stats = &table.pre_grasps;
    assert_eq!(stats.len(), 9);
    assert_eq!(table.trials(), 18);
    let mut histogram = [0u64; 5];
    for p in stats {
        for (n, &c) in p.held.iter().enumerate() {
            histogram[n.min(4)] += c;
        }
    }
    assert_eq!(histogram, pass1.label_histogram);
    for p in stats {
        let shares: f64 = (0..p.held.len() as u32).map(|n| p.share_exactly(n)).sum();
        assert!((shares - 1.0).abs() < 1e-12, "{p:?}");
        assert_eq!(p.share_exactly(1000), 0.0);
        let c = all.iter().find(|c| c.shape == p.shape).unwrap();
        assert_eq!((c.trials, c.successes), (p.trials(), p.successes()));
    }
    assert_eq!(
        PreGraspTable::read(&first.join("pre-grasps.json")).unwrap(),
        table
    );
    // What is not a first pass of these objects, refused by name.
    let err = |r: Result<PreGraspTable, CollectError>| r.unwrap_err().to_string();
    let nothing = second.join("nothing");
    assert!(err(PreGraspTable::load(std::slice::from_ref(&nothing))).contains("nothing"));
    assert!(err(PreGraspTable::load(&[])).contains("no collection"));
    std::fs::create_dir_all(&second).unwrap();
    let list = second.join("list.json");
    std::fs::write(&list, r#"[{"shape": [0, 30, 30, 30], "held": [1]}]"#).unwrap();
    assert!(err(PreGraspTable::read(&list)).contains("not a table of pre-grasps"));
    let cubes = second.join("cubes.json");
    PreGraspTable {
        objects: ObjectKind::Cube,
        pile_count: Some(250),
        pre_grasps: vec![],
    }
    .write(&cubes)
    .unwrap();
    // Tables of piles of different sizes are not summed.
    let deeper = second.join("deeper.json");
    PreGraspTable {
        pile_count: Some(150),
        ..table.clone()
    }
    .write(&deeper)
    .unwrap();
    let e = err(PreGraspTable::load(&[first.clone(), deeper.clone()]));
    assert!(
        e.contains("piles of 150") && e.contains("piles of 60"),
        "{e}"
    );
    // A table that does not say its piles sums to one that does not.
    let unsaid = second.join("unsaid.json");
    PreGraspTable {
        pile_count: None,
        ..table.clone()
    }
    .write(&unsaid)
    .unwrap();
    let both = PreGraspTable::load(&[first.clone(), unsaid]).unwrap();
    assert_eq!((both.pile_count, both.trials()), (None, 36));
    assert!(err(PreGraspTable::load(&[first.clone(), cubes.clone()]))
        .contains("one table is of one object kind"));
    assert!(PreGraspTable::read(&cubes)
        .unwrap()
        .expect_objects(ObjectKind::Ball)
        .unwrap_err()
        .to_string()
        .contains("cubes, not balls"));
    // Foam cubes take the simulated cubes' selection; cubes not a foam
    // table's.
    let table = PreGraspTable::read(&cubes).unwrap();
    table.expect_objects(ObjectKind::FoamCube).unwrap();
    let foam = PreGraspTable {
        objects: ObjectKind::FoamCube,
        pile_count: None,
        pre_grasps: vec![],
    };
    assert!(foam
        .expect_objects(ObjectKind::Cube)
        .unwrap_err()
        .to_string()
        .contains("foam-cubes, not cubes"));
    std::fs::remove_dir_all(&second).unwrap();
    let shapes: Vec<PreShape> = Grid::Quick.pre_shapes();
    assert!(
        chosen.iter().all(|c| shapes.contains(&c.shape)),
        "{chosen:?}"
    );
    let mut req = request(&second, 2, Shard::default());
    req.selected = Some(chosen.clone());
    req.repeats = 1;
    let m = collect(&req, &|_, _| {}).unwrap();
    assert_eq!((m.run.pre_grasps, m.trials), (3, 3));
    assert_eq!(m.run.selected.as_ref().unwrap(), &chosen);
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
        assert_eq!(m.run.piles, 9);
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

#[test]
fn merged_shards_are_the_whole_run_and_other_runs_are_refused() {
    let (whole, split, other) = (dir("m-whole"), dir("m-split"), dir("m-other"));
    // A pile per trial: every shard has six.
    let req = |d: &Path, s: Shard| CollectRequest {
        trials_per_pile: 1,
        ..request(d, 2, s)
    };
    let w = collect(&req(&whole, Shard::default()), &|_, _| {}).unwrap();
    for s in ["1/3", "2/3", "3/3"] {
        let m = collect(&req(&split, s.parse().unwrap()), &|_, _| {}).unwrap();
        assert_eq!(m.trials, 6);
    }
    let m = merge(&split).unwrap();
    assert!(m.logs_checked);
    assert_eq!(m.manifest.merged_shards, Some(3));
    assert_eq!(
        (
            m.manifest.trials,
            m.manifest.label_histogram,
            m.manifest.run.piles
        ),
        (w.trials, w.label_histogram, w.run.piles)
    );
    assert_eq!(m.manifest.files.len(), 6, "two files of each shard");
    assert_eq!(m.manifest.closed_range.frames, w.closed_range.frames);
    let read = |p: &Path| PreGraspTable::read(p).unwrap();
    assert_eq!(
        read(&split.join("pre-grasps.json")),
        read(&whole.join("pre-grasps.json"))
    );
    let written: Manifest =
        serde_json::from_str(&std::fs::read_to_string(split.join("manifest.json")).unwrap())
            .unwrap();
    assert_eq!(written.merged_shards, Some(3));
    // Merging again is allowed (its own manifest.json is no other run).
    assert!(merge(&split).is_ok());

    let err = |d: &Path| merge(d).unwrap_err().to_string();
    let copy = |from: &Path, to: &Path, skip: &[&str]| {
        let _ = std::fs::remove_dir_all(to);
        std::fs::create_dir_all(to).unwrap();
        for e in std::fs::read_dir(from).unwrap() {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap().to_str().unwrap().to_string();
            if !skip.iter().any(|s| name.contains(s)) {
                std::fs::copy(&p, to.join(&name)).unwrap();
            }
        }
    };
    // The manifests and tables alone (the logs not kept) still merge.
    copy(
        &split,
        &other,
        &[".mcap", "manifest.json", "pre-grasps.json"],
    );
    let kept = merge(&other).unwrap();
    assert!(!kept.logs_checked);
    assert_eq!(kept.manifest.trials, w.trials);
    // A shard missing, a trial log missing, a table missing.
    copy(&split, &other, &["manifest-2of3", "manifest.json"]);
    assert!(
        err(&other).contains("shard 2/3 is missing"),
        "{}",
        err(&other)
    );
    copy(&split, &other, &["trials-3of3-0000", "manifest.json"]);
    assert!(
        err(&other).contains("trials-3of3-0000.mcap"),
        "{}",
        err(&other)
    );
    copy(&split, &other, &["pre-grasps-1of3", "manifest.json"]);
    assert!(
        err(&other).contains("pre-grasps-1of3.json is missing"),
        "{}",
        err(&other)
    );
    // A shard of another seed, an unfinished shard, an unsharded run.
    copy(&split, &other, &["manifest.json"]);
    let edit = |name: &str, f: &dyn Fn(&mut Manifest)| {
        let p = other.join(name);
        let mut m: Manifest = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
        f(&mut m);
        std::fs::write(&p, serde_json::to_string(&m).unwrap()).unwrap();
    };
    edit("manifest-3of3.json", &|m| m.run.seed = 12);
    let e = err(&other);
    assert!(
        e.contains("manifest-3of3.json has seed 12") && e.contains("different runs"),
        "{e}"
    );
    edit("manifest-3of3.json", &|m| {
        m.run.seed = 11;
        m.trials -= 1;
        m.files[0].trials -= 1;
    });
    assert!(
        err(&other).contains("an unfinished shard"),
        "{}",
        err(&other)
    );
    copy(&split, &other, &["manifest.json"]);
    std::fs::copy(whole.join("manifest.json"), other.join("manifest.json")).unwrap();
    assert!(err(&other).contains("mixes runs"), "{}", err(&other));
    assert!(
        err(&whole).contains("no shard manifests"),
        "{}",
        err(&whole)
    );
    for d in [whole, split, other] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn the_kept_tables_count_their_manifests_trials() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut checked = 0;
    for d in std::fs::read_dir(root.join("datasets")).unwrap() {
        let d = d.unwrap().path();
        if !d.is_dir() {
            continue;
        }
        for f in std::fs::read_dir(&d).unwrap() {
            let f = f.unwrap().path();
            let name = f.file_name().unwrap().to_str().unwrap().to_string();
            if !name.starts_with("manifest") {
                continue;
            }
            let m: Manifest = serde_json::from_str(&std::fs::read_to_string(&f).unwrap()).unwrap();
            let t = PreGraspTable::read(&d.join(pre_grasps_file(m.shard))).unwrap();
            assert_eq!((t.objects, t.trials()), (m.run.objects, m.trials), "{name}");
            checked += 1;
        }
    }
    assert!(
        checked > 0,
        "datasets/ keeps at least one collection's record"
    );
    // A model's first pass is a table of the model's kind.
    let mut models = 0;
    for d in std::fs::read_dir(root.join("models")).unwrap() {
        let d = d.unwrap().path();
        let first = d.join("first-pass.json");
        if !first.exists() {
            continue;
        }
        let card: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join("card.json")).unwrap()).unwrap();
        let t = PreGraspTable::read(&first).unwrap();
        assert_eq!(
            serde_json::to_value(t.objects).unwrap(),
            card["object_kind"],
            "{}",
            d.display()
        );
        assert!(t.trials() > 0);
        models += 1;
    }
    assert!(models > 0, "the ball model carries its first pass");
}
