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
use zenoh::{Session, Wait};

use iceoryx2::identifiers::UniquePublisherId;

use iceoryx2::service::ipc_threadsafe;

use crate::ipc::{Delivery, IpcError, IpcNode, IpcPublisher, IpcSubscriber};
use crate::net::{declare_subscriber, Decoder, NetError, NetPublisher, Rejects};
use crate::pace::{Pacer, Rest};
use handful_core::msg::{
    ArmState, CountEstimate, HandState, Message, PickRound, SceneState, TrialEvent,
};
use handful_core::topic::{RobotName, Topic};

#[derive(Debug, thiserror::Error)]
pub enum GatewayError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Net(#[from] NetError),
    #[error("gateway inbound side: {0}")]
    Inbound(String),
    #[error(
        "a gateway for robot {robot} on host {host} is already running (pid {pid}): one per host \
         and robot, or every message would cross twice (lock {path})"
    )]
    AlreadyRunning {
        robot: String,
        host: String,
        pid: String,
        path: String,
    },
    #[error("gateway lock {path}: {source}")]
    Lock {
        path: String,
        source: std::io::Error,
    },
}

/// One gateway per host and robot: an exclusive lock on a file named by
/// both, held while the gateway runs. The kernel lets it go when the
/// process ends, however it ends, so a gateway restarted after a kill
/// takes it at once.
pub struct GatewayLock {
    _file: std::fs::File,
}

impl GatewayLock {
    /// The lock's file: in a directory of this user's, named like the
    /// host's iceoryx2 resources ([`crate::ipc::domain`]), so that hosts
    /// simulated on one machine keep apart.
    pub fn path(robot: &RobotName, host: &str) -> std::path::PathBuf {
        let (_, prefix) = crate::ipc::domain(host);
        // SAFETY: getuid has no preconditions and cannot fail.
        let uid = unsafe { libc::getuid() };
        std::path::Path::new(&format!("/tmp/handful-u{uid}"))
            .join(format!("{prefix}gateway_{robot}.lock"))
    }

    /// Takes the lock, or names the gateway that holds it.
    pub fn take(robot: &RobotName, host: &str) -> Result<Self, GatewayError> {
        use std::io::{Read, Seek, Write};
        let path = Self::path(robot, host);
        let shown = path.display().to_string();
        let io = |source| GatewayError::Lock {
            path: shown.clone(),
            source,
        };
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io)?;
        match file.try_lock() {
            Ok(()) => {
                file.set_len(0).map_err(io)?;
                file.rewind().map_err(io)?;
                writeln!(file, "{}", std::process::id()).map_err(io)?;
                Ok(GatewayLock { _file: file })
            }
            Err(std::fs::TryLockError::WouldBlock) => {
                let mut pid = String::new();
                let _ = file.read_to_string(&mut pid);
                let pid = match pid.trim() {
                    "" => "unknown".to_string(),
                    p => p.to_string(),
                };
                Err(GatewayError::AlreadyRunning {
                    robot: robot.to_string(),
                    host: host.to_string(),
                    pid,
                    path: shown,
                })
            }
            Err(std::fs::TryLockError::Error(e)) => Err(io(e)),
        }
    }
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

/// The outbound side's pacing ([`Pacer`]): polling starts this long
/// before a periodic message is due (more than a wake-up takes here)...
const POLL_LEAD: Duration = Duration::from_micros(500);

/// ... and goes on this long after it was due (or after the last message
/// while the traffic has no pattern) before the side sleeps.
const POLL_GRACE: Duration = Duration::from_millis(5);

/// Longest rest of the outbound direction between two looks at the ports
/// with nothing announced on the robot's wake service.
const WAKE_TIMEOUT: Duration = Duration::from_millis(5);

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

/// Inbound, one topic: Zenoh -> this host's iceoryx2, in Zenoh's own
/// receive callback (no hand-over to another thread: on two cores a
/// thread woken per message costs more than the decoding).
struct InLane<M: Message> {
    decoder: Decoder<M>,
    to_ipc: IpcPublisher<M, ipc_threadsafe::Service>,
    counts: Arc<TopicCounts>,
    host: String,
    failed: Arc<Failure>,
}

