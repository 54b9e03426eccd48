//! `handful demo`: the whole system on this host in one command. The
//! gateway, the sim bridge, the live estimator, the recorder and the viewer
//! run as separate processes through the launcher of `handful up` (the
//! launch file is saved with the run, to edit and rerun); this process
//! watches the bus and prints each trial as it ends, then scores the
//! decisions from the recording and writes the summary and a report.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime};

use serde::Serialize;

use handful_bus::ipc::IpcNode;
use handful_bus::launch::{self, LaunchFile, ProcessSpec};
use handful_bus::BusArgs;
use handful_core::msg::{AnyMessage, CountEstimate, Method, ObjectKind, TrialEvent, TrialPhase};
use handful_core::report::percentile;
use handful_estimator::evaluate::{point, score_points};
use handful_recorder::reader::scan_file;
use handful_viewer::paint::snake;

/// The methods the demo's estimator runs, in table order.
pub const METHODS: [Method; 4] = [
    Method::Force,
    Method::Volume,
    Method::Ensemble,
    Method::Closing,
];

#[derive(Clone, Debug)]
pub struct DemoRequest {
    /// The handful binary the processes run.
    pub exe: PathBuf,
    /// The run directory (default `runs/<UTC timestamp>`).
    pub out: Option<PathBuf>,
    pub objects: ObjectKind,
    pub trials: u64,
    pub seed: u64,
    pub profile: String,
    pub goal: Option<u32>,
    /// Where the shipped models are.
    pub models: PathBuf,
    pub bus: BusArgs,
}

/// One trial as the summary holds it.
#[derive(Clone, Debug, Serialize)]
pub struct TrialSummary {
    pub trial_id: u64,
    pub label: Option<u32>,
    pub pre_grasp: PreGraspDeg,
    /// Each method's decision count.
    pub counts: BTreeMap<String, u32>,
    /// Each method's decision point (what it is scored by).
    pub points: BTreeMap<String, f64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct PreGraspDeg {
    pub spread_deg: f64,
    pub fingers_deg: [f64; 3],
}

#[derive(Clone, Debug, Serialize)]
pub struct MethodSummary {
    pub n: usize,
    pub rmse: Option<f64>,
    pub accuracy: Option<f64>,
    /// Share of trials whose label exceeds the point (for the volume
    /// bound: how often the upper bound failed).
    pub exceeded: Option<f64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct DemoSummary {
    pub dir: String,
    pub objects: String,
    pub profile: String,
    pub seed: u64,
    pub goal: Option<u32>,
    pub model: String,
    pub trials: Vec<TrialSummary>,
    pub methods: BTreeMap<String, MethodSummary>,
    /// The estimator's arrival -> publication latency over every estimate.
    pub latency_p50_us: Option<f64>,
    pub latency_p99_us: Option<f64>,
    pub wall_seconds: f64,
    pub files: Vec<String>,
    /// False when the run was stopped (Ctrl-C) before all trials ended.
    pub complete: bool,
    /// Trials whose end the demo saw on the bus.
    pub ended: u64,
    /// Processes restarted after they died, and each death.
    pub restarts: BTreeMap<String, u32>,
    pub deaths: Vec<(String, String)>,
}

/// The shipped model for an object kind and sensor profile.
pub fn model_for(models: &Path, objects: ObjectKind, profile: &str) -> PathBuf {
    let name = match (objects, profile) {
        (ObjectKind::Ball, "bh8-real") => "ball-real",
        (k, _) => k.name(),
    };
    models.join(name)
}

/// The launch file of a demo run writing into `dir`.
pub fn launch_file(req: &DemoRequest, dir: &Path) -> LaunchFile {
    let model = model_for(&req.models, req.objects, &req.profile);
    let path = |f: &str| dir.join(f).display().to_string();
    // Every process restarts when it dies, and goes on from where its
    // predecessor stopped (--resume): the run survives any one crash.
    let proc_ = |name: &str, args: Vec<String>, ready: Option<&str>, wait: bool| ProcessSpec {
        name: name.into(),
        args,
        wait,
        ready: ready.map(str::to_string),
        restart: true,
    };
    let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    let methods = METHODS.map(|m| snake(&m)).join(",");
    let mut bridge = s(&[
        "bridge",
        "sim",
        "--objects",
        req.objects.name(),
        "--trials",
        &req.trials.to_string(),
        "--seed",
        &req.seed.to_string(),
        "--profile",
        &req.profile,
        "--rate",
        "realtime",
        "--resume",
    ]);
    if let Some(k) = req.goal {
        bridge.extend(s(&[
            "--goal",
            &k.to_string(),
            "--model",
            &model.display().to_string(),
        ]));
    }
    LaunchFile {
        gateway: true,
        restart_gateway: true,
        process: vec![
            proc_(
                "viewer",
                s(&["view", "--out", &path("session.rrd"), "--resume"]),
                Some("viewing"),
                false,
            ),
            proc_(
                "recorder",
                s(&[
                    "record",
                    "--out",
                    &path("trials.mcap"),
                    "--profile",
                    &req.profile,
                    "--resume",
                ]),
                Some("recording"),
                false,
            ),
            proc_(
                "estimator",
                s(&[
                    "estimator",
                    "--model",
                    &model.display().to_string(),
                    "--methods",
                    &methods,
                ]),
                Some("estimating"),
                false,
            ),
            proc_("bridge", bridge, None, true),
        ],
    }
}

/// A free TCP port on the loopback interface, as a Zenoh endpoint.
fn loopback_endpoint() -> std::io::Result<handful_bus::Endpoint> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    format!("tcp/127.0.0.1:{port}")
        .parse()
        .map_err(|e| std::io::Error::other(format!("{e}")))
}

/// `runs/20261212-224501` for now (UTC).
pub fn default_dir() -> PathBuf {
    let secs = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let (days, rest) = (secs / 86_400, secs % 86_400);
    // Civil date from days since 1970-01-01 (proleptic Gregorian).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    PathBuf::from("runs").join(format!(
        "{y:04}{m:02}{d:02}-{:02}{:02}{:02}",
        rest / 3600,
        rest % 3600 / 60,
        rest % 60
    ))
}

