//! When a polling reader may sleep: most handful traffic is periodic (hand
//! states at 250 Hz, arm states at 500 Hz), so a reader that has seen a
//! few messages knows roughly when the next one is due. It sleeps on the
//! robot's wake service until shortly before then and polls only around
//! the due time (as Linux's hybrid block polling sleeps for part of the
//! expected completion time). A message that comes early still ends the
//! sleep through its wake-up; one that comes late is polled for a while,
//! then waited for asleep. On two cores a reader that spins between
//! messages takes the core that Zenoh's threads, the estimator or the
//! sender need; one that sleeps throughout pays a wake-up per message.

use std::time::{Duration, Instant};

/// Gaps between arrivals remembered: the shortest of them is the period
/// expected next.
const GAPS: usize = 8;

/// What a reader that just found nothing does next.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Rest {
    /// Look again at once (yielding the core first).
    Poll,
    /// Sleep on the wake service for at most this long.
    Sleep(Duration),
}

/// The arrival pattern of one reader and its rest policy.
#[derive(Clone, Debug)]
pub struct Pacer {
    /// How long before the due time polling starts: more than a sleeping
    /// thread's wake-up latency, so the wake-up is over when the message
    /// comes.
    lead: Duration,
    /// How long after the due time polling goes on before the reader
    /// waits asleep (a late message, or the stream has stopped).
    grace: Duration,
    /// Longest sleep with nothing due (lets the caller see its flags).
    idle: Duration,
    last: Option<Instant>,
    gaps: [Duration; GAPS],
    known: usize,
    next_gap: usize,
}

impl Pacer {
    pub fn new(lead: Duration, grace: Duration, idle: Duration) -> Self {
        Pacer {
            lead,
            grace,
            idle,
            last: None,
            gaps: [Duration::ZERO; GAPS],
            known: 0,
            next_gap: 0,
        }
    }

    /// Something arrived at `now` (once per look that found anything: a
    /// burst read in one look is one arrival).
    pub fn arrived(&mut self, now: Instant) {
        if let Some(last) = self.last {
            let gap = now.saturating_duration_since(last);
            // Closer than the lead: the same burst (an arm state and the
            // hand state of one instant), timed from its end.
            if gap < self.lead {
                self.last = Some(now);
                return;
            }
            // A gap longer than the idle sleep is a pause, not the period.
            if gap <= self.idle * 4 {
                self.gaps[self.next_gap] = gap;
                self.next_gap = (self.next_gap + 1) % GAPS;
                self.known = (self.known + 1).min(GAPS);
            }
        }
        self.last = Some(now);
    }

    /// The period expected: the shortest recent gap, once there are a few.
    pub fn period(&self) -> Option<Duration> {
        (self.known >= 3).then(|| self.gaps[..self.known].iter().copied().min())?
    }

    /// What to do after a look that found nothing, at `now`.
    pub fn rest(&self, now: Instant) -> Rest {
        let Some(last) = self.last else {
            return Rest::Sleep(self.idle);
        };
        let since = now.saturating_duration_since(last);
        let Some(period) = self.period() else {
            // No pattern yet: poll for a while after traffic, as before
            // there was one.
            return if since < self.grace {
                Rest::Poll
            } else {
                Rest::Sleep(self.idle)
            };
        };
        let poll_from = period.saturating_sub(self.lead);
        if since < poll_from {
            Rest::Sleep((poll_from - since).min(self.idle))
        } else if since < period + self.grace {
            Rest::Poll
        } else {
            Rest::Sleep(self.idle)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const US: Duration = Duration::from_micros(1);

    fn pacer() -> Pacer {
        Pacer::new(300 * US, 1000 * US, Duration::from_millis(5))
    }

    #[test]
    fn a_periodic_stream_is_slept_through_and_polled_around_its_due_time() {
        let mut p = pacer();
        let t0 = Instant::now();
        let period = 4000 * US;
        for k in 0..5 {
            p.arrived(t0 + period * k);
        }
        let last = t0 + period * 4;
        assert_eq!(p.period(), Some(period));
        // Just after a message: asleep until 300 us before the next.
        assert_eq!(p.rest(last + 100 * US), Rest::Sleep(3600 * US));
        assert_eq!(p.rest(last + 3699 * US), Rest::Sleep(1 * US));
        // Around the due time: polling, until the grace is over.
        assert_eq!(p.rest(last + 3700 * US), Rest::Poll);
        assert_eq!(p.rest(last + 4999 * US), Rest::Poll);
        assert_eq!(
            p.rest(last + 5000 * US),
            Rest::Sleep(Duration::from_millis(5))
        );
    }

    #[test]
    fn a_burst_is_one_arrival_and_the_shortest_gap_is_the_period() {
        // Arm states every 2 ms, with a hand state 50 us after every
        // second one, read as they come.
        let mut p = pacer();
        let t0 = Instant::now();
        for k in [0u32, 2000, 2050, 4000, 6000, 6050, 8000] {
            p.arrived(t0 + k * US);
        }
        // From the end of the 2,050 us burst to the 4,000 us arrival.
        assert_eq!(p.period(), Some(1950 * US));
        assert_eq!(p.rest(t0 + 8010 * US), Rest::Sleep(1640 * US));
    }

    #[test]
    fn bursts_poll_and_pauses_do_not_count_as_the_period() {
        let mut p = pacer();
        let t0 = Instant::now();
        // No pattern yet: poll within the grace, then sleep.
        p.arrived(t0);
        assert_eq!(p.rest(t0 + 10 * US), Rest::Poll);
        assert_eq!(
            p.rest(t0 + 2000 * US),
            Rest::Sleep(Duration::from_millis(5))
        );
        // Back to back (closer than the lead): one burst, polled for.
        for k in 1..10u32 {
            p.arrived(t0 + k * 20 * US);
        }
        assert_eq!(p.period(), None);
        assert_eq!(p.rest(t0 + 200 * US), Rest::Poll);
        // A steady 1 kHz, then a pause of a minute: not a period.
        for k in 1..5u32 {
            p.arrived(t0 + 180 * US + k * 1000 * US);
        }
        assert_eq!(p.period(), Some(1000 * US));
        p.arrived(t0 + Duration::from_secs(60));
        assert_eq!(p.period(), Some(1000 * US));
    }

    #[test]
    fn before_any_message_it_sleeps() {
        assert_eq!(
            pacer().rest(Instant::now()),
            Rest::Sleep(Duration::from_millis(5))
        );
    }
}
