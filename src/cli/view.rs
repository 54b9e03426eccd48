//! Pictures and recordings for people: the viewer, plots, the demo.

use super::*;

#[derive(Args)]
pub(super) struct ViewArgs {
    #[command(flatten)]
    bus: BusArgs,
    /// The .rrd file to write (never overwritten).
    #[arg(long)]
    out: PathBuf,
    /// Convert these MCAP trial logs instead of viewing the bus.
    #[arg(long, num_args = 1.., value_name = "IN.mcap")]
    from: Vec<PathBuf>,
    /// Stop once this many trials have ended (live).
    #[arg(long, conflicts_with = "from")]
    trials: Option<u64>,
    #[command(flatten)]
    paint: PaintOptions,
    /// Go on from a viewer that stopped (live): an existing --out is left
    /// as it is and the next part written beside it (session.2.rrd, ...).
    #[arg(long, conflicts_with = "from")]
    resume: bool,
    /// Print the report as JSON at the end.
    #[arg(long)]
    json: bool,
}

#[derive(Subcommand)]
pub(super) enum PlotCommand {
    /// One trial of a trial log: its tactile pads at the decision and after
    /// the lift, its joints, and each method's estimate against the label.
    Trial(PlotTrialArgs),
}

#[derive(Args)]
pub(super) struct PlotTrialArgs {
    /// The trial log.
    file: PathBuf,
    /// The trial's id.
    #[arg(long)]
    trial: u64,
    /// The robot, when the file holds several (default: the first with
    /// that trial).
    #[arg(long)]
    robot: Option<RobotName>,
    /// Directory for the PNGs.
    #[arg(long)]
    out: PathBuf,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub(super) struct DemoArgs {
    #[command(flatten)]
    bus: BusArgs,
    /// Object kind in the pile: ball, cube or foam-cube.
    #[arg(long, default_value = "ball")]
    objects: ObjectKind,
    #[arg(long, default_value_t = 10)]
    trials: u64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Sensor profile: ideal or bh8-real.
    #[arg(long, default_value = DEFAULT_PROFILE)]
    profile: String,
    /// Re-grasp before lifting until the decision estimate says K.
    #[arg(long)]
    goal: Option<u32>,
    /// The run directory (default runs/<UTC timestamp>).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Where the shipped models are (default models/ here, else the
    /// repository's).
    #[arg(long)]
    models: Option<PathBuf>,
    /// Print the summary as JSON at the end (the per-trial lines go to
    /// stderr).
    #[arg(long)]
    json: bool,
}

pub(super) fn cmd_view(a: ViewArgs) -> anyhow::Result<()> {
    a.bus.validate()?;
    a.paint.check().map_err(anyhow::Error::msg)?;
    let req = ViewRequest {
        out: if a.resume {
            handful_recorder::parts::next_part(&a.out)
        } else {
            a.out
        },
        robot: a.bus.robot.clone(),
        paint: a.paint,
    };
    let report = if a.from.is_empty() {
        let stop = stop_flag()?;
        let _bus = join(&a.bus, "viewer")?;
        view_live(
            &req,
            a.trials,
            &stop,
            &mut || tracing::info!(out = %req.out.display(), "viewing"),
        )?
    } else {
        view_files(&a.from, &req)?
    };
    if a.json {
        out(&(serde_json::to_string(&report)? + "\n"))
    } else {
        out(&format!(
            "{}: {} hand states, {} arm states, {} events, {} estimates, {} scenes; {} trials ended; {:.1} MB{}\n",
            report.out,
            report.counts.hand_states,
            report.counts.arm_states,
            report.counts.trial_events,
            report.counts.estimates,
            report.counts.scenes,
            report.counts.trials_ended,
            report.rrd_bytes as f64 / 1e6,
            report
                .warnings
                .iter()
                .map(|w| format!("\nwarning: {w}"))
                .collect::<String>()
        ))
    }
}

pub(super) fn cmd_plot(command: PlotCommand) -> anyhow::Result<()> {
    match command {
        PlotCommand::Trial(a) => {
            let report = plot_trial(&a.file, a.trial, a.robot.as_ref(), &a.out)?;
            if a.json {
                out(&(serde_json::to_string(&report)? + "\n"))
            } else {
                out(&(report.pngs.join("\n") + "\n"))
            }
        }
    }
}

pub(super) fn cmd_demo(a: DemoArgs) -> anyhow::Result<()> {
    a.bus.validate()?;
    anyhow::ensure!(a.trials > 0, "--trials must be at least 1");
    anyhow::ensure!(
        ["ideal", "bh8-real"].contains(&a.profile.as_str()),
        "--profile {:?}: choose ideal or bh8-real",
        a.profile
    );
    let models = a.models.unwrap_or_else(|| {
        let here = PathBuf::from("models");
        if here.is_dir() {
            here
        } else {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models")
        }
    });
    let req = handful::demo::DemoRequest {
        exe: std::env::current_exe()?,
        out: a.out,
        objects: a.objects,
        trials: a.trials,
        seed: a.seed,
        profile: a.profile,
        goal: a.goal,
        models,
        bus: a.bus,
    };
    let stop = stop_flag()?;
    let json = a.json;
    let summary = handful::demo::run_demo(
        &req,
        &stop,
        &mut |line| {
            if json {
                err_line(line)
            } else {
                let _ = out(&format!("{line}\n"));
            }
        },
        &|line| {
            // Warnings and errors of the processes, as they come.
            // Zenoh's own warnings (link events at shutdown) stay in
            // processes.log.
            let warn = line.contains("WARN") && !line.contains("zenoh");
            if warn || line.contains("ERROR") || line.contains("[up]") {
                err_line(line);
            }
        },
    )?;
    if json {
        out(&(serde_json::to_string_pretty(&summary)? + "\n"))
    } else {
        out(&format!(
            "\n{}\nfiles in {}/\n",
            summary.table(),
            summary.dir
        ))
    }
}
