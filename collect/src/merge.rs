//! `collect --merge DIR`: the shards of one run, written into one
//! directory (by several machines, a cluster's job array, or one machine
//! on several days), checked to add up to the whole run and summed into
//! one manifest and one table of pre-grasps.

use std::path::{Path, PathBuf};

use handful_core::hand::RangeTally;

use crate::{
    io_err, manifest_file, pre_grasps_file, CollectError, Manifest, PilePlan, PreGraspTable, Run,
    Shard,
};

/// Refuses to add a shard of `run` (of `shards`) to a directory whose
/// manifests (any shard's, or a merged one) are another run's, naming the
/// field.
pub(crate) fn check_same_run(dir: &Path, run: &Run, shards: u32) -> Result<(), CollectError> {
    for (name, m) in manifests(dir)? {
        let differs = run.first_difference(&m.run).or_else(|| {
            (m.shards() != shards)
                .then(|| ("shards".into(), shards.to_string(), m.shards().to_string()))
        });
        if let Some((field, mine, theirs)) = differs {
            return Err(bad(format!(
                "{} holds another run ({name}: {field} {theirs}, this run's {mine}): resume it with the same flags, or give another --out",
                dir.display()
            )));
        }
    }
    Ok(())
}

/// What [`merge`] found and wrote.
#[derive(Clone, Debug)]
pub struct Merged {
    pub manifest: Manifest,
    pub table: PreGraspTable,
    /// Whether every trial log the shards' manifests list was found in the
    /// directory; false when it holds none at all (the logs were not kept:
    /// only the manifests and tables were merged).
    pub logs_checked: bool,
    /// The files written: `manifest.json`, `pre-grasps.json`.
    pub written: Vec<PathBuf>,
}

fn bad(msg: String) -> CollectError {
    CollectError::Bad(msg)
}

/// Every manifest in `dir` (`manifest.json`, `manifest-IofN.json`), by
/// name.
fn manifests(dir: &Path) -> Result<Vec<(String, Manifest)>, CollectError> {
    let mut found = Vec::new();
    for e in std::fs::read_dir(dir).map_err(io_err(dir))? {
        let path = e.map_err(io_err(dir))?.path();
        let Some(name) = path.file_name().and_then(|n| n.to_str()).map(str::to_owned) else {
            continue;
        };
        if !(name.starts_with("manifest") && name.ends_with(".json")) {
            continue;
        }
        let text = std::fs::read_to_string(&path).map_err(io_err(&path))?;
        let m: Manifest = serde_json::from_str(&text).map_err(|e| {
            bad(format!(
                "{}: not a collection's manifest: {e}",
                path.display()
            ))
        })?;
        if manifest_file(m.shard) != name {
            return Err(bad(format!(
                "{}: its manifest says shard {}, its name another",
                path.display(),
                m.shard
            )));
        }
        found.push((name, m));
    }
    found.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(found)
}

