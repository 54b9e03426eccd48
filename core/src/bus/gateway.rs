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

use iceoryx2::identifiers::UniquePublisherId;

use crate::bus::ipc::{Delivery, IpcError, IpcNode, IpcPublisher, IpcSubscriber};
use crate::bus::net::{declare_subscriber, Decoder, NetError, NetPublisher, Rejects};
use crate::msg::{ArmState, CountEstimate, HandState, Message, SceneState, TrialEvent};
use crate::topic::{RobotName, Topic};

#[derive(Debug, thiserror::Error)]
pub enum GatewayError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Net(#[from] NetError),
    #[error("gateway inbound side: {0}")]
    Inbound(String),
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

/// Samples from Zenoh waiting for the inbound thread; when it is full the
/// Zenoh receive path waits (back-pressure to the sender), nothing drops.
const INBOUND_QUEUE: usize = 4096;

/// How long a gateway direction keeps polling after its last message
/// before it rests (blocks, or sleeps on the robot's wake service).
const SPIN_AFTER_TRAFFIC: Duration = Duration::from_millis(5);

/// Longest rest of the outbound direction between two looks at the ports
/// with nothing announced on the robot's wake service.
const WAKE_TIMEOUT: Duration = Duration::from_millis(5);

/// A sample from Zenoh and the topic it came on.
struct Inbound {
    topic: Topic,
    sample: zenoh::sample::Sample,
}

/// Outbound, one topic: this host's iceoryx2 -> Zenoh.
struct OutLane<M: Message> {
    from_ipc: IpcSubscriber<M>,
    to_net: NetPublisher<M>,
    counts: Arc<TopicCounts>,
}

impl<M: Message> OutLane<M> {
    fn new(
        node: &IpcNode,
        session: &Session,
        robot: &RobotName,
        host: &str,
        counts: Arc<TopicCounts>,
    ) -> Result<Self, GatewayError> {
        Ok(OutLane {
            from_ipc: node.subscriber()?,
            to_net: NetPublisher::new(session, robot, host)?,
            counts,
        })
    }

    /// Sends on what waits, skipping what the inbound side injected (its
    /// publishers' ids in `own`); how many moved.
    fn pump(&self, own: &[UniquePublisherId]) -> Result<usize, GatewayError> {
        let mut moved = 0;
        while let Some((m, from)) = self.from_ipc.receive_from()? {
            // What the inbound side injected is not traffic of this
            // direction: skipping it must not keep this thread spinning.
            if own.contains(&from) {
                continue;
            }
            moved += 1;
            self.to_net.send(&m)?;
            self.counts.to_net.fetch_add(1, Ordering::Relaxed);
        }
        Ok(moved)
    }
}

/// Inbound, one topic: Zenoh -> this host's iceoryx2.
struct InLane<M: Message> {
    decoder: Decoder<M>,
    to_ipc: IpcPublisher<M>,
    counts: Arc<TopicCounts>,
}

impl<M: Message> InLane<M> {
    fn new(
        node: &IpcNode,
        robot: &RobotName,
        counts: Arc<TopicCounts>,
    ) -> Result<Self, GatewayError> {
        Ok(InLane {
            decoder: Decoder::with_rejects(robot, counts.rejects.clone()),
            to_ipc: node.publisher(Delivery::Reliable)?,
            counts,
        })
    }

    fn take(&self, sample: &zenoh::sample::Sample, host: &str) -> Result<(), GatewayError> {
        let Some((r, _)) = self.decoder.decode(sample) else {
            return Ok(());
        };
        if r.host.as_deref() == Some(host) {
            self.counts.own_host.fetch_add(1, Ordering::Relaxed);
            return Ok(());
        }
        self.to_ipc.send(&r.msg)?;
        self.counts.from_net.fetch_add(1, Ordering::Relaxed);
        Ok(())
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

    fn of(&self, topic: Topic) -> Arc<TopicCounts> {
        self.topics
            .iter()
            .find(|(t, _)| *t == topic)
            .map(|(_, c)| c.clone())
            .expect("every topic is counted")
    }
}

/// The inbound side, on its own thread (iceoryx2 ports stay on the thread
/// that made them): waits on the Zenoh samples and publishes them into
/// iceoryx2. Sends its publishers' ids to `ids` once they exist.
fn run_inbound(
    robot: &RobotName,
    host: &str,
    counts: &GatewayCounts,
    samples: std::sync::mpsc::Receiver<Inbound>,
    ids: std::sync::mpsc::Sender<Result<Vec<UniquePublisherId>, String>>,
    stop: &AtomicBool,
) -> Result<(), GatewayError> {
    let made = (|| -> Result<_, GatewayError> {
        let node = IpcNode::in_domain(robot, "gateway-in", host)?;
        Ok((
            InLane::<HandState>::new(&node, robot, counts.of(Topic::HandState))?,
            InLane::<ArmState>::new(&node, robot, counts.of(Topic::ArmState))?,
            InLane::<TrialEvent>::new(&node, robot, counts.of(Topic::TrialEvent))?,
            InLane::<CountEstimate>::new(&node, robot, counts.of(Topic::EstimateCount))?,
            InLane::<SceneState>::new(&node, robot, counts.of(Topic::SimScene))?,
            node,
        ))
    })();
    let (hand, arm, event, estimate, scene, _node) = match made {
        Ok(lanes) => lanes,
        Err(e) => {
            let _ = ids.send(Err(e.to_string()));
            return Err(e);
        }
    };
    let _ = ids.send(Ok(vec![
        hand.to_ipc.id(),
        arm.to_ipc.id(),
        event.to_ipc.id(),
        estimate.to_ipc.id(),
        scene.to_ipc.id(),
    ]));
    while !stop.load(Ordering::Relaxed) {
        // Blocking with a short timeout: no spinning while Zenoh is quiet
        // (on two cores a spinning thread here slows everything else on
        // the path more than the wake-up costs), a prompt stop.
        let Ok(Inbound { topic, sample }) = samples.recv_timeout(Duration::from_millis(20)) else {
            continue;
        };
        match topic {
            Topic::HandState => hand.take(&sample, host)?,
            Topic::ArmState => arm.take(&sample, host)?,
            Topic::TrialEvent => event.take(&sample, host)?,
            Topic::EstimateCount => estimate.take(&sample, host)?,
            Topic::SimScene => scene.take(&sample, host)?,
        }
    }
    Ok(())
}

/// Declares the Zenoh subscriber of `M` feeding the inbound queue.
fn subscribe<M: Message>(
    session: &Session,
    robot: &RobotName,
    queue: &std::sync::mpsc::SyncSender<Inbound>,
) -> Result<zenoh::pubsub::Subscriber<()>, GatewayError> {
    let queue = queue.clone();
    let callback = zenoh::handlers::Callback::from(move |sample| {
        // Blocks while the queue is full; fails only once the gateway is
        // stopping.
        let _ = queue.send(Inbound {
            topic: M::TOPIC,
            sample,
        });
    });
    Ok(declare_subscriber::<M, _>(session, robot, true, callback)?)
}

/// Runs the gateway for `robot` until `stop` is set. `ready` is called
/// once every port exists, with the counts to watch.
///
/// Outbound (this thread) polls the local iceoryx2 subscribers, spinning
/// while traffic flows and sleeping briefly when idle; inbound (a second
/// thread) blocks on the Zenoh samples, so a quiet direction costs no CPU.
pub fn run_gateway(
    session: &Session,
    robot: &RobotName,
    host: &str,
    stop: &AtomicBool,
    ready: &mut dyn FnMut(&GatewayCounts),
) -> Result<GatewayCounts, GatewayError> {
    let counts = GatewayCounts {
        topics: Topic::ALL
            .iter()
            .map(|t| (*t, Arc::new(TopicCounts::default())))
            .collect(),
    };
    let (queue, samples) = std::sync::mpsc::sync_channel(INBOUND_QUEUE);
    let (ids_tx, ids_rx) = std::sync::mpsc::channel();
    let inbound_stop = AtomicBool::new(false);
    std::thread::scope(|scope| {
        let inbound = std::thread::Builder::new()
            .name("gateway-in".into())
            .spawn_scoped(scope, || {
                run_inbound(robot, host, &counts, samples, ids_tx, &inbound_stop)
            })
            .expect("spawning the inbound thread");
        let result = (|| -> Result<(), GatewayError> {
            let own = ids_rx
                .recv()
                .map_err(|_| GatewayError::Inbound("ended before it started".into()))?
                .map_err(GatewayError::Inbound)?;
            let node = IpcNode::in_domain(robot, "gateway", host)?;
            let out = |t| counts.of(t);
            let hand =
                OutLane::<HandState>::new(&node, session, robot, host, out(Topic::HandState))?;
            let arm = OutLane::<ArmState>::new(&node, session, robot, host, out(Topic::ArmState))?;
            let event =
                OutLane::<TrialEvent>::new(&node, session, robot, host, out(Topic::TrialEvent))?;
            let estimate = OutLane::<CountEstimate>::new(
                &node,
                session,
                robot,
                host,
                out(Topic::EstimateCount),
            )?;
            let scene =
                OutLane::<SceneState>::new(&node, session, robot, host, out(Topic::SimScene))?;
            let _subscribers = [
                subscribe::<HandState>(session, robot, &queue)?,
                subscribe::<ArmState>(session, robot, &queue)?,
                subscribe::<TrialEvent>(session, robot, &queue)?,
                subscribe::<CountEstimate>(session, robot, &queue)?,
                subscribe::<SceneState>(session, robot, &queue)?,
            ];
            let wake = node.wake()?;
            ready(&counts);
            let mut idle_since = Instant::now();
            while !stop.load(Ordering::Relaxed) {
                let moved = hand.pump(&own)?
                    + arm.pump(&own)?
                    + event.pump(&own)?
                    + estimate.pump(&own)?
                    + scene.pump(&own)?;
                if moved > 0 {
                    idle_since = Instant::now();
                } else if idle_since.elapsed() > SPIN_AFTER_TRAFFIC {
                    // Idle for a while: asleep until a publisher of the
                    // robot sends (the timeout bounds the wait should a
                    // wake-up be lost, and lets `stop` be seen). While
                    // busy, spin: a wake-up costs tens of microseconds.
                    wake.wait(WAKE_TIMEOUT)?;
                } else {
                    std::thread::yield_now();
                }
            }
            Ok(())
        })();
        inbound_stop.store(true, Ordering::Relaxed);
        let inbound = inbound.join().expect("the inbound thread panicked");
        result.and(inbound)
    })?;
    Ok(counts)
}
