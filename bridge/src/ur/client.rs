//! `handful bridge ur`: an RTDE client of a UR controller publishing
//! ArmState. One session: protocol version 2, the controller's version, an
//! output recipe (timestamp, actual_q, actual_qd, actual_TCP_pose,
//! actual_TCP_force, robot_mode, safety_mode), start, then data packages.
//! A dropped link is reconnected with a growing pause; a refused recipe
//! or protocol version is an error that names the cause (retrying would
//! not help).

use std::io::{ErrorKind, Read, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime};

use serde::Serialize;

use handful_core::msg::ArmState;
use handful_core::sink::MessageSink;

use super::rtde::{
    decode_fields, CodecError, FieldType, Framer, Reply, Request, Value, IN_USE, NOT_FOUND,
    PROTOCOL_VERSION,
};

/// The output recipe, in order.
pub const RECIPE: [&str; 7] = [
    "timestamp",
    "actual_q",
    "actual_qd",
    "actual_TCP_pose",
    "actual_TCP_force",
    "robot_mode",
    "safety_mode",
];

#[derive(Clone, Debug)]
pub struct UrRequest {
    pub host: String,
    pub port: u16,
    pub hz: f64,
    /// How long a reply may take.
    pub reply_timeout: Duration,
    /// How long the data stream may pause before the link counts as lost.
    pub data_timeout: Duration,
    /// Longest pause between reconnection attempts.
    pub max_backoff: Duration,
    /// Where the stream's robot and safety modes are kept, for a client
    /// that must stop when the arm does.
    pub modes: Arc<ControllerModes>,
}

/// The controller's `robot_mode` and `safety_mode` as its data stream last
/// gave them.
#[derive(Debug, Default)]
pub struct ControllerModes {
    robot: AtomicI32,
    safety: AtomicI32,
    seen: AtomicBool,
}

impl ControllerModes {
    /// (robot_mode, safety_mode), once a data package has come.
    pub fn get(&self) -> Option<(i32, i32)> {
        self.seen.load(Ordering::Acquire).then(|| {
            (
                self.robot.load(Ordering::Relaxed),
                self.safety.load(Ordering::Relaxed),
            )
        })
    }

    fn set(&self, robot: i32, safety: i32) {
        self.robot.store(robot, Ordering::Relaxed);
        self.safety.store(safety, Ordering::Relaxed);
        self.seen.store(true, Ordering::Release);
    }
}

impl ControllerModes {
    /// Why the arm is not moving as told, if the modes say so: not running
    /// (powered off, idle, booting, in backdrive) or not in normal safety
    /// (a protective stop, an emergency stop, a fault, a violation).
    pub fn halted(&self) -> Option<String> {
        use super::outputs::constants::{ROBOT_MODE_RUNNING, SAFETY_NORMAL};
        let (robot, safety) = self.get()?;
        let safety_name = match safety {
            SAFETY_NORMAL => None,
            2 => Some("reduced"),
            3 => Some("protective stop"),
            4 => Some("recovery"),
            5 => Some("safeguard stop"),
            6 => Some("system emergency stop"),
            7 => Some("robot emergency stop"),
            8 => Some("violation"),
            9 => Some("fault"),
            10 => Some("validate joint id"),
            11 => Some("undefined"),
            12 => Some("automatic mode safeguard stop"),
            13 => Some("three-position enabling stop"),
            _ => Some("not a safety mode of the RTDE guide"),
        };
        match (robot, safety_name) {
            // Reduced mode still moves, slower: not a stop.
            (ROBOT_MODE_RUNNING, None | Some("reduced")) => None,
            (ROBOT_MODE_RUNNING, Some(name)) => Some(format!("safety_mode {safety} ({name})")),
            (r, _) => Some(format!(
                "robot_mode {r} (not running), safety_mode {safety}"
            )),
        }
    }
}

