//! What this process has moved on the bus, per topic: messages sent and
//! received on its ports and payloads rejected. Every port counts into one
//! process-wide table; [`crate::presence::join`] answers Zenoh queries
//! on `handful/<robot>/stats/<host>/<role>/<pid>` with a [`Snapshot`], and
//! `handful ps` takes two snapshots a window apart to show rates.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Instant;

use serde::{Deserialize, Serialize};

/// One topic's counters in this process.
#[derive(Debug, Default)]
pub struct TopicStats {
    pub sent: AtomicU64,
    pub received: AtomicU64,
    pub rejected: AtomicU64,
    /// Messages this process could not deliver (a stuck subscriber) or
    /// chose not to handle (a consumer that fell behind).
    pub dropped: AtomicU64,
    /// Messages known lost before they reached this process: a source's
    /// seq jumped (a link that was down, a queue on the way that dropped).
    pub lost: AtomicU64,
}

impl TopicStats {
    pub fn add_sent(&self, n: u64) {
        self.sent.fetch_add(n, Ordering::Relaxed);
    }
    pub fn add_received(&self, n: u64) {
        self.received.fetch_add(n, Ordering::Relaxed);
    }
    pub fn add_rejected(&self, n: u64) {
        self.rejected.fetch_add(n, Ordering::Relaxed);
    }
    pub fn add_dropped(&self, n: u64) {
        self.dropped.fetch_add(n, Ordering::Relaxed);
    }
    pub fn add_lost(&self, n: u64) {
        self.lost.fetch_add(n, Ordering::Relaxed);
    }
}

struct Table {
    start: Instant,
    topics: Mutex<BTreeMap<String, Arc<TopicStats>>>,
}

fn table() -> &'static Table {
    static TABLE: OnceLock<Table> = OnceLock::new();
    TABLE.get_or_init(|| Table {
        start: Instant::now(),
        topics: Mutex::new(BTreeMap::new()),
    })
}

/// The counters of `topic` (a topic path such as `hand/state`), shared by
/// every port of this process on it.
pub fn topic(topic: &str) -> Arc<TopicStats> {
    let t = table();
    let mut topics = t.topics.lock().unwrap_or_else(|e| e.into_inner());
    topics.entry(topic.to_string()).or_default().clone()
}

/// One topic's totals at one moment.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Totals {
    pub sent: u64,
    pub received: u64,
    pub rejected: u64,
    #[serde(default)]
    pub dropped: u64,
    #[serde(default)]
    pub lost: u64,
}

/// Every topic's totals, with the process's own clock.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    /// Seconds since the process first counted anything.
    pub uptime_s: f64,
    pub topics: BTreeMap<String, Totals>,
}

pub fn snapshot() -> Snapshot {
    let t = table();
    let topics = t.topics.lock().unwrap_or_else(|e| e.into_inner());
    Snapshot {
        uptime_s: t.start.elapsed().as_secs_f64(),
        topics: topics
            .iter()
            .map(|(k, s)| {
                (
                    k.clone(),
                    Totals {
                        sent: s.sent.load(Ordering::Relaxed),
                        received: s.received.load(Ordering::Relaxed),
                        rejected: s.rejected.load(Ordering::Relaxed),
                        dropped: s.dropped.load(Ordering::Relaxed),
                        lost: s.lost.load(Ordering::Relaxed),
                    },
                )
            })
            .collect(),
    }
}

/// One topic's rates between two snapshots, messages per second.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Rates {
    pub sent_hz: f64,
    pub received_hz: f64,
    pub rejected_hz: f64,
    /// Totals at the later snapshot.
    pub totals: Totals,
}

/// Per-topic rates from `before` to `after` (the same process); topics
/// that moved nothing in the window and have no totals are left out.
pub fn rates(before: &Snapshot, after: &Snapshot) -> BTreeMap<String, Rates> {
    let dt = after.uptime_s - before.uptime_s;
    let per_s = |a: u64, b: u64| {
        if dt > 0.0 {
            a.saturating_sub(b) as f64 / dt
        } else {
            0.0
        }
    };
    after
        .topics
        .iter()
        .filter(|(_, t)| **t != Totals::default())
        .map(|(k, t)| {
            let b = before.topics.get(k).copied().unwrap_or_default();
            (
                k.clone(),
                Rates {
                    sent_hz: per_s(t.sent, b.sent),
                    received_hz: per_s(t.received, b.received),
                    rejected_hz: per_s(t.rejected, b.rejected),
                    totals: *t,
                },
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_are_the_change_over_the_window() {
        let c = topic("test/rates");
        c.add_sent(5);
        let mut before = snapshot();
        c.add_sent(100);
        c.add_received(7);
        let mut after = snapshot();
        // A window of exactly 2 s (uptimes are floats).
        (before.uptime_s, after.uptime_s) = (1.0, 3.0);
        let r = rates(&before, &after)["test/rates"];
        assert_eq!(r.sent_hz, 50.0);
        assert_eq!(r.received_hz, 3.5);
        assert_eq!(r.totals.sent, 105);
        // The same counters whoever asks for them.
        assert!(Arc::ptr_eq(&c, &topic("test/rates")));
    }
}
