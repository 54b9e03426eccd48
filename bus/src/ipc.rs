//! On one host: the core messages over iceoryx2 publish-subscribe,
//! zero-copy (each message's `#[repr(C)]` layout is the payload), one
//! service per topic named `handful/<robot>/<topic>`.
//!
//! Every service is opened with the same settings ([`ServiceLimits`]), so
//! any handful process can create it or join it. Publishers choose what a
//! full subscriber queue means ([`Delivery`]): `Reliable` waits for the
//! subscriber (the recorder loses nothing), `Latest` drops for that
//! subscriber (a slow consumer never stalls the source).

use std::marker::PhantomData;
use std::sync::Arc;
use std::time::Duration;

use iceoryx2::port::backpressure_strategy::BackpressureStrategy;
use iceoryx2::prelude::*;

use crate::stats::TopicStats;
use handful_core::msg::Message;
use handful_core::topic::RobotName;

/// How long a publishing process stays after its last message before it
/// exits: iceoryx2 drops the unread samples of a publisher that is gone,
/// and handful subscribers poll every few hundred microseconds.
pub const LINGER: std::time::Duration = std::time::Duration::from_millis(300);

/// Limits every handful service is created with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ServiceLimits {
    /// Messages a subscriber may hold unread.
    pub subscriber_buffer: usize,
    pub max_publishers: usize,
    pub max_subscribers: usize,
    pub max_nodes: usize,
}

impl Default for ServiceLimits {
    fn default() -> Self {
        // 1024 HandStates are 4 s at 250 Hz; 16 publishers: several robots'
        // gateways and bridges on one host.
        ServiceLimits {
            subscriber_buffer: 1024,
            max_publishers: 16,
            max_subscribers: 16,
            max_nodes: 32,
        }
    }
}

/// What a publisher does when a subscriber's queue is full.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Delivery {
    /// Wait until the subscriber has room: nothing is lost.
    Reliable,
    /// Drop the message for that subscriber: the source never waits.
    Latest,
}

#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    #[error("iceoryx2 node for robot {robot}: {why}")]
    Node { robot: String, why: String },
    #[error("iceoryx2 service {service}: {why}")]
    Service { service: String, why: String },
    #[error("iceoryx2 {port} on {service}: {why}")]
    Port {
        port: &'static str,
        service: String,
        why: String,
    },
    #[error("iceoryx2 on {service}: {why}")]
    Io { service: String, why: String },
}

/// One process's iceoryx2 node, for one robot's topics.
/// How long a reliable publisher waits on one subscriber that takes
/// nothing before it counts it as stuck (dead, or stopped): from then on
/// that subscriber misses messages (counted as dropped, logged) and dead
/// processes' ports are removed, so one killed or frozen consumer never
/// stalls the source for the others.
pub const STUCK_AFTER: Duration = Duration::from_secs(2);

/// Subscribers found stuck, by port id, and when: a stuck one is skipped
/// at once for a while instead of being waited on again for every message.
type StuckList = Arc<std::sync::Mutex<std::collections::HashMap<u128, std::time::Instant>>>;

/// Removes the resources of this domain's dead iceoryx2 nodes (processes
/// killed outright): their ports then leave every service.
pub fn remove_dead_nodes(config: &iceoryx2::config::Config) -> usize {
    let mut removed = 0;
    let _ = Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            if view.try_remove_stale_resources().is_ok() {
                removed += 1;
            }
        }
        CallbackProgression::Continue
    });
    removed
}

/// The iceoryx2 name of the service `key`.
fn service_name(key: &str) -> Result<ServiceName, IpcError> {
    ServiceName::new(key).map_err(|e| IpcError::Service {
        service: key.to_string(),
        why: format!("{e:?}"),
    })
}

/// Why service `key` did not open, as the user can act on it.
fn not_opened(key: &str, e: impl std::fmt::Debug) -> IpcError {
    IpcError::Service {
        service: key.to_string(),
        why: format!("{e:?} (another program may hold this name with other settings)"),
    }
}

