//! `handful record`: the bus (this host's iceoryx2 services of one robot,
//! or of several into one file) into MCAP trial logs, as the collector
//! writes them. Every message
//! subscribed to is written as it arrives (each topic in its publish
//! order); trial records (labels) are written at each trial's end and
//! again whenever a label comes, late ones included.
//!
//! On stop (SIGINT, SIGTERM) the waiting messages are drained and the file
//! is finished with its summary and indexes. A recorder killed outright
//! leaves a file without them; `handful recover` restores everything up to
//! its last complete chunk.

use std::collections::BTreeMap;
use std::path::PathBuf;

pub use crate::parts::{next_part, parts};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::Serialize;

use handful_bus::ipc::{IpcError, IpcNode, IpcSubscriber, IpcWake};
use handful_bus::order::StampOrder;
use handful_bus::trials::{TrialBook, TrialEntry};
use handful_core::msg::{ArmState, CountEstimate, HandState, SceneState, TrialEvent, TrialPhase};
use handful_core::topic::{RobotName, Topic};

use crate::format::{Compression, Gap, SessionInfo};
use crate::writer::{TrialLogWriter, WriteError};

/// Longest sleep between two looks at the ports with nothing announced.
const WAKE_TIMEOUT: Duration = Duration::from_millis(5);

/// How a recording is cut into files.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum SplitFiles {
    /// One file: `--out` is the file.
    None,
    /// One file per trial: `--out` is a directory of `trial-<id>.mcap`.
    PerTrial,
}

#[derive(Clone, Debug)]
pub struct RecordRequest {
    pub out: PathBuf,
    pub split: SplitFiles,
    pub robot: RobotName,
    /// Further robots recorded into the same file, each on its own
    /// channels (one file only: no per-trial split, no resume).
    pub more_robots: Vec<RobotName>,
    /// Topics recorded (default: all).
    pub topics: Vec<Topic>,
    pub compression: Compression,
    pub sensor_profile: String,
    /// Go on from a recorder that stopped: a file that exists is left as
    /// it is and the next part written beside it (`trials.2.mcap`, ...).
    pub resume: bool,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct RecordReport {
    pub files: Vec<String>,
    pub messages: u64,
    pub trials: u64,
    /// Trials whose records a resumed recorder wrote from the bus's
    /// history (they ended while no recorder ran).
    pub trials_filled_in: u64,
    /// Gaps marked (a source's seq jumped) and the messages they miss.
    pub gaps: u64,
    pub missing: u64,
    pub wall_seconds: f64,
}

/// A recorder's share of the bus's trial history: the books it answers
/// from, one per robot of [`RecordRequest::robots`] in that order, and
/// (resuming) how to ask the others, once its subscriptions exist (so that
/// every trial is either in the answer or received live).
pub struct Trials<'a> {
    pub books: &'a [TrialBook],
    pub ask: Option<&'a dyn Fn() -> BTreeMap<u64, TrialEntry>>,
}

/// The trials a resumed recorder writes from the bus's history: labelled
/// there but not, or otherwise, in the recording's earlier files.
fn missed(req: &RecordRequest, known: &BTreeMap<u64, TrialEntry>) -> Vec<TrialEntry> {
    if !req.resume || known.is_empty() {
        return Vec::new();
    }
    let files: Vec<PathBuf> = match req.split {
        SplitFiles::None => parts(&req.out),
        SplitFiles::PerTrial => std::fs::read_dir(&req.out)
            .map(|d| {
                d.filter_map(|e| e.ok().map(|e| e.path()))
                    .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
                    .collect()
            })
            .unwrap_or_default(),
    };
    let mut recorded: BTreeMap<u64, Option<u32>> = BTreeMap::new();
    for f in &files {
        // Only the trial records: no message decoded.
        match crate::reader::scan_file_topics(f, &|_| false, &mut |_| {}) {
            Ok(scan) => {
                for ((robot, id), rec) in scan.trials {
                    if robot == req.robot.as_str() {
                        recorded.insert(id, rec.label);
                    }
                }
            }
            Err(e) => tracing::warn!("earlier part {}: {e}", f.display()),
        }
    }
    known
        .iter()
        .filter(|(id, t)| {
            t.labelled
                .is_some_and(|l| recorded.get(*id) != Some(&l.label.get()))
        })
        .map(|(_, t)| t.clone())
        .collect()
}

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Write(#[from] WriteError),
    #[error("{path}: {why}")]
    Io { path: String, why: String },
    #[error("{0}")]
    Request(String),
}