/// Checks that the shard manifests in `dir` are all the shards of one run
/// (same objects, pile, grid, repeats, piles, profile, seed and
/// selection; every shard once; each with every trial of its piles, run
/// or refused), that their trial logs are there (when any are) and their
/// tables sum to their trials; then writes the whole run's
/// `manifest.json` and `pre-grasps.json` beside them.
pub fn merge(dir: &Path) -> Result<Merged, CollectError> {
    let (whole, mut shards): (Vec<_>, Vec<_>) = manifests(dir)?
        .into_iter()
        .partition(|(_, m)| m.shard.count == 1);
    shards.sort_by_key(|(_, m)| m.shard.index);
    let Some((first_name, first)) = shards.first() else {
        return Err(bad(format!(
            "{} holds no shard manifests (manifest-IofN.json) to merge",
            dir.display()
        )));
    };
    if let Some((name, _)) = whole.iter().find(|(_, m)| m.merged_shards.is_none()) {
        return Err(bad(format!(
            "{name} in {} is an unsharded run's manifest: the directory mixes runs",
            dir.display()
        )));
    }
    let count = first.shard.count;
    for (name, m) in &shards[1..] {
        let differs = first.run.first_difference(&m.run).or_else(|| {
            (m.shard.count != count).then(|| {
                (
                    "shards".into(),
                    count.to_string(),
                    m.shard.count.to_string(),
                )
            })
        });
        if let Some((field, a, b)) = differs {
            return Err(bad(format!(
                "{name} has {field} {b}, {first_name} {a}: shards of different runs"
            )));
        }
    }
    if let Some(index) = (1..=count).find(|&i| !shards.iter().any(|(_, m)| m.shard.index == i)) {
        return Err(bad(format!(
            "shard {index}/{count} is missing (no {} in {})",
            manifest_file(Shard { index, count }),
            dir.display()
        )));
    }
    let total = first.run.pre_grasps as u64 * first.run.repeats as u64;
    let plan = PilePlan::new(
        first.run.seed,
        total,
        first.run.trials_per_pile,
        first.run.repeats,
    );
    if plan.piles != first.run.piles {
        return Err(bad(format!(
            "{first_name}: {} piles, but {total} trials at {} per pile and {} repeats make {}",
            first.run.piles, first.run.trials_per_pile, first.run.repeats, plan.piles
        )));
    }
    for (name, m) in &shards {
        let expected: u64 = plan
            .piles_of(m.shard)
            .map(|p| plan.trials_of(p, total).count() as u64)
            .sum();
        if m.trials + m.refused != expected {
            return Err(bad(format!(
                "{name}: {} trials and {} refused, but shard {} has {expected}: an unfinished shard (run it again: it resumes)",
                m.trials, m.refused, m.shard
            )));
        }
        let listed: u64 = m.files.iter().map(|f| f.trials).sum();
        if listed != m.trials {
            return Err(bad(format!(
                "{name}: its files hold {listed} trials, it says {}",
                m.trials
            )));
        }
    }

    // The trial logs, where kept.
    let any_logs = std::fs::read_dir(dir)
        .map_err(io_err(dir))?
        .filter_map(|e| e.ok())
        .any(|e| e.path().extension().is_some_and(|x| x == "mcap"));
    if any_logs {
        for (name, m) in &shards {
            if let Some(f) = m.files.iter().find(|f| !dir.join(&f.name).is_file()) {
                return Err(bad(format!(
                    "{} (listed in {name}) is not in {}",
                    f.name,
                    dir.display()
                )));
            }
        }
    }

    // The tables, summed; they must count the manifests' trials.
    let tables: Vec<PathBuf> = shards
        .iter()
        .map(|(_, m)| dir.join(pre_grasps_file(m.shard)))
        .collect();
    if let Some(t) = tables.iter().find(|t| !t.is_file()) {
        return Err(bad(format!(
            "{} is missing: run that shard's collect again (it resumes and writes its table)",
            t.display()
        )));
    }
    let table = PreGraspTable::load(&tables)?;
    table.expect_objects(first.run.objects)?;
    let trials: u64 = shards.iter().map(|(_, m)| m.trials).sum();
    if table.trials() != trials {
        return Err(bad(format!(
            "the shards' tables count {} trials, their manifests {trials}",
            table.trials()
        )));
    }

    let mut range = RangeTally::default();
    let mut histogram = [0u64; 5];
    for (_, m) in &shards {
        range.merge(&m.closed_range);
        for (h, x) in histogram.iter_mut().zip(m.label_histogram) {
            *h += x;
        }
    }
    let sum = |f: fn(&Manifest) -> u64| shards.iter().map(|(_, m)| f(m)).sum::<u64>();
    let wall: f64 = shards.iter().map(|(_, m)| m.wall_seconds).sum();
    let mut files: Vec<_> = shards.iter().flat_map(|(_, m)| m.files.clone()).collect();
    files.sort_by(|a, b| a.name.cmp(&b.name));
    let resumed = sum(|m| m.resumed);
    let manifest = Manifest {
        shard: Shard::default(),
        files,
        trials,
        refused: sum(|m| m.refused),
        label_histogram: histogram,
        closed_range: range,
        resumed,
        wall_seconds: wall,
        trials_per_second: (trials - resumed) as f64 / wall.max(1e-9),
        merged_shards: Some(count),
        ..first.clone()
    };
    let whole = dir.join(manifest_file(Shard::default()));
    let table_path = dir.join(pre_grasps_file(Shard::default()));
    std::fs::write(
        &whole,
        serde_json::to_string_pretty(&manifest).expect("serialises") + "\n",
    )
    .map_err(io_err(&whole))?;
    table.write(&table_path)?;
    Ok(Merged {
        manifest,
        table,
        logs_checked: any_logs,
        written: vec![whole, table_path],
    })
}