/// The iceoryx2 domain of `host` for this process's user: the directory
/// iceoryx2 keeps its files in and the prefix of its resources (files
/// there and shared memory in /dev/shm). One per host, so that hosts
/// simulated on one machine stay apart, and one per user: iceoryx2 makes
/// its files with their creator's permissions, so a domain another user
/// opened first would be closed to this one.
pub fn domain(host: &str) -> (String, String) {
    // SAFETY: getuid has no preconditions and cannot fail.
    let uid = unsafe { libc::getuid() };
    let prefix = format!("hf_{host}_u{uid}_")
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect();
    (format!("/tmp/iceoryx2-u{uid}/"), prefix)
}

/// `S` is iceoryx2's service flavour: `ipc::Service` (ports stay on the
/// thread that made them) unless a port must be used from other threads,
/// as the gateway's inbound publishers are from Zenoh's callbacks
/// (`ipc_threadsafe::Service`: the same shared memory and services, its
/// ports behind a mutex, so both kinds of port meet on one service).
pub struct IpcNode<S: iceoryx2::service::Service = ipc::Service> {
    node: Node<S>,
    config: iceoryx2::config::Config,
    robot: RobotName,
    limits: ServiceLimits,
}

impl IpcNode {
    /// A node named `role` (shown by iceoryx2's tools) in this host's
    /// domain ([`crate::net::host_id`]: shared memory is per machine,
    /// so hosts simulated on one machine, as the tests do, each get their
    /// own resource prefix). Signal handling is left to the process (it
    /// decides how to stop cleanly).
    pub fn new(robot: &RobotName, role: &str) -> Result<Self, IpcError> {
        Self::in_domain(robot, role, &crate::net::host_id())
    }

    /// A node in the iceoryx2 domain of `host`.
    pub fn in_domain(robot: &RobotName, role: &str, host: &str) -> Result<Self, IpcError> {
        Self::build(robot, role, host)
    }
}

impl IpcNode<ipc_threadsafe::Service> {
    /// A node in the domain of `host` whose ports any thread may use.
    pub fn shared_in_domain(robot: &RobotName, role: &str, host: &str) -> Result<Self, IpcError> {
        Self::build(robot, role, host)
    }
}

