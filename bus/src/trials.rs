//! Trial history on the bus. A process that knows trials (the bridge that
//! ran them, the recorder that wrote them) keeps a [`TrialBook`] and
//! answers queries on `handful/<robot>/trials/<role>/<pid>` with what it
//! holds: per trial its `start` event and its latest labelled one. A
//! process restarted after a crash asks ([`ask`]) and learns what it
//! missed: a recorder the labels of trials that ended while it was down, a
//! bridge where the trial ids go on.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use zenoh::query::Queryable;
use zenoh::{Session, Wait};

use crate::net::NetError;
use handful_core::msg::{LabelSource, TrialEvent, TrialPhase};
use handful_core::sink::MessageSink;
use handful_core::topic::RobotName;

/// How many trials a book keeps (the latest): a week of trials at one per
/// few seconds, a few MB.
pub const BOOK_TRIALS: usize = 100_000;

/// One trial as a book holds it.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrialEntry {
    pub start: Option<TrialEvent>,
    /// The latest event with a label (end, or an operator's label).
    pub labelled: Option<TrialEvent>,
    /// Whether the trial's `end` was seen.
    pub ended: bool,
}

/// The trials one process knows, shared with its queryable.
#[derive(Clone, Default)]
pub struct TrialBook {
    trials: Arc<Mutex<BTreeMap<u64, TrialEntry>>>,
}

impl TrialBook {
    pub fn note(&self, e: &TrialEvent) {
        let mut t = self.trials.lock().unwrap_or_else(|e| e.into_inner());
        let entry = t.entry(e.trial_id).or_default();
        if e.phase == TrialPhase::Start {
            entry.start = Some(*e);
        }
        if e.phase == TrialPhase::End {
            entry.ended = true;
        }
        if e.label.get().is_some() && entry.labelled.is_none_or(|l| !outranks(&l, e)) {
            entry.labelled = Some(*e);
        }
        while t.len() > BOOK_TRIALS {
            t.pop_first();
        }
    }

    pub fn entries(&self) -> BTreeMap<u64, TrialEntry> {
        self.trials
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// Answers `handful/<robot>/trials/<role>/<pid>` with the entries.
    pub fn serve(
        &self,
        session: &Session,
        robot: &RobotName,
        role: &str,
    ) -> Result<Queryable<()>, NetError> {
        let key = format!("handful/{robot}/trials/{role}/{}", std::process::id());
        let (book, reply_key) = (self.clone(), key.clone());
        session
            .declare_queryable(key.clone())
            .callback(move |query| {
                let body = serde_json::to_vec(&book.entries()).expect("trials serialise");
                if let Err(e) = query.reply(reply_key.clone(), body).wait() {
                    tracing::debug!(key = %reply_key, "trials reply failed: {e}");
                }
            })
            .wait()
            .map_err(|e| NetError::Declare {
                what: "trials queryable",
                key,
                why: e.to_string(),
            })
    }
}

/// An operator's label outranks the simulator's, whichever came first (as
/// in the recorder's trial records).
fn outranks(a: &TrialEvent, b: &TrialEvent) -> bool {
    a.source == LabelSource::Operator && b.source != LabelSource::Operator
}

/// Notes the labels operators give on this host's trial/event (`handful
/// label`, here or through the gateway) into `book` until `stop`, so that
/// a label given while no recorder runs is in the history a resumed
/// recorder asks for. Its own thread: iceoryx2 ports stay where they were
/// made.
pub fn watch_labels(
    book: TrialBook,
    robot: RobotName,
    stop: Arc<std::sync::atomic::AtomicBool>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let sub = crate::ipc::IpcNode::new(&robot, "bridge-labels")
            .and_then(|node| Ok((node.subscriber::<TrialEvent>()?, node)));
        let (sub, _node) = match sub {
            Ok(s) => s,
            Err(e) => {
                tracing::warn!("operators' labels are not kept for a resumed recorder: {e}");
                return;
            }
        };
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            loop {
                match sub.receive() {
                    Ok(Some(e)) if e.source == LabelSource::Operator => {
                        book.note(&e);
                        tracing::info!(
                            trial = e.trial_id,
                            label = ?e.label.get(),
                            "operator's label noted"
                        );
                    }
                    Ok(Some(_)) => {}
                    Ok(None) => break,
                    Err(e) => {
                        tracing::warn!("reading trial/event for labels: {e}");
                        break;
                    }
                }
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    })
}

/// Notes every trial event that passes on to the sink.
pub struct Noting<'a> {
    pub book: &'a TrialBook,
}

impl MessageSink for Noting<'_> {
    fn trial_event(&mut self, m: &TrialEvent) {
        self.book.note(m)
    }
}