impl UrRequest {
    pub fn new(host: &str, port: u16, hz: f64) -> Self {
        UrRequest {
            host: host.to_string(),
            port,
            hz,
            reply_timeout: Duration::from_secs(2),
            data_timeout: Duration::from_secs(5),
            max_backoff: Duration::from_secs(8),
            modes: Arc::default(),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum UrError {
    #[error("--hz {0}: give a rate in (0, 500] Hz")]
    Rate(f64),
    #[error("{host}: the controller refuses RTDE protocol version {version}")]
    ProtocolVersion { host: String, version: u16 },
    #[error("{host}: the controller refused output {variable}: {why}")]
    Refused {
        host: String,
        variable: String,
        why: String,
    },
    #[error("{host}: the controller would not start the data stream")]
    NotStarted { host: String },
    #[error(
        "{host}: controller version {version} is older than RTDE protocol 2 (needs 3.5 or later)"
    )]
    ControllerTooOld { host: String, version: String },
    #[error("{host}: unexpected answer from the controller: {got}")]
    Unexpected { host: String, got: String },
}

/// A problem of one session: the link (retried) or the controller's
/// answer (fatal).
enum SessionEnd {
    Link(String),
    Fatal(UrError),
    Stopped,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct UrReport {
    pub controller_version: Option<String>,
    pub sessions: u64,
    pub packages: u64,
    pub reconnects: u64,
    pub text_messages: Vec<String>,
}

struct Conn {
    stream: TcpStream,
    framer: Framer,
    host: String,
}

impl Conn {
    fn send(&mut self, r: &Request) -> Result<(), SessionEnd> {
        let bytes = r
            .package()
            .encode()
            .map_err(|e| SessionEnd::Link(e.to_string()))?;
        self.stream
            .write_all(&bytes)
            .map_err(|e| SessionEnd::Link(format!("send: {e}")))
    }

