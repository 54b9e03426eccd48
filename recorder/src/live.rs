//! `handful record`: the bus (this host's iceoryx2 services of one robot)
//! into MCAP trial logs, as the collector writes them. Every message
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

pub use handful_core::parts::{next_part, parts};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::Serialize;

use handful_core::bus::ipc::{IpcError, IpcNode, IpcSubscriber};
use handful_core::bus::trials::{TrialBook, TrialEntry};
use handful_core::msg::{ArmState, CountEstimate, HandState, SceneState, TrialEvent, TrialPhase};
use handful_core::order::StampOrder;
use handful_core::topic::{RobotName, Topic};

use crate::format::{Compression, SessionInfo};
use crate::writer::{TrialLogWriter, WriteError};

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
    pub wall_seconds: f64,
}

/// A recorder's share of the bus's trial history: the book it answers
/// from, and (resuming) how to ask the others, once its subscriptions
/// exist (so that every trial is either in the answer or received live).
pub struct Trials<'a> {
    pub book: &'a TrialBook,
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
}

struct Subs {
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
    if req.split == SplitFiles::PerTrial {
        std::fs::create_dir_all(&req.out).map_err(|e| RecordError::Io {
            path: req.out.display().to_string(),
            why: e.to_string(),
        })?;
    } else if req.out.exists() && !req.resume {
        return Err(WriteError::Exists(req.out.display().to_string()).into());
    }
    let node = IpcNode::new(&req.robot, "recorder")?;
    let want = |t: Topic| req.topics.is_empty() || req.topics.contains(&t);
    let subs = Subs {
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
    };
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
            trials.book.note(e);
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
    let mut round: Vec<Item> = Vec::new();
    // Hand, arm and trial messages in the one order the live estimator
    // also acts on (handful_core::order); estimates and scenes as they come.
    let mut order: StampOrder<Item> = StampOrder::new();
    loop {
        // Read the flag before draining: what was sent before the stop is
        // still written.
        let stopping = stop.load(Ordering::Relaxed);
        round.clear();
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
        // Events, the readings, events again: see handful_core::order.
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
        let arrived = drained > 0 || !round.is_empty();
        let mut placed: Vec<Item> = std::iter::from_fn(|| order.pop()).collect();
        if stopping {
            placed.extend(order.drain());
        }
        // Estimates and scenes merged in by stamp (stable: the placed
        // messages keep their order).
        placed.append(&mut round);
        placed.sort_by_key(Item::order);
        let round = placed;
        for item in &round {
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
            match item {
                Item::Event(e) => {
                    w.write_event(&robot, e)?;
                    trials.book.note(e);
                }
                Item::Hand(m) => w.write(&robot, m)?,
                Item::Arm(m) => w.write(&robot, m)?,
                Item::Estimate(m) => w.write(&robot, m)?,
                Item::Scene(m) => w.write(&robot, m.as_ref())?,
            }
        }
        if stopping {
            break;
        }
        if !arrived {
            std::thread::sleep(Duration::from_micros(200));
        }
    }
    files.close()?;
    let mut report = files.report;
    report.wall_seconds = started.elapsed().as_secs_f64();
    Ok(report)
}