/// What every answering process knows of `robot`'s trials, merged: a
/// start from anyone, the label with the latest stamp, ended if anyone saw
/// the end. A session just opened may not reach the others yet: this asks
/// again until someone answers, for up to `patience` (then: nobody knows,
/// an empty history).
pub fn ask(
    session: &Session,
    robot: &RobotName,
    patience: Duration,
) -> Result<BTreeMap<u64, TrialEntry>, NetError> {
    let key = format!("handful/{robot}/trials/**");
    let started = std::time::Instant::now();
    loop {
        let replies = session
            .get(&key)
            .timeout(Duration::from_millis(500))
            .wait()
            .map_err(|e| NetError::Declare {
                what: "trials query",
                key: key.clone(),
                why: e.to_string(),
            })?;
        let mut out: BTreeMap<u64, TrialEntry> = BTreeMap::new();
        let mut answers = 0;
        while let Ok(reply) = replies.recv() {
            let Ok(sample) = reply.result() else { continue };
            answers += 1;
            let entries: BTreeMap<u64, TrialEntry> =
                match serde_json::from_slice(&sample.payload().to_bytes()) {
                    Ok(e) => e,
                    Err(e) => {
                        tracing::warn!(key = %sample.key_expr(), "unreadable trials answer: {e}");
                        continue;
                    }
                };
            for (id, theirs) in entries {
                merge(out.entry(id).or_default(), theirs);
            }
        }
        if answers > 0 || started.elapsed() >= patience {
            return Ok(out);
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn merge(ours: &mut TrialEntry, theirs: TrialEntry) {
    if ours.start.is_none() {
        ours.start = theirs.start;
    }
    if let Some(l) = theirs.labelled {
        let newer =
            |o: &TrialEvent| !outranks(o, &l) && (outranks(&l, o) || l.stamp_ns > o.stamp_ns);
        if ours.labelled.is_none_or(|o| newer(&o)) {
            ours.labelled = Some(l);
        }
    }
    ours.ended |= theirs.ended;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn event(id: u64, phase: TrialPhase, stamp: u64, label: Option<u32>) -> TrialEvent {
        TrialEvent {
            trial_id: id,
            phase,
            stamp_ns: stamp,
            label: label.into(),
            source: LabelSource::Sim,
            ..TrialEvent::default()
        }
    }

    #[test]
    fn a_book_keeps_each_trials_start_and_latest_label() {
        let book = TrialBook::default();
        book.note(&event(3, TrialPhase::Start, 1, None));
        book.note(&event(3, TrialPhase::Closed, 2, None));
        book.note(&event(3, TrialPhase::End, 3, Some(2)));
        book.note(&event(4, TrialPhase::Start, 4, None));
        let e = book.entries();
        assert_eq!(e[&3].start.unwrap().stamp_ns, 1);
        assert_eq!(e[&3].labelled.unwrap().label.get(), Some(2));
        assert!(e[&3].ended && !e[&4].ended);
        assert!(e[&4].labelled.is_none());
    }

    #[test]
    fn an_operators_label_outranks_the_simulators_in_either_order() {
        let operator = |id, stamp| TrialEvent {
            source: LabelSource::Operator,
            ..event(id, TrialPhase::Label, stamp, Some(5))
        };
        let book = TrialBook::default();
        // Given while the trial ran, then the end's own label.
        book.note(&operator(1, 2));
        book.note(&event(1, TrialPhase::End, 3, Some(1)));
        // Given after the end.
        book.note(&event(2, TrialPhase::End, 4, Some(1)));
        book.note(&operator(2, 5));
        let e = book.entries();
        assert_eq!(e[&1].labelled.unwrap().label.get(), Some(5));
        assert_eq!(e[&2].labelled.unwrap().label.get(), Some(5));
        // Merged answers too: the operator's, though stamped earlier.
        let mut ours = TrialEntry {
            labelled: Some(event(1, TrialPhase::End, 9, Some(1))),
            ..TrialEntry::default()
        };
        merge(
            &mut ours,
            TrialEntry {
                labelled: Some(operator(1, 2)),
                ..TrialEntry::default()
            },
        );
        assert_eq!(ours.labelled.unwrap().label.get(), Some(5));
        merge(
            &mut ours,
            TrialEntry {
                labelled: Some(event(1, TrialPhase::End, 20, Some(0))),
                ..TrialEntry::default()
            },
        );
        assert_eq!(ours.labelled.unwrap().label.get(), Some(5));
    }

    #[test]
    fn answers_merge_to_the_latest_label() {
        let mut ours = TrialEntry {
            labelled: Some(event(1, TrialPhase::End, 5, Some(1))),
            ended: true,
            ..TrialEntry::default()
        };
        merge(
            &mut ours,
            TrialEntry {
                start: Some(event(1, TrialPhase::Start, 1, None)),
                labelled: Some(event(1, TrialPhase::Label, 9, Some(3))),
                ended: false,
            },
        );
        assert_eq!(ours.start.unwrap().stamp_ns, 1);
        assert_eq!(ours.labelled.unwrap().label.get(), Some(3));
        assert!(ours.ended);
    }
}