impl<S: iceoryx2::service::Service> IpcNode<S> {
    fn build(robot: &RobotName, role: &str, host: &str) -> Result<Self, IpcError> {
        let err = |why: String| IpcError::Node {
            robot: robot.to_string(),
            why,
        };
        let name = NodeName::new(role).map_err(|e| err(format!("node name {role:?}: {e:?}")))?;
        let mut config = iceoryx2::config::Config::global_config().clone();
        let (root, prefix) = domain(host);
        config.global.set_root_path(
            &iceoryx2::prelude::Path::new(root.as_bytes())
                .map_err(|e| err(format!("domain directory {root:?}: {e:?}")))?,
        );
        config.global.prefix = iceoryx2::prelude::FileName::new(prefix.as_bytes())
            .map_err(|e| err(format!("domain {prefix:?}: {e:?}")))?;
        let node = NodeBuilder::new()
            .config(&config)
            .name(&name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<S>()
            .map_err(|e| err(format!("{e:?}")))?;
        Ok(IpcNode {
            node,
            config,
            robot: robot.clone(),
            limits: ServiceLimits::default(),
        })
    }

    pub fn robot(&self) -> &RobotName {
        &self.robot
    }

    fn service<M: Message>(
        &self,
    ) -> Result<
        (
            String,
            iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, M, ()>,
        ),
        IpcError,
    > {
        let key = M::TOPIC.key(&self.robot);
        let name = service_name(&key)?;
        let l = self.limits;
        let factory = self
            .node
            .service_builder(&name)
            .publish_subscribe::<M>()
            .enable_safe_overflow(false)
            .history_size(0)
            .subscriber_max_buffer_size(l.subscriber_buffer)
            .max_publishers(l.max_publishers)
            .max_subscribers(l.max_subscribers)
            .max_nodes(l.max_nodes)
            .open_or_create()
            .map_err(|e| not_opened(&key, e))?;
        Ok((key, factory))
    }

    /// A publisher for what enters the bus on this host: its sends wake
    /// the host's readers ([`IpcNode::wake`]) and its gateway's outbound
    /// side ([`IpcNode::gateway_wake`]).
    pub fn publisher<M: Message>(
        &self,
        delivery: Delivery,
    ) -> Result<IpcPublisher<M, S>, IpcError> {
        self.publisher_waking(delivery, true)
    }

    /// A publisher for what the gateway's inbound side brings in from the
    /// net: its sends wake the host's readers but not the gateway's
    /// outbound side, which would only skip them (woken for nothing once
    /// per message that arrives).
    pub fn inbound_publisher<M: Message>(
        &self,
        delivery: Delivery,
    ) -> Result<IpcPublisher<M, S>, IpcError> {
        self.publisher_waking(delivery, false)
    }

    fn publisher_waking<M: Message>(
        &self,
        delivery: Delivery,
        wakes_gateway: bool,
    ) -> Result<IpcPublisher<M, S>, IpcError> {
        let (service, factory) = self.service::<M>()?;
        let stats = crate::stats::topic(M::TOPIC.path());
        let builder = factory.publisher_builder();
        let builder = match delivery {
            Delivery::Reliable => {
                let stuck: StuckList = Arc::default();
                let config = self.config.clone();
                let (stats, service) = (stats.clone(), service.clone());
                builder
                    .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
                    .set_backpressure_handler(move |info: &iceoryx2::port::BackpressureInfo| {
                        hold_signals_while_waiting();
                        let mut stuck = stuck.lock().unwrap_or_else(|e| e.into_inner());
                        let now = std::time::Instant::now();
                        stuck.retain(|_, at| now.duration_since(*at) < STUCK_AFTER * 5);
                        if stuck.contains_key(&info.receiver_port_id) {
                            stats.add_dropped(1);
                            return iceoryx2::port::BackpressureAction::DiscardData;
                        }
                        if info.elapsed_time < STUCK_AFTER {
                            return iceoryx2::port::BackpressureAction::Retry;
                        }
                        stuck.insert(info.receiver_port_id, now);
                        stats.add_dropped(1);
                        let removed = remove_dead_nodes(&config);
                        tracing::warn!(
                            service = %service,
                            dead_processes_removed = removed,
                            "a subscriber took nothing for {STUCK_AFTER:?}: it misses messages until it catches up"
                        );
                        iceoryx2::port::BackpressureAction::DiscardData
                    })
            }
            Delivery::Latest => builder.backpressure_strategy(BackpressureStrategy::DiscardData),
        };
        let port = builder.create().map_err(|e| IpcError::Port {
            port: "publisher",
            service: service.clone(),
            why: format!("{e:?}"),
        })?;
        let notifier = |key: &str| -> Result<Notifying<S>, IpcError> {
            let (wake_service, factory) = self.wake_service(key)?;
            let port = factory
                .notifier_builder()
                .create()
                .map_err(|e| IpcError::Port {
                    port: "notifier",
                    service: wake_service,
                    why: format!("{e:?}"),
                })?;
            Ok(Notifying {
                port,
                _factory: factory,
            })
        };
        Ok(IpcPublisher {
            port,
            stats: crate::stats::topic(M::TOPIC.path()),
            service,
            wake: notifier(READERS_WAKE)?,
            gateway_wake: if wakes_gateway {
                Some(notifier(GATEWAY_WAKE)?)
            } else {
                None
            },
            _factory: factory,
        })
    }

    /// One of the robot's wake-up event services, `handful/<robot>/<key>`:
    /// a handful publisher notifies it after a send that reached a
    /// subscriber, so a reader of several topics can sleep until there is
    /// something to read instead of polling ([`IpcWake`]). Readers listen
    /// on [`READERS_WAKE`], which every publisher notifies; the gateway's
    /// outbound side on [`GATEWAY_WAKE`], which the gateway's own inbound
    /// publishers leave alone.
    fn wake_service(
        &self,
        key: &str,
    ) -> Result<
        (
            String,
            iceoryx2::service::port_factory::event::PortFactory<S>,
        ),
        IpcError,
    > {
        let key = format!("handful/{}/{key}", self.robot);
        let name = service_name(&key)?;
        let l = self.limits;
        let factory = self
            .node
            .service_builder(&name)
            .event()
            // Every publisher of every topic notifies: five topics' worth.
            .max_notifiers(l.max_publishers * 5)
            .max_listeners(l.max_subscribers)
            .max_nodes(l.max_nodes)
            .open_or_create()
            .map_err(|e| not_opened(&key, e))?;
        Ok((key, factory))
    }
}

impl IpcNode {
    /// A wake-up listener for this robot's topics (see [`IpcWake`]).
    pub fn wake(&self) -> Result<IpcWake, IpcError> {
        self.wake_on(READERS_WAKE)
    }