impl RecordRequest {
    /// Every robot recorded, the first the session's.
    pub fn robots(&self) -> Vec<RobotName> {
        let mut all = vec![self.robot.clone()];
        for r in &self.more_robots {
            if !all.contains(r) {
                all.push(r.clone());
            }
        }
        all
    }

    fn check(&self) -> Result<(), RecordError> {
        if self.robots().len() > 1 {
            if self.split == SplitFiles::PerTrial {
                return Err(RecordError::Request(
                    "several robots go into one file: --split per-trial takes one robot (their trials interleave)".into(),
                ));
            }
            if self.resume {
                return Err(RecordError::Request(
                    "--resume takes one robot (the trial history is asked per robot)".into(),
                ));
            }
        }
        Ok(())
    }
}

/// One robot's subscriptions.
struct Subs {
    robot: RobotName,
    hand: Option<IpcSubscriber<HandState>>,
    arm: Option<IpcSubscriber<ArmState>>,
    event: Option<IpcSubscriber<TrialEvent>>,
    estimate: Option<IpcSubscriber<CountEstimate>>,
    scene: Option<IpcSubscriber<SceneState>>,
}

/// One message of any topic, as a round of draining collects them (hand
/// states dominate a round: boxing them would only add allocations).
#[allow(clippy::large_enum_variant)]
enum Item {
    Hand(HandState),
    Arm(ArmState),
    Event(TrialEvent),
    Estimate(CountEstimate),
    // 20 KB against the others' 1 KB: boxed, so a round's vector stays small.
    Scene(Box<SceneState>),
}

impl Item {
    /// Where the item goes in the file: by stamp, and at one stamp the
    /// sensor readings before what describes them (the hand and arm state
    /// at `t`, then the scene, then an event or estimate at `t`), the order
    /// in which a source produces them. The live estimator orders its
    /// input the same way ([`handful_core::topic::Topic::tie_rank`]).
    fn order(&self) -> (u64, u8) {
        let (stamp, topic) = match self {
            Item::Hand(m) => (m.stamp_ns, Topic::HandState),
            Item::Arm(m) => (m.stamp_ns, Topic::ArmState),
            Item::Event(m) => (m.stamp_ns, Topic::TrialEvent),
            Item::Estimate(m) => (m.stamp_ns, Topic::EstimateCount),
            Item::Scene(m) => (m.stamp_ns, Topic::SimScene),
        };
        (stamp, topic.tie_rank())
    }
}

/// The last seq and stamp seen per topic, to find gaps.
#[derive(Default)]
struct GapWatch {
    last: std::collections::HashMap<(RobotName, Topic), (u64, u64)>,
}

impl GapWatch {
    fn see(&mut self, robot: &RobotName, topic: Topic, seq: u64, stamp: u64) -> Option<Gap> {
        let before = self.last.insert((robot.clone(), topic), (seq, stamp));
        match before {
            Some((last, from)) if seq > last + 1 => Some(Gap {
                robot: robot.clone(),
                topic: topic.path().to_string(),
                last_seq: last,
                next_seq: seq,
                from_ns: from,
                to_ns: stamp,
            }),
            _ => None,
        }
    }
}

struct Files {
    req: RecordRequest,
    writer: Option<TrialLogWriter<std::io::BufWriter<std::fs::File>>>,
    report: RecordReport,
}

impl Files {
    fn path_for(&self, trial: u64) -> PathBuf {
        let path = match self.req.split {
            SplitFiles::None => self.req.out.clone(),
            SplitFiles::PerTrial => self.req.out.join(format!("trial-{trial:06}.mcap")),
        };
        if self.req.resume {
            next_part(&path)
        } else {
            path
        }
    }

    fn open(
        &mut self,
        trial: u64,
    ) -> Result<&mut TrialLogWriter<std::io::BufWriter<std::fs::File>>, RecordError> {
        if self.writer.is_none() {
            let path = self.path_for(trial);
            let session = SessionInfo::new(self.req.robot.clone(), &self.req.sensor_profile, None);
            self.writer = Some(TrialLogWriter::create(
                &path,
                session,
                self.req.compression,
            )?);
            self.report.files.push(path.display().to_string());
        }
        Ok(self.writer.as_mut().expect("just opened"))
    }

