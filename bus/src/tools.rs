//! `handful echo` and `handful hz`, as `ros2 topic echo` and `hz`: one
//! topic of this host's bus, printed or timed.

use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::ipc::{IpcError, IpcNode};
use handful_core::msg::{
    ArmState, CountEstimate, HandState, Message, PickRound, SceneState, TrialEvent,
};
use handful_core::topic::{RobotName, Topic};

#[derive(Debug, thiserror::Error)]
pub enum ToolError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error("writing: {0}")]
    Io(#[from] std::io::Error),
}

/// How `echo` prints a message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EchoFormat {
    /// One JSON object per line.
    Json,
    /// Rust's pretty debug form, a blank line between messages.
    Text,
}

fn echo_typed<M: Message>(
    node: &IpcNode,
    format: EchoFormat,
    count: Option<u64>,
    stop: &AtomicBool,
    out: &mut dyn Write,
    ready: &mut dyn FnMut(),
) -> Result<u64, ToolError> {
    let sub = node.subscriber::<M>()?;
    ready();
    let mut n = 0;
    while !stop.load(Ordering::Relaxed) && count.is_none_or(|c| n < c) {
        match sub.receive()? {
            Some(m) => {
                match format {
                    EchoFormat::Json => {
                        writeln!(out, "{}", serde_json::to_string(&m).expect("serialises"))?
                    }
                    EchoFormat::Text => writeln!(out, "{m:#?}\n")?,
                }
                n += 1;
            }
            None => std::thread::sleep(Duration::from_micros(200)),
        }
    }
    out.flush()?;
    Ok(n)
}

/// Prints `topic`'s messages until `count` are printed or `stop` is set;
/// returns how many. `ready` is called once the subscription exists.
pub fn echo(
    robot: &RobotName,
    topic: Topic,
    format: EchoFormat,
    count: Option<u64>,
    stop: &AtomicBool,
    out: &mut dyn Write,
    ready: &mut dyn FnMut(),
) -> Result<u64, ToolError> {
    let node = IpcNode::new(robot, "echo")?;
    let n = &node;
    match topic {
        Topic::HandState => echo_typed::<HandState>(n, format, count, stop, out, ready),
        Topic::ArmState => echo_typed::<ArmState>(n, format, count, stop, out, ready),
        Topic::TrialEvent => echo_typed::<TrialEvent>(n, format, count, stop, out, ready),
        Topic::EstimateCount => echo_typed::<CountEstimate>(n, format, count, stop, out, ready),
        Topic::SimScene => echo_typed::<SceneState>(n, format, count, stop, out, ready),
        Topic::PickRound => echo_typed::<PickRound>(n, format, count, stop, out, ready),
    }
}

/// One `hz` window.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Rate {
    pub topic: String,
    pub messages: u64,
    pub seconds: f64,
    /// Arrivals per second of wall time.
    pub hz: f64,
    /// Messages per second of their own stamps (the source's rate,
    /// whatever the bus did to their spacing).
    pub stamp_hz: Option<f64>,
}

fn hz_typed<M: Message>(
    node: &IpcNode,
    topic: Topic,
    window: Duration,
    windows: Option<u64>,
    stop: &AtomicBool,
    on_window: &mut dyn FnMut(&Rate),
    ready: &mut dyn FnMut(),
) -> Result<Vec<Rate>, ToolError> {
    let sub = node.subscriber::<M>()?;
    ready();
    let mut out = Vec::new();
    while !stop.load(Ordering::Relaxed) && windows.is_none_or(|w| (out.len() as u64) < w) {
        let start = Instant::now();
        let (mut n, mut first, mut last) = (0u64, None, 0u64);
        while start.elapsed() < window && !stop.load(Ordering::Relaxed) {
            match sub.receive()? {
                Some(m) => {
                    n += 1;
                    first.get_or_insert(m.stamp_ns());
                    last = m.stamp_ns();
                }
                None => std::thread::sleep(Duration::from_micros(100)),
            }
        }
        let seconds = start.elapsed().as_secs_f64();
        let stamp_hz = first
            .filter(|f| last > *f && n > 1)
            .map(|f| (n - 1) as f64 / ((last - f) as f64 * 1e-9));
        let r = Rate {
            topic: topic.path().to_string(),
            messages: n,
            seconds,
            hz: n as f64 / seconds,
            stamp_hz,
        };
        on_window(&r);
        out.push(r);
    }
    Ok(out)
}

