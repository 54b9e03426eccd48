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
//!
//! With a busy-poll window (`--busy-poll`, one robot), one thread does
//! both: it keeps polling the ports for that long after the last message
//! instead of sleeping, and estimates between two looks. On this machine
//! waking a sleeping process costs ~100 us at the median and ~0.5 ms at
//! the 99th percentile (docs/benchmarks.md); polling takes a core while
//! data flows instead. The queue, its dropping rule and reloads are the
//! same; the messages wait in iceoryx2's buffers while a frame is
//! estimated. Between frames the model runs now and then on a frame it
//! has seen, result thrown away, to keep its weights in the cache
//! ([`WARM_EVERY`]).

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

use serde::Serialize;

use handful_bus::ipc::{Delivery, IpcError, IpcNode, IpcPublisher};
use handful_bus::reader::{BusReader, IDLE_WAIT};
use handful_core::msg::{AnyMessage, CountEstimate};
use handful_core::report::percentile;
use handful_core::topic::{RobotName, Topic};

use crate::ensemble::ModelError;
use crate::live::{estimate, TrackError, Tracker, Work};
use crate::model::Model;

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
    /// Zero: sleep on the wake-up service when nothing is waiting. Else
    /// keep polling this long after the last message (see the module
    /// docs); one robot only.
    pub busy_poll: Duration,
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
    #[error("--busy-poll serves one robot on its one thread; {0} were given (drop --more-robots or --busy-poll)")]
    BusyPollRobots(usize),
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
                handful_bus::stats::topic(Topic::HandState.path()).add_dropped(1);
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

    fn try_pop(&self) -> Option<(Work, Instant)> {
        self.items
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .pop_front()
    }
}

/// The estimating side: the model (reloaded when asked) and the tallies.
struct Estimating<'r> {
    req: &'r ServeRequest,
    model: Model,
    report: ServeReport,
    latencies: Vec<f64>,
    /// A frame estimated (the first) and when the model last ran:
    /// busy-polling keeps its weights in the cache between frames.
    seen_work: Option<Work>,
    ran_at: Instant,
}

/// Busy-polling, the model runs on a frame it has seen again (the result
/// thrown away) when it has not run for this long, so that its weights
/// are in this core's cache when the next frame comes rather than evicted
/// by whatever ran between frames: the estimator's own time fell from
/// p50 27-64 / p99 80-260 us to 20-25 / 51-119 us (`handful bench live`,
/// six runs each, docs/benchmarks.md), for a run of the model about every
/// 500 us of polling that a polling core spends anyway.
const WARM_EVERY: Duration = Duration::from_micros(500);

impl Estimating<'_> {
    /// Reads the model again if SIGHUP asked for it; a model that fails to
    /// load or is for other objects is refused and the running one kept.
    fn reload_if_asked(&mut self, reload: &AtomicBool) {
        if !reload.swap(false, Ordering::Relaxed) {
            return;
        }
        let (req, model) = (self.req, &mut self.model);
        match load_model(&req.model) {
            Ok(m) if m.card.object_kind == model.card.object_kind => {
                tracing::info!(from = %model.version, to = %m.version, "model reloaded");
                *model = m;
                self.report.reloads += 1;
            }
            Ok(m) => {
                tracing::error!(
                    "reload refused: {} is for {} objects, the running model for {}",
                    req.model.display(),
                    m.card.object_kind.name(),
                    model.card.object_kind.name()
                );
                self.report.failed_reloads += 1;
            }
            Err(e) => {
                tracing::error!("reload failed, keeping {}: {e}", model.version);
                self.report.failed_reloads += 1;
            }
        }
    }

    /// Estimates one piece of work that arrived `at` and publishes it.
    fn estimate(
        &mut self,
        publisher: &IpcPublisher<CountEstimate>,
        work: &Work,
        at: Instant,
    ) -> Result<(), ServeError> {
        let mut estimates = estimate(&self.model, std::slice::from_ref(work), &self.req.methods)
            .map_err(|e| ServeError::Estimate(e.to_string()))?;
        self.ran_at = Instant::now();
        if self.seen_work.is_none() {
            self.seen_work = Some(work.clone());
        }
        if !self.req.extra_delay.is_zero() {
            std::thread::sleep(self.req.extra_delay);
        }
        let latency = at.elapsed();
        for e in &mut estimates {
            e.latency_ns = latency.as_nanos() as u64;
            publisher.send(e)?;
        }
        self.latencies.push(latency.as_secs_f64() * 1e6);
        self.report.estimates += estimates.len() as u64;
        if work.decision {
            self.report.decisions += 1;
            // One line per trial: what each method decided, before the lift.
            let counts: Vec<String> = estimates
                .iter()
                .map(|e| format!("{}:{}", e.method.name(), e.count))
                .collect();
            tracing::info!(
                trial = estimates.first().map_or(0, |e| e.trial_id),
                counts = %counts.join(","),
                "decision published"
            );
        } else {
            self.report.estimated_frames += 1;
        }
        Ok(())
    }

    /// Runs the model on the first frame it estimated if it has been idle
    /// for [`WARM_EVERY`] (nothing is published or counted).
    fn keep_warm(&mut self) {
        if self.ran_at.elapsed() < WARM_EVERY {
            return;
        }
        if let Some(w) = &self.seen_work {
            let _ = std::hint::black_box(estimate(
                &self.model,
                std::slice::from_ref(w),
                &self.req.methods,
            ));
        }
        self.ran_at = Instant::now();
    }
}