    fn close(&mut self) -> Result<(), RecordError> {
        if let Some(w) = self.writer.take() {
            let stats = w.finish()?;
            self.report.messages += stats.messages;
            self.report.trials += stats.trials;
        }
        Ok(())
    }
}

/// Records until `stop` is set. `ready` is called once every subscription
/// exists (what is published before that is not seen: iceoryx2 keeps no
/// history for late subscribers).
pub fn record(
    req: &RecordRequest,
    trials: &Trials,
    stop: &AtomicBool,
    ready: &mut dyn FnMut(),
) -> Result<RecordReport, RecordError> {
    let started = Instant::now();
    req.check()?;
    if trials.books.len() != req.robots().len() {
        return Err(RecordError::Request(format!(
            "{} trial books for {} robots: one per robot",
            trials.books.len(),
            req.robots().len()
        )));
    }
    if req.split == SplitFiles::PerTrial {
        std::fs::create_dir_all(&req.out).map_err(|e| RecordError::Io {
            path: req.out.display().to_string(),
            why: e.to_string(),
        })?;
    } else if req.out.exists() && !req.resume {
        return Err(WriteError::Exists(req.out.display().to_string()).into());
    }
    let want = |t: Topic| req.topics.is_empty() || req.topics.contains(&t);
    let mut nodes = Vec::new();
    let mut all_subs = Vec::new();
    for robot in req.robots() {
        let node = IpcNode::new(&robot, "recorder")?;
        all_subs.push(Subs {
            robot,
            hand: want(Topic::HandState)
                .then(|| node.subscriber())
                .transpose()?,
            arm: want(Topic::ArmState)
                .then(|| node.subscriber())
                .transpose()?,
            event: want(Topic::TrialEvent)
                .then(|| node.subscriber())
                .transpose()?,
            estimate: want(Topic::EstimateCount)
                .then(|| node.subscriber())
                .transpose()?,
            scene: want(Topic::SimScene)
                .then(|| node.subscriber())
                .transpose()?,
        });
        nodes.push(node);
    }
    // Asleep between messages: the robots' publishers wake this side.
    let wakes = nodes
        .iter()
        .map(IpcNode::wake)
        .collect::<Result<Vec<_>, _>>()?;
    let mut files = Files {
        req: req.clone(),
        writer: None,
        report: RecordReport::default(),
    };
    let robot = req.robot.clone();
    // Trials that ended while no recorder ran: their events from the bus's
    // history, so that no label is lost.
    let known = trials.ask.map(|ask| ask()).unwrap_or_default();
    for t in missed(req, &known) {
        let id = t.labelled.map_or(0, |l| l.trial_id);
        let w = files.open(id)?;
        for e in t.start.iter().chain(t.labelled.iter()) {
            w.write_event(&robot, e)?;
            trials.books[0].note(e);
        }
        files.report.trials_filled_in += 1;
        if req.split == SplitFiles::PerTrial {
            files.close()?;
        }
    }
    if req.split == SplitFiles::None {
        // The file exists from the start: a recording that got nothing is
        // an empty log, not a missing file.
        files.open(0)?;
    }
    if files.report.trials_filled_in > 0 {
        tracing::info!(
            trials = files.report.trials_filled_in,
            "trial records filled in from the bus's history"
        );
    }
    ready();
    let mut current_trial = 0u64;
    // Per robot: hand, arm and trial messages in the one order the live
    // estimator also acts on (handful_bus::order); estimates and scenes
    // as they come.
    let mut orders: Vec<StampOrder<Item>> = all_subs.iter().map(|_| StampOrder::new()).collect();
    let mut gaps = GapWatch::default();
    // Gaps marked and messages they miss.
    let mut files_gaps = (0u64, 0u64);
    IpcWake::on_any(&wakes, |wait| -> Result<(), RecordError> {
        loop {
            // Read the flag before draining: what was sent before the stop is
            // still written.
            let stopping = stop.load(Ordering::Relaxed);
            let mut arrived = false;
            for ((subs, order), book) in all_subs.iter().zip(orders.iter_mut()).zip(trials.books) {
                let mut round: Vec<Item> = Vec::new();
                let mut drained = 0usize;
                macro_rules! drain {
                    ($sub:expr, $variant:ident, $topic:expr) => {
                        if let Some(s) = &$sub {
                            while let Some(m) = s.receive()? {
                                order.push($topic, m.stamp_ns, Item::$variant(m));
                                drained += 1;
                            }
                        }
                    };
                }
                // Events, the readings, events again: see handful_bus::order.
                drain!(subs.event, Event, Topic::TrialEvent);
                drain!(subs.hand, Hand, Topic::HandState);
                drain!(subs.arm, Arm, Topic::ArmState);
                drain!(subs.event, Event, Topic::TrialEvent);
                if let Some(s) = &subs.estimate {
                    while let Some(m) = s.receive()? {
                        round.push(Item::Estimate(m));
                    }
                }
                if let Some(s) = &subs.scene {
                    while let Some(m) = s.receive()? {
                        round.push(Item::Scene(Box::new(m)));
                    }
                }
                arrived |= drained > 0 || !round.is_empty();
                let mut placed: Vec<Item> = std::iter::from_fn(|| order.pop()).collect();
                if stopping {
                    placed.extend(order.drain());
                }
                // Estimates and scenes merged in by stamp (stable: the placed
                // messages keep their order).
                placed.append(&mut round);
                placed.sort_by_key(Item::order);
                let robot = &subs.robot;
                for item in &placed {
                    if let Item::Event(e) = item {
                        if req.split == SplitFiles::PerTrial
                            && e.phase == TrialPhase::Approach
                            && e.trial_id != current_trial
                        {
                            files.close()?;
                            current_trial = e.trial_id;
                        }
                        if files.writer.is_none() {
                            current_trial = e.trial_id;
                        }
                    }
                    let w = files.open(current_trial)?;
                    let gap = match item {
                        Item::Hand(m) => gaps.see(robot, Topic::HandState, m.seq, m.stamp_ns),
                        Item::Arm(m) => gaps.see(robot, Topic::ArmState, m.seq, m.stamp_ns),
                        _ => None,
                    };
                    if let Some(g) = gap {
                        tracing::warn!(
                            robot = %g.robot,
                            topic = %g.topic,
                            missing = g.missing(),
                            "gap: messages lost on the way (marked in the file)"
                        );
                        w.write_gap(&g)?;
                        handful_bus::stats::topic(&g.topic).add_lost(g.missing());
                        files_gaps.0 += 1;
                        files_gaps.1 += g.missing();
                    }
                    match item {
                        Item::Event(e) => {
                            w.write_event(robot, e)?;
                            book.note(e);
                        }
                        Item::Hand(m) => w.write(robot, m)?,
                        Item::Arm(m) => w.write(robot, m)?,
                        Item::Estimate(m) => w.write(robot, m)?,
                        Item::Scene(m) => w.write(robot, m.as_ref())?,
                    }
                }
            }
            if stopping {
                break;
            }
            if !arrived {
                // The timeout bounds the wait should a wake-up be lost (and
                // releases what the order holds past its wait).
                wait(WAKE_TIMEOUT)?;
            }
        }
        Ok(())
    })??;
    files.close()?;
    let mut report = files.report;
    (report.gaps, report.missing) = files_gaps;
    report.wall_seconds = started.elapsed().as_secs_f64();
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_seq_jump_is_a_gap_and_a_restart_or_a_repeat_is_not() {
        let (r, o) = (
            "r".parse::<RobotName>().unwrap(),
            "o".parse::<RobotName>().unwrap(),
        );
        let mut w = GapWatch::default();
        assert_eq!(w.see(&r, Topic::HandState, 5, 50), None);
        assert_eq!(w.see(&r, Topic::HandState, 6, 60), None);
        // Another topic and another robot keep their own count.
        assert_eq!(w.see(&r, Topic::ArmState, 100, 61), None);
        assert_eq!(w.see(&o, Topic::HandState, 900, 62), None);
        let g = w
            .see(&r, Topic::HandState, 10, 100)
            .expect("6 -> 10 misses 3");
        assert_eq!((g.last_seq, g.next_seq, g.missing()), (6, 10, 3));
        assert_eq!((g.from_ns, g.to_ns), (60, 100));
        assert_eq!(g.topic, "hand/state");
        // A source that starts again from 0 is a new run, not a gap.
        assert_eq!(w.see(&r, Topic::HandState, 0, 200), None);
        assert_eq!(w.see(&r, Topic::HandState, 1, 210), None);
        assert_eq!(w.see(&r, Topic::ArmState, 101, 211), None);
    }
}
