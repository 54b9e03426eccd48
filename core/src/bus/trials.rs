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

use crate::bus::net::NetError;
use crate::msg::{TrialEvent, TrialPhase};
use crate::sink::MessageSink;
use crate::topic::RobotName;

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
        if e.label.get().is_some() {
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
        if ours.labelled.is_none_or(|o| l.stamp_ns > o.stamp_ns) {
            ours.labelled = Some(l);
        }
    }
    ours.ended |= theirs.ended;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::LabelSource;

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
