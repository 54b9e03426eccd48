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
//! seen; a reading topic read but not yet heard holds everything once the
//! source's first reading came (the first hand state waits for the first
//! arm state). A message not placed is released anyway, in order, once it
//! and the reading topic it waits for have both been silent for
//! [`StampOrder::MAX_WAIT`] (a source that stopped, a hand bridge without
//! an arm bridge, an operator's label with no readings around it). Silence
//! is judged by the drains themselves ([`StampOrder::checked`]): a
//! consumer that was slow to look again has not heard silence, so how fast
//! it runs cannot change the order. Nothing
//! is held longer than [`StampOrder::MAX_HOLD`] (readings of two clocks
//! that disagree would otherwise hold one topic for as long as they
//! differ).

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use handful_core::topic::Topic;

pub struct StampOrder<T> {
    pending: BTreeMap<(u64, u8, u64), (Instant, T)>,
    arrivals: u64,
    /// Each reading topic subscribed to (`None`: not read).
    hand: Option<Reading>,
    arm: Option<Reading>,
    created: Instant,
    /// When the source's first reading came.
    first_reading: Option<Instant>,
    /// When the last complete drain began: every topic was looked at since.
    checked: Option<Instant>,
}

/// What is known of one reading topic: its last stamp and when it came.
#[derive(Clone, Copy, Default)]
struct Reading {
    last: Option<(u64, Instant)>,
}

impl<T> Default for StampOrder<T> {
    fn default() -> Self {
        Self::for_readings(true, true)
    }
}

impl<T> StampOrder<T> {
    /// How long a reading topic must have been silent before what waits
    /// for it goes out anyway.
    pub const MAX_WAIT: Duration = Duration::from_millis(20);
    /// How long a message is held at most, whatever still flows (judged
    /// by the drains, like silence).
    pub const MAX_HOLD: Duration = Duration::from_secs(1);

    /// An order over hand states, arm states and events.
    pub fn new() -> Self {
        Self::default()
    }

    /// An order for a consumer that reads hand states and/or arm states
    /// (a topic not read is never waited for; one read but not yet heard
    /// is, from the source's first reading on).
    pub fn for_readings(hand: bool, arm: bool) -> Self {
        StampOrder {
            pending: BTreeMap::new(),
            arrivals: 0,
            hand: hand.then(Reading::default),
            arm: arm.then(Reading::default),
            created: Instant::now(),
            first_reading: None,
            checked: None,
        }
    }

    /// A message of `topic` (hand/state, arm/state or trial/event)
    /// stamped `stamp`, as it was drained.
    pub fn push(&mut self, topic: Topic, stamp: u64, item: T) {
        let now = Instant::now();
        let reading = match topic {
            Topic::HandState => self.hand.as_mut(),
            Topic::ArmState => self.arm.as_mut(),
            _ => None,
        };
        if let Some(r) = reading {
            r.last = Some((stamp, now));
            self.first_reading.get_or_insert(now);
        }
        self.arrivals += 1;
        self.pending
            .insert((stamp, topic.tie_rank(), self.arrivals), (now, item));
    }

    /// Every topic was drained, the drain beginning at `began`: what has
    /// not come by then has been silent since its last arrival.
    pub fn checked(&mut self, began: Instant) {
        self.checked = Some(began);
    }

    /// The reading topic an unplaced message waits for: the one with the
    /// lowest last stamp, one not heard yet first. Its last stamp, and
    /// since when it has been silent.
    fn blocker(&self) -> Option<(Option<u64>, Instant)> {
        let since = self.first_reading.unwrap_or(self.created);
        [self.hand, self.arm]
            .into_iter()
            .flatten()
            .map(|r| match r.last {
                Some((stamp, heard)) => (Some(stamp), heard),
                None => (None, since),
            })
            .min_by_key(|(stamp, _)| *stamp)
    }

    /// Whether a message stamped `stamp` surely comes before anything
    /// not yet seen.
    fn placed(&self, stamp: u64) -> bool {
        // Unseen readings are stamped after the last seen of their topic;
        // unseen events at or after every reading seen, and at one stamp
        // an event goes after the readings and after the events seen.
        matches!(self.blocker(), Some((Some(low), _)) if stamp <= low)
    }

    /// Whether waiting longer for what might come before a message that
    /// came at `since` is pointless: a drain begun [`Self::MAX_WAIT`] after
    /// both that message and the last of the reading topic it waits for
    /// brought nothing of that topic. The source had that long to send
    /// what precedes the message (a source sends an event just before the
    /// reading of its stamp, and may pause between trials).
    fn silent(&self, since: Instant) -> bool {
        let Some(checked) = self.checked else {
            return false;
        };
        let heard = self.blocker().map_or(since, |(_, heard)| heard.max(since));
        checked.saturating_duration_since(heard) >= Self::MAX_WAIT
    }

