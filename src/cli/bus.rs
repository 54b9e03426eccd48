//! Processes on the bus: the recorder, the gateway, the launcher, echo,
//! hz, label, ps and the live estimator.

use super::*;

#[derive(Args)]
pub(super) struct RecordArgs {
    #[command(flatten)]
    bus: BusArgs,
    #[command(flatten)]
    record: RecordRequest,
    /// Print the report as JSON at the end.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub(super) struct GatewayArgs {
    #[command(flatten)]
    bus: BusArgs,
    /// Print the per-topic counts as JSON at the end.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub(super) struct Ros2Args {
    /// The Zenoh session rmw_zenoh's nodes meet on: give its router,
    /// e.g. `-e tcp/localhost:7447` (rmw_zenoh's default).
    #[command(flatten)]
    bus: BusArgs,
    /// The ROS 2 domain ID, 0 to 232 (default: ROS_DOMAIN_ID, else 0).
    #[arg(long, env = "ROS_DOMAIN_ID", default_value = "0", value_name = "ID")]
    ros_domain: RosDomain,
    /// Print what was published per topic as JSON at the end.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub(super) struct UpArgs {
    /// The launch file (TOML: [[process]] name, args, wait).
    file: PathBuf,
    /// Bus flags for every process (--listen goes to the gateway only).
    #[command(flatten)]
    bus: BusArgs,
}

#[derive(Args)]
pub(super) struct EchoArgs {
    #[command(flatten)]
    bus: BusArgs,
    /// The topic, e.g. hand/state.
    #[arg(value_parser = topic_path)]
    topic: Topic,
    /// Stop after this many messages.
    #[arg(long, short = 'n')]
    count: Option<u64>,
    /// One JSON object per line.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub(super) struct HzArgs {
    #[command(flatten)]
    bus: BusArgs,
    /// The topic, e.g. hand/state.
    #[arg(value_parser = topic_path)]
    topic: Topic,
    /// Seconds per report.
    #[arg(long, default_value_t = 1.0)]
    window: f64,
    /// Stop after this many reports.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    windows: Option<u64>,
    /// One JSON object per report.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub(super) struct LabelArgs {
    #[command(flatten)]
    bus: BusArgs,
    /// The trial id.
    #[arg(long)]
    trial: u64,
    /// Objects that stayed in the hand.
    #[arg(long)]
    count: u32,
}

