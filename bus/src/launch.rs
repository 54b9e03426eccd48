//! `handful up FILE.toml`: start the listed handful processes and this
//! host's gateway, forward their logs with a `[name]` prefix, stop them
//! all on Ctrl-C, and report a process that dies (no silent restarts).
//!
//! ```toml
//! [[process]]
//! name = "recorder"
//! args = ["record", "--out", "run.mcap"]
//!
//! [[process]]
//! name = "bridge"
//! args = ["bridge", "sim", "--trials", "3"]
//! wait = true      # the run is over when every `wait` process has finished
//! ```
//!
//! A process may name the log line that says it is ready (`ready =
//! "recording"`): the next one starts only once it has logged it, so a
//! source never publishes before its consumers subscribe.
//!
//! A process that dies stops the run, unless it is marked `restart =
//! true`: then the death is reported and the process started again with
//! the same command line (the others keep running), up to
//! [`MAX_QUICK_DEATHS`] deaths in a row within [`QUICK_DEATH`] of a start.
//!
//! Every process gets the launcher's bus flags appended, so one `--robot`
//! or `-e` reaches them all.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LaunchFile {
    /// Start this host's gateway too (default true).
    #[serde(default = "yes")]
    pub gateway: bool,
    /// Restart the gateway when it dies (see [`ProcessSpec::restart`]).
    #[serde(default, skip_serializing_if = "is_false")]
    pub restart_gateway: bool,
    #[serde(default)]
    pub process: Vec<ProcessSpec>,
}

fn yes() -> bool {
    true
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessSpec {
    pub name: String,
    /// The handful command line, without the program name.
    pub args: Vec<String>,
    /// The run ends when every process marked `wait` has finished.
    #[serde(default)]
    pub wait: bool,
    /// Start the next process once this one logs a line containing this.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ready: Option<String>,
    /// When it dies, report it and start it again (the others keep
    /// running) instead of stopping the run.
    #[serde(default, skip_serializing_if = "is_false")]
    pub restart: bool,
}

fn is_false(b: &bool) -> bool {
    !*b
}

/// A restarted process that dies this soon after starting ...
pub const QUICK_DEATH: Duration = Duration::from_secs(3);
/// ... this many times in a row is given up on: the run stops.
pub const MAX_QUICK_DEATHS: u32 = 3;

/// What happened to the processes of a run.
#[derive(Clone, Debug, Default, Serialize)]
pub struct LaunchReport {
    /// Each death, in order: the process and how it ended.
    pub deaths: Vec<(String, String)>,
    /// Restarts per process.
    pub restarts: std::collections::BTreeMap<String, u32>,
}

/// How long a process may take to log its `ready` line.
pub const READY_TIMEOUT: Duration = Duration::from_secs(60);

/// After this long without its `ready` line, `up` says what it waits for.
const READY_PATIENCE: Duration = Duration::from_secs(5);

#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    #[error("launch file {path}: {why}")]
    File { path: String, why: String },
    #[error("starting {name}: {why}")]
    Start { name: String, why: String },
    #[error("process {name} died ({status}); the others were stopped")]
    Died { name: String, status: String },
    #[error("process {name} died {times} times within {secs} s of starting ({status}); the others were stopped")]
    DiesAtStart {
        name: String,
        status: String,
        times: u32,
        secs: u64,
    },
    #[error("process {name} did not log {ready:?} within {secs} s; the others were stopped")]
    NotReady {
        name: String,
        ready: String,
        secs: u64,
    },
}

impl LaunchFile {
    pub fn load(path: &Path) -> Result<LaunchFile, LaunchError> {
        let bad = |why: String| LaunchError::File {
            path: path.display().to_string(),
            why,
        };
        let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
        let file: LaunchFile = toml::from_str(&text).map_err(|e| bad(e.to_string()))?;
        if file.process.is_empty() {
            return Err(bad("no [[process]] listed".into()));
        }
        let mut names = std::collections::BTreeSet::new();
        for p in &file.process {
            if p.name.is_empty() || p.args.is_empty() {
                return Err(bad(format!("process {:?} needs a name and args", p.name)));
            }
            if !names.insert(p.name.clone()) || p.name == "gateway" && file.gateway {
                return Err(bad(format!("process name {:?} is used twice", p.name)));
            }
        }
        Ok(file)
    }
}

struct Running {
    spec: ProcessSpec,
    child: Child,
    done: Option<ExitStatus>,
    started: std::time::Instant,
    quick_deaths: u32,
}

fn signal(pid: u32, sig: &str) {
    let _ = Command::new("kill")
        .args([sig, &pid.to_string()])
        .stderr(Stdio::null())
        .status();
}