    /// The next reply (text messages handed to `text`), waiting at most
    /// `timeout`; None when nothing came in time.
    fn next(
        &mut self,
        timeout: Duration,
        stop: &AtomicBool,
        text: &mut dyn FnMut(String),
    ) -> Result<Option<Reply>, SessionEnd> {
        let deadline = Instant::now() + timeout;
        let mut buf = [0u8; 8192];
        loop {
            match self.framer.next_package() {
                Ok(Some(p)) => match Reply::decode(&p) {
                    Ok(Reply::Text {
                        message, source, ..
                    }) => {
                        text(format!("{source}: {message}"));
                        continue;
                    }
                    Ok(r) => return Ok(Some(r)),
                    Err(e) => return Err(SessionEnd::Link(format!("bad package: {e}"))),
                },
                Ok(None) => {}
                Err(e) => return Err(SessionEnd::Link(format!("broken stream: {e}"))),
            }
            if stop.load(Ordering::Relaxed) {
                return Err(SessionEnd::Stopped);
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
            match self.stream.read(&mut buf) {
                Ok(0) => return Err(SessionEnd::Link("the controller closed the link".into())),
                Ok(n) => self.framer.push(&buf[..n]),
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
                Err(e) => return Err(SessionEnd::Link(format!("receive: {e}"))),
            }
        }
    }

    fn reply(
        &mut self,
        timeout: Duration,
        stop: &AtomicBool,
        text: &mut dyn FnMut(String),
        what: &str,
    ) -> Result<Reply, SessionEnd> {
        self.next(timeout, stop, text)?
            .ok_or_else(|| SessionEnd::Link(format!("no reply to {what} in {timeout:?}")))
    }
}

fn wall_ns() -> u64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// The ArmState of one data package of [`RECIPE`]. Stamps follow the
/// controller's clock from the session's first package, placed at the wall
/// time that package arrived.
fn arm_state(values: &[Value], clock: &mut Option<(f64, u64)>, seq: u64) -> ArmState {
    let v6 = |i: usize| match values.get(i) {
        Some(Value::Vector6d(v)) => *v,
        _ => [0.0; 6],
    };
    let t = match values.first() {
        Some(Value::Double(t)) => *t,
        _ => 0.0,
    };
    let (t0, wall0) = *clock.get_or_insert((t, wall_ns()));
    ArmState {
        stamp_ns: wall0 + ((t - t0).max(0.0) * 1e9).round() as u64,
        seq,
        q: v6(1),
        qd: v6(2),
        tcp_pose: v6(3),
        wrench: v6(4),
    }
}

/// One session until the link drops, the controller refuses, or `stop`.
fn session(
    req: &UrRequest,
    sink: &mut dyn MessageSink,
    stop: &AtomicBool,
    report: &mut UrReport,
    seq: &mut u64,
    on_connected: &mut dyn FnMut(&str),
) -> SessionEnd {
    let host = format!("{}:{}", req.host, req.port);
    let addr = match (req.host.as_str(), req.port)
        .to_socket_addrs()
        .map(|mut a| a.next())
    {
        Ok(Some(a)) => a,
        Ok(None) | Err(_) => return SessionEnd::Link(format!("cannot resolve {host}")),
    };
    let stream = match TcpStream::connect_timeout(&addr, req.reply_timeout) {
        Ok(s) => s,
        Err(e) => return SessionEnd::Link(format!("connect: {e}")),
    };
    let _ = stream.set_nodelay(true);
    if let Err(e) = stream.set_read_timeout(Some(Duration::from_millis(20))) {
        return SessionEnd::Link(e.to_string());
    }
    let mut c = Conn {
        stream,
        framer: Framer::default(),
        host: host.clone(),
    };
    let texts = std::cell::RefCell::new(Vec::new());
    let mut text = |t: String| {
        tracing::info!(controller = %host, "{t}");
        texts.borrow_mut().push(t);
    };
    let t = req.reply_timeout;
    let result = (|| -> Result<SessionEnd, SessionEnd> {
        c.send(&Request::ProtocolVersion(PROTOCOL_VERSION))?;
        match c.reply(t, stop, &mut text, "the protocol version request")? {
            Reply::ProtocolVersion { accepted: true } => {}
            Reply::ProtocolVersion { accepted: false } => {
                return Err(SessionEnd::Fatal(UrError::ProtocolVersion {
                    host: c.host.clone(),
                    version: PROTOCOL_VERSION,
                }))
            }
            other => return Err(unexpected(&c.host, &other)),
        }
        c.send(&Request::ControllerVersion)?;
        match c.reply(t, stop, &mut text, "the controller version request")? {
            Reply::ControllerVersion {
                major,
                minor,
                bugfix,
                build,
            } => {
                let v = format!("{major}.{minor}.{bugfix}.{build}");
                if (major, minor) < (3, 5) {
                    return Err(SessionEnd::Fatal(UrError::ControllerTooOld {
                        host: c.host.clone(),
                        version: v,
                    }));
                }
                report.controller_version = Some(v);
            }
            other => return Err(unexpected(&c.host, &other)),
        }
        c.send(&Request::SetupOutputs {
            frequency: req.hz,
            names: RECIPE.iter().map(|s| s.to_string()).collect(),
        })?;
        let (recipe, types) = match c.reply(t, stop, &mut text, "the output setup")? {
            Reply::SetupOutputs { recipe, types } => (recipe, types),
            other => return Err(unexpected(&c.host, &other)),
        };
        if types.len() != RECIPE.len() {
            return Err(SessionEnd::Fatal(UrError::Unexpected {
                host: c.host.clone(),
                got: format!("{} types for {} variables", types.len(), RECIPE.len()),
            }));
        }
        let mut field_types = Vec::with_capacity(types.len());
        for (name, ty) in RECIPE.iter().zip(&types) {
            if ty == NOT_FOUND || ty == IN_USE {
                return Err(SessionEnd::Fatal(UrError::Refused {
                    host: c.host.clone(),
                    variable: name.to_string(),
                    why: if ty == NOT_FOUND {
                        "NOT_FOUND (this controller has no such output)".into()
                    } else {
                        "IN_USE (another client holds it)".into()
                    },
                }));
            }
            field_types.push(FieldType::parse(ty).map_err(|e: CodecError| {
                SessionEnd::Fatal(UrError::Unexpected {
                    host: c.host.clone(),
                    got: e.to_string(),
                })
            })?);
        }
        c.send(&Request::Start)?;
        loop {
            match c.reply(t, stop, &mut text, "the start request")? {
                Reply::Start { accepted: true } => break,
                Reply::Start { accepted: false } => {
                    return Err(SessionEnd::Fatal(UrError::NotStarted {
                        host: c.host.clone(),
                    }))
                }
                // Data of an earlier start may still be in flight.
                Reply::Data { .. } => {}
                other => return Err(unexpected(&c.host, &other)),
            }
        }
        report.sessions += 1;
        on_connected(&c.host);
        let mut clock = None;
        let mut last_modes = None;
        loop {
            match c.reply(req.data_timeout, stop, &mut text, "the data stream")? {
                Reply::Data { recipe: r, payload } if r == recipe => {
                    let values = decode_fields(&field_types, &payload)
                        .map_err(|e| SessionEnd::Link(format!("data package: {e}")))?;
                    let modes = (values.get(5).copied(), values.get(6).copied());
                    if let (Some(Value::Int32(r)), Some(Value::Int32(s))) = modes {
                        req.modes.set(r, s);
                    }
                    if last_modes != Some(modes) {
                        tracing::info!(robot_mode = ?modes.0, safety_mode = ?modes.1, "controller modes");
                        last_modes = Some(modes);
                    }
                    let arm = arm_state(&values, &mut clock, *seq);
                    *seq += 1;
                    report.packages += 1;
                    sink.arm_state(&arm);
                }
                Reply::Data { .. } => {}
                other => return Err(unexpected(&c.host, &other)),
            }
        }
    })();
    report.text_messages.extend(texts.into_inner());
    match result {
        Ok(end) | Err(end) => {
            // Tell the controller we are going (best effort).
            let _ = c.send(&Request::Pause);
            end
        }
    }
}

fn unexpected(host: &str, got: &Reply) -> SessionEnd {
    SessionEnd::Fatal(UrError::Unexpected {
        host: host.to_string(),
        got: format!("{got:?}").chars().take(120).collect(),
    })
}

/// Runs the bridge until `stop`; reconnects after a dropped link.
/// `on_connected` is called at the start of every session.
pub fn run_ur(
    req: &UrRequest,
    sink: &mut dyn MessageSink,
    stop: &AtomicBool,
    on_connected: &mut dyn FnMut(&str),
) -> Result<UrReport, UrError> {
    if !(req.hz > 0.0 && req.hz <= 500.0) {
        return Err(UrError::Rate(req.hz));
    }
    let mut report = UrReport::default();
    let mut seq = 0u64;
    let mut backoff = Duration::from_millis(250);
    loop {
        let before = report.packages;
        match session(req, sink, stop, &mut report, &mut seq, on_connected) {
            SessionEnd::Stopped => return Ok(report),
            SessionEnd::Fatal(e) => return Err(e),
            SessionEnd::Link(why) => {
                if report.packages > before {
                    // It was working: start the pauses over.
                    backoff = Duration::from_millis(250);
                }
                tracing::warn!(
                    controller = %format!("{}:{}", req.host, req.port),
                    "RTDE link: {why}; reconnecting in {:.2} s",
                    backoff.as_secs_f64()
                );
                let until = Instant::now() + backoff;
                while Instant::now() < until {
                    if stop.load(Ordering::Relaxed) {
                        return Ok(report);
                    }
                    std::thread::sleep(Duration::from_millis(20));
                }
                report.reconnects += 1;
                backoff = (backoff * 2).min(req.max_backoff);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ur::server::VirtualController;
    use handful_core::sink::CollectSink;
    use std::net::TcpListener;
    use std::sync::Arc;

    /// The simulated arm's controller, as the sim bridge sets it up.
    fn test_model() -> crate::ur::outputs::ControllerModel {
        crate::sim::trial::Simulator::new(Default::default()).controller_model()
    }

    /// A controller that answers the handshake from a script: the protocol
    /// version reply, then the setup reply's types.
    fn scripted(accept_version: bool, types: Vec<String>) -> (u16, std::thread::JoinHandle<()>) {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let port = listener.local_addr().unwrap().port();
        let h = std::thread::spawn(move || {
            let (mut s, _) = listener.accept().unwrap();
            let mut framer = Framer::default();
            let mut buf = [0u8; 1024];
            loop {
                let n = match s.read(&mut buf) {
                    Ok(0) | Err(_) => return,
                    Ok(n) => n,
                };
                framer.push(&buf[..n]);
                while let Ok(Some(p)) = framer.next_package() {
                    let reply = match Request::decode(&p).unwrap() {
                        Request::ProtocolVersion(_) => Reply::ProtocolVersion {
                            accepted: accept_version,
                        },
                        Request::ControllerVersion => Reply::ControllerVersion {
                            major: 5,
                            minor: 9,
                            bugfix: 0,
                            build: 1,
                        },
                        Request::SetupOutputs { .. } => Reply::SetupOutputs {
                            recipe: 1,
                            types: types.clone(),
                        },
                        _ => continue,
                    };
                    let bytes = reply.package().encode().unwrap();
                    if s.write_all(&bytes).is_err() {
                        return;
                    }
                }
            }
        });
        (port, h)
    }

    fn types_with(at: usize, what: &str) -> Vec<String> {
        let mut t: Vec<String> = RECIPE
            .iter()
            .map(|n| {
                crate::ur::outputs::output_type(n)
                    .unwrap()
                    .name()
                    .to_string()
            })
            .collect();
        t[at] = what.to_string();
        t
    }

    fn run_against(port: u16) -> Result<UrReport, UrError> {
        let stop = AtomicBool::new(false);
        let mut sink = CollectSink::default();
        run_ur(
            &UrRequest::new("127.0.0.1", port, 500.0),
            &mut sink,
            &stop,
            &mut |_| {},
        )
    }

    #[test]
    fn a_refused_recipe_names_the_variable_and_the_reason() {
        let (port, h) = scripted(true, types_with(4, NOT_FOUND));
        let e = run_against(port).unwrap_err().to_string();
        assert!(
            e.contains("actual_TCP_force") && e.contains("NOT_FOUND"),
            "{e}"
        );
        h.join().unwrap();
        let (port, h) = scripted(true, types_with(1, IN_USE));
        let e = run_against(port).unwrap_err().to_string();
        assert!(e.contains("actual_q") && e.contains("IN_USE"), "{e}");
        h.join().unwrap();
    }

    #[test]
    fn a_refused_protocol_version_is_an_error() {
        let (port, h) = scripted(false, vec![]);
        let e = run_against(port).unwrap_err().to_string();
        assert!(e.contains("refuses RTDE protocol version 2"), "{e}");
        h.join().unwrap();
    }

    #[test]
    fn bad_rates_are_refused() {
        for hz in [0.0, -1.0, 501.0, f64::NAN] {
            let stop = AtomicBool::new(false);
            let e = run_ur(
                &UrRequest::new("127.0.0.1", 1, hz),
                &mut CollectSink::default(),
                &stop,
                &mut |_| {},
            );
            assert!(matches!(e, Err(UrError::Rate(_))), "{hz}");
        }
    }

    #[test]
    fn the_client_reads_the_virtual_controller_and_reconnects() {
        let vc = VirtualController::bind("127.0.0.1:0", test_model()).unwrap();
        let port = vc.local_addr().port();
        let arm = ArmState {
            stamp_ns: 5,
            seq: 3,
            q: [0.1, -1.2, 1.3, -0.4, 1.5, 0.6],
            qd: [0.01; 6],
            tcp_pose: [0.4, 0.1, 0.3, 3.1, 0.05, -0.02],
            wrench: [1.0, -2.0, 3.5, 0.1, 0.2, 0.3],
        };
        vc.update(&arm);
        let stop = Arc::new(AtomicBool::new(false));
        struct Until {
            got: Vec<ArmState>,
            stop: Arc<AtomicBool>,
        }
        impl MessageSink for Until {
            fn arm_state(&mut self, m: &ArmState) {
                self.got.push(*m);
                if self.got.len() >= 50 {
                    self.stop.store(true, Ordering::Relaxed);
                }
            }
        }
        let mut sink = Until {
            got: Vec::new(),
            stop: stop.clone(),
        };
        let mut req = UrRequest::new("127.0.0.1", port, 500.0);
        req.max_backoff = Duration::from_millis(300);
        let report = run_ur(&req, &mut sink, &stop, &mut |_| {}).unwrap();
        assert_eq!(report.controller_version.as_deref(), Some("5.11.0.108000"));
        assert_eq!(report.sessions, 1);
        assert!(sink.got.len() >= 50);
        for (i, m) in sink.got.iter().enumerate() {
            assert_eq!(
                (m.q, m.qd, m.tcp_pose, m.wrench),
                (arm.q, arm.qd, arm.tcp_pose, arm.wrench)
            );
            assert_eq!(m.seq, i as u64);
        }
        // The controller goes away and comes back on the same port: the
        // bridge reconnects and goes on counting.
        drop(vc);
        let stop2 = Arc::new(AtomicBool::new(false));
        let mut sink = Until {
            got: Vec::new(),
            stop: stop2.clone(),
        };
        let t = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(600));
            let vc = VirtualController::bind(&format!("127.0.0.1:{port}"), test_model()).unwrap();
            vc.update(&arm);
            std::thread::sleep(Duration::from_secs(3));
            drop(vc);
        });
        let report = run_ur(&req, &mut sink, &stop2, &mut |_| {}).unwrap();
        assert!(report.reconnects >= 1, "{report:?}");
        assert_eq!(sink.got.len(), 50);
        t.join().unwrap();
    }
}