#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    #[error("{0} exists and is not empty: choose another --out")]
    Exists(String),
    #[error("no model at {0} (the shipped models are in models/: run from the repository or pass --models)")]
    NoModel(String),
    #[error("{path}: {why}")]
    Io { path: String, why: String },
    #[error(transparent)]
    Launch(#[from] launch::LaunchError),
    #[error(transparent)]
    Ipc(#[from] handful_bus::ipc::IpcError),
    #[error(transparent)]
    Read(#[from] handful_recorder::ReadError),
    #[error("report: {0}")]
    Report(String),
    #[error("--goal {0}: give 1 to 4 objects")]
    Goal(u32),
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> DemoError + '_ {
    move |e| DemoError::Io {
        path: path.display().to_string(),
        why: e.to_string(),
    }
}

/// One line per ended trial, as the bus tells it.
fn trial_line(e: &TrialEvent, decisions: &BTreeMap<String, CountEstimate>) -> String {
    let g = &e.pre_grasp;
    let label = e.label.get();
    let mut line = format!(
        "trial {:>3}  spread {:>3.0} fingers {:>3.0}/{:>3.0}/{:>3.0} deg  label {}  |",
        e.trial_id,
        g.spread.to_degrees(),
        g.fingers[0].to_degrees(),
        g.fingers[1].to_degrees(),
        g.fingers[2].to_degrees(),
        label.map_or("-".into(), |n| n.to_string())
    );
    for m in METHODS {
        match decisions.get(&snake(&m)) {
            // An upper bound, not an estimate: held or exceeded.
            Some(d) if m == Method::Volume => {
                let b = d.volume_bound.get().unwrap_or(d.expected);
                let mark = match label {
                    Some(n) if n as f64 > b + 1e-9 => "exceeded",
                    Some(_) => "held",
                    None => "?",
                };
                line += &format!("  volume <= {b:.1} {mark}");
            }
            Some(d) => {
                let mark = match label {
                    Some(n) if d.count == n.min(4) => "right",
                    Some(_) => "wrong",
                    None => "?",
                };
                line += &format!("  {} {} {mark}", snake(&m), d.count);
            }
            None => line += &format!("  {} -", snake(&m)),
        }
    }
    line
}

/// Scores the decisions recorded in the parts of a recording (a
/// restarted recorder writes the next part) against their labels.
pub fn summarise(parts: &[PathBuf]) -> Result<(Vec<TrialSummary>, Vec<f64>), DemoError> {
    let mut starts: BTreeMap<u64, TrialEvent> = BTreeMap::new();
    let mut decisions: BTreeMap<u64, BTreeMap<String, CountEstimate>> = BTreeMap::new();
    let mut latencies = Vec::new();
    let mut records: BTreeMap<u64, handful_recorder::TrialRecord> = BTreeMap::new();
    for part in parts {
        let scan = scan_file(part, &mut |r| match r.msg {
            AnyMessage::Event(e) if e.phase == TrialPhase::Start => {
                starts.insert(e.trial_id, e);
            }
            AnyMessage::Estimate(c) => {
                latencies.push(c.latency_ns as f64 / 1e3);
                if c.decision && c.valid {
                    // The last decision of a trial is the one lifted on (a
                    // goal-seeking run decides once per grasp).
                    decisions
                        .entry(c.trial_id)
                        .or_default()
                        .insert(snake(&c.method), c);
                }
            }
            _ => {}
        })?;
        for ((_, id), rec) in scan.trials {
            // A labelled record wins over an unlabelled one; the later
            // part's over the earlier's.
            let keep = records
                .get(&id)
                .is_some_and(|r| r.label.is_some() && rec.label.is_none());
            if !keep {
                records.insert(id, rec);
            }
        }
    }
    let mut trials = Vec::new();
    for (id, rec) in &records {
        let ds = decisions.get(id);
        let pick = |f: &dyn Fn(&CountEstimate) -> f64| -> BTreeMap<String, f64> {
            ds.map(|ds| ds.iter().map(|(m, c)| (m.clone(), f(c))).collect())
                .unwrap_or_default()
        };
        let g = starts.get(id).map(|e| e.pre_grasp).unwrap_or(rec.pre_grasp);
        trials.push(TrialSummary {
            trial_id: *id,
            label: rec.label,
            pre_grasp: PreGraspDeg {
                spread_deg: g.spread.to_degrees(),
                fingers_deg: g.fingers.map(f64::to_degrees),
            },
            counts: ds
                .map(|ds| ds.iter().map(|(m, c)| (m.clone(), c.count)).collect())
                .unwrap_or_default(),
            points: pick(&|c| point(&snake(&c.method), c)),
        });
    }
    latencies.sort_by(f64::total_cmp);
    Ok((trials, latencies))
}

/// Per method: RMSE of the decision point and accuracy of the decision
/// count against the label (the evaluate tables' definitions).
pub fn score(trials: &[TrialSummary]) -> BTreeMap<String, MethodSummary> {
    let mut out = BTreeMap::new();
    for m in METHODS {
        let name = snake(&m);
        let rows: Vec<(u32, f64, usize)> = trials
            .iter()
            .filter_map(|t| {
                Some((
                    t.label?,
                    *t.points.get(&name)?,
                    *t.counts.get(&name)? as usize,
                ))
            })
            .collect();
        let s = score_points(&rows, 0);
        out.insert(
            name,
            MethodSummary {
                n: s.n,
                rmse: s.rmse,
                accuracy: s.accuracy,
                exceeded: s.exceeded,
            },
        );
    }
    out
}

impl DemoSummary {
    /// The final table, for people.
    pub fn table(&self) -> String {
        let f = |v: Option<f64>, d: usize| v.map_or("-".into(), |v| format!("{v:.d$}"));
        let mut t = format!(
            "{} trials, {} objects, profile {}, model {}\n{:<10} {:>4} {:>7} {:>9} {:>9}\n",
            self.trials.len(),
            self.objects,
            self.profile,
            self.model,
            "method",
            "n",
            "RMSE",
            "accuracy",
            "exceeded"
        );
        for (m, s) in &self.methods {
            t += &format!(
                "{:<10} {:>4} {:>7} {:>9} {:>9}\n",
                m,
                s.n,
                f(s.rmse, 3),
                f(s.accuracy.map(|a| a * 100.0), 1),
                f(s.exceeded.map(|a| a * 100.0), 1)
            );
        }
        t += "(accuracy and exceeded in %; volume is an upper bound: read its exceeded share)\n";
        t += &format!(
            "estimator latency (arrival -> publication): p50 {} us, p99 {} us\n",
            f(self.latency_p50_us, 0),
            f(self.latency_p99_us, 0)
        );
        t
    }
}

/// Runs the demo until its trials are done or `stop` is set; `line`
/// receives the per-trial lines, `log` the processes' log lines.
pub fn run_demo(
    req: &DemoRequest,
    stop: &AtomicBool,
    line: &mut dyn FnMut(&str),
    log: &(dyn Fn(&str) + Sync),
) -> Result<DemoSummary, DemoError> {
    let started = Instant::now();
    // With no endpoints given, the demo stays on this host: without this,
    // every demo on a lab network would find (and mix with) the others.
    let mut bus = req.bus.clone();
    if bus.connect.is_empty() && bus.listen.is_empty() && bus.config.is_none() {
        // The processes meet through the gateway on a loopback port (so a
        // restarted one can ask the others what it missed).
        bus.no_multicast_scouting = true;
        bus.listen = vec![loopback_endpoint().map_err(io(Path::new("127.0.0.1")))?];
    }
    let req = &DemoRequest { bus, ..req.clone() };
    // The bridge would refuse it only once every process is up.
    if let Some(goal) = req.goal {
        use handful_bridge::sim::goal::{GoalPolicy, DEFAULT_MAX_REGRASPS, DEFAULT_REGRASP_STEP};
        GoalPolicy::new(goal, DEFAULT_REGRASP_STEP, DEFAULT_MAX_REGRASPS)
            .map_err(|_| DemoError::Goal(goal))?;
    }
    let dir = req.out.clone().unwrap_or_else(default_dir);
    if dir.exists() && std::fs::read_dir(&dir).map_err(io(&dir))?.next().is_some() {
        return Err(DemoError::Exists(dir.display().to_string()));
    }
    let model = model_for(&req.models, req.objects, &req.profile);
    if !model.join("card.json").exists() {
        return Err(DemoError::NoModel(model.display().to_string()));
    }
    std::fs::create_dir_all(&dir).map_err(io(&dir))?;
    let file = launch_file(req, &dir);
    let launch_path = dir.join("launch.toml");
    let text = format!(
        "# handful demo's launch file. Rerun it with `handful up {}`\n# after moving this run's outputs away (nothing is ever overwritten).\n{}",
        launch_path.display(),
        toml::to_string(&file).map_err(|e| DemoError::Report(e.to_string()))?
    );
    std::fs::write(&launch_path, text).map_err(io(&launch_path))?;

    // This process's view of the bus: subscribed before the bridge starts.
    let node = IpcNode::new(&req.bus.robot, "demo")?;
    let events = node.subscriber::<TrialEvent>()?;
    let estimates = node.subscriber::<CountEstimate>()?;
    // Every process's log in processes.log; `log` sees each line too.
    let log_path = dir.join("processes.log");
    let log_file = std::sync::Mutex::new(std::io::BufWriter::new(
        std::fs::File::create(&log_path).map_err(io(&log_path))?,
    ));
    let log_both = |l: &str| {
        use std::io::Write;
        let mut f = log_file.lock().unwrap_or_else(|e| e.into_inner());
        let _ = writeln!(f, "{l}");
        log(l);
    };
    let launched = std::thread::scope(|scope| {
        let launcher = scope.spawn(|| launch::run(&req.exe, &file, &req.bus, stop, &log_both));
        let mut decisions: BTreeMap<u64, BTreeMap<String, CountEstimate>> = BTreeMap::new();
        let mut ended = 0u64;
        let mut watch = || -> Result<bool, DemoError> {
            let mut any = false;
            while let Some(c) = estimates.receive()? {
                any = true;
                if c.decision && c.valid {
                    decisions
                        .entry(c.trial_id)
                        .or_default()
                        .insert(snake(&c.method), c);
                }
            }
            while let Some(e) = events.receive()? {
                any = true;
                if e.phase == TrialPhase::End {
                    ended += 1;
                    let ds = decisions.remove(&e.trial_id).unwrap_or_default();
                    line(&trial_line(&e, &ds));
                }
            }
            Ok(any)
        };
        while !launcher.is_finished() {
            if !watch()? {
                std::thread::sleep(Duration::from_millis(5));
            }
        }
        watch()?;
        let result = launcher.join().expect("the launcher panicked");
        result.map(|r| (ended, r)).map_err(DemoError::from)
    });
    let (ended, launch_report) = launched?;
    drop(node);
    {
        use std::io::Write;
        let _ = log_file.lock().unwrap_or_else(|e| e.into_inner()).flush();
    }

    let mcap = dir.join("trials.mcap");
    let recorded = handful_recorder::parts::parts(&mcap);
    let (trials, latencies) = summarise(&recorded)?;
    let methods = score(&trials);
    let mut summary = DemoSummary {
        dir: dir.display().to_string(),
        objects: req.objects.name().into(),
        profile: req.profile.clone(),
        seed: req.seed,
        goal: req.goal,
        model: model.display().to_string(),
        // The launcher returned: the bridge ran its last trial. A trial it
        // was killed in is aborted, not ended.
        complete: !stop.load(Ordering::Relaxed),
        ended,
        restarts: launch_report.restarts,
        deaths: launch_report.deaths,
        trials,
        methods,
        latency_p50_us: percentile(&latencies, 0.5),
        latency_p99_us: percentile(&latencies, 0.99),
        wall_seconds: 0.0,
        files: Vec::new(),
    };
    let report = write_report(&dir, &recorded, &summary)?;
    summary.wall_seconds = started.elapsed().as_secs_f64();
    summary.files = recorded
        .iter()
        .cloned()
        .chain(handful_recorder::parts::parts(&dir.join("session.rrd")))
        .chain(["launch.toml", "summary.json", "processes.log"].map(|f| dir.join(f)))
        .map(|f| f.display().to_string())
        .chain(report)
        .collect();
    let path = dir.join("summary.json");
    let json =
        serde_json::to_string_pretty(&summary).map_err(|e| DemoError::Report(e.to_string()))?;
    std::fs::write(&path, json + "\n").map_err(io(&path))?;
    Ok(summary)
}

/// report.md with the table, the trials and plots of the first trials.
fn write_report(dir: &Path, parts: &[PathBuf], s: &DemoSummary) -> Result<Vec<String>, DemoError> {
    let mut md = format!(
        "# handful demo\n\n{} trials of {} objects, sensor profile `{}`, seed {}, model `{}`{}.\n\n",
        s.trials.len(),
        s.objects,
        s.profile,
        s.seed,
        s.model,
        s.goal
            .map_or(String::new(), |k| format!(", goal-seeking K = {k}"))
    );
    md += "Decisions at the `closed` phase (before the lift) against the label (objects held after it).\n\n";
    md +=
        "| method | n | RMSE | accuracy (%) | label above the point (%) |\n|---|---|---|---|---|\n";
    let f = |v: Option<f64>, d: usize| v.map_or("-".into(), |v| format!("{v:.d$}"));
    for (m, x) in &s.methods {
        md += &format!(
            "| {m} | {} | {} | {} | {} |\n",
            x.n,
            f(x.rmse, 3),
            f(x.accuracy.map(|a| a * 100.0), 1),
            f(x.exceeded.map(|a| a * 100.0), 1)
        );
    }
    md += &format!(
        "\nEstimator latency (arrival -> publication): p50 {} us, p99 {} us.\n\n",
        f(s.latency_p50_us, 0),
        f(s.latency_p99_us, 0)
    );
    md += "| trial | label |";
    for m in METHODS {
        md += &format!(" {} |", snake(&m));
    }
    md += "\n|---|---|";
    md += &"---|".repeat(METHODS.len());
    md += "\n";
    for t in &s.trials {
        md += &format!(
            "| {} | {} |",
            t.trial_id,
            t.label.map_or("-".into(), |n| n.to_string())
        );
        for m in METHODS {
            md += &format!(
                " {} |",
                t.counts
                    .get(&snake(&m))
                    .map_or("-".into(), |n| n.to_string())
            );
        }
        md += "\n";
    }
    let mut files = Vec::new();
    let plots = dir.join("plots");
    // A trial cut by a stop may have its events but no readings.
    for t in s.trials.iter().take(2) {
        md += &format!("\n## Trial {}\n\n", t.trial_id);
        // The trial is in one of the parts: the first that plots it.
        let mut tried = parts
            .iter()
            .map(|f| handful_viewer::plot::plot_trial(f, t.trial_id, None, &plots));
        let p = match tried.find(Result::is_ok).unwrap_or_else(|| {
            handful_viewer::plot::plot_trial(&parts[0], t.trial_id, None, &plots)
        }) {
            Ok(p) => p,
            Err(e) => {
                md += &format!("No plots: {e}.\n");
                continue;
            }
        };
        for png in &p.pngs {
            let rel = Path::new(png)
                .strip_prefix(dir)
                .map(|r| r.display().to_string())
                .unwrap_or_else(|_| png.clone());
            md += &format!("![{rel}]({rel})\n\n");
        }
        files.extend(p.pngs);
    }
    md += "\nOpen `session.rrd` with `rerun session.rrd` (pip install rerun-sdk==0.36.3); rerun this run with `handful up launch.toml`.\n";
    let path = dir.join("report.md");
    std::fs::write(&path, md).map_err(io(&path))?;
    files.insert(0, path.display().to_string());
    Ok(files)
}
