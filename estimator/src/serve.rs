//! `handful estimator`: the live estimator on this host's bus, for one
//! robot or several. A receiving thread per robot drains hand/state, arm/state and trial/event from iceoryx2 as
//! they come (so the bridge, whose publisher waits for full subscribers,
//! never waits on us), orders each round as the recorder does, runs the
//! [`Tracker`] and queues the work; this thread estimates and publishes
//! estimate/count. When estimating falls behind, the oldest per-frame work
//! is dropped (counted); decisions never are, and go before the frames
//! waiting. SIGHUP reloads the model
//! between two estimates while the receiver keeps queueing, so no frame is
//! lost to a reload.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

use serde::Serialize;

use handful_core::bus::ipc::{Delivery, IpcError, IpcNode};
use handful_core::msg::{ArmState, CountEstimate, HandState, TrialEvent};
use handful_core::order::StampOrder;
use handful_core::report::percentile;
use handful_core::topic::{RobotName, Topic};

use crate::ensemble::ModelError;
use crate::live::{estimate, TrackError, Tracker, Work};
use crate::model::Model;

/// Longest sleep between two looks at the ports with nothing announced.
const WAKE_TIMEOUT: Duration = Duration::from_millis(5);

#[derive(Clone, Debug)]
pub struct ServeRequest {
    pub model: PathBuf,
    pub robot: RobotName,
    /// Further robots estimated for, each with its own receiver and
    /// tracker; one queue and one model serve them all.
    pub more_robots: Vec<RobotName>,
    /// [`crate::live::parse_methods`]'s names.
    pub methods: Vec<&'static str>,
    pub every: u64,
    /// Work waiting at most; beyond it the oldest frame is dropped.
    pub queue: usize,
    /// Extra time spent on each estimate (to rehearse a slower model).
    pub extra_delay: Duration,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct ServeReport {
    pub model: String,
    pub hand_states: u64,
    pub estimated_frames: u64,
    pub decisions: u64,
    pub estimates: u64,
    /// Frames not estimated because estimating fell behind.
    pub dropped: u64,
    pub reloads: u64,
    pub failed_reloads: u64,
    /// From a hand state's arrival to its estimates' publication, us.
    pub latency_p50_us: Option<f64>,
    pub latency_p99_us: Option<f64>,
}

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error(transparent)]
    Track(#[from] TrackError),
    #[error("estimating: {0}")]
    Estimate(String),
}

struct Queue {
    items: Mutex<VecDeque<(Work, Instant)>>,
    ready: Condvar,
    cap: usize,
    dropped: AtomicU64,
}

impl Queue {
    fn push(&self, w: Work, at: Instant) {
        let mut items = self.items.lock().unwrap_or_else(|e| e.into_inner());
        if items.len() >= self.cap {
            if let Some(i) = items.iter().position(|(w, _)| !w.decision) {
                items.remove(i);
                self.dropped.fetch_add(1, Ordering::Relaxed);
                // Shown by `handful ps` beside the hand/state rates.
                handful_core::bus::stats::topic(Topic::HandState.path()).add_dropped(1);
            }
        }
        if w.decision {
            // The decision goes before the frames waiting: it is what the
            // grasp waits on before lifting.
            let n = items.len();
            let at_front = items.iter().position(|(w, _)| !w.decision);
            items.insert(at_front.unwrap_or(n), (w, at));
        } else {
            items.push_back((w, at));
        }
        self.ready.notify_one();
    }

    fn pop(&self, wait: Duration) -> Option<(Work, Instant)> {
        let items = self.items.lock().unwrap_or_else(|e| e.into_inner());
        let (mut items, _) = self
            .ready
            .wait_timeout_while(items, wait, |i| i.is_empty())
            .unwrap_or_else(|e| e.into_inner());
        items.pop_front()
    }
}

/// Loads `dir` and checks it fits this build and the method list.
pub fn load_model(dir: &std::path::Path) -> Result<Model, ModelError> {
    let model = Model::open(dir)?;
    model.check_inputs()?;
    Ok(model)
}

/// Message of one of the three input topics (by value: mostly hand
/// states, which pass through at once).
#[allow(clippy::large_enum_variant)]
enum Input {
    Hand(HandState),
    Arm(ArmState),
    Event(TrialEvent),
}