    /// The gateway's outbound wake-up listener: woken by what publishers
    /// of this host send, not by the gateway's inbound side.
    pub fn gateway_wake(&self) -> Result<IpcWake, IpcError> {
        self.wake_on(GATEWAY_WAKE)
    }

    fn wake_on(&self, key: &str) -> Result<IpcWake, IpcError> {
        let (service, factory) = self.wake_service(key)?;
        let listener = factory
            .listener_builder()
            .create()
            .map_err(|e| IpcError::Port {
                port: "listener",
                service: service.clone(),
                why: format!("{e:?}"),
            })?;
        Ok(IpcWake {
            listener,
            service,
            _factory: factory,
        })
    }

    pub fn subscriber<M: Message>(&self) -> Result<IpcSubscriber<M>, IpcError> {
        let (service, factory) = self.service::<M>()?;
        let port = factory
            .subscriber_builder()
            .buffer_size(self.limits.subscriber_buffer)
            .create()
            .map_err(|e| IpcError::Port {
                port: "subscriber",
                service: service.clone(),
                why: format!("{e:?}"),
            })?;
        Ok(IpcSubscriber {
            port,
            stats: crate::stats::topic(M::TOPIC.path()),
            service,
            _factory: factory,
            _m: PhantomData,
        })
    }
}

/// The wake-up service readers listen on.
const READERS_WAKE: &str = "wake";
/// The wake-up service the gateway's outbound side listens on.
const GATEWAY_WAKE: &str = "wake/gateway";

/// A notifier with the service it belongs to.
struct Notifying<S: iceoryx2::service::Service> {
    port: iceoryx2::port::notifier::Notifier<S>,
    _factory: iceoryx2::service::port_factory::event::PortFactory<S>,
}

thread_local! {
    /// This thread's signal mask before a reliable send began to wait.
    static MASK_BEFORE_WAIT: std::cell::Cell<Option<libc::sigset_t>> =
        const { std::cell::Cell::new(None) };
}

/// Called as a reliable send starts to wait for a full subscriber: holds
/// back the signals handful processes handle (SIGINT, SIGTERM, SIGHUP) on
/// this thread until the send returns ([`release_signals`]). iceoryx2
/// waits in sleeps that a signal cuts short, and then gives the send up
/// half-delivered (`InternalError`): a stop or a reload asked during the
/// wait would lose the message and end the process with an error. Sends
/// that do not wait pay nothing.
fn hold_signals_while_waiting() {
    if MASK_BEFORE_WAIT.get().is_some() {
        return;
    }
    // SAFETY: both sets are initialised (zeroed, then sigemptyset) before
    // use; pthread_sigmask changes this thread's mask only.
    unsafe {
        let mut held: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut held);
        for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
            libc::sigaddset(&mut held, sig);
        }
        let mut before: libc::sigset_t = std::mem::zeroed();
        if libc::pthread_sigmask(libc::SIG_BLOCK, &held, &mut before) == 0 {
            MASK_BEFORE_WAIT.set(Some(before));
        }
    }
}

/// After a send: the mask as it was, so that a signal held back during
/// its wait is taken now.
fn release_signals() {
    if let Some(before) = MASK_BEFORE_WAIT.take() {
        // SAFETY: `before` is the mask pthread_sigmask gave back.
        unsafe {
            libc::pthread_sigmask(libc::SIG_SETMASK, &before, std::ptr::null_mut());
        }
    }
}

pub struct IpcPublisher<M: Message, S: iceoryx2::service::Service = ipc::Service> {
    port: iceoryx2::port::publisher::Publisher<S, M, ()>,
    service: String,
    stats: Arc<TopicStats>,
    wake: Notifying<S>,
    /// None for the gateway's inbound publishers.
    gateway_wake: Option<Notifying<S>>,
    _factory: iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, M, ()>,
}

