//! One way onto the bus for a process that reads: the recorder, the live
//! estimator and the viewer all take a robot's messages through a
//! [`BusReader`]. It subscribes to the robot's topics on this host, drains
//! them in the order [`crate::order`] needs (events, the readings, the
//! estimates and the scene, events again, pick rounds), hands them over in that one
//! order, and sleeps on the robot's wake service when nothing came, so
//! that a reader costs nothing between messages. [`read_until`] is the
//! whole loop for readers that only act on each message; a reader with a
//! loop of its own (the live estimator, which estimates between looks)
//! calls [`BusReader::drain`], [`BusReader::next_placed`] and
//! [`BusReader::wait`] itself.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use handful_core::msg::{
    AnyMessage, ArmState, CountEstimate, HandState, PickRound, SceneState, TrialEvent,
};
use handful_core::topic::{RobotName, Topic};

use crate::ipc::{IpcError, IpcNode, IpcSubscriber, IpcWake};
use crate::order::StampOrder;

/// How long a reader sleeps at most when nothing came: the bound should a
/// wake-up be lost, and how soon what [`StampOrder`] holds past its wait
/// is released.
pub const IDLE_WAIT: Duration = Duration::from_millis(5);

/// A robot's topics on this host, read in one order.
pub struct BusReader {
    robot: RobotName,
    hand: Option<IpcSubscriber<HandState>>,
    arm: Option<IpcSubscriber<ArmState>>,
    event: Option<IpcSubscriber<TrialEvent>>,
    estimate: Option<IpcSubscriber<CountEstimate>>,
    scene: Option<IpcSubscriber<SceneState>>,
    pick: Option<IpcSubscriber<PickRound>>,
    /// Taken out while [`read_until`] waits on several readers at once.
    wake: Option<IpcWake>,
    order: StampOrder<AnyMessage>,
    _node: IpcNode,
}

impl BusReader {
    /// Subscribes as `role` to `topics` of `robot` (every topic when
    /// `topics` is empty). What was published before this returns is not
    /// seen: iceoryx2 keeps no history for late subscribers.
    pub fn open(robot: &RobotName, role: &str, topics: &[Topic]) -> Result<Self, IpcError> {
        let node = IpcNode::new(robot, role)?;
        // A subscriber of each topic asked for (each type's own topic).
        fn wanted<M: handful_core::msg::Message>(
            node: &IpcNode,
            topics: &[Topic],
        ) -> Result<Option<IpcSubscriber<M>>, IpcError> {
            (topics.is_empty() || topics.contains(&M::TOPIC))
                .then(|| node.subscriber())
                .transpose()
        }
        let hand = wanted(&node, topics)?;
        let arm = wanted(&node, topics)?;
        Ok(BusReader {
            robot: robot.clone(),
            order: StampOrder::for_readings(hand.is_some(), arm.is_some()),
            hand,
            arm,
            event: wanted(&node, topics)?,
            estimate: wanted(&node, topics)?,
            scene: wanted(&node, topics)?,
            pick: wanted(&node, topics)?,
            wake: Some(node.wake()?),
            _node: node,
        })
    }

    pub fn robot(&self) -> &RobotName {
        &self.robot
    }

    /// Takes every message waiting into the order; how many there were.
    pub fn drain(&mut self) -> Result<usize, IpcError> {
        fn take<M: handful_core::msg::Message + Into<AnyMessage>>(
            sub: &Option<IpcSubscriber<M>>,
            order: &mut StampOrder<AnyMessage>,
        ) -> Result<usize, IpcError> {
            let mut n = 0;
            if let Some(s) = sub {
                while let Some(m) = s.receive()? {
                    order.push(M::TOPIC, m.stamp_ns(), m.into());
                    n += 1;
                }
            }
            Ok(n)
        }
        let began = Instant::now();
        let order = &mut self.order;
        // Events before and after the readings: see crate::order.
        let n = take(&self.event, order)?
            + take(&self.hand, order)?
            + take(&self.arm, order)?
            + take(&self.estimate, order)?
            + take(&self.scene, order)?
            + take(&self.event, order)?
            + take(&self.pick, order)?;
        order.checked(began);
        Ok(n)
    }

