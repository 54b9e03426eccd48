//! What every end-to-end test uses: the real binary, refusals, scratch dirs.
#![allow(dead_code)] // each test file uses its own part

use std::path::PathBuf;
use std::process::{Command, Output};
use std::time::Duration;

use serde_json::Value;

pub fn handful(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_handful"))
        .args(args)
        .output()
        .expect("run handful")
}

/// Runs `args`, which must succeed and print JSON.
pub fn ok_json(args: &[&str]) -> Value {
    succeeded(handful(args), args)
}

/// Runs `args` on `host`'s bus; it must succeed and print JSON.
pub fn ok_json_on(host: &str, args: &[&str]) -> Value {
    succeeded(handful_on(host, args).output().expect("run handful"), args)
}

/// Runs `args` on `host`'s bus; it must fail (a run stopped early) and
/// still print its JSON report.
pub fn failed_json_on(host: &str, args: &[&str]) -> Value {
    let out = handful_on(host, args).output().expect("run handful");
    assert!(!out.status.success(), "handful {args:?} succeeded");
    serde_json::from_slice(&out.stdout).expect("JSON on stdout")
}

fn succeeded(out: Output, args: &[&str]) -> Value {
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

/// A fresh scratch directory for one test. The first call of a process
/// removes those of test processes that have ended: a failed run's files
/// stay for a look until the next run, and the temporary directory does
/// not fill up run after run (a suite leaves about 100 MB).
pub fn tmp(name: &str) -> PathBuf {
    static SWEPT: std::sync::Once = std::sync::Once::new();
    SWEPT.call_once(remove_ended_runs);
    let dir = std::env::temp_dir().join(format!("handful-e2e-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Removes the scratch directories (`handful-e2e-<pid>-...`) whose
/// process is no longer running; anything else, or what it may not
/// remove, it leaves.
fn remove_ended_runs() {
    let Ok(entries) = std::fs::read_dir(std::env::temp_dir()) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(pid) = name
            .to_str()
            .and_then(|n| n.strip_prefix("handful-e2e-"))
            .and_then(|rest| rest.split('-').next())
            .and_then(|p| p.parse::<u32>().ok())
        else {
            continue;
        };
        let running = std::path::Path::new(&format!("/proc/{pid}")).exists();
        if pid != std::process::id() && !running {
            let _ = std::fs::remove_dir_all(entry.path());
        }
    }
}

/// A child process killed if the test fails before it ends, with the
/// lines it has logged since it was ready.
pub struct Guard(pub Option<std::process::Child>, pub Log);

/// A process's log lines as they come (stderr, where `tracing` writes).
#[derive(Clone, Default)]
pub struct Log(
    std::sync::Arc<(std::sync::Mutex<Vec<String>>, std::sync::Condvar)>,
    /// Set once the stream has ended (its process closed it).
    std::sync::Arc<std::sync::atomic::AtomicBool>,
);

impl Log {
    fn push(&self, line: String) {
        let (lines, more) = &*self.0;
        lines.lock().unwrap().push(line);
        more.notify_all();
    }

    fn close(&self) {
        let (lines, more) = &*self.0;
        // Under the lock, so that a waiter cannot miss it.
        let _held = lines.lock().unwrap();
        self.1.store(true, std::sync::atomic::Ordering::SeqCst);
        more.notify_all();
    }

    /// Waits until the stream has ended: every line is in.
    pub fn wait_end(&self) {
        self.wait_until("end", LOG_PATIENCE, |_| {
            self.1.load(std::sync::atomic::Ordering::SeqCst)
        })
    }

    /// Waits (at most `within`) until `done` holds of the lines so far;
    /// panics naming `what` and the lines seen when it does not.
    pub fn wait_until(&self, what: &str, within: Duration, done: impl Fn(&[String]) -> bool) {
        let (lines, more) = &*self.0;
        let deadline = std::time::Instant::now() + within;
        let mut seen = lines.lock().unwrap();
        loop {
            if done(&seen) {
                return;
            }
            let now = std::time::Instant::now();
            assert!(
                now < deadline,
                "no log {what} within {within:?}; the log:\n{}",
                seen.join("")
            );
            seen = more.wait_timeout(seen, deadline - now).unwrap().0;
        }
    }

    /// Waits (at most `within`) for a line for which `wanted` holds.
    pub fn wait_for(&self, what: &str, within: Duration, wanted: impl Fn(&str) -> bool) {
        self.wait_until(&format!("line {what}"), within, |all| {
            all.iter().any(|l| wanted(l))
        })
    }

    /// Every line so far.
    pub fn lines(&self) -> Vec<String> {
        self.0 .0.lock().unwrap().clone()
    }

    /// A log of what `from` prints, line by line, from a thread of its own.
    pub fn of(from: impl std::io::Read + Send + 'static) -> Log {
        use std::io::BufRead;
        let log = Log::default();
        let keep = log.clone();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(from).lines() {
                let Ok(line) = line else { break };
                keep.push(line + "\n");
            }
            keep.close();
        });
        log
    }

    /// Waits for a line holding every one of `words`: a `key=value`
    /// word as one of the line's fields, any other as a part of the line.
    pub fn wait_line(&self, words: &[&str]) {
        self.wait_for(&format!("with {words:?}"), LOG_PATIENCE, |l| {
            words.iter().all(|w| {
                if w.contains('=') {
                    l.split_whitespace().any(|t| t == *w)
                } else {
                    l.contains(w)
                }
            })
        });
    }
}

/// How long a test waits for a process to log what it waits for: a bound
/// for a stuck process, not a timing (a loaded machine takes long).
pub const LOG_PATIENCE: Duration = Duration::from_secs(120);

impl Drop for Guard {
    fn drop(&mut self) {
        if let Some(c) = self.0.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Guard {
    /// Waits for the process to log a line with every one of `words`
    /// ([`Log::wait_line`]).
    pub fn wait_line(&self, words: &[&str]) {
        self.1.wait_line(words)
    }

    /// Waits until the recorder or estimator has dealt with trial `trial`:
    /// recorded its end (a recorder) or published its decision (an
    /// estimator), `what` being "trial recorded" or "decision published".
    pub fn wait_trial(&self, what: &str, trial: u64) {
        self.wait_line(&[what, &format!("trial={trial}")])
    }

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
    Guard(Some(child), Log::of(err))
}

/// `handful args` on `host`'s bus, once its log says `ready`.
pub fn start_on(host: &str, args: &[&str], ready: &str) -> Guard {
    start_ready(handful_on(host, args), Some(ready))
}

/// A recorder of `robot` on `host`'s bus into `file`, once recording.
pub fn recorder_on(host: &str, robot: &str, file: &std::path::Path) -> Guard {
    let file = file.to_str().unwrap();
    start_on(
        host,
        &["record", "--robot", robot, "--out", file, "--json"],
        "recording",
    )
}

/// `base` then `extra`, as owned strings (for argument lists built up).
pub fn strings(base: &[&str], extra: &[&str]) -> Vec<String> {
    base.iter().chain(extra).map(|s| s.to_string()).collect()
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
    g.1.wait_end();
    assert!(
        out.status.success(),
        "exit {:?}; its log:\n{}",
        out.status,
        g.1.lines().join("\n")
    );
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

/// A commanded cell's RTDE and script ports are fixed (ur_rtde's and the
/// manuals' ports): one cell at a time in a test binary.
static CELL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// The sim bridge as a commanded cell (`bridge sim --rtde-listen
/// --script-listen --pucks-listen`) of its own robot name (the host's), its
/// pucks on a free port, held alone until dropped.
pub struct CommandedCell {
    pub host: String,
    pub pucks: String,
    pub guard: Guard,
    // Last: the cell is gone before the next test may start one.
    _one: std::sync::MutexGuard<'static, ()>,
}

impl CommandedCell {
    /// `extra`: more `bridge sim` arguments (`--count 60`).
    pub fn up(tag: &str, extra: &[&str]) -> CommandedCell {
        let one = CELL.lock().unwrap_or_else(|e| e.into_inner());
        let host = format!("{tag}{}", std::process::id());
        let pucks = format!("127.0.0.1:{}", free_port());
        let mut args = vec![
            "bridge",
            "sim",
            "--robot",
            &host,
            "--rtde-listen",
            "127.0.0.1:30004",
            "--script-listen",
            "127.0.0.1:30002",
            "--pucks-listen",
            &pucks,
        ];
        args.extend_from_slice(extra);
        let guard = start_ready(handful_on(&host, &args), Some("commanded cell"));
        CommandedCell {
            host,
            pucks,
            guard,
            _one: one,
        }
    }
}
