//! A first pass's outcome per pre-grasp: how many of each pre-grasp's
//! trials held each number of objects. What the second pass selects from
//! and what the pick policies plan with.
//!
//! Every collection writes its table beside its manifest
//! (`pre-grasps.json`, or `pre-grasps-IofN.json` for a shard), a few
//! hundred kilobytes however many trials it ran, so a long first pass can
//! be run shard by shard, on several machines or days, and its tables
//! kept and merged without the trial logs.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use handful_core::msg::ObjectKind;

use handful_bridge::sim::grid::paper_neighbours;

use crate::{io_err, CollectError, PreShape, Shard};

/// A pre-grasp chosen for its success rate in an earlier collection.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SelectedPreGrasp {
    /// Spread, F1, F2, F3, degrees.
    pub shape: PreShape,
    pub trials: u64,
    /// Trials that held one or more objects.
    pub successes: u64,
    pub success_rate: f64,
}

/// What an earlier collection says of one pre-grasp: how many of its
/// trials held each number of objects after the lift. The statistics a
/// policy that wants a given count chooses its pre-grasp from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PreGraspStats {
    /// Spread, F1, F2, F3, degrees.
    pub shape: PreShape,
    /// `held[n]`: trials that held exactly `n` objects (as long as the
    /// largest count seen).
    pub held: Vec<u64>,
}

impl PreGraspStats {
    pub fn trials(&self) -> u64 {
        self.held.iter().sum()
    }

    /// Trials that held one or more objects.
    pub fn successes(&self) -> u64 {
        self.held.iter().skip(1).sum()
    }

    /// Share of the trials that held exactly `n` objects.
    pub fn share_exactly(&self, n: u32) -> f64 {
        let trials = self.trials();
        if trials == 0 {
            return 0.0;
        }
        self.held.get(n as usize).copied().unwrap_or(0) as f64 / trials as f64
    }
}

/// The file a collection writes its table to, beside its manifest.
pub fn pre_grasps_file(shard: Shard) -> String {
    if shard.count == 1 {
        "pre-grasps.json".into()
    } else {
        format!("pre-grasps-{}of{}.json", shard.index, shard.count)
    }
}

/// Every pre-grasp of one or more collections of one object kind, in the
/// order of their angles.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PreGraspTable {
    pub objects: ObjectKind,
    /// Objects in the pile every trial grasped in: a pre-grasp's shares
    /// are of piles of this depth. None when not known (a table written
    /// without it) or when its trials grasped in piles of different sizes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pile_count: Option<u32>,
    pub pre_grasps: Vec<PreGraspStats>,
}

/// Angles as the table's key: hundredths of a degree (the angles went
/// through radians on the way into the trial logs).
fn key(shape: PreShape) -> [i64; 4] {
    shape.map(|a| (a * 100.0).round() as i64)
}

impl PreGraspTable {
    pub fn trials(&self) -> u64 {
        self.pre_grasps.iter().map(PreGraspStats::trials).sum()
    }

    /// One table from collections' directories (their trial logs) and
    /// table files, their counts summed pre-grasp by pre-grasp: the shards
    /// of one pass, or passes run on different days. Refuses sources of
    /// different object kinds, naming them.
    pub fn load(sources: &[PathBuf]) -> Result<PreGraspTable, CollectError> {
        let mut tables = Vec::new();
        for source in sources {
            let t = if source.is_dir() {
                Self::from_trial_logs(&trial_logs(source, None)?)?
            } else {
                Self::read(source)?
            };
            tables.push((source, t));
        }
        let Some((first, mut all)) = tables.first().cloned() else {
            return Err(CollectError::Bad(
                "no collection given to read pre-grasps from".into(),
            ));
        };
        for (source, t) in &tables[1..] {
            if t.objects != all.objects {
                return Err(CollectError::Bad(format!(
                    "{} holds {} trials but {} holds {}: one table is of one object kind",
                    source.display(),
                    t.objects.name(),
                    first.display(),
                    all.objects.name()
                )));
            }
            if let (Some(a), Some(b)) = (all.pile_count, t.pile_count) {
                if a != b {
                    return Err(CollectError::Bad(format!(
                        "{} grasped in piles of {b} objects but {} in piles of {a}: one table is of one pile size",
                        source.display(),
                        first.display(),
                    )));
                }
            }
            all.add(t);
        }
        Ok(all)
    }

    /// A table file ([`PreGraspTable::write`]).
    pub fn read(path: &Path) -> Result<PreGraspTable, CollectError> {
        let bad =
            |why: String| CollectError::Bad(format!("pre-grasp table {}: {why}", path.display()));
        let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
        let t: PreGraspTable = serde_json::from_str(&text).map_err(|e| {
            bad(format!(
                "not a table of pre-grasps ({{\"objects\", \"pre_grasps\"}}): {e}"
            ))
        })?;
        if let Some(p) = t
            .pre_grasps
            .iter()
            .find(|p| p.shape.iter().any(|a| !a.is_finite()))
        {
            return Err(bad(format!(
                "pre-grasp {:?} has an angle that is not a number",
                p.shape
            )));
        }
        Ok(t)
    }