    /// The next message in order, once nothing still unseen can come
    /// before it (or it has waited [`StampOrder::MAX_WAIT`] for a topic
    /// that went silent).
    pub fn next_placed(&mut self) -> Option<AnyMessage> {
        self.order.pop()
    }

    /// Everything held, in order: at a stop, when nothing more will come.
    pub fn flush(&mut self) -> Vec<AnyMessage> {
        self.order.drain().collect()
    }

    /// Sleeps at most `timeout` until a publisher of the robot sends (or
    /// a signal comes); true if woken.
    pub fn wait(&self, timeout: Duration) -> Result<bool, IpcError> {
        match &self.wake {
            Some(w) => w.wait(timeout),
            None => Ok(false),
        }
    }

    /// Takes the wake-ups pending without waiting: a reader that polls
    /// instead of sleeping calls it so that they do not pile up.
    pub fn take_wakes(&self) -> Result<(), IpcError> {
        match &self.wake {
            Some(w) => w.take_pending(),
            None => Ok(()),
        }
    }
}

/// Reads `readers` until `stop` is set, handing each message with its
/// robot to `each`, each robot's in the one order. Asleep (at most
/// [`IDLE_WAIT`]) when nothing came. The flag is read before each round
/// of draining, so what was sent before the stop is still handed over,
/// then everything held is flushed.
pub fn read_until<E: From<IpcError>>(
    readers: &mut [BusReader],
    stop: &AtomicBool,
    mut each: impl FnMut(&RobotName, AnyMessage) -> Result<(), E>,
) -> Result<(), E> {
    let wakes: Vec<IpcWake> = readers
        .iter_mut()
        .map(|r| {
            r.wake
                .take()
                .expect("a reader holds its wake outside read_until")
        })
        .collect();
    let result = IpcWake::on_any(&wakes, |wait| -> Result<(), E> {
        loop {
            let stopping = stop.load(Ordering::Relaxed);
            let mut arrived = 0;
            for r in readers.iter_mut() {
                arrived += r.drain()?;
                while let Some(m) = r.order.pop() {
                    each(&r.robot, m)?;
                }
                if stopping {
                    for m in r.flush() {
                        each(&r.robot, m)?;
                    }
                }
            }
            if stopping {
                return Ok(());
            }
            if arrived == 0 {
                wait(IDLE_WAIT)?;
            }
        }
    });
    for (r, w) in readers.iter_mut().zip(wakes) {
        r.wake = Some(w);
    }
    result?
}

#[cfg(test)]
mod tests {
    use super::*;
    use handful_core::msg::TrialPhase;
    use std::sync::atomic::AtomicBool;

    use crate::ipc::Delivery;

    fn robot(tag: &str) -> RobotName {
        format!("reader-{tag}-{}", std::process::id())
            .parse()
            .expect("a valid robot name")
    }

    fn hand(stamp: u64, seq: u64) -> HandState {
        HandState {
            stamp_ns: stamp,
            seq,
            ..Default::default()
        }
    }

    #[test]
    fn messages_come_out_in_stamp_order_whatever_order_the_topics_are_drained_in() {
        let robot = robot("order");
        let mut reader = BusReader::open(&robot, "reader", &[]).expect("reader");
        let node = IpcNode::new(&robot, "source").expect("node");
        let hands = node
            .publisher::<HandState>(Delivery::Reliable)
            .expect("hand");
        let arms = node.publisher::<ArmState>(Delivery::Reliable).expect("arm");
        let events = node
            .publisher::<TrialEvent>(Delivery::Reliable)
            .expect("events");
        // The closed event at 20 is sent before the readings it follows.
        let closed = TrialEvent {
            stamp_ns: 20,
            phase: TrialPhase::Closed,
            ..Default::default()
        };
        events.send(&closed).expect("send");
        hands.send(&hand(10, 0)).expect("send");
        hands.send(&hand(20, 1)).expect("send");
        arms.send(&ArmState {
            stamp_ns: 20,
            ..Default::default()
        })
        .expect("send");
        assert_eq!(reader.drain().expect("drain"), 4);
        let got: Vec<(u64, Topic)> = std::iter::from_fn(|| reader.next_placed())
            .map(|m| (m.stamp_ns(), m.topic()))
            .collect();
        assert_eq!(
            got,
            [
                (10, Topic::HandState),
                (20, Topic::HandState),
                (20, Topic::ArmState),
                (20, Topic::TrialEvent)
            ]
        );
        assert!(reader.flush().is_empty());
    }

