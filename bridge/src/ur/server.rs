//! A virtual UR controller: the server side of RTDE, serving an arm state
//! that a source keeps up to date (the simulator's). Any RTDE client
//! connects to it as to a real e-Series controller: protocol version 2,
//! controller version 5.11, output recipes over every output of the RTDE
//! guide that version has ([`crate::ur::outputs`]; anything else answers
//! NOT_FOUND), start, pause, data packages at the asked frequency (at most
//! 500 Hz).

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};

use handful_core::msg::ArmState;
use handful_core::sink::MessageSink;

use super::outputs::{output_type, ControllerModel, ControllerState};
use super::rtde::{Framer, Package, Reply, Request, NOT_FOUND, PROTOCOL_VERSION};

/// The controller version the virtual controller reports (an e-Series).
pub const CONTROLLER_VERSION: (u32, u32, u32, u32) = (5, 11, 0, 108_000);
/// The e-Series' highest output rate.
pub const MAX_HZ: f64 = 500.0;

struct Shared {
    model: ControllerModel,
    /// None until the source's first arm state: no data before then.
    latest: Mutex<Option<ControllerState>>,
    /// Unix time of the controller's start, ns (its timestamp's zero).
    epoch_ns: u64,
    stop: AtomicBool,
    clients: AtomicU64,
    packages: AtomicU64,
}

/// A running virtual controller; stops when dropped.
pub struct VirtualController {
    shared: Arc<Shared>,
    addr: SocketAddr,
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

impl VirtualController {
    /// Listens on `addr` (e.g. 127.0.0.1:30004) and serves the arm of
    /// `model` to every client, each on its own thread.
    pub fn bind(addr: &str, model: ControllerModel) -> std::io::Result<VirtualController> {
        let listener = TcpListener::bind(addr)?;
        listener.set_nonblocking(true)?;
        let addr = listener.local_addr()?;
        let shared = Arc::new(Shared {
            model,
            latest: Mutex::new(None),
            epoch_ns: now_ns(),
            stop: AtomicBool::new(false),
            clients: AtomicU64::new(0),
            packages: AtomicU64::new(0),
        });
        let s = shared.clone();
        std::thread::Builder::new()
            .name("rtde-accept".into())
            .spawn(move || accept(listener, s))?;
        Ok(VirtualController { shared, addr })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// The arm state the controller serves from now on.
    pub fn update(&self, arm: &ArmState) {
        let mut latest = self.shared.latest.lock().unwrap_or_else(|e| e.into_inner());
        let next = ControllerState::next(latest.as_ref(), arm, &self.shared.model);
        *latest = Some(next);
    }

    /// The safety mode served from now on (RTDE's `safety_mode`,
    /// `safety_status` and `safety_status_bits`): a source that stops the
    /// arm (the commanded cell's protective stop) says so here.
    pub fn set_safety_mode(&self, mode: i32) {
        let mut latest = self.shared.latest.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(s) = latest.as_mut() {
            s.safety_mode = mode;
        }
    }

    /// Clients served so far and data packages sent.
    pub fn counts(&self) -> (u64, u64) {
        (
            self.shared.clients.load(Ordering::Relaxed),
            self.shared.packages.load(Ordering::Relaxed),
        )
    }
}

impl Drop for VirtualController {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
    }
}

/// Passes arm states on to a virtual controller.
pub struct ControllerSink<'a>(pub &'a VirtualController);

impl MessageSink for ControllerSink<'_> {
    fn arm_state(&mut self, m: &ArmState) {
        self.0.update(m);
    }
}

fn accept(listener: TcpListener, shared: Arc<Shared>) {
    while !shared.stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((stream, peer)) => {
                shared.clients.fetch_add(1, Ordering::Relaxed);
                let s = shared.clone();
                let _ = std::thread::Builder::new()
                    .name("rtde-client".into())
                    .spawn(move || {
                        if let Err(e) = serve(stream, &s) {
                            tracing::info!(%peer, "RTDE client gone: {e}");
                        }
                    });
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(20))
            }
            Err(e) => {
                tracing::warn!("RTDE accept: {e}");
                std::thread::sleep(Duration::from_millis(100));
            }
        }
    }
}