impl<M: Message, S: iceoryx2::service::Service> IpcPublisher<M, S> {
    /// Writes `msg` straight into shared memory and delivers it; returns
    /// how many subscribers got it.
    pub fn send(&self, msg: &M) -> Result<usize, IpcError> {
        let io = |why: String| IpcError::Io {
            service: self.service.clone(),
            why,
        };
        let sample = self
            .port
            .loan_uninit()
            .map_err(|e| io(format!("loan: {e:?}")))?;
        let sent = sample.write_payload(*msg).send();
        release_signals();
        let delivered = sent.map_err(|e| io(format!("send: {e:?}")))?;
        self.stats.add_sent(1);
        if delivered > 0 {
            // A reader that sleeps on the robot's wake service looks now.
            // The message is delivered already: a failed wake-up only
            // delays it to the reader's next look, so it is not an error.
            for wake in std::iter::once(&self.wake).chain(&self.gateway_wake) {
                if let Err(e) = wake.port.notify() {
                    tracing::debug!(service = %self.service, "wake-up not sent: {e:?}");
                }
            }
        }
        Ok(delivered)
    }

    pub fn service(&self) -> &str {
        &self.service
    }

    /// This port's id, as the samples it sends carry it.
    pub fn id(&self) -> iceoryx2::identifiers::UniquePublisherId {
        self.port.id()
    }
}

/// Sleeps until a handful publisher of the robot sent something (or a
/// time has passed): what a process that reads several topics waits on
/// between looks, instead of polling. A wake-up sent while the reader was
/// busy is kept and ends the next wait at once, so nothing is missed by
/// draining first and waiting after.
pub struct IpcWake {
    listener: iceoryx2::port::listener::Listener<ipc::Service>,
    service: String,
    _factory: iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
}

impl IpcWake {
    /// Waits at most `timeout` for a wake-up; true if one came (every one
    /// pending is taken). A signal (SIGINT, SIGHUP) ends the wait early,
    /// as a wake-up does, so the caller sees its stop or reload flag.
    ///
    /// The wait is a `ppoll` on the listener's socket, which a notifier
    /// writes to when it wakes it: iceoryx2's own timed wait uses the
    /// socket's receive timeout, which the kernel counts in ticks (4 ms at
    /// this machine's 250 Hz), too coarse for a reader that sleeps until
    /// shortly before its next message is due ([`crate::pace`]).
    pub fn wait(&self, timeout: Duration) -> Result<bool, IpcError> {
        // SAFETY: the descriptor belongs to the listener, which outlives
        // this call; ppoll only reads it.
        let fd = unsafe { self.listener.file_descriptor().native_handle() };
        let mut watch = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        let limit = libc::timespec {
            tv_sec: timeout.as_secs().min(i32::MAX as u64) as libc::time_t,
            tv_nsec: timeout.subsec_nanos() as libc::c_long,
        };
        // SAFETY: one valid pollfd, a valid timespec, no signal mask change.
        let ready = unsafe { libc::ppoll(&mut watch, 1, &limit, std::ptr::null()) };
        if ready < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() == std::io::ErrorKind::Interrupted {
                return Ok(true);
            }
            return Err(IpcError::Io {
                service: self.service.clone(),
                why: format!("wait: {e}"),
            });
        }
        self.take()
    }

    /// Takes every wake-up pending, without waiting; true if there was one
    /// (or a signal came).
    fn take(&self) -> Result<bool, IpcError> {
        match self.listener.try_wait(|_| {}) {
            Ok(n) => Ok(n > 0),
            Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(true),
            Err(e) => Err(IpcError::Io {
                service: self.service.clone(),
                why: format!("wait: {e:?}"),
            }),
        }
    }

    /// Runs `body` with a wait on all of `wakes` at once (a recorder of
    /// several robots): [`IpcWake::wait`]'s contract, until any of them is
    /// woken or the timeout has passed, the woken ones' wake-ups taken.
    /// The wait set behind it is made once, for the whole of `body`.
    pub fn on_any<R>(
        wakes: &[IpcWake],
        body: impl FnOnce(&mut dyn FnMut(Duration) -> Result<bool, IpcError>) -> R,
    ) -> Result<R, IpcError> {
        match wakes {
            [] => Ok(body(&mut |t| {
                std::thread::sleep(t);
                Ok(false)
            })),
            [one] => Ok(body(&mut |t| one.wait(t))),
            _ => {
                let io = |why: String| IpcError::Io {
                    service: wakes[0].service.clone(),
                    why,
                };
                let waitset = iceoryx2::waitset::WaitSetBuilder::new()
                    .signal_handling_mode(SignalHandlingMode::Disabled)
                    .create::<ipc::Service>()
                    .map_err(|e| io(format!("wait set: {e:?}")))?;
                let guards = wakes
                    .iter()
                    .map(|w| waitset.attach_notification(&w.listener))
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(|e| io(format!("wait set: {e:?}")))?;
                let mut woken = vec![false; wakes.len()];
                let mut wait = |t: Duration| -> Result<bool, IpcError> {
                    woken.fill(false);
                    waitset
                        .wait_and_process_once_with_timeout(
                            |id| {
                                for (k, g) in guards.iter().enumerate() {
                                    woken[k] |= id.has_event_from(g);
                                }
                                CallbackProgression::Continue
                            },
                            t,
                        )
                        .map_err(|e| io(format!("wait: {e:?}")))?;
                    for (w, _) in wakes.iter().zip(&woken).filter(|(_, &k)| k) {
                        w.take_pending()?;
                    }
                    Ok(woken.contains(&true))
                };
                Ok(body(&mut wait))
            }
        }
    }

    /// Takes the wake-ups pending without waiting: a reader that polls
    /// instead of sleeping calls it so they do not pile up (a full
    /// listener buffer makes the publishers' notifications fail).
    pub fn take_pending(&self) -> Result<(), IpcError> {
        self.take().map(|_| ())
    }
}

