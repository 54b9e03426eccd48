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
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use serde::Serialize;

use handful_bus::ipc::IpcError;
use handful_bus::reader::{read_until, BusReader};
use handful_bus::trials::{TrialBook, TrialEntry};
use handful_core::msg::{AnyMessage, TrialPhase};
use handful_core::topic::{RobotName, Topic};

use crate::format::{Compression, Gap, SessionInfo};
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

/// What `handful record` records, and where: its command line's flags
/// (the robot is the bus flags' `--robot`, set after parsing).
#[derive(Clone, Debug, clap::Args)]
pub struct RecordRequest {
    /// The trial log to write (a directory with --split per-trial).
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, value_enum, default_value_t = SplitFiles::None)]
    pub split: SplitFiles,
    /// Topics to record (default: all), e.g. hand/state arm/state.
    #[arg(long, num_args = 1.., value_parser = <Topic as std::str::FromStr>::from_str)]
    pub topics: Vec<Topic>,
    /// Further robots on this host to record into the same file, each on
    /// its own channels, comma-separated (--robot is the session's).
    #[arg(long, value_delimiter = ',')]
    pub more_robots: Vec<RobotName>,
    #[arg(long, default_value = "zstd")]
    pub compression: Compression,
    /// Leave Foxglove's 3D scene (its transforms and scene channels) out
    /// of the trial log.
    #[arg(long)]
    pub no_foxglove: bool,
    /// Go on from a recorder that stopped (killed, restarted by `handful
    /// up`): an existing file is left as it is and the next part written
    /// beside it (trials.2.mcap, ...), with the records of trials that
    /// ended in between, from the bus's history.
    #[arg(long)]
    pub resume: bool,
    /// The sensor profile to note in the session header.
    #[arg(long = "profile", value_name = "PROFILE", default_value = "unknown")]
    pub sensor_profile: String,
    /// The session's robot: the bus flags' `--robot`.
    #[arg(skip = RobotName::default())]
    pub robot: RobotName,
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
    #[error(transparent)]
    Net(#[from] handful_bus::net::NetError),
}