/// The bus flags of one process: the gateway listens; the others connect
/// to what it listens on when no --connect is given (so that they meet
/// through it without multicast scouting).
fn args_for(bus: &crate::BusArgs, gateway: bool) -> Vec<String> {
    if gateway || !bus.connect.is_empty() || bus.listen.is_empty() {
        return bus.to_args(gateway);
    }
    let mut local = bus.clone();
    local.connect = bus
        .listen
        .iter()
        .filter_map(|e| {
            e.to_string()
                .replace("/0.0.0.0:", "/127.0.0.1:")
                .replace("/[::]:", "/[::1]:")
                .parse()
                .ok()
        })
        .collect();
    local.to_args(false)
}

/// Runs `file` with `exe` (the handful binary) and the bus flags of `bus`
/// appended to every command (`--listen` only to the gateway: one
/// listener per endpoint), until Ctrl-C (`stop`) or every `wait` process
/// is done. Log lines go to `log` as `[name] line`.
pub fn run(
    exe: &PathBuf,
    file: &LaunchFile,
    bus: &crate::BusArgs,
    stop: &AtomicBool,
    log: &(dyn Fn(&str) + Sync),
) -> Result<LaunchReport, LaunchError> {
    let mut specs: Vec<ProcessSpec> = Vec::new();
    if file.gateway {
        specs.push(ProcessSpec {
            name: "gateway".into(),
            args: vec!["gateway".into()],
            wait: false,
            ready: Some("gateway up".into()),
            restart: file.restart_gateway,
        });
    }
    specs.extend(file.process.iter().cloned());
    let mut running: Vec<Running> = Vec::new();
    let mut report = LaunchReport::default();
    let seen_ready = std::sync::Mutex::new(std::collections::BTreeSet::<String>::new());
    std::thread::scope(|scope| {
        let kill_all = |running: &mut Vec<Running>| {
            for r in running.iter_mut().filter(|r| r.done.is_none()) {
                signal(r.child.id(), "-9");
                let _ = r.child.wait();
            }
        };
        // Starts one process and forwards its output, marking it ready
        // when its ready line comes.
        let spawn = |spec: &ProcessSpec| -> Result<Child, LaunchError> {
            let mut child = Command::new(exe)
                .args(&spec.args)
                .args(args_for(bus, spec.name == "gateway"))
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .map_err(|e| LaunchError::Start {
                    name: spec.name.clone(),
                    why: e.to_string(),
                })?;
            for stream in [
                child
                    .stdout
                    .take()
                    .map(|s| Box::new(s) as Box<dyn std::io::Read + Send>),
                child
                    .stderr
                    .take()
                    .map(|s| Box::new(s) as Box<dyn std::io::Read + Send>),
            ]
            .into_iter()
            .flatten()
            {
                let name = spec.name.clone();
                let ready = spec.ready.clone();
                let seen = &seen_ready;
                scope.spawn(move || {
                    for line in BufReader::new(stream).lines().map_while(Result::ok) {
                        if ready.as_ref().is_some_and(|r| line.contains(r.as_str())) {
                            let mut s = seen.lock().unwrap_or_else(|e| e.into_inner());
                            s.insert(name.clone());
                        }
                        log(&format!("[{name}] {line}"));
                    }
                });
            }
            Ok(child)
        };
        for spec in &specs {
            let child = match spawn(spec) {
                Ok(c) => c,
                Err(e) => {
                    kill_all(&mut running);
                    return Err(e);
                }
            };
            running.push(Running {
                spec: spec.clone(),
                child,
                done: None,
                started: std::time::Instant::now(),
                quick_deaths: 0,
            });
            if let Some(ready) = &spec.ready {
                let started = std::time::Instant::now();
                let deadline = started + READY_TIMEOUT;
                let mut said = false;
                let r = running.last_mut().expect("just pushed");
                loop {
                    if !said && started.elapsed() > READY_PATIENCE {
                        // A process slow to come up is named, not waited
                        // for in silence.
                        log(&format!(
                            "[up] waiting for {} to log {ready:?} (at most {} s)",
                            spec.name,
                            READY_TIMEOUT.as_secs()
                        ));
                        said = true;
                    }
                    if seen_ready
                        .lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .contains(&spec.name)
                    {
                        break;
                    }
                    if let Ok(Some(status)) = r.child.try_wait() {
                        r.done = Some(status);
                        kill_all(&mut running);
                        return Err(LaunchError::Died {
                            name: spec.name.clone(),
                            status: status.to_string(),
                        });
                    }
                    if stop.load(Ordering::Relaxed) {
                        // Ctrl-C while starting: the usual clean stop.
                        break;
                    }
                    if std::time::Instant::now() > deadline {
                        kill_all(&mut running);
                        return Err(LaunchError::NotReady {
                            name: spec.name.clone(),
                            ready: ready.clone(),
                            secs: READY_TIMEOUT.as_secs(),
                        });
                    }
                    std::thread::sleep(Duration::from_millis(10));
                }
            }
            if stop.load(Ordering::Relaxed) {
                break;
            }
        }
        let mut failure = None;
        loop {
            for r in running.iter_mut().filter(|r| r.done.is_none()) {
                let Ok(Some(status)) = r.child.try_wait() else {
                    continue;
                };
                let name = r.spec.name.clone();
                if status.success() {
                    r.done = Some(status);
                    log(&format!("[up] {name} finished"));
                    continue;
                }
                report.deaths.push((name.clone(), status.to_string()));
                let quick = r.started.elapsed() < QUICK_DEATH;
                r.quick_deaths = if quick { r.quick_deaths + 1 } else { 0 };
                if !r.spec.restart || stop.load(Ordering::Relaxed) {
                    r.done = Some(status);
                    log(&format!("[up] {name} died: {status}"));
                    failure.get_or_insert(LaunchError::Died {
                        name,
                        status: status.to_string(),
                    });
                    continue;
                }
                if r.quick_deaths >= MAX_QUICK_DEATHS {
                    r.done = Some(status);
                    log(&format!("[up] {name} died: {status}; not restarted again"));
                    failure.get_or_insert(LaunchError::DiesAtStart {
                        name,
                        status: status.to_string(),
                        times: r.quick_deaths,
                        secs: QUICK_DEATH.as_secs(),
                    });
                    continue;
                }
                let n = report.restarts.entry(name.clone()).or_insert(0);
                *n += 1;
                log(&format!(
                    "[up] {name} died: {status}; restarting it (restart {n})"
                ));
                match spawn(&r.spec) {
                    Ok(child) => {
                        r.child = child;
                        r.started = std::time::Instant::now();
                    }
                    Err(e) => {
                        r.done = Some(status);
                        failure.get_or_insert(e);
                    }
                }
            }
            let waited = running.iter().any(|r| r.spec.wait)
                && running
                    .iter()
                    .filter(|r| r.spec.wait)
                    .all(|r| r.done.is_some());
            if failure.is_some() || waited || stop.load(Ordering::Relaxed) {
                break;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        // Stop the rest, the gateway last: SIGTERM, then SIGKILL after 10 s.
        for r in running.iter_mut().rev() {
            if r.done.is_none() {
                signal(r.child.id(), "-15");
                let deadline = std::time::Instant::now() + Duration::from_secs(10);
                loop {
                    if let Ok(Some(s)) = r.child.try_wait() {
                        r.done = Some(s);
                        break;
                    }
                    if std::time::Instant::now() > deadline {
                        signal(r.child.id(), "-9");
                        r.done = r.child.wait().ok();
                        break;
                    }
                    std::thread::sleep(Duration::from_millis(20));
                }
            }
        }
        match failure {
            Some(e) => Err(e),
            None => Ok(report),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped(name: &str) -> LaunchFile {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../launch")
            .join(name);
        LaunchFile::load(&path).unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn the_shipped_launch_files_load() {
        let robot = shipped("robot.toml");
        assert!(robot.gateway);
        assert_eq!(robot.process[0].args[..2], ["bridge", "sim"]);
        assert!(robot.process[0].wait);
        let lab = shipped("lab.toml");
        let names: Vec<&str> = lab.process.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(names, ["viewer", "recorder", "estimator"]);
        assert!(lab.process.iter().all(|p| p.ready.is_some() && !p.wait));
        let pick = shipped("pick.toml");
        let names: Vec<&str> = pick.process.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(names, ["viewer", "recorder", "estimator", "pick"]);
        assert_eq!(pick.process[3].args[..2], ["pick", "--live"]);
        assert!(pick.process[3].wait);
    }

    #[test]
    fn processes_connect_to_what_the_gateway_listens_on() {
        let bus = crate::BusArgs {
            listen: vec!["tcp/0.0.0.0:7447".parse().unwrap()],
            ..Default::default()
        };
        let gw = args_for(&bus, true);
        assert!(
            gw.windows(2).any(|w| w == ["-l", "tcp/0.0.0.0:7447"]),
            "{gw:?}"
        );
        assert!(!gw.contains(&"-e".to_string()), "{gw:?}");
        let other = args_for(&bus, false);
        assert!(
            other.windows(2).any(|w| w == ["-e", "tcp/127.0.0.1:7447"]),
            "{other:?}"
        );
        assert!(!other.contains(&"-l".to_string()), "{other:?}");
        // An explicit --connect is kept as given.
        let far = crate::BusArgs {
            connect: vec!["tcp/10.0.0.2:7447".parse().unwrap()],
            ..bus
        };
        let other = args_for(&far, false);
        assert!(
            other.windows(2).any(|w| w == ["-e", "tcp/10.0.0.2:7447"]),
            "{other:?}"
        );
    }

    #[test]
    fn a_launch_file_round_trips_through_toml() {
        let file = shipped("lab.toml");
        let text = toml::to_string(&file).unwrap();
        let back: LaunchFile = toml::from_str(&text).unwrap();
        assert_eq!(back, file);
    }
}