pub struct IpcSubscriber<M: Message> {
    port: iceoryx2::port::subscriber::Subscriber<ipc::Service, M, ()>,
    service: String,
    stats: Arc<TopicStats>,
    _factory: iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, M, ()>,
    _m: PhantomData<M>,
}

impl<M: Message> IpcSubscriber<M> {
    /// The next message, if one is waiting (a copy: the shared-memory
    /// sample is released at once, so publishers never wait on us).
    pub fn receive(&self) -> Result<Option<M>, IpcError> {
        match self.port.receive() {
            Ok(Some(sample)) => {
                self.stats.add_received(1);
                Ok(Some(*sample))
            }
            Ok(None) => Ok(None),
            Err(e) => Err(IpcError::Io {
                service: self.service.clone(),
                why: format!("receive: {e:?}"),
            }),
        }
    }

    pub fn service(&self) -> &str {
        &self.service
    }

    /// [`IpcSubscriber::receive`] with the id of the publisher that sent
    /// it (the gateway skips what it injected itself).
    pub fn receive_from(
        &self,
    ) -> Result<Option<(M, iceoryx2::identifiers::UniquePublisherId)>, IpcError> {
        match self.port.receive() {
            Ok(Some(sample)) => {
                self.stats.add_received(1);
                Ok(Some((*sample, sample.header().publisher_id())))
            }
            Ok(None) => Ok(None),
            Err(e) => Err(IpcError::Io {
                service: self.service.clone(),
                why: format!("receive: {e:?}"),
            }),
        }
    }
}

/// A [`MessageSink`](handful_core::sink::MessageSink) that publishes every message
/// on its iceoryx2 service (reliable: a source waits for a full subscriber
/// rather than lose data). Errors are counted and the first kept.
pub struct IpcSink {
    hand: IpcPublisher<handful_core::msg::HandState>,
    arm: IpcPublisher<handful_core::msg::ArmState>,
    event: IpcPublisher<handful_core::msg::TrialEvent>,
    estimate: IpcPublisher<handful_core::msg::CountEstimate>,
    scene: IpcPublisher<handful_core::msg::SceneState>,
    pick: IpcPublisher<handful_core::msg::PickRound>,
    pub sent: u64,
    pub errors: u64,
    pub first_error: Option<String>,
}