    /// Writes the table as JSON, a pre-grasp per line (kept tables diff
    /// line by line).
    pub fn write(&self, path: &Path) -> Result<(), CollectError> {
        let rows: Vec<String> = self
            .pre_grasps
            .iter()
            .map(|p| serde_json::to_string(p).expect("a pre-grasp serializes"))
            .collect();
        let pile = self
            .pile_count
            .map_or(String::new(), |n| format!("\"pile_count\": {n}, "));
        let text = format!(
            "{{\"objects\": {}, {pile}\"pre_grasps\": [\n{}\n]}}\n",
            serde_json::to_string(&self.objects).expect("a kind serializes"),
            rows.join(",\n")
        );
        std::fs::write(path, text).map_err(io_err(path))
    }

    /// The table of these trial logs (every trial read once).
    pub fn from_trial_logs(files: &[PathBuf]) -> Result<PreGraspTable, CollectError> {
        let mut by_shape: BTreeMap<[i64; 4], Vec<u64>> = BTreeMap::new();
        let mut kinds: Vec<ObjectKind> = Vec::new();
        let mut piles: Vec<u32> = Vec::new();
        handful_recorder::dataset::read_trials(files, Default::default(), &mut |row| {
            if !kinds.contains(&row.object_kind) {
                kinds.push(row.object_kind);
            }
            if !piles.contains(&row.pile_count) {
                piles.push(row.pile_count);
            }
            let g = row.pre_grasp;
            let shape = [g.spread, g.fingers[0], g.fingers[1], g.fingers[2]].map(f64::to_degrees);
            let held = by_shape.entry(key(shape)).or_default();
            let n = row.label as usize;
            if held.len() <= n {
                held.resize(n + 1, 0);
            }
            held[n] += 1;
        })
        .map_err(|e| CollectError::Bad(e.to_string()))?;
        let objects = match kinds[..] {
            [one] => one,
            [] => {
                return Err(CollectError::Bad(format!(
                    "{} trial log(s) hold no labelled trial",
                    files.len()
                )))
            }
            _ => {
                let names: Vec<&str> = kinds.iter().map(|k| k.name()).collect();
                return Err(CollectError::Bad(format!(
                    "the trial logs mix object kinds ({}): one table is of one kind",
                    names.join(", ")
                )));
            }
        };
        Ok(PreGraspTable {
            objects,
            pile_count: match piles[..] {
                [one] => Some(one),
                _ => None,
            },
            pre_grasps: by_shape
                .into_iter()
                .map(|(key, held)| PreGraspStats {
                    shape: key.map(|v| v as f64 / 100.0),
                    held,
                })
                .collect(),
        })
    }

    /// Adds another table's counts, pre-grasp by pre-grasp (a pile size
    /// not known in either is not known in the sum).
    fn add(&mut self, other: &PreGraspTable) {
        if other.pile_count != self.pile_count {
            self.pile_count = None;
        }
        let mut by_shape: BTreeMap<[i64; 4], PreGraspStats> = self
            .pre_grasps
            .drain(..)
            .map(|p| (key(p.shape), p))
            .collect();
        for p in &other.pre_grasps {
            let mine = by_shape
                .entry(key(p.shape))
                .or_insert_with(|| PreGraspStats {
                    shape: p.shape,
                    held: Vec::new(),
                });
            if mine.held.len() < p.held.len() {
                mine.held.resize(p.held.len(), 0);
            }
            for (m, o) in mine.held.iter_mut().zip(&p.held) {
                *m += o;
            }
        }
        self.pre_grasps = by_shape.into_values().collect();
    }

    /// Refuses a table of another object kind than `objects` (or than the
    /// kind whose first pass chooses its pre-grasps: cubes for foam
    /// cubes, [`ObjectKind::first_pass_kind`]).
    pub fn expect_objects(&self, objects: ObjectKind) -> Result<(), CollectError> {
        if self.objects != objects && self.objects != objects.first_pass_kind() {
            return Err(CollectError::Bad(format!(
                "the pre-grasps are of {}s, not {}s",
                self.objects.name(),
                objects.name()
            )));
        }
        Ok(())
    }

    /// The paper's second pass: the `k` pre-grasps that most often held
    /// one or more objects; ties go to the one with more trials, then to
    /// the smaller angles.
    pub fn select(&self, k: usize) -> Vec<SelectedPreGrasp> {
        rank_pre_grasps(&self.pre_grasps, success_rate)
            .into_iter()
            .take(k)
            .map(|p| SelectedPreGrasp {
                shape: p.shape,
                trials: p.trials(),
                successes: p.successes(),
                success_rate: success_rate(p),
            })
            .collect()
    }
}

