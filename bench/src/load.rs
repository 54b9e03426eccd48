//! `handful bench load`: many robots on one host into one recorder and one
//! estimator. Each robot is a synthetic source in this process (its own
//! iceoryx2 node and ports, as a bridge has): an arm state and a hand state
//! per tick at a fixed rate, and a trial's events (start, approach, closed,
//! lift, end with a label) every few seconds. The recorder and the
//! estimator are real `handful record` / `handful estimator` processes,
//! each serving every robot (`--more-robots`). Afterwards the recorder's
//! file is read back and counted per robot against what was sent, and each
//! estimate's latency (hand state published -> estimate received here) is
//! summarised, beside the estimator's own (arrival -> publication). The
//! two processes' resident memory is sampled through the run.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::process::{interrupt, spawn_ready, Proc};
use handful_bus::ipc::{Delivery, IpcNode, LINGER};
use handful_core::fixed::Maybe;
use handful_core::msg::{
    AnyMessage, ArmState, CountEstimate, HandState, LabelSource, ObjectKind, TrialEvent, TrialPhase,
};
use handful_core::report::percentile;
use handful_core::topic::RobotName;

#[derive(Clone, Debug)]
pub struct LoadRequest {
    pub exe: PathBuf,
    pub model: PathBuf,
    pub methods: String,
    pub robots: usize,
    /// Hand (and arm) states per second per robot.
    pub hz: f64,
    pub seconds: f64,
    /// Estimate every n-th hand state (the estimator's --every).
    pub every: u64,
    /// The estimator's work queue (its --queue).
    pub queue: usize,
    /// One trial's events per this many seconds per robot.
    pub trial_seconds: f64,
    /// Where the recording goes (kept).
    pub out: PathBuf,
}

/// One robot's counts.
#[derive(Clone, Debug, Default, Serialize)]
pub struct RobotLoad {
    pub robot: String,
    pub hand_sent: u64,
    pub arm_sent: u64,
    pub events_sent: u64,
    pub hand_recorded: u64,
    pub arm_recorded: u64,
    pub events_recorded: u64,
    /// Hand and arm states whose seq did not follow the one before.
    pub seq_breaks: u64,
    pub estimates_received: u64,
    pub decisions_received: u64,
    /// Hand states published later than their tick by more than 1 ms (the
    /// path pushed back).
    pub late: u64,
}

#[derive(Clone, Debug, Serialize)]
pub struct LoadBench {
    pub robots: usize,
    pub hz: f64,
    pub seconds: f64,
    pub model: String,
    pub methods: String,
    pub every: u64,
    pub queue: usize,
    pub per_robot: Vec<RobotLoad>,
    /// Messages sent by all sources / found in the recording.
    pub sent: u64,
    pub recorded_of_sent: u64,
    /// Sent but not in the file (0: nothing lost).
    pub lost: u64,
    /// Hand states per second all robots together achieved.
    pub achieved_hz: f64,
    pub recorder_messages: u64,
    pub recorder_gaps: u64,
    pub file: String,
    pub file_bytes: u64,
    /// Hand state published -> its estimate received here, us.
    pub estimate_p50_us: Option<f64>,
    pub estimate_p99_us: Option<f64>,
    /// `closed` event published -> the decision estimate received, us.
    pub decision_p50_us: Option<f64>,
    pub decision_p99_us: Option<f64>,
    /// The estimator's own report.
    pub estimator_hand_states: u64,
    pub estimator_frames: u64,
    pub estimator_decisions: u64,
    pub estimator_dropped: u64,
    pub estimator_p50_us: Option<f64>,
    pub estimator_p99_us: Option<f64>,
    /// Resident memory, MiB: after start and the most seen during the run.
    pub recorder_rss_mib: [f64; 2],
    pub estimator_rss_mib: [f64; 2],
    /// CPU seconds each process used over the run.
    pub recorder_cpu_s: f64,
    pub estimator_cpu_s: f64,
}

/// One source's results, before the file is read.
struct Source {
    load: RobotLoad,
    /// When its last hand state went out.
    done: Instant,
    estimate_us: Vec<f64>,
    decision_us: Vec<f64>,
}