impl<M: Message> InLane<M> {
    fn new(
        node: &IpcNode<ipc_threadsafe::Service>,
        robot: &RobotName,
        host: &str,
        counts: Arc<TopicCounts>,
        failed: Arc<Failure>,
    ) -> Result<Self, GatewayError> {
        Ok(InLane {
            decoder: Decoder::with_rejects(robot, counts.rejects.clone()),
            to_ipc: node.inbound_publisher(Delivery::Reliable)?,
            counts,
            host: host.to_string(),
            failed,
        })
    }

    /// Publishes one sample into iceoryx2 (a reliable publisher: while a
    /// local subscriber is full this waits, and so does Zenoh's receive
    /// path: back-pressure to the sender, nothing dropped).
    fn take(&self, sample: &zenoh::sample::Sample) {
        let Some((r, _)) = self.decoder.decode(sample) else {
            return;
        };
        if r.host.as_deref() == Some(self.host.as_str()) {
            self.counts.own_host.fetch_add(1, Ordering::Relaxed);
            return;
        }
        match self.to_ipc.send(&r.msg) {
            Ok(_) => {
                self.counts.from_net.fetch_add(1, Ordering::Relaxed);
            }
            Err(e) => self.failed.set(e.to_string()),
        }
    }
}

/// The first failure of the inbound side (in Zenoh's callbacks, which
/// cannot return one): the gateway's loop sees it and stops with it.
#[derive(Default)]
struct Failure {
    any: AtomicBool,
    first: std::sync::Mutex<Option<String>>,
}

impl Failure {
    fn set(&self, why: String) {
        let mut first = self.first.lock().unwrap_or_else(|e| e.into_inner());
        if first.is_none() {
            tracing::error!("gateway inbound side: {why}");
            *first = Some(why);
        }
        self.any.store(true, Ordering::Release);
    }

