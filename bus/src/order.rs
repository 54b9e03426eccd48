//! One order for a source's hand states, arm states and trial events, the
//! same for whoever drains them from the bus: the recorder writes it and
//! the live estimator acts on it, so a replay of the file sees exactly
//! what the live estimator saw.
//!
//! The order is by stamp, and at one stamp readings before events (hand,
//! arm, then events: [`Topic::tie_rank`]). Each topic arrives in its own
//! queue, so a consumer draining them in turn can see a later message of
//! one topic before an earlier one of another. [`StampOrder`] holds what
//! it cannot yet place: drained in the order events, hands, arms, events
//! again, a message is released once nothing still unseen can come before
//! it. A source publishes in stamp order, so a hand or arm state not yet
//! seen is stamped after the last one seen of its topic, and an event not
//! yet seen (published after the second event drain) after every reading
//! seen. What waits longer than [`StampOrder::MAX_WAIT`] (a source that
//! stopped, an operator's label with no readings around it) is released
//! anyway, in order.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use handful_core::topic::Topic;

pub struct StampOrder<T> {
    pending: BTreeMap<(u64, u8, u64), (Instant, T)>,
    arrivals: u64,
    last_hand: Option<u64>,
    last_arm: Option<u64>,
}

impl<T> Default for StampOrder<T> {
    fn default() -> Self {
        StampOrder {
            pending: BTreeMap::new(),
            arrivals: 0,
            last_hand: None,
            last_arm: None,
        }
    }
}

impl<T> StampOrder<T> {
    /// How long a message waits at most for what might come before it.
    pub const MAX_WAIT: Duration = Duration::from_millis(20);

    pub fn new() -> Self {
        Self::default()
    }

    /// A message of `topic` (hand/state, arm/state or trial/event)
    /// stamped `stamp`, as it was drained.
    pub fn push(&mut self, topic: Topic, stamp: u64, item: T) {
        match topic {
            Topic::HandState => self.last_hand = Some(stamp),
            Topic::ArmState => self.last_arm = Some(stamp),
            _ => {}
        }
        self.arrivals += 1;
        self.pending.insert(
            (stamp, topic.tie_rank(), self.arrivals),
            (Instant::now(), item),
        );
    }

    /// Whether a message stamped `stamp` surely comes before anything
    /// not yet seen.
    fn placed(&self, stamp: u64) -> bool {
        let readings: Vec<u64> = [self.last_hand, self.last_arm]
            .into_iter()
            .flatten()
            .collect();
        let Some(low) = readings.iter().min() else {
            return false;
        };
        // Unseen readings are stamped after the last seen of their topic;
        // unseen events at or after every reading seen, and at one stamp
        // an event goes after the readings and after the events seen.
        stamp <= *low
    }

    /// The next message in order, if it can be placed (or has waited
    /// [`Self::MAX_WAIT`]).
    pub fn pop(&mut self) -> Option<T> {
        let (&(stamp, rank, n), (since, _)) = self.pending.first_key_value()?;
        if self.placed(stamp) || since.elapsed() >= Self::MAX_WAIT {
            return self.pending.remove(&(stamp, rank, n)).map(|(_, t)| t);
        }
        None
    }

    /// Everything still held, in order (at the end of a stream).
    pub fn drain(&mut self) -> impl Iterator<Item = T> + '_ {
        std::mem::take(&mut self.pending)
            .into_values()
            .map(|(_, t)| t)
    }

    pub fn is_empty(&self) -> bool {
        self.pending.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn all(o: &mut StampOrder<&'static str>) -> Vec<&'static str> {
        std::iter::from_fn(|| o.pop()).collect()
    }

    #[test]
    fn an_event_drained_before_the_reading_it_follows_waits_for_it() {
        let mut o = StampOrder::new();
        o.push(Topic::HandState, 10, "hand 10");
        o.push(Topic::ArmState, 10, "arm 10");
        // The closed event at 20 was drained before hand 20 was published.
        o.push(Topic::TrialEvent, 20, "closed 20");
        assert_eq!(all(&mut o), ["hand 10", "arm 10"]);
        o.push(Topic::HandState, 20, "hand 20");
        // An arm state between 10 and 20 may still come before hand 20.
        assert_eq!(all(&mut o), Vec::<&str>::new());
        o.push(Topic::ArmState, 20, "arm 20");
        // Now nothing unseen can come before any of them.
        assert_eq!(all(&mut o), ["hand 20", "arm 20", "closed 20"]);
        o.push(Topic::ArmState, 22, "arm 22");
        o.push(Topic::HandState, 24, "hand 24");
        assert_eq!(all(&mut o), ["arm 22"]);
        assert_eq!(o.drain().collect::<Vec<_>>(), ["hand 24"]);
    }

    #[test]
    fn a_lone_event_goes_out_after_the_longest_wait() {
        let mut o = StampOrder::new();
        o.push(Topic::TrialEvent, 5, "label");
        assert!(o.pop().is_none());
        std::thread::sleep(StampOrder::<()>::MAX_WAIT);
        assert_eq!(o.pop(), Some("label"));
        assert!(o.is_empty());
    }
}