/// The receiving side (its own thread: iceoryx2 ports stay where they
/// were made). Ends when `stop` is set or on a trial the model cannot
/// take (the error says which).
fn receive(
    robot: &RobotName,
    mut tracker: Tracker,
    queue: &Queue,
    hands: &AtomicU64,
    ready: &Mutex<Vec<Result<(), String>>>,
    stop: &AtomicBool,
) -> Result<(), ServeError> {
    let ports = (|| -> Result<_, IpcError> {
        let node = IpcNode::new(robot, "estimator-in")?;
        Ok((
            node.subscriber::<TrialEvent>()?,
            node.subscriber::<HandState>()?,
            node.subscriber::<ArmState>()?,
            node.wake()?,
            node,
        ))
    })();
    let (events, hand, arm, wake, _node) = match ports {
        Ok(p) => {
            ready.lock().unwrap_or_else(|e| e.into_inner()).push(Ok(()));
            p
        }
        Err(e) => {
            ready
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .push(Err(format!("{robot}: {e}")));
            return Err(e.into());
        }
    };
    // The order the recorder writes (handful_core::order): a replay of its
    // file gives the tracker the same sequence.
    let mut order: StampOrder<Input> = StampOrder::new();
    let feed = |m: Input, tracker: &mut Tracker, now: Instant| -> Result<(), ServeError> {
        let work = match m {
            Input::Hand(h) => {
                hands.fetch_add(1, Ordering::Relaxed);
                tracker.hand(&h)
            }
            Input::Arm(a) => {
                tracker.arm(&a);
                None
            }
            Input::Event(e) => tracker.event(&e)?,
        };
        if let Some(w) = work {
            queue.push(w, now);
        }
        Ok(())
    };
    loop {
        let stopping = stop.load(Ordering::Relaxed);
        let mut drained = 0usize;
        // Events, the readings, events again (see handful_core::order).
        while let Some(e) = events.receive()? {
            order.push(Topic::TrialEvent, e.stamp_ns, Input::Event(e));
            drained += 1;
        }
        while let Some(h) = hand.receive()? {
            order.push(Topic::HandState, h.stamp_ns, Input::Hand(h));
            drained += 1;
        }
        while let Some(a) = arm.receive()? {
            order.push(Topic::ArmState, a.stamp_ns, Input::Arm(a));
            drained += 1;
        }
        while let Some(e) = events.receive()? {
            order.push(Topic::TrialEvent, e.stamp_ns, Input::Event(e));
            drained += 1;
        }
        let now = Instant::now();
        while let Some(m) = order.pop() {
            feed(m, &mut tracker, now)?;
        }
        if stopping {
            for m in order.drain() {
                feed(m, &mut tracker, now)?;
            }
            break;
        }
        if drained == 0 {
            // Asleep until a publisher of the robot sends (the timeout
            // only bounds the wait should a wake-up be lost).
            wake.wait(WAKE_TIMEOUT)?;
        }
    }
    Ok(())
}

