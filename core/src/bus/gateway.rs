//! The per-host gateway: every known topic of one robot, iceoryx2 <->
//! Zenoh, with loop prevention.
//!
//! Out: what a local process published on iceoryx2 goes to Zenoh stamped
//! with this host's id; what the gateway itself injected into iceoryx2
//! (its own publisher's id on the sample) is not sent back. In: what
//! arrives from Zenoh from another session goes into iceoryx2, unless its
//! attachment names this host (it left from here). So nothing returns to
//! the host it left, and with one gateway per host nothing arrives twice.
//!
//! iceoryx2's own Zenoh tunnel was not used: it carries the raw `repr(C)`
//! payload, and the Zenoh side here must be plain JSON for any client.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::Serialize;
use zenoh::Session;

use crate::bus::ipc::{Delivery, IpcError, IpcNode, IpcPublisher, IpcSubscriber};
use crate::bus::net::{NetError, NetPublisher, NetSubscriber, Rejects};
use crate::msg::{ArmState, CountEstimate, HandState, Message, SceneState, TrialEvent};
use crate::topic::{RobotName, Topic};

#[derive(Debug, thiserror::Error)]
pub enum GatewayError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Net(#[from] NetError),
}

/// Counts of one topic through the gateway.
#[derive(Debug, Default)]
pub struct TopicCounts {
    pub to_net: AtomicU64,
    pub from_net: AtomicU64,
    /// Zenoh messages dropped because they left from this host.
    pub own_host: AtomicU64,
    pub rejects: Arc<Rejects>,
}

#[derive(Clone, Debug, Serialize, PartialEq, Eq)]
pub struct TopicReport {
    pub topic: String,
    pub to_net: u64,
    pub from_net: u64,
    pub own_host: u64,
    pub rejected: u64,
}

/// Messages taken from Zenoh per topic per round (well below the
/// subscriber buffer of 1024).
const BATCH: usize = 64;

/// One topic's four ports.
struct Lane<M: Message> {
    from_ipc: IpcSubscriber<M>,
    to_ipc: IpcPublisher<M>,
    from_net: NetSubscriber<M>,
    to_net: NetPublisher<M>,
    counts: Arc<TopicCounts>,
    host: String,
}

impl<M: Message> Lane<M> {
    fn new(
        node: &IpcNode,
        session: &Session,
        robot: &RobotName,
        host: &str,
    ) -> Result<Self, GatewayError> {
        let from_net = NetSubscriber::new(session, robot, true)?;
        let counts = Arc::new(TopicCounts {
            rejects: from_net.rejects.clone(),
            ..TopicCounts::default()
        });
        Ok(Lane {
            from_ipc: node.subscriber()?,
            to_ipc: node.publisher(Delivery::Reliable)?,
            to_net: NetPublisher::new(session, robot, host)?,
            from_net,
            counts,
            host: host.to_string(),
        })
    }

    /// Moves what is waiting both ways; returns how many messages moved.
    /// At most [`BATCH`] come in from Zenoh per call: each one injected
    /// also lands in the gateway's own iceoryx2 subscriber, which must be
    /// drained before it fills, or the reliable publisher would wait on
    /// the gateway itself.
    fn pump(&self) -> Result<usize, GatewayError> {
        let mut moved = 0;
        let own = self.to_ipc.id();
        while let Some((m, from)) = self.from_ipc.receive_from()? {
            if from == own {
                continue;
            }
            self.to_net.send(&m)?;
            self.counts.to_net.fetch_add(1, Ordering::Relaxed);
            moved += 1;
        }
        for _ in 0..BATCH {
            let Some(sample) = self.from_net.try_sample() else {
                break;
            };
            moved += 1;
            let Some((r, _)) = self.from_net.decode(&sample) else {
                continue;
            };
            if r.host.as_deref() == Some(self.host.as_str()) {
                self.counts.own_host.fetch_add(1, Ordering::Relaxed);
                continue;
            }
            self.to_ipc.send(&r.msg)?;
            self.counts.from_net.fetch_add(1, Ordering::Relaxed);
        }
        Ok(moved)
    }
}

/// The gateway's counts, shared with whoever reports them.
#[derive(Default)]
pub struct GatewayCounts {
    pub topics: Vec<(Topic, Arc<TopicCounts>)>,
}

impl GatewayCounts {
    pub fn report(&self) -> Vec<TopicReport> {
        self.topics
            .iter()
            .map(|(t, c)| TopicReport {
                topic: t.path().to_string(),
                to_net: c.to_net.load(Ordering::Relaxed),
                from_net: c.from_net.load(Ordering::Relaxed),
                own_host: c.own_host.load(Ordering::Relaxed),
                rejected: c.rejects.total(),
            })
            .collect()
    }
}

/// Runs the gateway for `robot` until `stop` is set. `ready` is called
/// once every port exists, with the counts to watch.
pub fn run_gateway(
    session: &Session,
    robot: &RobotName,
    host: &str,
    stop: &AtomicBool,
    ready: &mut dyn FnMut(&GatewayCounts),
) -> Result<GatewayCounts, GatewayError> {
    let node = IpcNode::in_domain(robot, "gateway", host)?;
    let hand = Lane::<HandState>::new(&node, session, robot, host)?;
    let arm = Lane::<ArmState>::new(&node, session, robot, host)?;
    let event = Lane::<TrialEvent>::new(&node, session, robot, host)?;
    let estimate = Lane::<CountEstimate>::new(&node, session, robot, host)?;
    let scene = Lane::<SceneState>::new(&node, session, robot, host)?;
    let counts = GatewayCounts {
        topics: vec![
            (Topic::HandState, hand.counts.clone()),
            (Topic::ArmState, arm.counts.clone()),
            (Topic::TrialEvent, event.counts.clone()),
            (Topic::EstimateCount, estimate.counts.clone()),
            (Topic::SimScene, scene.counts.clone()),
        ],
    };
    ready(&counts);
    let mut idle_since = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        let moved = hand.pump()? + arm.pump()? + event.pump()? + estimate.pump()? + scene.pump()?;
        if moved > 0 {
            idle_since = Instant::now();
        } else if idle_since.elapsed() > Duration::from_millis(5) {
            // Idle for a while: poll gently. While busy, spin.
            std::thread::sleep(Duration::from_micros(200));
        } else {
            std::thread::yield_now();
        }
    }
    Ok(counts)
}
