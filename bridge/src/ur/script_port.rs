//! The virtual controller's script port: URScript received over TCP as a
//! UR controller's secondary interface takes it (port 30002 on a real
//! one). A `def name(): ... end` block is one program; any other line is
//! a program of its own. Each program replaces the one running, as on the
//! controller (so several lines sent without a `def` leave only the last
//! one running). What the virtual controller does not accept
//! ([`crate::ur::script`]) is refused, logged with the line and function
//! it names, and counted; nothing of that program runs.

use std::io::{BufRead, BufReader, ErrorKind};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use super::script::{parse_program, Motion, ScriptError};

/// The secondary interface's port on a UR controller.
pub const SCRIPT_PORT: u16 = 30002;

#[derive(Default)]
struct Shared {
    programs: Mutex<Vec<Vec<Motion>>>,
    refused: Mutex<Vec<ScriptError>>,
    received: AtomicU64,
    stop: AtomicBool,
}

/// A listening script port; stops when dropped.
pub struct ScriptPort {
    shared: Arc<Shared>,
    addr: SocketAddr,
}

impl ScriptPort {
    pub fn bind(addr: &str) -> std::io::Result<ScriptPort> {
        let listener = TcpListener::bind(addr)?;
        listener.set_nonblocking(true)?;
        let addr = listener.local_addr()?;
        let shared = Arc::new(Shared::default());
        let s = shared.clone();
        std::thread::Builder::new()
            .name("script-accept".into())
            .spawn(move || accept(listener, s))?;
        Ok(ScriptPort { shared, addr })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// The programs received since the last call, oldest first.
    pub fn take(&self) -> Vec<Vec<Motion>> {
        std::mem::take(
            &mut *self
                .shared
                .programs
                .lock()
                .unwrap_or_else(|e| e.into_inner()),
        )
    }

    /// Programs received (taken or refused) and the refusals so far.
    pub fn received(&self) -> u64 {
        self.shared.received.load(Ordering::Relaxed)
    }

    pub fn refused(&self) -> Vec<ScriptError> {
        self.shared
            .refused
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }
}

impl Drop for ScriptPort {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
    }
}

fn accept(listener: TcpListener, shared: Arc<Shared>) {
    while !shared.stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((stream, peer)) => {
                let s = shared.clone();
                let _ = std::thread::Builder::new()
                    .name("script-client".into())
                    .spawn(move || {
                        if let Err(e) = serve(stream, &s) {
                            tracing::info!(%peer, "script client gone: {e}");
                        }
                    });
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(20))
            }
            Err(e) => {
                tracing::warn!("script port accept: {e}");
                std::thread::sleep(Duration::from_millis(100));
            }
        }
    }
}

fn program(text: &str, shared: &Shared) {
    shared.received.fetch_add(1, Ordering::Relaxed);
    match parse_program(text) {
        Ok(motions) => {
            tracing::info!(motions = motions.len(), "URScript program received");
            shared
                .programs
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .push(motions);
        }
        Err(e) => {
            tracing::error!("URScript program refused: {e}");
            shared
                .refused
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .push(e);
        }
    }
}

fn serve(stream: TcpStream, shared: &Shared) -> std::io::Result<()> {
    stream.set_read_timeout(Some(Duration::from_millis(200)))?;
    let mut reader = BufReader::new(stream);
    let mut block: Option<String> = None;
    let mut line = String::new();
    while !shared.stop.load(Ordering::Relaxed) {
        match reader.read_line(&mut line) {
            Ok(0) => break,
            Ok(_) => {
                let text = std::mem::take(&mut line);
                let t = text.trim();
                match &mut block {
                    Some(b) => {
                        b.push_str(&text);
                        if t == "end" {
                            let whole = block.take().unwrap_or_default();
                            program(&whole, shared);
                        }
                    }
                    None if t.starts_with("def ") => block = Some(text),
                    None if t.is_empty() || t.starts_with('#') => {}
                    None => program(t, shared),
                }
            }
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
            Err(e) => return Err(e),
        }
    }
    if let Some(b) = block {
        // The client left in the middle of a program: refused as such.
        program(&b, shared);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;
    use std::time::Instant;

    fn wait_for(port: &ScriptPort, n: u64) {
        let t = Instant::now();
        while port.received() < n && t.elapsed() < Duration::from_secs(5) {
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    #[test]
    fn lines_and_blocks_are_programs_and_refusals_are_named() {
        let port = ScriptPort::bind("127.0.0.1:0").unwrap();
        let mut c = TcpStream::connect(port.local_addr()).unwrap();
        c.write_all(b"movej([0, -1.57, 1.57, -1.57, -1.57, 0], a=1.2, v=0.5)\n")
            .unwrap();
        c.write_all(b"def trial():\n  movel(p[0.1, -0.5, 0.4, 0, 3.14, 0], a=0.5, v=0.1)\n  stopl(1.0)\nend\n")
            .unwrap();
        c.write_all(b"set_digital_out(1, True)\n").unwrap();
        wait_for(&port, 3);
        let programs = port.take();
        assert_eq!(programs.len(), 2);
        assert_eq!(programs[0].len(), 1);
        assert!(matches!(
            programs[1][..],
            [Motion::MoveL { .. }, Motion::StopL { .. }]
        ));
        let refused = port.refused();
        assert_eq!(refused.len(), 1);
        assert!(
            refused[0].to_string().contains("set_digital_out"),
            "{}",
            refused[0]
        );
        assert!(port.take().is_empty());
    }

    #[test]
    fn a_program_cut_off_is_refused() {
        let port = ScriptPort::bind("127.0.0.1:0").unwrap();
        {
            let mut c = TcpStream::connect(port.local_addr()).unwrap();
            c.write_all(b"def trial():\n  stopj(2.0)\n").unwrap();
        }
        wait_for(&port, 1);
        assert!(port.take().is_empty());
        assert!(port.refused()[0].to_string().contains("no `end`"));
    }
}