/// When each hand state and `closed` event went out, and the latencies of
/// the estimates that came back for them.
#[derive(Default)]
struct Timing {
    sent_at: Vec<Option<Instant>>,
    closed_at: std::collections::HashMap<u64, Instant>,
    estimate_us: Vec<f64>,
    decision_us: Vec<f64>,
}

impl Timing {
    fn take(&mut self, e: CountEstimate, load: &mut RobotLoad) {
        if e.decision {
            load.decisions_received += 1;
            if let Some(at) = self.closed_at.remove(&e.trial_id) {
                self.decision_us.push(at.elapsed().as_secs_f64() * 1e6);
            }
        } else {
            load.estimates_received += 1;
            let sent = self
                .sent_at
                .get_mut(e.hand_seq as usize)
                .and_then(Option::take);
            if let Some(at) = sent {
                self.estimate_us.push(at.elapsed().as_secs_f64() * 1e6);
            }
        }
    }
}

fn proc_status(pid: u32, key: &str) -> Option<f64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines()
        .find_map(|l| l.strip_prefix(key))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
}

/// User + system CPU seconds of `pid` (Linux's 100 ticks per second).
fn cpu_seconds(pid: u32) -> Option<f64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name, which is in parentheses.
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

fn pid(p: &Proc) -> u32 {
    p.0.as_ref().expect("running").id()
}

/// Runs one robot's source until `ticks` hand states are out.
#[allow(clippy::too_many_arguments)]
fn run_source(
    robot: &RobotName,
    host: &str,
    kind: ObjectKind,
    hz: f64,
    ticks: u64,
    trial_ticks: u64,
    t0: Instant,
    epoch_ns: u64,
) -> anyhow::Result<Source> {
    let node = IpcNode::in_domain(robot, "bench-load", host)?;
    let hands = node.publisher::<HandState>(Delivery::Reliable)?;
    let arms = node.publisher::<ArmState>(Delivery::Reliable)?;
    let events = node.publisher::<TrialEvent>(Delivery::Reliable)?;
    let estimates = node.subscriber::<CountEstimate>()?;
    let period = Duration::from_secs_f64(1.0 / hz);
    let period_ns = (1e9 / hz) as u64;
    let mut load = RobotLoad {
        robot: robot.to_string(),
        ..RobotLoad::default()
    };
    let mut t = Timing {
        sent_at: vec![None; ticks as usize],
        ..Timing::default()
    };
    // The phases of one trial at fractions of its ticks.
    let phases = [
        (0, TrialPhase::Start),
        (trial_ticks / 20, TrialPhase::Approach),
        (trial_ticks / 2, TrialPhase::Closed),
        (trial_ticks * 3 / 5, TrialPhase::Lift),
        (trial_ticks * 9 / 10, TrialPhase::End),
    ];
    for i in 0..ticks {
        let due = t0 + period * i as u32;
        loop {
            while let Some(e) = estimates.receive()? {
                t.take(e, &mut load);
            }
            let now = Instant::now();
            if now >= due {
                if now - due > Duration::from_millis(1) {
                    load.late += 1;
                }
                break;
            }
            // Sleep, not spin: ten sources share two cores with the
            // processes under test.
            std::thread::sleep((due - now).min(Duration::from_micros(500)));
        }
        let stamp_ns = epoch_ns + i * period_ns;
        arms.send(&ArmState {
            stamp_ns,
            seq: i,
            ..ArmState::default()
        })?;
        t.sent_at[i as usize] = Some(Instant::now());
        hands.send(&HandState {
            stamp_ns,
            seq: i,
            ..HandState::default()
        })?;
        load.arm_sent += 1;
        load.hand_sent += 1;
        let (trial, at) = (i / trial_ticks, i % trial_ticks);
        for (when, phase) in phases {
            if at == when {
                let end = phase == TrialPhase::End;
                if phase == TrialPhase::Closed {
                    t.closed_at.insert(trial, Instant::now());
                }
                events.send(&TrialEvent {
                    stamp_ns,
                    trial_id: trial,
                    phase,
                    object_kind: kind,
                    pile_count: 60,
                    label: if end { Maybe::some(1) } else { Maybe::none() },
                    source: LabelSource::Sim,
                    ..TrialEvent::default()
                })?;
                load.events_sent += 1;
            }
        }
    }
    let done = Instant::now();
    // The estimates still on their way.
    let drain = Instant::now() + Duration::from_secs(5);
    while Instant::now() < drain {
        match estimates.receive()? {
            Some(e) => t.take(e, &mut load),
            None => std::thread::sleep(Duration::from_millis(1)),
        }
    }
    std::thread::sleep(LINGER);
    Ok(Source {
        load,
        done,
        estimate_us: t.estimate_us,
        decision_us: t.decision_us,
    })
}