impl IpcSink {
    pub fn new(node: &IpcNode, delivery: Delivery) -> Result<Self, IpcError> {
        Ok(IpcSink {
            hand: node.publisher(delivery)?,
            arm: node.publisher(delivery)?,
            event: node.publisher(delivery)?,
            estimate: node.publisher(delivery)?,
            scene: node.publisher(delivery)?,
            pick: node.publisher(delivery)?,
            sent: 0,
            errors: 0,
            first_error: None,
        })
    }

    fn done(&mut self, r: Result<usize, IpcError>) {
        match r {
            Ok(_) => self.sent += 1,
            Err(e) => {
                self.errors += 1;
                if self.first_error.is_none() {
                    tracing::error!("{e}");
                    self.first_error = Some(e.to_string());
                }
            }
        }
    }
}

impl handful_core::sink::MessageSink for IpcSink {
    fn hand_state(&mut self, m: &handful_core::msg::HandState) {
        let r = self.hand.send(m);
        self.done(r);
    }
    fn arm_state(&mut self, m: &handful_core::msg::ArmState) {
        let r = self.arm.send(m);
        self.done(r);
    }
    fn trial_event(&mut self, m: &handful_core::msg::TrialEvent) {
        let r = self.event.send(m);
        self.done(r);
    }
    fn count_estimate(&mut self, m: &handful_core::msg::CountEstimate) {
        let r = self.estimate.send(m);
        self.done(r);
    }
    fn scene_state(&mut self, m: &handful_core::msg::SceneState) {
        let r = self.scene.send(m);
        self.done(r);
    }
    fn pick_round(&mut self, m: &handful_core::msg::PickRound) {
        let r = self.pick.send(m);
        self.done(r);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use handful_core::msg::HandState;

    #[test]
    fn a_send_wakes_the_robots_listener_and_a_quiet_wait_times_out() {
        // A domain of this test's own (the process id keeps parallel runs apart).
        let host = format!("wake{}", std::process::id());
        let robot: RobotName = "waketest".parse().unwrap();
        let node = IpcNode::in_domain(&robot, "wake-test", &host).unwrap();
        let publisher = node.publisher::<HandState>(Delivery::Latest).unwrap();
        let subscriber = node.subscriber::<HandState>().unwrap();
        let wake = node.wake().unwrap();
        // Whatever port creation announced, taken.
        while wake.wait(Duration::from_millis(20)).unwrap() {}
        assert!(
            !wake.wait(Duration::from_millis(30)).unwrap(),
            "nothing was sent"
        );
        let h = HandState {
            seq: 7,
            ..HandState::default()
        };
        assert_eq!(publisher.send(&h).unwrap(), 1);
        // Sent before the wait began: the wake-up was kept for it.
        assert!(
            wake.wait(Duration::from_secs(2)).unwrap(),
            "the send woke no one"
        );
        assert_eq!(subscriber.receive().unwrap().map(|h| h.seq), Some(7));
        // A send no subscriber gets wakes no one.
        drop(subscriber);
        assert_eq!(publisher.send(&h).unwrap(), 0);
        assert!(!wake.wait(Duration::from_millis(30)).unwrap());
    }

    /// The gateway's outbound side is woken by this host's publishers,
    /// not by its own inbound side's, which the host's readers still are.
    #[test]
    fn the_inbound_side_wakes_the_readers_and_not_the_gateway() {
        let host = format!("wakegw{}", std::process::id());
        let robot: RobotName = "waketest4".parse().unwrap();
        let node = IpcNode::in_domain(&robot, "wake-gw", &host).unwrap();
        let subscriber = node.subscriber::<HandState>().unwrap();
        let (reader, gateway) = (node.wake().unwrap(), node.gateway_wake().unwrap());
        let local = node.publisher::<HandState>(Delivery::Latest).unwrap();
        let inbound = node
            .inbound_publisher::<HandState>(Delivery::Latest)
            .unwrap();
        for w in [&reader, &gateway] {
            while w.wait(Duration::from_millis(20)).unwrap() {}
        }
        let h = HandState::default();
        assert_eq!(inbound.send(&h).unwrap(), 1);
        assert!(
            reader.wait(Duration::from_secs(2)).unwrap(),
            "reader not woken"
        );
        assert!(
            !gateway.wait(Duration::from_millis(50)).unwrap(),
            "the inbound side woke the gateway"
        );
        assert_eq!(local.send(&h).unwrap(), 1);
        assert!(
            reader.wait(Duration::from_secs(2)).unwrap(),
            "reader not woken"
        );
        assert!(
            gateway.wait(Duration::from_secs(2)).unwrap(),
            "a local send did not wake the gateway"
        );
        assert!(subscriber.receive().unwrap().is_some());
        assert!(subscriber.receive().unwrap().is_some());
    }

    /// A port of a thread-safe node (the gateway's inbound side, used
    /// from Zenoh's callbacks) meets plain ports on the same service, and
    /// its send ends a wait already under way (not at the timeout).
    #[test]
    fn a_send_from_another_thread_wakes_a_waiting_reader() {
        let host = format!("wakeshared{}", std::process::id());
        let robot: RobotName = "waketest3".parse().unwrap();
        let node = IpcNode::in_domain(&robot, "wake-reader", &host).unwrap();
        let subscriber = node.subscriber::<HandState>().unwrap();
        let wake = node.wake().unwrap();
        let shared = IpcNode::shared_in_domain(&robot, "wake-sender", &host).unwrap();
        let publisher = shared.publisher::<HandState>(Delivery::Reliable).unwrap();
        while wake.wait(Duration::from_millis(20)).unwrap() {}
        let sender = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(50));
            let h = HandState {
                seq: 11,
                ..HandState::default()
            };
            // The publisher comes back: its unread samples go with it.
            (publisher.send(&h).unwrap(), publisher)
        });
        let asked = Duration::from_secs(60);
        let start = std::time::Instant::now();
        assert!(wake.wait(asked).unwrap(), "the send woke no one");
        assert!(
            start.elapsed() < asked / 2,
            "the wait ran to its timeout instead of ending at the send"
        );
        let (delivered, _publisher) = sender.join().unwrap();
        assert_eq!(delivered, 1);
        assert_eq!(subscriber.receive().unwrap().map(|h| h.seq), Some(11));
    }

    /// Waiting on two robots' wake services: a send of either ends the
    /// wait, its wake-ups are all taken, a quiet pair times out.
    #[test]
    fn a_send_of_either_robot_ends_a_wait_on_both() {
        let host = format!("wakeany{}", std::process::id());
        let robots: Vec<RobotName> = ["waketest1", "waketest2"]
            .iter()
            .map(|r| r.parse().unwrap())
            .collect();
        let nodes: Vec<IpcNode> = robots
            .iter()
            .map(|r| IpcNode::in_domain(r, "wake-any-test", &host).unwrap())
            .collect();
        let publishers: Vec<_> = nodes
            .iter()
            .map(|n| n.publisher::<HandState>(Delivery::Latest).unwrap())
            .collect();
        let _subscribers: Vec<_> = nodes
            .iter()
            .map(|n| n.subscriber::<HandState>().unwrap())
            .collect();
        let wakes: Vec<IpcWake> = nodes.iter().map(|n| n.wake().unwrap()).collect();
        IpcWake::on_any(&wakes, |wait| {
            while wait(Duration::from_millis(20)).unwrap() {}
            assert!(!wait(Duration::from_millis(30)).unwrap());
            for p in publishers.iter().rev() {
                assert_eq!(p.send(&HandState::default()).unwrap(), 1);
                assert!(
                    wait(Duration::from_secs(2)).unwrap(),
                    "the send woke no one"
                );
                // Taken by that wait: the next one times out.
                assert!(!wait(Duration::from_millis(30)).unwrap());
            }
        })
        .unwrap();
        // One robot: its own wait; none: a plain sleep.
        publishers[0].send(&HandState::default()).unwrap();
        IpcWake::on_any(&wakes[..1], |wait| {
            assert!(wait(Duration::from_secs(2)).unwrap());
        })
        .unwrap();
        IpcWake::on_any(
            &[],
            |wait| assert!(!wait(Duration::from_millis(1)).unwrap()),
        )
        .unwrap();
    }
}
