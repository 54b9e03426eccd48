//! The dataset reader: from any set of trial logs, one row per labelled
//! trial with the paper's inputs at the moment before the lift.
//!
//! Files are read one at a time in path order and each trial is emitted
//! once its file is read (so a later `label` record wins), in the order
//! the trials ended: memory holds one file and its rows, never the set.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Serialize;

use handful_core::msg::{ArmState, HandState, ObjectKind, PreGrasp, TrialPhase, CELLS_PER_PAD};

use crate::reader::{scan_file_raw, ReadError};
use handful_core::topic::Topic;

/// The hand and arm state at one moment.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Frame {
    pub hand: HandState,
    pub arm: ArmState,
}

/// One labelled trial.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TrialRow {
    pub file: String,
    pub robot: String,
    pub trial_id: u64,
    pub pre_grasp: PreGrasp,
    pub object_kind: ObjectKind,
    pub pile_count: u32,
    /// The pile the trial grasped in, where its record names one.
    pub pile: Option<String>,
    /// Objects that stayed in the hand.
    pub label: u32,
    /// The last hand and arm states at or before the `closed` event.
    pub before_lift: Frame,
    /// The last ones at or before the `settled` event.
    pub after_lift: Option<Frame>,
    /// With [`DatasetOptions::closing`]: every hand state from the
    /// `approach` event to the `closed` one (the hand going down and
    /// closing).
    pub closing: Vec<HandState>,
    /// With [`DatasetOptions::frames`]: every hand state from the `start`
    /// event to the `end` one, with the wrist as last read.
    #[serde(skip)]
    pub frames: Vec<Observation>,
}

/// Values per observation: the paper's 106 inputs, then the wrist wrench.
pub const OBSERVATION_LEN: usize = PAPER_INPUTS + 6;

/// One hand state of a trial and the wrist wrench of the arm state last
/// read before it (zero before the first), as [`observation_names`]
/// orders them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observation {
    pub stamp_ns: u64,
    pub state: [f32; OBSERVATION_LEN],
}

/// The names of the paper's inputs (joints, the palm's and each finger's
/// 24 cells, the strain gauges) and then the wrist wrench's: the one
/// column order of every table of them.
pub fn observation_names() -> Vec<String> {
    let mut n: Vec<String> = handful_core::hand::joint::NAMES
        .iter()
        .map(|s| s.to_string())
        .collect();
    for pad in ["palm", "f1", "f2", "f3"] {
        n.extend((0..CELLS_PER_PAD).map(|k| format!("{pad}_{k}")));
    }
    n.extend(["strain_f1", "strain_f2", "strain_f3"].map(String::from));
    n.extend(["fx", "fy", "fz", "tx", "ty", "tz"].map(|w| format!("wrist_{w}")));
    n
}

/// The paper's 106 inputs of a hand state: joints, tactile (palm, F1,
/// F2, F3), strain.
pub fn paper_inputs_of(h: &HandState) -> [f64; PAPER_INPUTS] {
    let mut out = [0.0; PAPER_INPUTS];
    out[..7].copy_from_slice(&h.joints);
    let t = &h.tactile;
    for (k, pad) in [&t.palm, &t.f1, &t.f2, &t.f3].iter().enumerate() {
        out[7 + k * CELLS_PER_PAD..7 + (k + 1) * CELLS_PER_PAD].copy_from_slice(&pad[..]);
    }
    out[PAPER_INPUTS - 3..].copy_from_slice(&h.strain);
    out
}

impl Observation {
    pub fn of(hand: &HandState, wrench: [f64; 6]) -> Self {
        let mut state = [0.0f32; OBSERVATION_LEN];
        for (o, v) in state
            .iter_mut()
            .zip(paper_inputs_of(hand).iter().chain(&wrench))
        {
            *o = *v as f32;
        }
        Observation {
            stamp_ns: hand.stamp_ns,
            state,
        }
    }
}

/// Values per paper row: 7 joints, 96 tactile cells, 3 strain gauges.
pub const PAPER_INPUTS: usize = 7 + 4 * CELLS_PER_PAD + 3;

impl TrialRow {
    /// The paper's 106 inputs before the lift: joints, tactile (palm, F1,
    /// F2, F3), strain.
    pub fn paper_inputs(&self) -> [f64; PAPER_INPUTS] {
        paper_inputs_of(&self.before_lift.hand)
    }

    /// The paper's data point: the 106 inputs and the label.
    pub fn paper_row(&self) -> [f64; PAPER_INPUTS + 1] {
        let mut out = [0.0; PAPER_INPUTS + 1];
        out[..PAPER_INPUTS].copy_from_slice(&self.paper_inputs());
        out[PAPER_INPUTS] = self.label as f64;
        out
    }

    pub fn split(&self, fractions: SplitFractions) -> Split {
        Split::of_trial(&self.robot, self.trial_id, self.pile.as_deref(), fractions)
    }
}