    #[test]
    fn a_reader_of_some_topics_sees_only_those() {
        let robot = robot("some");
        let mut reader = BusReader::open(&robot, "reader", &[Topic::TrialEvent]).expect("reader");
        let node = IpcNode::new(&robot, "source").expect("node");
        let hands = node
            .publisher::<HandState>(Delivery::Reliable)
            .expect("hand");
        let events = node
            .publisher::<TrialEvent>(Delivery::Reliable)
            .expect("events");
        hands.send(&hand(5, 0)).expect("send");
        events
            .send(&TrialEvent {
                stamp_ns: 6,
                ..Default::default()
            })
            .expect("send");
        assert_eq!(reader.drain().expect("drain"), 1);
        // With no readings subscribed nothing can place the event: the
        // flush at a stop still gives it.
        let all = reader.flush();
        assert_eq!(all.len(), 1);
        assert_eq!(all[0].topic(), Topic::TrialEvent);
    }

    #[test]
    fn read_until_hands_over_what_was_sent_before_the_stop_for_every_robot() {
        let robots = [robot("a"), robot("b")];
        let mut readers: Vec<BusReader> = robots
            .iter()
            .map(|r| BusReader::open(r, "reader", &[]).expect("reader"))
            .collect();
        let nodes: Vec<IpcNode> = robots
            .iter()
            .map(|r| IpcNode::new(r, "source").expect("node"))
            .collect();
        // Kept while they are read: a publisher's samples go with it.
        let publishers: Vec<_> = nodes
            .iter()
            .map(|node| {
                node.publisher::<HandState>(Delivery::Reliable)
                    .expect("hand")
            })
            .collect();
        for (k, hands) in publishers.iter().enumerate() {
            for i in 0..3 {
                hands.send(&hand(100 * k as u64 + i, i)).expect("send");
            }
        }
        // Stopped before the first round: that round still drains.
        let stop = AtomicBool::new(true);
        let mut seen: Vec<(String, u64)> = Vec::new();
        read_until(&mut readers, &stop, |robot, m| -> Result<(), IpcError> {
            seen.push((robot.to_string(), m.stamp_ns()));
            Ok(())
        })
        .expect("read");
        let want: Vec<(String, u64)> = robots
            .iter()
            .enumerate()
            .flat_map(|(k, r)| (0..3).map(move |i| (r.to_string(), 100 * k as u64 + i)))
            .collect();
        assert_eq!(seen, want);
        // The readers hold their wakes again afterwards.
        assert!(readers.iter().all(|r| r.wake.is_some()));
    }

    #[test]
    fn an_error_of_the_handler_ends_the_reading_and_is_returned() {
        let robot = robot("err");
        let mut readers = vec![BusReader::open(&robot, "reader", &[]).expect("reader")];
        let node = IpcNode::new(&robot, "source").expect("node");
        let hands = node
            .publisher::<HandState>(Delivery::Reliable)
            .expect("hand");
        hands.send(&hand(1, 0)).expect("send");
        let stop = AtomicBool::new(false);
        #[derive(Debug)]
        struct Refused;
        impl From<IpcError> for Refused {
            fn from(_: IpcError) -> Self {
                Refused
            }
        }
        let r = read_until(&mut readers, &stop, |_, _| Err(Refused));
        assert!(matches!(r, Err(Refused)));
        assert!(readers[0].wake.is_some());
    }
}