impl RecordRequest {
    /// Whether this recording resumes earlier parts: `resume` asked for,
    /// and the file (or, split per trial, the directory's files) already
    /// there. Only then is the bus asked what was missed: a first start
    /// has missed nothing.
    pub fn resumes_earlier_parts(&self) -> bool {
        self.resume
            && match self.split {
                SplitFiles::None => self.out.exists(),
                SplitFiles::PerTrial => {
                    std::fs::read_dir(&self.out).is_ok_and(|mut d| d.next().is_some())
                }
            }
    }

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
            let mut w = TrialLogWriter::create(&path, session, self.req.compression)?;
            w.set_foxglove(!self.req.no_foxglove);
            self.writer = Some(w);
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
        // Found now, not when the first trial's file would overwrite one.
        if !req.resume {
            let mut earlier: Vec<String> = std::fs::read_dir(&req.out)
                .map_err(|e| RecordError::Io {
                    path: req.out.display().to_string(),
                    why: e.to_string(),
                })?
                .filter_map(|e| e.ok()?.file_name().into_string().ok())
                .filter(|n| n.starts_with("trial-") && n.ends_with(".mcap"))
                .collect();
            earlier.sort();
            if let Some(first) = earlier.first() {
                return Err(RecordError::Request(format!(
                    "{} holds {} trial logs of an earlier recording ({first}, ...): give another --out, or --resume to add to them",
                    req.out.display(),
                    earlier.len()
                )));
            }
        }
    } else if req.out.exists() && !req.resume {
        return Err(WriteError::Exists(req.out.display().to_string()).into());
    }
    let mut readers = req
        .robots()
        .iter()
        .map(|robot| BusReader::open(robot, "recorder", &req.topics))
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
    let mut gaps = GapWatch::default();
    // Gaps marked and messages they miss.
    let mut files_gaps = (0u64, 0u64);
    let robots = req.robots();
    // Each robot's messages in the one order the live estimator also acts
    // on (handful_bus::order).
    read_until(
        &mut readers,
        stop,
        |robot, msg| -> Result<(), RecordError> {
            if let AnyMessage::Event(e) = &msg {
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
            let gap = match &msg {
                AnyMessage::Hand(m) => gaps.see(robot, Topic::HandState, m.seq, m.stamp_ns),
                AnyMessage::Arm(m) => gaps.see(robot, Topic::ArmState, m.seq, m.stamp_ns),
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
            w.record(robot, &msg)?;
            if let AnyMessage::Event(e) = &msg {
                if matches!(e.phase, TrialPhase::End | TrialPhase::Label) {
                    tracing::info!(
                        robot = %robot,
                        trial = e.trial_id,
                        label = ?e.label.get(),
                        "trial recorded"
                    );
                }
                let k = robots.iter().position(|r| r == robot).expect("one of ours");
                trials.books[k].note(e);
            }
            Ok(())
        },
    )?;
    files.close()?;
    let mut report = files.report;
    (report.gaps, report.missing) = files_gaps;
    report.wall_seconds = started.elapsed().as_secs_f64();
    Ok(report)
}

/// `handful record` on the process's Zenoh session: answers each robot's
/// trial history (a bridge of any of them that restarts asks for its last
/// trial), asks the bus for the trials this recording missed when it
/// resumes earlier parts (for up to `ask`), and records until `stop`.
pub fn record_on_bus(
    req: &RecordRequest,
    session: &zenoh::Session,
    ask: Duration,
    stop: &AtomicBool,
    ready: &mut dyn FnMut(),
) -> Result<RecordReport, RecordError> {
    let robots = req.robots();
    let books: Vec<TrialBook> = robots.iter().map(|_| TrialBook::default()).collect();
    let _answering = robots
        .iter()
        .zip(&books)
        .map(|(r, b)| b.serve(session, r, "recorder"))
        .collect::<Result<Vec<_>, _>>()?;
    let history = || {
        handful_bus::trials::ask(session, &req.robot, ask).unwrap_or_else(|e| {
            tracing::warn!("asking the bus for the trial history: {e}");
            Default::default()
        })
    };
    record(
        req,
        &Trials {
            books: &books,
            ask: req
                .resumes_earlier_parts()
                .then_some(&history as &dyn Fn() -> _),
        },
        stop,
        ready,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use handful_core::msg::TrialEvent;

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

    fn request(out: PathBuf, robot: &RobotName, resume: bool) -> RecordRequest {
        RecordRequest {
            out,
            split: SplitFiles::None,
            robot: robot.clone(),
            more_robots: Vec::new(),
            topics: Vec::new(),
            compression: Compression::Zstd,
            no_foxglove: false,
            sensor_profile: "ideal".into(),
            resume,
        }
    }

    fn scratch(tag: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("handful-record-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn only_a_resume_with_something_recorded_resumes_earlier_parts() {
        let dir = scratch("parts");
        let robot: RobotName = "r".parse().unwrap();
        let file = dir.join("trials.mcap");
        assert!(!request(file.clone(), &robot, true).resumes_earlier_parts());
        std::fs::write(&file, b"").unwrap();
        assert!(request(file.clone(), &robot, true).resumes_earlier_parts());
        assert!(!request(file, &robot, false).resumes_earlier_parts());
        let mut per_trial = request(dir.join("split"), &robot, true);
        per_trial.split = SplitFiles::PerTrial;
        std::fs::create_dir_all(&per_trial.out).unwrap();
        assert!(!per_trial.resumes_earlier_parts(), "an empty directory");
        std::fs::write(per_trial.out.join("trial-000000.mcap"), b"").unwrap();
        assert!(per_trial.resumes_earlier_parts());
        let _ = std::fs::remove_dir_all(&dir);
    }

    fn session() -> zenoh::Session {
        let args = handful_bus::BusArgs {
            no_multicast_scouting: true,
            ..handful_bus::BusArgs::default()
        };
        handful_bus::net::open_session(&args).unwrap()
    }

    fn event(trial_id: u64, phase: TrialPhase, stamp_ns: u64, label: Option<u32>) -> TrialEvent {
        TrialEvent {
            stamp_ns,
            trial_id,
            phase,
            label: label.into(),
            ..Default::default()
        }
    }

    /// The publishers a test source used: kept until the recording ends
    /// (a publisher's samples go with it).
    type Sent = Vec<Box<dyn std::any::Any>>;

    /// Records what `send` publishes once the recorder is ready, then stops.
    fn record_once(
        req: &RecordRequest,
        session: &zenoh::Session,
        send: &dyn Fn(&handful_bus::ipc::IpcNode) -> Sent,
    ) -> RecordReport {
        let stop = AtomicBool::new(false);
        let node = handful_bus::ipc::IpcNode::new(&req.robot, "test-source").unwrap();
        let mut alive = Sent::new();
        let report = record_on_bus(req, session, Duration::from_secs(2), &stop, &mut || {
            alive = send(&node);
            // The flag is read before each drain: what was sent is kept.
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
        })
        .unwrap();
        drop(alive);
        report
    }

    #[test]
    fn a_resumed_recording_writes_the_next_part_and_fills_in_what_it_missed() {
        use handful_bus::ipc::Delivery;
        use handful_core::msg::HandState;
        let dir = scratch("resume");
        let robot: RobotName = format!("rec-{}", std::process::id()).parse().unwrap();
        let session = session();
        let first = request(dir.join("trials.mcap"), &robot, false);
        let report = record_once(&first, &session, &|node| {
            let hands = node.publisher::<HandState>(Delivery::Reliable).unwrap();
            let events = node.publisher::<TrialEvent>(Delivery::Reliable).unwrap();
            events.send(&event(0, TrialPhase::Start, 1, None)).unwrap();
            for i in 0..3 {
                hands
                    .send(&HandState {
                        stamp_ns: 2 + i,
                        seq: i,
                        ..Default::default()
                    })
                    .unwrap();
            }
            events.send(&event(0, TrialPhase::End, 9, Some(2))).unwrap();
            vec![Box::new(hands), Box::new(events)]
        });
        assert_eq!(report.files, [first.out.display().to_string()]);
        assert_eq!(
            (report.messages, report.trials, report.trials_filled_in),
            (5, 1, 0)
        );
        // Trial 1 ran and was labelled while no recorder ran: a bridge's
        // book on the bus still knows it.
        let book = TrialBook::default();
        book.note(&event(1, TrialPhase::Start, 20, None));
        book.note(&event(1, TrialPhase::End, 30, Some(1)));
        let _bridge = book.serve(&session, &robot, "bridge").unwrap();
        let again = request(dir.join("trials.mcap"), &robot, true);
        let report = record_once(&again, &session, &|_| Sent::new());
        assert_eq!(
            report.files,
            [dir.join("trials.2.mcap").display().to_string()]
        );
        assert_eq!(report.trials_filled_in, 1, "{report:?}");
        // The first part is left as it was.
        let scan = crate::reader::scan_file(&first.out, &mut |_| {}).unwrap();
        assert_eq!(scan.trials.len(), 1);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