#[derive(Clone, Copy, Debug, Default)]
pub struct DatasetOptions {
    /// Keep the closing phase's hand states in each row.
    pub closing: bool,
    /// Keep every hand state of each trial, with the wrist.
    pub frames: bool,
}

/// What a read found besides the rows.
#[derive(Clone, Debug, Default, Serialize)]
pub struct DatasetStats {
    pub files: usize,
    pub rows: u64,
    /// Trials without a label or without a before-lift frame.
    pub skipped: u64,
    pub problems: Vec<String>,
    /// The seeds of the files' sessions, sorted, each once.
    pub seeds: Vec<u64>,
}

/// Which part of the data a trial belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    Train,
    Validation,
    Test,
}

/// Shares of train and validation; the rest is test.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SplitFractions {
    pub train: f64,
    pub validation: f64,
}

impl SplitFractions {
    /// The paper's simulation split: 60 / 20 / 20.
    pub const SIM: SplitFractions = SplitFractions {
        train: 0.6,
        validation: 0.2,
    };
    /// The paper's transfer-learning split: 40 / 10 / 50.
    pub const TRANSFER: SplitFractions = SplitFractions {
        train: 0.4,
        validation: 0.1,
    };
}

impl Split {
    /// A trial's split: by its pile where it names one (every trial of a
    /// pile in the same split, so that no pile is in two), else by its
    /// robot and trial id. The same trial always lands in the same split,
    /// whatever files it is read from and in what order.
    pub fn of_trial(robot: &str, trial_id: u64, pile: Option<&str>, f: SplitFractions) -> Split {
        match pile {
            Some(p) => Split::of_pile(p, f),
            None => Split::of(robot, trial_id, f),
        }
    }

    /// By a hash of the pile's name: FNV-1a, then a 64-bit finaliser
    /// (SplitMix64's), as names that differ only in their last characters
    /// differ only in FNV-1a's low bits.
    pub fn of_pile(pile: &str, f: SplitFractions) -> Split {
        let mut z = fnv1a(b"pile/".iter().copied().chain(pile.bytes()));
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        Split::from_hash(z ^ (z >> 31), f)
    }

    /// By a hash of robot and trial id.
    pub fn of(robot: &str, trial_id: u64, f: SplitFractions) -> Split {
        let bytes = robot.bytes().chain([b'/']).chain(trial_id.to_le_bytes());
        Split::from_hash(fnv1a(bytes), f)
    }

    fn from_hash(h: u64, f: SplitFractions) -> Split {
        let u = (h >> 11) as f64 / (1u64 << 53) as f64;
        if u < f.train {
            Split::Train
        } else if u < f.train + f.validation {
            Split::Validation
        } else {
            Split::Test
        }
    }
}

/// FNV-1a: fixed, unlike std's randomised hasher.
fn fnv1a(bytes: impl Iterator<Item = u8>) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// A robot's latest hand and arm states, still as JSON (most are never
/// needed: only the ones at the close and after the lift are decoded), and
/// its open trial.
#[derive(Default)]
struct Latest {
    hand: Vec<u8>,
    arm: Vec<u8>,
    trial: Option<u64>,
}

impl Latest {
    fn frame(&self) -> Option<Frame> {
        Some(Frame {
            hand: serde_json::from_slice(&self.hand).ok()?,
            arm: serde_json::from_slice(&self.arm).ok()?,
        })
    }
}

/// One trial being put together while its file is read.
#[derive(Default)]
struct Partial {
    order: usize,
    pre_grasp: Option<PreGrasp>,
    object_kind: ObjectKind,
    pile_count: u32,
    pile: Option<String>,
    label: Option<u32>,
    before: Option<Frame>,
    after: Option<Frame>,
    closing: Vec<HandState>,
    in_closing: bool,
    frames: Vec<Observation>,
    /// Between the `start` and `end` events.
    open: bool,
}