#[derive(Args)]
pub(super) struct PsArgs {
    #[command(flatten)]
    bus: BusArgs,
    /// How long to wait for answers, seconds.
    #[arg(long, default_value_t = 1.0)]
    timeout: f64,
    /// Rates are measured over this many seconds.
    #[arg(long, default_value_t = 1.0)]
    window: f64,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub(super) struct EstimatorArgs {
    #[command(flatten)]
    bus: BusArgs,
    /// A trained model directory (e.g. models/ball).
    #[arg(long)]
    model: PathBuf,
    /// Methods to publish, comma-separated: force, volume, naive, encoder,
    /// encoder_regression, ensemble, closing.
    #[arg(long, default_value = handful_estimator::live::DEFAULT_METHODS)]
    methods: String,
    /// Further robots on this host to estimate for, comma-separated
    /// (their estimates go out on each robot's own estimate/count).
    #[arg(long, value_delimiter = ',')]
    more_robots: Vec<RobotName>,
    /// Estimate every n-th hand state (decisions always).
    #[arg(long, default_value_t = 1)]
    every: u64,
    /// Frames waiting at most before the oldest is dropped.
    #[arg(long, default_value_t = 4096, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
    queue: usize,
    /// Extra time per estimate, us (to rehearse a slower model).
    #[arg(long, default_value_t = 0)]
    extra_delay_us: u64,
    /// Keep polling this many us after the last message instead of
    /// sleeping, receiving and estimating on one thread: no wake-up in
    /// each frame's latency, one core taken while data flows (0: sleep at
    /// once). One robot only.
    #[arg(long, default_value_t = 0, value_name = "US")]
    busy_poll: u64,
    /// Print the report as JSON at the end.
    #[arg(long)]
    json: bool,
}

pub(super) fn cmd_record(a: RecordArgs) -> anyhow::Result<()> {
    a.bus.validate()?;
    let req = RecordRequest {
        robot: a.bus.robot.clone(),
        ..a.record
    };
    let stop = stop_flag()?;
    let bus = join(&a.bus, "recorder")?;
    let report = record_on_bus(
        &req,
        &bus.session,
        RESUME_ASK,
        &stop,
        &mut || tracing::info!(out = %req.out.display(), "recording"),
    )?;
    if a.json {
        out(&(serde_json::to_string(&report)? + "\n"))
    } else {
        out(&format!(
            "{} messages, {} trial records in {}\n",
            report.messages,
            report.trials,
            report.files.join(", ")
        ))
    }
}

pub(super) fn cmd_gateway(a: GatewayArgs) -> anyhow::Result<()> {
    a.bus.validate()?;
    let stop = stop_flag()?;
    let bus = join(&a.bus, "gateway")?;
    let (session, host) = (&bus.session, bus.host.clone());
    let counts = run_gateway(
        session,
        &a.bus.robot,
        &host,
        &stop,
        &mut |_| tracing::info!(robot = %a.bus.robot, host = %host, "gateway up"),
    )?;
    let report = counts.report();
    if a.json {
        out(&(serde_json::to_string(&report)? + "\n"))
    } else {
        let lines: Vec<String> = report
            .iter()
            .map(|t| {
                format!(
                    "{}: {} out, {} in, {} own dropped, {} rejected",
                    t.topic, t.to_net, t.from_net, t.own_host, t.rejected
                )
            })
            .collect();
        out(&(lines.join("\n") + "\n"))
    }
}

pub(super) fn cmd_ros2(a: Ros2Args) -> anyhow::Result<()> {
    a.bus.validate()?;
    let stop = stop_flag()?;
    let bus = join(&a.bus, "ros2")?;
    let report = mirror_until(
        &bus.session,
        &a.bus.robot,
        a.ros_domain,
        &stop,
        &mut |r| tracing::info!(robot = %r.robot, domain = %r.domain, node = %r.node, "mirroring"),
    )?;
    print(&report, a.json)
}

pub(super) fn cmd_up(a: UpArgs) -> anyhow::Result<()> {
    a.bus.validate()?;
    let file = handful_bus::launch::LaunchFile::load(&a.file)?;
    let stop = stop_flag()?;
    let exe = std::env::current_exe()?;
    let report = handful_bus::launch::run(&exe, &file, &a.bus, &stop, &|line| err_line(line))?;
    for (name, n) in &report.restarts {
        tracing::warn!(process = %name, restarts = n, "restarted after it died");
    }
    Ok(())
}

pub(super) fn cmd_echo(a: EchoArgs) -> anyhow::Result<()> {
    a.bus.validate()?;
    let stop = stop_flag()?;
    let _bus = join(&a.bus, "echo")?;
    let format = if a.json {
        EchoFormat::Json
    } else {
        EchoFormat::Text
    };
    let stdout = std::io::stdout();
    echo(
        &a.bus.robot,
        a.topic,
        format,
        a.count,
        &stop,
        &mut stdout.lock(),
        &mut || tracing::info!(topic = %a.topic, "echoing"),
    )?;
    Ok(())
}

pub(super) fn cmd_hz(a: HzArgs) -> anyhow::Result<()> {
    a.bus.validate()?;
    if !(a.window > 0.0 && a.window.is_finite()) {
        anyhow::bail!("--window {}: give a positive number of seconds", a.window);
    }
    let stop = stop_flag()?;
    let _bus = join(&a.bus, "hz")?;
    hz(
        &a.bus.robot,
        a.topic,
        std::time::Duration::from_secs_f64(a.window),
        a.windows,
        &stop,
        &mut |r| {
            let line = if a.json {
                serde_json::to_string(r).expect("serialises")
            } else {
                format!(
                    "{}: {:.1} Hz ({} in {:.2} s; {} by stamps)",
                    r.topic,
                    r.hz,
                    r.messages,
                    r.seconds,
                    r.stamp_hz.map_or("-".into(), |h| format!("{h:.1} Hz"))
                )
            };
            let _ = out(&(line + "\n"));
        },
        &mut || tracing::info!(topic = %a.topic, "measuring"),
    )?;
    Ok(())
}

pub(super) fn cmd_label(a: LabelArgs) -> anyhow::Result<()> {
    a.bus.validate()?;
    let bus = join(&a.bus, "label")?;
    let n = label(
        &bus.session,
        &a.bus.robot,
        a.trial,
        a.count,
        std::time::Duration::from_secs(2),
    )?;
    out(&format!(
        "label {} for trial {} taken by {n} subscriber(s)\n",
        a.count, a.trial
    ))
}

pub(super) fn cmd_ps(a: PsArgs) -> anyhow::Result<()> {
    a.bus.validate()?;
    for (flag, v) in [("--timeout", a.timeout), ("--window", a.window)] {
        if !(v > 0.0 && v.is_finite()) {
            anyhow::bail!("{flag} {v}: give a positive number of seconds");
        }
    }
    let session = open_session(&a.bus)?;
    let live = status(
        &session,
        std::time::Duration::from_secs_f64(a.timeout),
        std::time::Duration::from_secs_f64(a.window),
    )?;
    if a.json {
        out(&(serde_json::to_string(&live)? + "\n"))
    } else {
        out(&handful_bus::presence::table(&live))
    }
}

pub(super) fn cmd_estimator(a: EstimatorArgs) -> anyhow::Result<()> {
    a.bus.validate()?;
    anyhow::ensure!(a.every >= 1, "--every {}: give 1 or more", a.every);
    let methods = handful_estimator::live::parse_methods(&a.methods)
        .map_err(|e| anyhow::anyhow!("--methods {}: {e}", a.methods))?;
    let req = handful_estimator::serve::ServeRequest {
        model: a.model,
        robot: a.bus.robot.clone(),
        more_robots: a.more_robots,
        methods,
        every: a.every,
        queue: a.queue,
        extra_delay: std::time::Duration::from_micros(a.extra_delay_us),
        busy_poll: std::time::Duration::from_micros(a.busy_poll),
    };
    let (stop, reload) = handful_bus::signals::stop_and_reload_flags()?;
    let _bus = join(&a.bus, "estimator")?;
    let report = handful_estimator::serve::serve(
        &req,
        &stop,
        &reload,
        &mut |m| tracing::info!(model = %m.version, "estimating"),
    )?;
    if a.json {
        out(&(serde_json::to_string(&report)? + "\n"))
    } else {
        out(&format!(
            "{}: {} hand states, {} frames and {} decisions estimated, {} dropped, {} reloads; latency p50 {} us, p99 {} us\n",
            report.model,
            report.hand_states,
            report.estimated_frames,
            report.decisions,
            report.dropped,
            report.reloads,
            report.latency_p50_us.map_or("-".into(), |v| format!("{v:.0}")),
            report.latency_p99_us.map_or("-".into(), |v| format!("{v:.0}")),
        ))
    }
}