struct Recipe {
    names: Vec<String>,
    period: Duration,
    complete: bool,
}

fn send(stream: &mut TcpStream, reply: &Reply) -> std::io::Result<()> {
    let bytes = reply
        .package()
        .encode()
        .map_err(|e| std::io::Error::new(ErrorKind::InvalidData, e))?;
    stream.write_all(&bytes)
}

fn serve(mut stream: TcpStream, shared: &Shared) -> std::io::Result<()> {
    stream.set_nodelay(true)?;
    stream.set_read_timeout(Some(Duration::from_millis(1)))?;
    let mut framer = Framer::default();
    let mut buf = [0u8; 4096];
    let mut recipe: Option<Recipe> = None;
    let mut started = false;
    let mut next_send = Instant::now();
    loop {
        if shared.stop.load(Ordering::Relaxed) {
            return Ok(());
        }
        match stream.read(&mut buf) {
            Ok(0) => return Ok(()),
            Ok(n) => framer.push(&buf[..n]),
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
            Err(e) => return Err(e),
        }
        loop {
            let p: Package = match framer.next_package() {
                Ok(Some(p)) => p,
                Ok(None) => break,
                Err(e) => return Err(std::io::Error::new(ErrorKind::InvalidData, e)),
            };
            let request = match Request::decode(&p) {
                Ok(r) => r,
                Err(e) => {
                    // Tell the client, as the controller does, and go on.
                    send(
                        &mut stream,
                        &Reply::Text {
                            message: e.to_string(),
                            source: "handful virtual controller".into(),
                            level: 2,
                        },
                    )?;
                    continue;
                }
            };
            match request {
                Request::ProtocolVersion(v) => send(
                    &mut stream,
                    &Reply::ProtocolVersion {
                        accepted: v == PROTOCOL_VERSION,
                    },
                )?,
                Request::ControllerVersion => {
                    let (major, minor, bugfix, build) = CONTROLLER_VERSION;
                    send(
                        &mut stream,
                        &Reply::ControllerVersion {
                            major,
                            minor,
                            bugfix,
                            build,
                        },
                    )?
                }
                Request::SetupOutputs { frequency, names } => {
                    let types: Vec<String> = names
                        .iter()
                        .map(|n| output_type(n).map_or(NOT_FOUND.to_string(), |t| t.name().into()))
                        .collect();
                    let complete = !names.is_empty() && types.iter().all(|t| t != NOT_FOUND);
                    recipe = Some(Recipe {
                        names,
                        period: Duration::from_secs_f64(1.0 / frequency.min(MAX_HZ)),
                        complete,
                    });
                    send(&mut stream, &Reply::SetupOutputs { recipe: 1, types })?
                }
                Request::SetupInputs { names } => send(
                    &mut stream,
                    &Reply::SetupInputs {
                        recipe: 0,
                        types: names.iter().map(|_| NOT_FOUND.to_string()).collect(),
                    },
                )?,
                Request::Start => {
                    started = recipe.as_ref().is_some_and(|r| r.complete);
                    next_send = Instant::now();
                    send(&mut stream, &Reply::Start { accepted: started })?
                }
                Request::Pause => {
                    started = false;
                    send(&mut stream, &Reply::Pause { accepted: true })?
                }
                // The virtual controller takes no inputs.
                Request::Data { .. } => {}
            }
        }
        if let (true, Some(r)) = (started, &recipe) {
            let now = Instant::now();
            let latest = shared.latest.lock().unwrap_or_else(|e| e.into_inner());
            if let (true, Some(state)) = (now >= next_send, latest.as_ref()) {
                next_send += r.period;
                if next_send < now {
                    // Fell behind (a stalled client): no burst to catch up.
                    next_send = now + r.period;
                }
                let mut payload = Vec::with_capacity(8 + 48 * r.names.len());
                for n in &r.names {
                    // A recipe is only started when every name is known.
                    if let Some(v) = state.value(n, &shared.model, shared.epoch_ns) {
                        v.write(&mut payload);
                    }
                }
                drop(latest);
                send(&mut stream, &Reply::Data { recipe: 1, payload })?;
                shared.packages.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}