/// Reads `files` (in path order) and hands every labelled trial to
/// `on_row`.
pub fn read_trials(
    files: &[PathBuf],
    opts: DatasetOptions,
    on_row: &mut dyn FnMut(TrialRow),
) -> Result<DatasetStats, ReadError> {
    let mut files = files.to_vec();
    files.sort();
    let mut stats = DatasetStats::default();
    for path in &files {
        let name = path.display().to_string();
        let mut trials: BTreeMap<(String, u64), Partial> = BTreeMap::new();
        // The latest hand and arm state of each robot, and its open trial.
        let mut last: BTreeMap<String, Latest> = BTreeMap::new();
        let mut ended = 0usize;
        let scan = scan_file_raw(path, &mut |m| {
            let robot = m.robot.to_string();
            match m.topic {
                Topic::HandState => {
                    let latest = last.entry(robot.clone()).or_default();
                    latest.hand.clear();
                    latest.hand.extend_from_slice(m.data);
                    if opts.frames {
                        let open = latest
                            .trial
                            .and_then(|id| trials.get_mut(&(robot.clone(), id)))
                            .filter(|p| p.open);
                        if let Some(p) = open {
                            // The arm state is decoded only for a frame
                            // kept: most are replaced unread.
                            let wrench = if latest.arm.is_empty() {
                                Some([0.0; 6])
                            } else {
                                serde_json::from_slice::<ArmState>(&latest.arm)
                                    .ok()
                                    .map(|a| a.wrench)
                            };
                            match (serde_json::from_slice::<HandState>(m.data), wrench) {
                                (Ok(h), Some(w)) => p.frames.push(Observation::of(&h, w)),
                                _ => return false,
                            }
                        }
                    }
                    if opts.closing {
                        if let Some(p) = latest.trial.and_then(|id| trials.get_mut(&(robot, id))) {
                            if p.in_closing {
                                match serde_json::from_slice(m.data) {
                                    Ok(h) => p.closing.push(h),
                                    Err(_) => return false,
                                }
                            }
                        }
                    }
                    true
                }
                Topic::ArmState => {
                    let latest = last.entry(robot).or_default();
                    latest.arm.clear();
                    latest.arm.extend_from_slice(m.data);
                    true
                }
                Topic::TrialEvent => {
                    let Ok(e) = serde_json::from_slice::<handful_core::msg::TrialEvent>(m.data)
                    else {
                        return false;
                    };
                    let latest = last.entry(robot.clone()).or_default();
                    latest.trial = Some(e.trial_id);
                    let p = trials.entry((robot, e.trial_id)).or_default();
                    p.pre_grasp = Some(e.pre_grasp);
                    p.object_kind = e.object_kind;
                    p.pile_count = e.pile_count;
                    if e.label.get().is_some() {
                        p.label = e.label.get();
                    }
                    match e.phase {
                        TrialPhase::Start => {
                            p.open = true;
                            p.frames.clear();
                        }
                        TrialPhase::Approach => {
                            // A re-grasp approaches again: its closing
                            // phase starts over (as the live tracker's).
                            p.in_closing = true;
                            p.closing.clear();
                        }
                        TrialPhase::Closed => {
                            p.in_closing = false;
                            p.before = latest.frame();
                        }
                        TrialPhase::Settled => p.after = latest.frame(),
                        TrialPhase::End => {
                            p.open = false;
                            p.order = ended;
                            ended += 1;
                        }
                        _ => {}
                    }
                    true
                }
                Topic::EstimateCount | Topic::SimScene | Topic::PickRound => true,
            }
        })?;
        stats.files += 1;
        if let Some(seed) = scan.session.as_ref().and_then(|s| s.seed) {
            if let Err(at) = stats.seeds.binary_search(&seed) {
                stats.seeds.insert(at, seed);
            }
        }
        stats
            .problems
            .extend(scan.problems.iter().map(|p| format!("{name}: {p}")));
        // Labels from the trial records win over the events'; piles come
        // from the records alone.
        for ((robot, id), t) in &scan.trials {
            if let Some(p) = trials.get_mut(&(robot.clone(), *id)) {
                if t.label.is_some() {
                    p.label = t.label;
                }
                p.pile = t.pile.clone();
            }
        }
        let mut rows: Vec<(usize, TrialRow)> = Vec::new();
        for ((robot, trial_id), p) in trials {
            match (p.label, p.before, p.pre_grasp) {
                (Some(label), Some(before_lift), Some(pre_grasp)) => rows.push((
                    p.order,
                    TrialRow {
                        file: name.clone(),
                        robot,
                        trial_id,
                        pre_grasp,
                        object_kind: p.object_kind,
                        pile_count: p.pile_count,
                        pile: p.pile,
                        label,
                        before_lift,
                        after_lift: p.after,
                        closing: p.closing,
                        frames: p.frames,
                    },
                )),
                _ => stats.skipped += 1,
            }
        }
        rows.sort_by_key(|(order, r)| (*order, r.trial_id));
        for (_, row) in rows {
            stats.rows += 1;
            on_row(row);
        }
    }
    Ok(stats)
}

#[cfg(test)]
mod pile_split_tests {
    use super::*;

    #[test]
    fn piles_split_in_the_fractions_asked_for_and_always_the_same_way() {
        let names: Vec<String> = (0..20_000).map(|p| format!("s7-p{p}")).collect();
        let share = |which: Split| {
            names
                .iter()
                .filter(|n| Split::of_pile(n, SplitFractions::SIM) == which)
                .count() as f64
                / names.len() as f64
        };
        for (which, want) in [
            (Split::Train, 0.6),
            (Split::Validation, 0.2),
            (Split::Test, 0.2),
        ] {
            assert!(
                (share(which) - want).abs() < 0.015,
                "{which:?}: {}",
                share(which)
            );
        }
        // Pinned: a pile's split never changes between versions.
        let pinned: Vec<Split> = ["s7-p0", "s7-p1", "s7-p2", "s8-p0", "seed3"]
            .iter()
            .map(|n| Split::of_pile(n, SplitFractions::SIM))
            .collect();
        use Split::*;
        assert_eq!(pinned, [Test, Train, Validation, Test, Validation]);
    }
}