    /// The next message in order, if it can be placed (or the topic it
    /// waits for went silent, or it was held [`Self::MAX_HOLD`]).
    pub fn pop(&mut self) -> Option<T> {
        let (&(stamp, rank, n), (since, _)) = self.pending.first_key_value()?;
        let since = *since;
        // Held that long as a drain saw it, not as this consumer's clock
        // saw it: a consumer busy for a second has not waited a second.
        let held = self
            .checked
            .is_some_and(|c| c.saturating_duration_since(since) >= Self::MAX_HOLD);
        if self.placed(stamp) || self.silent(since) || held {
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
    fn a_slow_consumer_keeps_the_order_a_fast_one_sees() {
        // Hands drained up to 10, then arms up to 30 (the source ran on
        // while the hands were being taken), then the consumer was late to
        // look again: the arms past 10 still wait for the hands before them.
        let mut o = StampOrder::new();
        let began = Instant::now();
        for t in 1..=10 {
            o.push(Topic::HandState, t, ("hand", t));
        }
        for t in 1..=30 {
            o.push(Topic::ArmState, t, ("arm", t));
        }
        o.checked(began);
        let first = std::iter::from_fn(|| o.pop()).count();
        assert_eq!(first, 20, "hands and arms 1..=10");
        std::thread::sleep(StampOrder::<()>::MAX_WAIT * 2);
        assert!(o.pop().is_none(), "an arm released ahead of its hands");
        // The next drain brings the hands: all in stamp order.
        let began = Instant::now();
        for t in 11..=30 {
            o.push(Topic::HandState, t, ("hand", t));
        }
        o.checked(began);
        let rest: Vec<_> = std::iter::from_fn(|| o.pop()).collect();
        let want: Vec<_> = (11..=30).flat_map(|t| [("hand", t), ("arm", t)]).collect();
        assert_eq!(rest, want);
    }

    #[test]
    fn readings_wait_no_longer_once_a_drain_finds_their_topic_silent() {
        // A hand bridge that stopped: its arms go out once a drain begun
        // after the longest wait brought no hand.
        let mut o = StampOrder::new();
        o.push(Topic::HandState, 5, "hand 5");
        o.push(Topic::ArmState, 5, "arm 5");
        o.push(Topic::ArmState, 6, "arm 6");
        o.checked(Instant::now());
        assert_eq!(all(&mut o), ["hand 5", "arm 5"]);
        std::thread::sleep(StampOrder::<()>::MAX_WAIT);
        assert!(o.pop().is_none(), "no drain has looked since");
        o.checked(Instant::now());
        assert_eq!(all(&mut o), ["arm 6"]);
    }

    #[test]
    fn the_first_hand_states_wait_for_the_first_arm_state() {
        // The arm's first message was drained after two hands: the order
        // is the one a consumer that saw them all at once puts them in.
        let mut o = StampOrder::new();
        o.push(Topic::HandState, 0, "hand 0");
        o.push(Topic::HandState, 4, "hand 4");
        o.checked(Instant::now());
        assert_eq!(all(&mut o), Vec::<&str>::new());
        o.push(Topic::ArmState, 0, "arm 0");
        o.push(Topic::ArmState, 4, "arm 4");
        assert_eq!(all(&mut o), ["hand 0", "arm 0", "hand 4", "arm 4"]);
    }

    #[test]
    fn a_topic_not_read_is_not_waited_for_and_one_never_heard_only_briefly() {
        let mut hands_only = StampOrder::for_readings(true, false);
        hands_only.push(Topic::HandState, 1, "hand 1");
        assert_eq!(all(&mut hands_only), ["hand 1"]);
        // Both read, and no arm bridge runs: the hands go out once a drain
        // begun the longest wait after the first hand found no arm.
        let mut o = StampOrder::new();
        o.push(Topic::HandState, 1, "hand 1");
        o.checked(Instant::now());
        assert!(o.pop().is_none());
        std::thread::sleep(StampOrder::<()>::MAX_WAIT);
        o.checked(Instant::now());
        o.push(Topic::HandState, 2, "hand 2");
        assert_eq!(all(&mut o), ["hand 1"]);
        std::thread::sleep(StampOrder::<()>::MAX_WAIT);
        o.checked(Instant::now());
        assert_eq!(all(&mut o), ["hand 2"]);
    }

    #[test]
    fn an_event_after_a_pause_still_waits_for_the_reading_of_its_stamp() {
        // Between trials the source sent nothing for a while; the next
        // trial's approach is sent just before its first hand state.
        let mut o = StampOrder::new();
        o.push(Topic::HandState, 10, "hand 10");
        o.push(Topic::ArmState, 10, "arm 10");
        assert_eq!(all(&mut o), ["hand 10", "arm 10"]);
        std::thread::sleep(StampOrder::<()>::MAX_WAIT);
        o.checked(Instant::now());
        o.push(Topic::TrialEvent, 50, "approach 50");
        // However slow this consumer is, only a drain decides.
        std::thread::sleep(StampOrder::<()>::MAX_WAIT);
        assert!(o.pop().is_none());
        o.checked(Instant::now());
        o.push(Topic::HandState, 50, "hand 50");
        o.push(Topic::ArmState, 50, "arm 50");
        assert_eq!(all(&mut o), ["hand 50", "arm 50", "approach 50"]);
    }

    #[test]
    fn a_lone_event_goes_out_once_the_readings_were_silent_long_enough() {
        let mut o = StampOrder::new();
        o.push(Topic::TrialEvent, 5, "label");
        o.checked(Instant::now());
        assert!(o.pop().is_none());
        std::thread::sleep(StampOrder::<()>::MAX_WAIT);
        o.checked(Instant::now());
        assert_eq!(o.pop(), Some("label"));
        assert!(o.is_empty());
    }

    #[test]
    fn nothing_is_held_longer_than_the_longest_hold() {
        // Arms stamped on a clock far ahead of the hands': they would wait
        // for hands as long as the clocks differ.
        let mut o = StampOrder::new();
        o.push(Topic::HandState, 1, "hand 1");
        o.push(Topic::ArmState, 1_000_000_000_000, "arm");
        o.checked(Instant::now());
        assert_eq!(all(&mut o), ["hand 1"]);
        std::thread::sleep(StampOrder::<()>::MAX_HOLD);
        // A second spent busy, with no drain, is no reason.
        assert!(o.pop().is_none());
        o.checked(Instant::now());
        o.push(Topic::HandState, 2, "hand 2");
        assert_eq!(all(&mut o), ["hand 2", "arm"]);
    }
}
