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
}

/// How long a process may take to log its `ready` line.
pub const READY_TIMEOUT: Duration = Duration::from_secs(60);

#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    #[error("launch file {path}: {why}")]
    File { path: String, why: String },
    #[error("starting {name}: {why}")]
    Start { name: String, why: String },
    #[error("process {name} died ({status}); the others were stopped")]
    Died { name: String, status: String },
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
    name: String,
    child: Child,
    wait: bool,
    done: Option<ExitStatus>,
}

fn signal(pid: u32, sig: &str) {
    let _ = Command::new("kill")
        .args([sig, &pid.to_string()])
        .stderr(Stdio::null())
        .status();
}

/// Runs `file` with `exe` (the handful binary) and the bus flags of `bus`
/// appended to every command (`--listen` only to the gateway: one
/// listener per endpoint), until Ctrl-C (`stop`) or every `wait` process
/// is done. Log lines go to `log` as `[name] line`.
pub fn run(
    exe: &PathBuf,
    file: &LaunchFile,
    bus: &crate::bus::BusArgs,
    stop: &AtomicBool,
    log: &(dyn Fn(&str) + Sync),
) -> Result<(), LaunchError> {
    let mut specs: Vec<ProcessSpec> = Vec::new();
    if file.gateway {
        specs.push(ProcessSpec {
            name: "gateway".into(),
            args: vec!["gateway".into()],
            wait: false,
            ready: Some("gateway up".into()),
        });
    }
    specs.extend(file.process.iter().cloned());
    let mut running: Vec<Running> = Vec::new();
    let seen_ready = std::sync::Mutex::new(std::collections::BTreeSet::<String>::new());
    let result = std::thread::scope(|scope| {
        let kill_all = |running: &mut Vec<Running>| {
            for r in running.iter_mut() {
                signal(r.child.id(), "-9");
                let _ = r.child.wait();
            }
        };
        for spec in &specs {
            let mut child = match Command::new(exe)
                .args(&spec.args)
                .args(bus.to_args(spec.name == "gateway"))
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
            {
                Ok(c) => c,
                Err(e) => {
                    kill_all(&mut running);
                    return Err(LaunchError::Start {
                        name: spec.name.clone(),
                        why: e.to_string(),
                    });
                }
            };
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
            running.push(Running {
                name: spec.name.clone(),
                child,
                wait: spec.wait,
                done: None,
            });
            if let Some(ready) = &spec.ready {
                let deadline = std::time::Instant::now() + READY_TIMEOUT;
                let r = running.last_mut().expect("just pushed");
                loop {
                    if seen_ready
                        .lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .contains(&spec.name)
                    {
                        break;
                    }
                    if let Ok(Some(status)) = r.child.try_wait() {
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
                if let Ok(Some(status)) = r.child.try_wait() {
                    r.done = Some(status);
                    if status.success() {
                        log(&format!("[up] {} finished", r.name));
                    } else if failure.is_none() {
                        log(&format!("[up] {} died: {status}", r.name));
                        failure = Some((r.name.clone(), status.to_string()));
                    }
                }
            }
            let waited = running.iter().any(|r| r.wait)
                && running.iter().filter(|r| r.wait).all(|r| r.done.is_some());
            if failure.is_some() || waited || stop.load(Ordering::Relaxed) {
                break;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        // Stop the rest, the gateway last: SIGTERM, then SIGKILL after 10 s.
        let order: Vec<usize> = (0..running.len()).rev().collect();
        for &i in &order {
            let r = &mut running[i];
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
            Some((name, status)) => Err(LaunchError::Died { name, status }),
            None => Ok(()),
        }
    });
    result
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
    }

    #[test]
    fn a_launch_file_round_trips_through_toml() {
        let file = shipped("lab.toml");
        let text = toml::to_string(&file).unwrap();
        let back: LaunchFile = toml::from_str(&text).unwrap();
        assert_eq!(back, file);
    }
}