/// Measures `topic`'s rate over windows of `window` until `windows` are
/// done or `stop` is set. `ready` is called once the subscription exists.
pub fn hz(
    robot: &RobotName,
    topic: Topic,
    window: Duration,
    windows: Option<u64>,
    stop: &AtomicBool,
    on_window: &mut dyn FnMut(&Rate),
    ready: &mut dyn FnMut(),
) -> Result<Vec<Rate>, ToolError> {
    let node = IpcNode::new(robot, "hz")?;
    let (n, w) = (&node, window);
    match topic {
        Topic::HandState => hz_typed::<HandState>(n, topic, w, windows, stop, on_window, ready),
        Topic::ArmState => hz_typed::<ArmState>(n, topic, w, windows, stop, on_window, ready),
        Topic::TrialEvent => hz_typed::<TrialEvent>(n, topic, w, windows, stop, on_window, ready),
        Topic::EstimateCount => {
            hz_typed::<CountEstimate>(n, topic, w, windows, stop, on_window, ready)
        }
        Topic::SimScene => hz_typed::<SceneState>(n, topic, w, windows, stop, on_window, ready),
        Topic::PickRound => hz_typed::<PickRound>(n, topic, w, windows, stop, on_window, ready),
    }
}

/// Publishes an operator's label for `trial_id` on trial/event; the
/// recorder attaches it to that trial (late labels included). The trial
/// is looked up in the bus's trial history first (what the recorder and
/// the bridge answer for, within `timeout`): a trial none of them knows,
/// or a count above the objects in its pile, is refused; the label carries
/// the trial's pre-grasp, objects and pile. With no one answering it goes
/// out unchecked, said so. Waits up to `timeout` for a subscriber to take
/// it: a label nobody hears is an error.
pub fn label(
    session: &zenoh::Session,
    robot: &RobotName,
    trial_id: u64,
    count: u32,
    timeout: Duration,
) -> Result<usize, LabelError> {
    let history = crate::trials::ask(session, robot, timeout).unwrap_or_else(|e| {
        tracing::warn!("asking the bus for robot {robot}'s trial history: {e}");
        Default::default()
    });
    let start = if history.is_empty() {
        tracing::warn!(
            "no recorder or bridge of robot {robot} answered for its trial history: the label for trial {trial_id} goes out unchecked"
        );
        None
    } else {
        let Some(start) = history.get(&trial_id).and_then(|t| t.start) else {
            let (first, last) = (
                history.keys().next().copied().unwrap_or_default(),
                history.keys().next_back().copied().unwrap_or_default(),
            );
            return Err(LabelError::UnknownTrial {
                trial_id,
                robot: robot.to_string(),
                known: format!("{} trials, {first} to {last}", history.len()),
            });
        };
        if count > start.pile_count {
            return Err(LabelError::MoreThanPile {
                trial_id,
                count,
                pile: start.pile_count,
            });
        }
        Some(start)
    };
    let node = IpcNode::new(robot, "label")?;
    let publisher = node.publisher::<TrialEvent>(crate::ipc::Delivery::Reliable)?;
    let mut event = TrialEvent {
        stamp_ns: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64),
        trial_id,
        phase: handful_core::msg::TrialPhase::Label,
        label: handful_core::fixed::Maybe::some(count),
        source: handful_core::msg::LabelSource::Operator,
        ..TrialEvent::default()
    };
    if let Some(s) = start {
        event.pre_grasp = s.pre_grasp;
        event.object_kind = s.object_kind;
        event.pile_count = s.pile_count;
    }
    let start = Instant::now();
    loop {
        // Subscribers connect to a new publisher within moments.
        let n = publisher.send(&event)?;
        if n > 0 {
            // iceoryx2 drops a departed publisher's unread samples: stay a
            // moment so the subscribers (which poll every few hundred
            // microseconds) take it.
            std::thread::sleep(crate::ipc::LINGER);
            return Ok(n);
        }
        if start.elapsed() > timeout {
            return Err(LabelError::Unheard(publisher.service().to_string()));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[derive(Debug, thiserror::Error)]
pub enum LabelError {
    #[error(transparent)]
    Ipc(#[from] IpcError),
    #[error("no one on {0} took the label: start a recorder (or a gateway to one) first")]
    Unheard(String),
    #[error("no trial {trial_id} in robot {robot}'s trial history ({known}): check --trial")]
    UnknownTrial {
        trial_id: u64,
        robot: String,
        known: String,
    },
    #[error("--count {count}: trial {trial_id}'s pile held {pile} objects")]
    MoreThanPile {
        trial_id: u64,
        count: u32,
        pile: u32,
    },
}