/// What the receiving thread does between two looks at its ports when it
/// also estimates (busy-poll mode).
struct Inline<'a, 'r> {
    estimating: &'a mut Estimating<'r>,
    reload: &'a AtomicBool,
    on_ready: &'a mut dyn FnMut(&Model),
}

/// Loads `dir` and checks it fits this build and the method list.
pub fn load_model(dir: &std::path::Path) -> Result<Model, ModelError> {
    let model = Model::open(dir)?;
    model.check_inputs()?;
    Ok(model)
}

/// The receiving side (its own thread: iceoryx2 ports stay where they
/// were made). Ends when `stop` is set or on a trial the model cannot
/// take (the error says which). With `inline`, it also estimates and
/// publishes, polling for `req.busy_poll` after the last message before
/// it sleeps.
fn receive(
    robot: &RobotName,
    mut tracker: Tracker,
    queue: &Queue,
    hands: &AtomicU64,
    ready: &Mutex<Vec<Result<(), String>>>,
    stop: &AtomicBool,
    mut inline: Option<Inline<'_, '_>>,
) -> Result<(), ServeError> {
    let ports = (|| -> Result<_, IpcError> {
        let reader = BusReader::open(
            robot,
            "estimator-in",
            &[Topic::TrialEvent, Topic::HandState, Topic::ArmState],
        )?;
        // Inline, the estimates go out from this thread.
        let publisher = match inline {
            Some(_) => Some(
                IpcNode::new(robot, "estimator")?.publisher::<CountEstimate>(Delivery::Reliable)?,
            ),
            None => None,
        };
        Ok((reader, publisher))
    })();
    let (mut reader, publisher) = match ports {
        Ok(p) => {
            ready.lock().unwrap_or_else(|e| e.into_inner()).push(Ok(()));
            if let Some(i) = inline.as_mut() {
                (i.on_ready)(&i.estimating.model);
            }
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
    // The order the recorder writes (handful_bus::order): a replay of its
    // file gives the tracker the same sequence.
    let feed = |m: AnyMessage, tracker: &mut Tracker, now: Instant| -> Result<(), ServeError> {
        let work = match m {
            AnyMessage::Hand(h) => {
                hands.fetch_add(1, Ordering::Relaxed);
                tracker.hand(&h)
            }
            AnyMessage::Arm(a) => {
                tracker.arm(&a);
                None
            }
            AnyMessage::Event(e) => tracker.event(&e)?,
            // Not subscribed to.
            AnyMessage::Estimate(_) | AnyMessage::Scene(_) | AnyMessage::Pick(_) => None,
        };
        if let Some(w) = work {
            queue.push(w, now);
        }
        Ok(())
    };
    let busy_poll = inline
        .as_ref()
        .map_or(Duration::ZERO, |i| i.estimating.req.busy_poll);
    let mut last_message = Instant::now();
    let mut wakes_owed = false;
    loop {
        let stopping = stop.load(Ordering::Relaxed);
        let drained = reader.drain()?;
        let now = Instant::now();
        while let Some(m) = reader.next_placed() {
            feed(m, &mut tracker, now)?;
        }
        if stopping {
            for m in reader.flush() {
                feed(m, &mut tracker, now)?;
            }
            break;
        }
        if drained > 0 {
            last_message = now;
            // Polling, the wake-ups are not waited on: taken so they do
            // not pile up, once there is nothing to do (a system call, not
            // to be made between a frame and its estimate).
            wakes_owed |= inline.is_some();
        }
        if let (Some(i), Some(publisher)) = (inline.as_mut(), publisher.as_ref()) {
            i.estimating.reload_if_asked(i.reload);
            // One piece of work, then a look at the ports again: what
            // came meanwhile is ordered and queued before the next.
            if let Some((work, at)) = queue.try_pop() {
                i.estimating.estimate(publisher, &work, at)?;
                continue;
            }
        }
        if drained > 0 {
            continue;
        }
        if wakes_owed {
            reader.take_wakes()?;
            wakes_owed = false;
        }
        if last_message.elapsed() < busy_poll {
            if let Some(i) = inline.as_mut() {
                i.estimating.keep_warm();
            }
            // Yield, not spin: a task woken on this core runs at once
            // rather than at the next tick.
            std::thread::yield_now();
        } else {
            // Asleep until a publisher of the robot sends (the timeout
            // only bounds the wait should a wake-up be lost).
            reader.wait(IDLE_WAIT)?;
        }
    }
    if let (Some(i), Some(publisher)) = (inline.as_mut(), publisher.as_ref()) {
        while let Some((work, at)) = queue.try_pop() {
            i.estimating.estimate(publisher, &work, at)?;
        }
        std::thread::sleep(handful_bus::ipc::LINGER);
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
    let mut robots = vec![req.robot.clone()];
    for r in &req.more_robots {
        if !robots.contains(r) {
            robots.push(r.clone());
        }
    }
    if !req.busy_poll.is_zero() && robots.len() > 1 {
        return Err(ServeError::BusyPollRobots(robots.len()));
    }
    let mut estimating = Estimating {
        req,
        model: load_model(&req.model)?,
        report: ServeReport::default(),
        latencies: Vec::new(),
        seen_work: None,
        ran_at: Instant::now(),
    };
    let queue = Queue {
        items: Mutex::new(VecDeque::new()),
        ready: Condvar::new(),
        cap: req.queue.max(1),
        dropped: AtomicU64::new(0),
    };
    let hands = AtomicU64::new(0);
    let ready = Mutex::new(Vec::new());
    let tracker = |robot: &RobotName, model: &Model| {
        Tracker::new(robot.as_str(), model.card.object_kind, req.every).for_methods(&req.methods)
    };
    if !req.busy_poll.is_zero() {
        let t = tracker(&req.robot, &estimating.model);
        let inline = Inline {
            estimating: &mut estimating,
            reload,
            on_ready,
        };
        receive(&req.robot, t, &queue, &hands, &ready, stop, Some(inline))?;
    } else {
        serve_threads(
            &robots,
            &mut estimating,
            &queue,
            (&hands, &ready),
            (stop, reload),
            on_ready,
            &tracker,
        )?;
    }
    let Estimating {
        model,
        mut report,
        mut latencies,
        ..
    } = estimating;
    latencies.sort_by(f64::total_cmp);
    report.model = model.version.clone();
    report.hand_states = hands.load(Ordering::Relaxed);
    report.dropped = queue.dropped.load(Ordering::Relaxed);
    report.latency_p50_us = percentile(&latencies, 0.5);
    report.latency_p99_us = percentile(&latencies, 0.99);
    Ok(report)
}

/// A receiving thread per robot, estimating on this one.
fn serve_threads(
    robots: &[RobotName],
    estimating: &mut Estimating<'_>,
    queue: &Queue,
    (hands, ready): (&AtomicU64, &Mutex<Vec<Result<(), String>>>),
    (stop, reload): (&AtomicBool, &AtomicBool),
    on_ready: &mut dyn FnMut(&Model),
    tracker: &dyn Fn(&RobotName, &Model) -> Tracker,
) -> Result<(), ServeError> {
    // Receivers that have ended.
    let receivers_done = AtomicUsize::new(0);
    std::thread::scope(|scope| -> Result<(), ServeError> {
        let receivers: Vec<_> = robots
            .iter()
            .map(|robot| {
                let tracker = tracker(robot, &estimating.model);
                let done = &receivers_done;
                scope.spawn(move || {
                    let r = receive(robot, tracker, queue, hands, ready, stop, None);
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
            for robot in robots {
                let node = IpcNode::new(robot, "estimator")?;
                let publisher = node.publisher::<CountEstimate>(Delivery::Reliable)?;
                out.insert(robot.as_str().to_string(), (publisher, node));
            }
            Ok(out)
        })();
        let result = started.and_then(|publishers| {
            on_ready(&estimating.model);
            // Until told to stop and the receiver is done, then the queue
            // is drained.
            loop {
                estimating.reload_if_asked(reload);
                let Some((work, at)) = queue.pop(Duration::from_millis(20)) else {
                    if all_done() {
                        break;
                    }
                    continue;
                };
                let (publisher, _) = publishers
                    .get(&work.sample.robot)
                    .expect("work comes from the robots' own receivers");
                estimating.estimate(publisher, &work, at)?;
            }
            std::thread::sleep(handful_bus::ipc::LINGER);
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
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::live::Tracker;
    use handful_core::msg::{ArmState, HandState, ObjectKind};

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