pub fn bench_load(req: &LoadRequest) -> anyhow::Result<LoadBench> {
    anyhow::ensure!(
        (1..=64).contains(&req.robots),
        "--robots {}: give 1 to 64",
        req.robots
    );
    anyhow::ensure!(
        req.hz > 0.0 && req.hz <= 10_000.0 && req.hz.is_finite(),
        "--hz {}: give a rate in (0, 10000]",
        req.hz
    );
    anyhow::ensure!(
        req.seconds > 0.0 && req.seconds.is_finite(),
        "--seconds {}: give a positive duration",
        req.seconds
    );
    anyhow::ensure!(
        req.trial_seconds > 0.0 && req.trial_seconds.is_finite(),
        "--trial-seconds {}: give a positive duration",
        req.trial_seconds
    );
    anyhow::ensure!(req.every >= 1, "--every {}: give 1 or more", req.every);
    anyhow::ensure!(req.queue >= 1, "--queue {}: give 1 or more", req.queue);
    let model = handful_estimator::serve::load_model(&req.model)?;
    handful_estimator::live::parse_methods(&req.methods)
        .map_err(|e| anyhow::anyhow!("--methods: {e}"))?;
    std::fs::create_dir_all(&req.out)?;
    let me = std::process::id();
    let host = format!("ld{me}");
    let robots: Vec<RobotName> = (0..req.robots)
        .map(|i| format!("ld{me}r{i}").parse())
        .collect::<Result<_, _>>()?;
    let file = req.out.join(format!("load-{me}.mcap"));
    let names = |skip: usize| {
        robots[skip..]
            .iter()
            .map(|r| r.to_string())
            .collect::<Vec<_>>()
            .join(",")
    };
    let args = |v: &[&str]| -> Vec<String> {
        let mut a: Vec<String> = v.iter().map(|s| s.to_string()).collect();
        a.extend(["--robot".into(), robots[0].to_string()]);
        if robots.len() > 1 {
            a.extend(["--more-robots".into(), names(1)]);
        }
        // On one host: no Zenoh peers needed.
        a.push("--no-multicast-scouting".into());
        a
    };
    let file_s = file.to_str().expect("a UTF-8 path").to_string();
    let mut recorder = spawn_ready(
        &req.exe,
        &host,
        &args(&["record", "--out", &file_s, "--json"]),
        "recording",
    )?;
    let model_dir = req.model.to_str().expect("a UTF-8 path").to_string();
    let every = req.every.to_string();
    let queue = req.queue.to_string();
    let mut estimator = spawn_ready(
        &req.exe,
        &host,
        &args(&[
            "estimator",
            "--model",
            &model_dir,
            "--methods",
            &req.methods,
            "--every",
            &every,
            "--queue",
            &queue,
            "--json",
        ]),
        "estimating",
    )?;
    let (rec_pid, est_pid) = (pid(&recorder), pid(&estimator));
    let rss = |p: u32| proc_status(p, "VmRSS:").unwrap_or(0.0) / 1024.0;
    let mut rec_rss = [rss(rec_pid), 0.0];
    let mut est_rss = [rss(est_pid), 0.0];
    let (rec_cpu0, est_cpu0) = (
        cpu_seconds(rec_pid).unwrap_or(0.0),
        cpu_seconds(est_pid).unwrap_or(0.0),
    );
    let ticks = (req.seconds * req.hz).round().max(1.0) as u64;
    let trial_ticks = ((req.trial_seconds * req.hz).round() as u64).max(20);
    let kind = model.card.object_kind;
    let epoch_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    let t0 = Instant::now() + Duration::from_millis(300);
    let running = AtomicBool::new(true);
    let sources: Vec<anyhow::Result<Source>> = std::thread::scope(|scope| {
        let handles: Vec<_> = robots
            .iter()
            .map(|r| {
                let host = host.as_str();
                scope.spawn(move || {
                    run_source(r, host, kind, req.hz, ticks, trial_ticks, t0, epoch_ns)
                })
            })
            .collect();
        // Memory, sampled while the sources run.
        let sampler = scope.spawn(|| {
            while running.load(Ordering::Relaxed) {
                rec_rss[1] = rec_rss[1].max(rss(rec_pid));
                est_rss[1] = est_rss[1].max(rss(est_pid));
                std::thread::sleep(Duration::from_millis(250));
            }
        });
        let out = handles
            .into_iter()
            .map(|h| h.join().expect("a source panicked"))
            .collect();
        running.store(false, Ordering::Relaxed);
        sampler.join().expect("the sampler panicked");
        out
    });
    let rec_cpu = cpu_seconds(rec_pid).unwrap_or(0.0) - rec_cpu0;
    let est_cpu = cpu_seconds(est_pid).unwrap_or(0.0) - est_cpu0;
    let est_out = interrupt(&mut estimator)?;
    let rec_out = interrupt(&mut recorder)?;
    let est: serde_json::Value = serde_json::from_slice(&est_out.stdout).unwrap_or_default();
    let rec: serde_json::Value = serde_json::from_slice(&rec_out.stdout).map_err(|e| {
        anyhow::anyhow!(
            "the recorder's report: {e}: {}",
            String::from_utf8_lossy(&rec_out.stderr)
        )
    })?;
    let mut per_robot = Vec::new();
    let (mut estimate_us, mut decision_us) = (Vec::new(), Vec::new());
    // From the first tick to the last hand state out.
    let mut publishing = 0f64;
    for s in sources {
        let s = s?;
        publishing = publishing.max(s.done.duration_since(t0).as_secs_f64());
        per_robot.push(s.load);
        estimate_us.extend(s.estimate_us);
        decision_us.extend(s.decision_us);
    }
    let scan = count_file(&file, &mut per_robot)?;
    estimate_us.sort_by(f64::total_cmp);
    decision_us.sort_by(f64::total_cmp);
    let sent: u64 = per_robot
        .iter()
        .map(|r| r.hand_sent + r.arm_sent + r.events_sent)
        .sum();
    let recorded: u64 = per_robot
        .iter()
        .map(|r| {
            r.hand_recorded.min(r.hand_sent)
                + r.arm_recorded.min(r.arm_sent)
                + r.events_recorded.min(r.events_sent)
        })
        .sum();
    let hand_sent: u64 = per_robot.iter().map(|r| r.hand_sent).sum();
    Ok(LoadBench {
        robots: req.robots,
        hz: req.hz,
        seconds: req.seconds,
        model: model.version.clone(),
        methods: req.methods.clone(),
        every: req.every,
        queue: req.queue,
        per_robot,
        sent,
        recorded_of_sent: recorded,
        lost: sent - recorded,
        achieved_hz: hand_sent as f64 / publishing,
        recorder_messages: rec["messages"].as_u64().unwrap_or(0),
        recorder_gaps: scan,
        file: file.display().to_string(),
        file_bytes: std::fs::metadata(&file).map_or(0, |m| m.len()),
        estimate_p50_us: percentile(&estimate_us, 0.5),
        estimate_p99_us: percentile(&estimate_us, 0.99),
        decision_p50_us: percentile(&decision_us, 0.5),
        decision_p99_us: percentile(&decision_us, 0.99),
        estimator_hand_states: est["hand_states"].as_u64().unwrap_or(0),
        estimator_frames: est["estimated_frames"].as_u64().unwrap_or(0),
        estimator_decisions: est["decisions"].as_u64().unwrap_or(0),
        estimator_dropped: est["dropped"].as_u64().unwrap_or(0),
        estimator_p50_us: est["latency_p50_us"].as_f64(),
        estimator_p99_us: est["latency_p99_us"].as_f64(),
        recorder_rss_mib: rec_rss,
        estimator_rss_mib: est_rss,
        recorder_cpu_s: rec_cpu,
        estimator_cpu_s: est_cpu,
    })
}

