//! What every handful process shares at run time: stopping cleanly on
//! SIGINT or SIGTERM.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// A flag set when the process gets SIGINT or SIGTERM (a second signal of
/// either kind ends the process at once, for a stuck shutdown).
pub fn stop_flag() -> std::io::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // Registered first: exits if the flag is already set.
        signal_hook::flag::register_conditional_shutdown(sig, 130, stop.clone())?;
        signal_hook::flag::register(sig, stop.clone())?;
    }
    Ok(stop)
}

/// A flag set when the process gets SIGHUP (reload what you read at start;
/// the process clears it when it has).
pub fn reload_flag() -> std::io::Result<Arc<AtomicBool>> {
    let reload = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGHUP, reload.clone())?;
    Ok(reload)
}

/// A child process stopped (SIGKILL) if the bench fails.
pub struct Proc(pub Option<Child>);

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(c) = self.0.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Starts `exe args` with host id `host` and returns once a line of its
/// log contains `ready` (its log is drained from then on).
pub fn spawn_ready(exe: &Path, host: &str, args: &[String], ready: &str) -> anyhow::Result<Proc> {
    let mut child = Command::new(exe)
        .args(args)
        .env("HANDFUL_HOST", host)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| anyhow::anyhow!("starting {}: {e}", exe.display()))?;
    let mut err = BufReader::new(child.stderr.take().expect("piped"));
    let mut line = String::new();
    loop {
        line.clear();
        if err.read_line(&mut line)? == 0 {
            let _ = child.kill();
            anyhow::bail!(
                "{} {} ended before it was ready",
                exe.display(),
                args.join(" ")
            );
        }
        if line.contains(ready) {
            break;
        }
    }
    std::thread::spawn(move || for _ in err.lines() {});
    Ok(Proc(Some(child)))
}

/// SIGINT, then its output once it has ended.
pub fn interrupt(p: &mut Proc) -> anyhow::Result<std::process::Output> {
    let pid = p.0.as_ref().expect("running").id();
    // SIGINT: a clean finish. On failure the child stays in `p`, whose
    // drop kills and reaps it.
    let ok = Command::new("kill")
        .args(["-2", &pid.to_string()])
        .status()?
        .success();
    anyhow::ensure!(ok, "could not signal process {pid}");
    let child = p.0.take().expect("running");
    Ok(child.wait_with_output()?)
}

/// Two "hosts" on this machine joined over Zenoh: a `handful gateway` with
/// host id `host_a` listening on a free loopback port, one with `host_b`
/// connected to it, both up. Returns them and the endpoint (for the other
/// processes of the benchmark to connect to).
pub fn gateway_pair(
    exe: &Path,
    robot: &str,
    host_a: &str,
    host_b: &str,
) -> anyhow::Result<(Proc, Proc, String)> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let args = |flag: &str| -> Vec<String> {
        [
            "gateway",
            "--robot",
            robot,
            flag,
            &endpoint,
            "--no-multicast-scouting",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    let a = spawn_ready(exe, host_a, &args("-l"), "gateway up")?;
    let b = spawn_ready(exe, host_b, &args("-e"), "gateway up")?;
    Ok((a, b, endpoint))
}
