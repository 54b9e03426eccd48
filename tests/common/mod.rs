//! What every end-to-end test uses: the real binary, refusals, scratch dirs.
#![allow(dead_code)] // each test file uses its own part

use std::path::PathBuf;
use std::process::{Command, Output};

use serde_json::Value;

pub fn handful(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_handful"))
        .args(args)
        .output()
        .expect("run handful")
}

/// Runs `args`, which must succeed and print JSON.
pub fn ok_json(args: &[&str]) -> Value {
    let out = handful(args);
    assert!(
        out.status.success(),
        "handful {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON on stdout")
}

/// A refused input: non-zero exit, no panic, and stderr says `needle`.
pub fn refused(args: &[&str], needle: &str) {
    let out = handful(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "handful {args:?} should fail");
    assert!(
        !err.contains("panicked"),
        "handful {args:?} panicked: {err}"
    );
    assert!(
        err.contains(needle),
        "handful {args:?}: {err:?} lacks {needle:?}"
    );
}

/// A fresh scratch directory for one test.
pub fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("handful-e2e-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A child process killed if the test fails before it ends.
pub struct Guard(pub Option<std::process::Child>);

impl Drop for Guard {
    fn drop(&mut self) {
        if let Some(c) = self.0.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Guard {
    /// The child, no longer killed on drop.
    pub fn take(&mut self) -> std::process::Child {
        self.0.take().expect("still running")
    }

    /// The child's pid.
    pub fn id(&self) -> u32 {
        self.0.as_ref().expect("still running").id()
    }
}

/// Starts `cmd` (stdout and stderr piped) and returns once a line of its
/// log contains `ready` (at once for None); its log is drained from then
/// on, so it never blocks on a full pipe.
pub fn start_ready(mut cmd: Command, ready: Option<&str>) -> Guard {
    use std::io::{BufRead, BufReader};
    let mut child = cmd
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start the process");
    let mut err = BufReader::new(child.stderr.take().unwrap());
    if let Some(word) = ready {
        let mut line = String::new();
        loop {
            line.clear();
            assert!(
                err.read_line(&mut line).unwrap() > 0,
                "{cmd:?} ended before it logged {word:?}"
            );
            if line.contains(word) {
                break;
            }
        }
    }
    std::thread::spawn(move || for _ in err.lines() {});
    Guard(Some(child))
}

/// `handful args` with host id `host` (its own iceoryx2 domain).
pub fn handful_on(host: &str, args: &[&str]) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_handful"));
    cmd.args(args).env("HANDFUL_HOST", host);
    cmd
}

/// Sends signal `sig` to process `pid` with the kill command.
pub fn signal(pid: u32, sig: i32) {
    let ok = Command::new("kill")
        .args([format!("-{sig}"), pid.to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill -{sig} {pid}");
}

/// SIGINT, then the JSON report the process prints at its clean end.
pub fn finish(mut g: Guard) -> Value {
    let child = g.take();
    signal(child.id(), 2);
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "exit {:?}", out.status);
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stdout)))
}

pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Runs a Python script (the independent checkers: mcap, rerun-sdk,
/// ur-rtde, installed by scripts/test) with `args`; its JSON on stdout.
pub fn python(script: &str, args: &[&str]) -> Value {
    let out = Command::new("python3")
        .arg("-c")
        .arg(script)
        .args(args)
        .env("RERUN_ANALYTICS", "0")
        .output()
        .expect("python3 (scripts/test installs the checkers)");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// SIGINT, then the process's whole output (for one whose report is not
/// JSON on stdout).
pub fn finish_output(mut g: Guard) -> Output {
    let child = g.take();
    signal(child.id(), 2);
    child.wait_with_output().unwrap()
}