/// Counts the recording's messages per robot into `per_robot` and checks
/// each sensor topic's seq; returns the gap records found.
fn count_file(file: &Path, per_robot: &mut [RobotLoad]) -> anyhow::Result<u64> {
    use handful_core::topic::Topic;
    use handful_recorder::reader::scan_file_topics;
    let index: std::collections::HashMap<String, usize> = per_robot
        .iter()
        .enumerate()
        .map(|(i, r)| (r.robot.clone(), i))
        .collect();
    let mut last: Vec<[Option<u64>; 2]> = vec![[None; 2]; per_robot.len()];
    let want = |t: Topic| matches!(t, Topic::HandState | Topic::ArmState | Topic::TrialEvent);
    let scan = scan_file_topics(file, &want, &mut |r| {
        let robot = &r.robot;
        let (topic, seq) = match &r.msg {
            AnyMessage::Hand(m) => (0, Some(m.seq)),
            AnyMessage::Arm(m) => (1, Some(m.seq)),
            AnyMessage::Event(_) => (2, None),
            _ => return,
        };
        let Some(&i) = index.get(robot.as_str()) else {
            return;
        };
        let load = &mut per_robot[i];
        match topic {
            0 => load.hand_recorded += 1,
            1 => load.arm_recorded += 1,
            _ => load.events_recorded += 1,
        }
        if let Some(seq) = seq {
            let before = last[i][topic].replace(seq);
            if before.map_or(seq != 0, |b| seq != b + 1) {
                load.seq_breaks += 1;
            }
        }
    })?;
    anyhow::ensure!(
        scan.problems.is_empty(),
        "{}: {}",
        file.display(),
        scan.problems.join("; ")
    );
    Ok(scan.gaps.len() as u64)
}