/// Runs until `stop` is set; `reload` (SIGHUP) asks for the model to be
/// read again. `on_ready` is called once the ports exist.
pub fn serve(
    req: &ServeRequest,
    stop: &AtomicBool,
    reload: &AtomicBool,
    on_ready: &mut dyn FnMut(&Model),
) -> Result<ServeReport, ServeError> {
    let mut model = load_model(&req.model)?;
    let queue = Queue {
        items: Mutex::new(VecDeque::new()),
        ready: Condvar::new(),
        cap: req.queue.max(1),
        dropped: AtomicU64::new(0),
    };
    let hands = AtomicU64::new(0);
    let ready = Mutex::new(Vec::new());
    let mut robots = vec![req.robot.clone()];
    for r in &req.more_robots {
        if !robots.contains(r) {
            robots.push(r.clone());
        }
    }
    // Receivers that have ended.
    let receivers_done = AtomicUsize::new(0);
    let mut report = ServeReport::default();
    let mut latencies: Vec<f64> = Vec::new();
    std::thread::scope(|scope| -> Result<(), ServeError> {
        let receivers: Vec<_> = robots
            .iter()
            .map(|robot| {
                let tracker = Tracker::new(robot.as_str(), model.card.object_kind, req.every)
                    .for_methods(&req.methods);
                let (queue, hands, ready, done) = (&queue, &hands, &ready, &receivers_done);
                scope.spawn(move || {
                    let r = receive(robot, tracker, queue, hands, ready, stop);
                    if r.is_err() {
                        // A trial the model cannot take ends the whole
                        // estimator, as with one robot.
                        stop.store(true, Ordering::Relaxed);
                    }
                    done.fetch_add(1, Ordering::Relaxed);
                    r
                })
            })
            .collect();
        let all_done = || receivers_done.load(Ordering::Relaxed) == robots.len();
        // This side's ports (one publisher per robot), once the receivers'
        // exist.
        let started = (|| -> Result<_, ServeError> {
            loop {
                {
                    let ready = ready.lock().unwrap_or_else(|e| e.into_inner());
                    if let Some(Err(e)) = ready.iter().find(|r| r.is_err()) {
                        return Err(ServeError::Estimate(format!("receiver: {e}")));
                    }
                    if ready.len() == robots.len() {
                        break;
                    }
                }
                if receivers_done.load(Ordering::Relaxed) > 0 {
                    return Err(ServeError::Estimate("a receiver ended".into()));
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            let mut out = std::collections::HashMap::new();
            for robot in &robots {
                let node = IpcNode::new(robot, "estimator")?;
                let publisher = node.publisher::<CountEstimate>(Delivery::Reliable)?;
                out.insert(robot.as_str().to_string(), (publisher, node));
            }
            Ok(out)
        })();
        let result = started.and_then(|publishers| {
            on_ready(&model);
            // Until told to stop and the receiver is done, then the queue
            // is drained.
            loop {
                if reload.swap(false, Ordering::Relaxed) {
                    match load_model(&req.model) {
                        Ok(m) if m.card.object_kind == model.card.object_kind => {
                            tracing::info!(from = %model.version, to = %m.version, "model reloaded");
                            model = m;
                            report.reloads += 1;
                        }
                        Ok(m) => {
                            tracing::error!(
                                "reload refused: {} is for {} objects, the running model for {}",
                                req.model.display(),
                                m.card.object_kind.name(),
                                model.card.object_kind.name()
                            );
                            report.failed_reloads += 1;
                        }
                        Err(e) => {
                            tracing::error!("reload failed, keeping {}: {e}", model.version);
                            report.failed_reloads += 1;
                        }
                    }
                }
                let Some((work, at)) = queue.pop(Duration::from_millis(20)) else {
                    if all_done() {
                        break;
                    }
                    continue;
                };
                let (publisher, _) = publishers
                    .get(&work.sample.robot)
                    .expect("work comes from the robots' own receivers");
                let mut estimates = estimate(&model, std::slice::from_ref(&work), &req.methods)
                    .map_err(|e| ServeError::Estimate(e.to_string()))?;
                if !req.extra_delay.is_zero() {
                    std::thread::sleep(req.extra_delay);
                }
                let latency = at.elapsed();
                for e in &mut estimates {
                    e.latency_ns = latency.as_nanos() as u64;
                    publisher.send(e)?;
                }
                latencies.push(latency.as_secs_f64() * 1e6);
                report.estimates += estimates.len() as u64;
                if work.decision {
                    report.decisions += 1;
                } else {
                    report.estimated_frames += 1;
                }
            }
            std::thread::sleep(handful_core::bus::ipc::LINGER);
            Ok(())
        });
        // On an error here, the receivers must still end.
        stop.store(true, Ordering::Relaxed);
        let mut received = Ok(());
        for r in receivers {
            let r = r.join().expect("a receiver panicked");
            if received.is_ok() {
                received = r;
            }
        }
        result.and(received)
    })?;
    latencies.sort_by(f64::total_cmp);
    report.model = model.version.clone();
    report.hand_states = hands.load(Ordering::Relaxed);
    report.dropped = queue.dropped.load(Ordering::Relaxed);
    report.latency_p50_us = percentile(&latencies, 0.5);
    report.latency_p99_us = percentile(&latencies, 0.99);
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::live::Tracker;
    use handful_core::msg::ObjectKind;

    /// Work for hand state `seq` (decision or not), through a tracker.
    fn work(seq: u64, decision: bool) -> Work {
        let mut t = Tracker::new("r", ObjectKind::Ball, 1);
        t.arm(&ArmState::default());
        let mut w = t
            .hand(&HandState {
                stamp_ns: 1,
                seq,
                ..HandState::default()
            })
            .expect("an arm state came before");
        w.decision = decision;
        w
    }

    #[test]
    fn a_full_queue_drops_the_oldest_frame_and_a_decision_goes_first() {
        let q = Queue {
            items: Mutex::new(VecDeque::new()),
            ready: Condvar::new(),
            cap: 3,
            dropped: AtomicU64::new(0),
        };
        let now = Instant::now();
        for seq in 0..3 {
            q.push(work(seq, false), now);
        }
        q.push(work(10, true), now);
        q.push(work(11, true), now);
        q.push(work(3, false), now);
        let order: Vec<(u64, bool)> = std::iter::from_fn(|| q.pop(Duration::ZERO))
            .map(|(w, _)| (w.sample.before.0.seq, w.decision))
            .collect();
        // Frames 0, 1 and 2 made room; the decisions, in their order, first.
        assert_eq!(order, [(10, true), (11, true), (3, false)]);
        assert_eq!(q.dropped.load(Ordering::Relaxed), 3);
    }
}
