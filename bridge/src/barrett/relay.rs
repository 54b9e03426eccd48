//! A source's hand read through the puck protocol: each HandState is
//! loaded into virtual pucks and read back by the Barrett bridge's host
//! side over the in-process bus, so what goes on to the bus is what
//! `bridge barrett` would publish for a real hand in that state (encoder
//! counts, 12-bit cells, strain counts). The stamp and seq stay the
//! source's: the sample is the source's, only its values went through the
//! pucks.

use handful_core::hand::FingerDrive;
use handful_core::msg::{ArmState, CountEstimate, HandState, SceneState, TrialEvent};
use handful_core::sink::MessageSink;

use super::hand::{
    in_process_bus, BusEnd, HandBusError, PuckHost, PuckReadings, Scales, VirtualPucks,
};

pub struct PuckRelay<'a> {
    inner: &'a mut dyn MessageSink,
    pucks: VirtualPucks,
    host: PuckHost<BusEnd>,
    /// Readings relayed, and readings the pucks failed to give (lost).
    pub relayed: u64,
    pub failed: u64,
    pub first_error: Option<String>,
}

impl<'a> PuckRelay<'a> {
    /// Starts the virtual pucks and wakes them, as the bridge does a hand.
    pub fn start(
        inner: &'a mut dyn MessageSink,
        scales: Scales,
        drive: FingerDrive,
    ) -> Result<PuckRelay<'a>, HandBusError> {
        let (host_end, puck_end) = in_process_bus();
        let first = PuckReadings::of(&HandState::default(), &drive, &scales);
        let pucks = VirtualPucks::start(puck_end, first, scales, drive);
        let host = PuckHost::connect(host_end, scales, drive)?;
        Ok(PuckRelay {
            inner,
            pucks,
            host,
            relayed: 0,
            failed: 0,
            first_error: None,
        })
    }
}

impl MessageSink for PuckRelay<'_> {
    fn hand_state(&mut self, h: &HandState) {
        let host = &self.host;
        self.pucks
            .update(PuckReadings::of(h, &host.drive, &host.scales));
        match self.host.read() {
            Ok(mut read) => {
                read.stamp_ns = h.stamp_ns;
                read.seq = h.seq;
                self.relayed += 1;
                self.inner.hand_state(&read);
            }
            Err(e) => {
                self.failed += 1;
                tracing::warn!(seq = h.seq, "hand reading through the pucks lost: {e}");
                self.first_error.get_or_insert_with(|| e.to_string());
            }
        }
    }
    fn arm_state(&mut self, m: &ArmState) {
        self.inner.arm_state(m)
    }
    fn trial_event(&mut self, m: &TrialEvent) {
        self.inner.trial_event(m)
    }
    fn count_estimate(&mut self, m: &CountEstimate) {
        self.inner.count_estimate(m)
    }
    fn scene_state(&mut self, m: &SceneState) {
        self.inner.scene_state(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use handful_core::sink::CollectSink;

    #[test]
    fn the_relay_passes_every_message_with_the_hand_through_the_pucks() {
        let mut out = CollectSink::default();
        let mut h = HandState {
            stamp_ns: 77,
            seq: 5,
            joints: [0.4, 1.0, 0.35, 0.9, 0.3, 1.1, 0.37],
            strain: [0.1, -0.2, 0.0],
            ..HandState::default()
        };
        h.tactile.f1[2] = 0.123;
        {
            let mut relay =
                PuckRelay::start(&mut out, Scales::default(), FingerDrive::default()).unwrap();
            relay.hand_state(&h);
            relay.trial_event(&TrialEvent::default());
            relay.arm_state(&ArmState::default());
            assert_eq!((relay.relayed, relay.failed), (1, 0));
        }
        assert_eq!((out.events.len(), out.arms.len()), (1, 1));
        let got = out.hands[0];
        assert_eq!((got.stamp_ns, got.seq), (77, 5));
        for j in 0..7 {
            assert!((got.joints[j] - h.joints[j]).abs() < 2e-4, "joint {j}");
        }
        // Quantised to the pad's 12 bits, not passed through as it was.
        assert_eq!(got.tactile.f1[2], (0.123f64 * 256.0).round() / 256.0);
        assert_ne!(got.tactile.f1[2], h.tactile.f1[2]);
    }
}