/// The trial logs in a collection's directory (of one shard's files
/// only, with `shard`), in name order.
pub(crate) fn trial_logs(dir: &Path, shard: Option<Shard>) -> Result<Vec<PathBuf>, CollectError> {
    let prefix = shard.map(crate::file_prefix);
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(io_err(dir))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .filter(|p| match &prefix {
            Some(prefix) => p
                .file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with(prefix.as_str())),
            None => true,
        })
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(CollectError::Bad(format!(
            "{} holds no trial logs to read pre-grasps from",
            dir.display()
        )));
    }
    Ok(files)
}

/// `stats` best first by `score`; ties go to the one with more trials,
/// then to the smaller angles. How the second pass and the pick policies
/// choose among a first pass's pre-grasps.
pub fn rank_pre_grasps<'a>(
    stats: impl IntoIterator<Item = &'a PreGraspStats>,
    score: impl Fn(&PreGraspStats) -> f64,
) -> Vec<&'a PreGraspStats> {
    let mut all: Vec<&PreGraspStats> = stats.into_iter().collect();
    all.sort_by(|a, b| {
        score(b)
            .total_cmp(&score(a))
            .then(b.trials().cmp(&a.trials()))
            .then(a.shape.partial_cmp(&b.shape).expect("finite"))
    });
    all
}

/// Each of `stats` with the trials of its neighbours on the paper's grid
/// (one step or less in every angle, [`paper_neighbours`]) added to its
/// own, in the same order. A pre-grasp's share of exactly n in a first
/// pass of 10 or 6 trials is mostly luck when the best of thousands is
/// taken; its neighbours grasp nearly alike, and pooled they predict what
/// the pre-grasp does on other piles better than its own trials do.
pub fn pooled_with_neighbours(stats: &[PreGraspStats]) -> Vec<PreGraspStats> {
    let index: std::collections::HashMap<[i64; 4], usize> = stats
        .iter()
        .enumerate()
        .map(|(i, s)| (key(s.shape), i))
        .collect();
    stats
        .iter()
        .map(|s| {
            let mut held = s.held.clone();
            for n in paper_neighbours(s.shape) {
                if let Some(&j) = index.get(&key(n)) {
                    let other = &stats[j].held;
                    if other.len() > held.len() {
                        held.resize(other.len(), 0);
                    }
                    for (h, o) in held.iter_mut().zip(other) {
                        *h += o;
                    }
                }
            }
            PreGraspStats {
                shape: s.shape,
                held,
            }
        })
        .collect()
}

/// The share of a pre-grasp's trials that held one or more objects.
pub fn success_rate(s: &PreGraspStats) -> f64 {
    s.successes() as f64 / s.trials().max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stats(shape: PreShape, held: &[u64]) -> PreGraspStats {
        PreGraspStats {
            shape,
            held: held.to_vec(),
        }
    }

    #[test]
    fn pooling_adds_the_grid_neighbours_trials_and_no_others() {
        let table = vec![
            stats([40.0, 48.0, 60.0, 60.0], &[0, 10]),
            // One step in the spread and F3: a neighbour.
            stats([60.0, 48.0, 60.0, 66.0], &[4, 2, 4]),
            // One step in F2: a neighbour of the first; of the second too
            // (one step in the spread, F2 and F3).
            stats([40.0, 48.0, 54.0, 60.0], &[6]),
            // Two spread steps away: not a neighbour of the first.
            stats([80.0, 48.0, 60.0, 60.0], &[0, 0, 0, 6]),
        ];
        let pooled = pooled_with_neighbours(&table);
        assert_eq!(pooled.len(), 4);
        assert_eq!(pooled[0].shape, table[0].shape);
        assert_eq!(pooled[0].held, vec![10, 12, 4]);
        assert_eq!(pooled[0].trials(), 26);
        // The spread-60 one neighbours all three others.
        assert_eq!(pooled[1].held, vec![10, 12, 4, 6]);
        assert_eq!(pooled[2].held, vec![10, 12, 4]);
        assert_eq!(pooled[3].held, vec![4, 2, 4, 6]);
        // The share of exactly one: the lucky 10 of 10 is pulled down.
        assert!((pooled[0].share_exactly(1) - 12.0 / 26.0).abs() < 1e-12);
        // Off the grid's steps nothing pools.
        let off = vec![
            stats([0.0, 30.0, 30.0, 30.0], &[4, 5, 1]),
            stats([40.0, 60.0, 60.0, 60.0], &[0, 2, 3, 5]),
        ];
        assert_eq!(pooled_with_neighbours(&off), off);
    }
}