    fn check(&self) -> Result<(), GatewayError> {
        if !self.any.load(Ordering::Acquire) {
            return Ok(());
        }
        let first = self.first.lock().unwrap_or_else(|e| e.into_inner());
        Err(GatewayError::Inbound(first.clone().unwrap_or_default()))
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

/// Declares the Zenoh subscriber of `M` whose callback publishes into
/// iceoryx2 through `lane`.
fn subscribe<M: Message + Send + Sync>(
    session: &Session,
    robot: &RobotName,
    lane: InLane<M>,
) -> Result<zenoh::pubsub::Subscriber<()>, GatewayError> {
    let callback = zenoh::handlers::Callback::from(move |sample| lane.take(&sample));
    Ok(declare_subscriber::<M, _>(session, robot, true, callback)?)
}

/// Runs the gateway for `robot` until `stop` is set. `ready` is called
/// once every port exists, with the counts to watch.
///
/// Outbound (this thread) polls the local iceoryx2 subscribers around the
/// times messages are due and sleeps on the robot's wake service between;
/// inbound runs in Zenoh's receive callbacks, so a quiet direction costs
/// no CPU and a sample from Zenoh wakes no thread of ours.
pub fn run_gateway(
    session: &Session,
    robot: &RobotName,
    host: &str,
    stop: &AtomicBool,
    ready: &mut dyn FnMut(&GatewayCounts),
) -> Result<GatewayCounts, GatewayError> {
    let _lock = GatewayLock::take(robot, host)?;
    let counts = GatewayCounts {
        topics: Topic::ALL
            .iter()
            .map(|t| (*t, Arc::new(TopicCounts::default())))
            .collect(),
    };
    let failed = Arc::new(Failure::default());
    let in_node = IpcNode::shared_in_domain(robot, "gateway-in", host)?;
    let in_lane = |t| counts.of(t);
    let (f, h) = (&failed, host);
    let hand_in =
        InLane::<HandState>::new(&in_node, robot, h, in_lane(Topic::HandState), f.clone())?;
    let arm_in = InLane::<ArmState>::new(&in_node, robot, h, in_lane(Topic::ArmState), f.clone())?;
    let event_in =
        InLane::<TrialEvent>::new(&in_node, robot, h, in_lane(Topic::TrialEvent), f.clone())?;
    let estimate_in =
        InLane::<CountEstimate>::new(&in_node, robot, h, in_lane(Topic::EstimateCount), f.clone())?;
    let scene_in =
        InLane::<SceneState>::new(&in_node, robot, h, in_lane(Topic::SimScene), f.clone())?;
    let pick_in =
        InLane::<PickRound>::new(&in_node, robot, h, in_lane(Topic::PickRound), f.clone())?;
    // What the inbound side injects, by publisher: not sent back out.
    let own = [
        hand_in.to_ipc.id(),
        arm_in.to_ipc.id(),
        event_in.to_ipc.id(),
        estimate_in.to_ipc.id(),
        scene_in.to_ipc.id(),
        pick_in.to_ipc.id(),
    ];
    let node = IpcNode::in_domain(robot, "gateway", host)?;
    let out = |t| counts.of(t);
    let hand = OutLane::<HandState>::new(&node, session, robot, host, out(Topic::HandState))?;
    let arm = OutLane::<ArmState>::new(&node, session, robot, host, out(Topic::ArmState))?;
    let event = OutLane::<TrialEvent>::new(&node, session, robot, host, out(Topic::TrialEvent))?;
    let estimate =
        OutLane::<CountEstimate>::new(&node, session, robot, host, out(Topic::EstimateCount))?;
    let scene = OutLane::<SceneState>::new(&node, session, robot, host, out(Topic::SimScene))?;
    let pick = OutLane::<PickRound>::new(&node, session, robot, host, out(Topic::PickRound))?;
    let subscribers = [
        subscribe(session, robot, hand_in)?,
        subscribe(session, robot, arm_in)?,
        subscribe(session, robot, event_in)?,
        subscribe(session, robot, estimate_in)?,
        subscribe(session, robot, scene_in)?,
        subscribe(session, robot, pick_in)?,
    ];
    let wake = node.gateway_wake()?;
    ready(&counts);
    let mut pace = Pacer::new(POLL_LEAD, POLL_GRACE, WAKE_TIMEOUT);
    let result = (|| -> Result<(), GatewayError> {
        while !stop.load(Ordering::Relaxed) {
            failed.check()?;
            let moved = hand.pump(&own)?
                + arm.pump(&own)?
                + event.pump(&own)?
                + estimate.pump(&own)?
                + scene.pump(&own)?
                + pick.pump(&own)?;
            if moved > 0 {
                pace.arrived(Instant::now());
                continue;
            }
            // Asleep until a publisher of the robot on this host sends
            // (not the inbound side: its sends are skipped here) or the
            // next message is nearly due; polling around the due time, where a
            // wake-up would cost tens of microseconds.
            match pace.rest(Instant::now()) {
                Rest::Poll => std::thread::yield_now(),
                Rest::Sleep(d) => {
                    wake.wait(d)?;
                }
            }
        }
        Ok(())
    })();
    // No callback runs once its subscriber is undeclared: the inbound
    // publishers are not used after this.
    for s in subscribers {
        if let Err(e) = s.undeclare().wait() {
            tracing::debug!("undeclaring a gateway subscriber: {e}");
        }
    }
    result.and(failed.check())?;
    Ok(counts)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_gateway_lock_for_one_host_and_robot_is_refused_until_the_first_goes() {
        let pid = std::process::id();
        let robot: RobotName = format!("lock{pid}").parse().unwrap();
        let other: RobotName = format!("lockother{pid}").parse().unwrap();
        let host = format!("lockhost{pid}");
        let first = GatewayLock::take(&robot, &host).unwrap();
        let e = GatewayLock::take(&robot, &host).err().expect("refused");
        let text = e.to_string();
        assert!(
            text.contains(&format!(
                "robot {robot} on host {host} is already running (pid {pid})"
            )),
            "{text}"
        );
        assert!(text.contains("gateway_lock"), "{text}");
        // Another robot on this host, and this robot on another host, are
        // not the same gateway.
        let _other_robot = GatewayLock::take(&other, &host).unwrap();
        let _other_host = GatewayLock::take(&robot, &format!("{host}b")).unwrap();
        drop(first);
        let _again = GatewayLock::take(&robot, &host).unwrap();
    }
}