impl std::fmt::Display for LoadBench {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        let us = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.0}"));
        writeln!(
            f,
            "{} robots x {} Hz hand + arm states for {} s into one recorder and one estimator ({}, {}, every {}, queue {}):",
            self.robots, self.hz, self.seconds, self.model, self.methods, self.every, self.queue
        )?;
        writeln!(
            f,
            "  recorder: {} of {} sent messages in {} ({:.1} MiB), lost {}, seq breaks {}, gap records {}",
            self.recorded_of_sent,
            self.sent,
            self.file,
            self.file_bytes as f64 / (1 << 20) as f64,
            self.lost,
            self.per_robot.iter().map(|r| r.seq_breaks).sum::<u64>(),
            self.recorder_gaps
        )?;
        writeln!(
            f,
            "  sources: {:.0} hand states/s together while publishing ({} late by > 1 ms)",
            self.achieved_hz,
            self.per_robot.iter().map(|r| r.late).sum::<u64>()
        )?;
        writeln!(
            f,
            "  estimator: {} hand states in, {} frames and {} decisions estimated, {} dropped; latency p50 {} us, p99 {} us (own: p50 {} us, p99 {} us); decisions p50 {} us, p99 {} us",
            self.estimator_hand_states,
            self.estimator_frames,
            self.estimator_decisions,
            self.estimator_dropped,
            us(self.estimate_p50_us),
            us(self.estimate_p99_us),
            us(self.estimator_p50_us),
            us(self.estimator_p99_us),
            us(self.decision_p50_us),
            us(self.decision_p99_us),
        )?;
        writeln!(
            f,
            "  memory MiB (start, peak): recorder {:.0}, {:.0}; estimator {:.0}, {:.0}; CPU s: recorder {:.1}, estimator {:.1}",
            self.recorder_rss_mib[0],
            self.recorder_rss_mib[1],
            self.estimator_rss_mib[0],
            self.estimator_rss_mib[1],
            self.recorder_cpu_s,
            self.estimator_cpu_s
        )
    }
}
