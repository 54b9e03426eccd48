//! The `handful` command line: the arguments of every command and where
//! each is dispatched; the behaviour is in the library crates.

use anyhow::Context;
use clap::{ArgGroup, Args, Parser, Subcommand};
use handful_bench::trial_log::bench_trial_log;
use handful_bridge::sim::config::DEFAULT_PILE_COUNT;
use handful_bridge::sim::live::{rates, LiveRequest, Rate};
use handful_bridge::sim::report::{self as sim_report, TrialRequest};
use handful_bridge::sim::sweep::{run_sweep, SweepRequest};
use handful_bridge::sim::{PileSnapshot, SimConfig, DEFAULT_PROFILE, DEFAULT_SEED};
use handful_bus::gateway::run_gateway;
use handful_bus::ipc::{Delivery, IpcNode, IpcSink};
use handful_bus::logging::LogArgs;
use handful_bus::net::open_session;
use handful_bus::presence::{join, status};
use handful_bus::ros2::{mirror_until, RosDomain};
use handful_bus::signals::stop_flag;
use handful_bus::tools::{echo, hz, label, EchoFormat};
use handful_bus::BusArgs;
use handful_collect::{collect, CollectRequest, Grid, PreGraspTable, Shard};
use handful_core::arm::{ArmModel, UrPose};
use handful_core::config::load_json;
use handful_core::hand::HandModel;
use handful_core::msg::{write_json_schemas, MessageInfo, ObjectKind};
use handful_core::report::{self, parse_list, AngleUnit};
use handful_core::sink::NullSink;
use handful_core::topic::{RobotName, Topic};
use handful_estimator::evaluate::EvalSplit;
use handful_estimator::train::{train, Progress, TrainRequest};
use handful_recorder::inspect::inspect_file;
use handful_recorder::live::{record_on_bus, RecordRequest};
use handful_recorder::recover::recover;
use handful_recorder::{Compression, SessionInfo, TrialLogWriter};
use handful_viewer::plot::plot_trial;
use handful_viewer::{view_files, view_live, PaintOptions, ViewRequest};
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

mod bench;
mod bridge;
mod bus;
mod data;
mod model;
mod pick;
mod sim;
mod trials;
mod view;

/// How many objects will a Barrett hand hold after the lift? Sensing,
/// estimation and logging around a simulated or real BH8-282 on a UR5e.
#[derive(Parser)]
#[command(name = "handful", version, propagate_version = true)]
struct Cli {
    #[command(flatten)]
    log: LogArgs,
    #[command(subcommand)]
    command: Command,
}

// Parsed once per run: the size difference between variants costs nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand)]
enum Command {
    /// The whole system on this host: gateway, sim bridge, live estimator,
    /// recorder and viewer as processes; a line per trial, a final table,
    /// and trials.mcap, session.rrd, summary.json, report.md in runs/.
    Demo(view::DemoArgs),
    /// Ask the hand and arm models: forward and inverse kinematics,
    /// grasp-volume points, tactile cell poses.
    #[command(subcommand)]
    Model(model::ModelCommand),
    /// Print (or write) the JSON Schema of every message, or of one topic's.
    Schema(model::SchemaArgs),
    /// The embedded grasping simulator.
    #[command(subcommand)]
    Sim(sim::SimCommand),
    /// Summarise trial logs: channels, message counts, duration, trials
    /// with labels, label histogram, problems found.
    Inspect(data::InspectArgs),
    /// Rewrite a truncated or unindexed trial log (a recorder killed
    /// mid-write) into a complete one with every readable message.
    Recover(data::RecoverArgs),
    /// Run the paper's data collection with the simulator in-process on all
    /// cores, into rolling MCAP trial logs and a manifest.json.
    Collect(data::CollectArgs),
    /// Take a desired number of objects out of the pile: the multi-object
    /// grasping benchmark's protocols (opo, apt, pta) on the embedded
    /// simulator, every policy on the same piles.
    Pick(pick::PickArgs),
    /// Sources of hand and arm data, publishing on the bus.
    #[command(subcommand)]
    Bridge(bridge::BridgeCommand),
    /// Write the bus (this host's, for one robot) into an MCAP trial log;
    /// a clean finish on SIGINT or SIGTERM.
    Record(bus::RecordArgs),
    /// Bridge this host's iceoryx2 topics and Zenoh, both ways, with loop
    /// prevention (one per host and robot).
    Gateway(bus::GatewayArgs),
    /// Mirror this host's hand and arm onto ROS 2 topics over Zenoh, as
    /// rmw_zenoh publishes them (JointState, WrenchStamped, the tactile
    /// image, trial events and estimates): a ROS 2 node on rmw_zenoh sees
    /// them as a node's topics (docs/ros2.md).
    Ros2(bus::Ros2Args),
    /// Start the processes a launch file lists, and this host's gateway;
    /// forward their logs; stop them all on Ctrl-C; report one that dies.
    Up(bus::UpArgs),
    /// Print one topic's messages on this host's bus, as ros2 topic echo.
    Echo(bus::EchoArgs),
    /// Measure one topic's rate on this host's bus, as ros2 topic hz.
    Hz(bus::HzArgs),
    /// Publish an operator's label for a trial (how many objects stayed);
    /// the recorder attaches it to that trial, late labels included.
    Label(bus::LabelArgs),
    /// List the live handful processes the bus reaches (host, role, pid).
    Ps(bus::PsArgs),
    /// The live estimator: estimate/count for this host's hand states,
    /// and each trial's decision at its `closed` phase (SIGHUP reloads
    /// the model).
    Estimator(bus::EstimatorArgs),
    /// Replays recordings through a model on the live estimator's code
    /// path: copies with the new estimates, and the evaluate tables.
    Reestimate(data::ReestimateArgs),
    /// Train every estimator of a model (force, volume, the paper's
    /// ensemble, ours) on labelled trial logs; --from fine-tunes a model.
    Train(data::TrainArgs),
    /// Score a model's methods on labelled trial logs: the paper's tables,
    /// confusion matrices, a Markdown report.
    Evaluate(data::EvaluateArgs),
    /// Write trials for other tools: labelled trials as CSV (one row per
    /// trial: split, label, the paper's 106 inputs, the wrist, the closing
    /// phase), or trial logs as rosbag2 bags for ROS 2.
    Export(data::ExportArgs),
    /// Write a Rerun recording (.rrd, no window): live from this host's
    /// bus until Ctrl-C or --trials, or offline from trial logs (--from).
    View(view::ViewArgs),
    /// Move or tare a real Barrett hand over CAN, e.g. between collected
    /// trials.
    Hand(bridge::HandCommandArgs),
    /// Trials on a real arm and hand (or the simulated commanded cell):
    /// the paper's protocol through URScript, RTDE and the pucks.
    #[command(subcommand)]
    Trials(trials::TrialsCommand),
    /// Pictures (PNG) of recorded data.
    #[command(subcommand)]
    Plot(view::PlotCommand),
    /// Benchmarks, each beside its reference in the same run.
    #[command(subcommand)]
    Bench(bench::BenchCommand),
}

fn grid(s: &str) -> Result<Grid, String> {
    s.parse()
}

fn shard(s: &str) -> Result<Shard, String> {
    s.parse()
}

/// The pile and simulator flags every simulating command shares.
#[derive(Args)]
struct PileArgs {
    /// Object kind in the pile: ball, cube or foam-cube.
    #[arg(long, value_parser = object_kind, default_value = "ball")]
    objects: ObjectKind,
    /// Objects in the pile.
    #[arg(long, default_value_t = DEFAULT_PILE_COUNT)]
    count: usize,
    /// Simulator configuration (JSON, as `handful sim config` prints it;
    /// -c/--config is the Zenoh configuration, on every bus process).
    #[arg(long = "sim-config", value_name = "FILE")]
    sim_config: Option<PathBuf>,
}

fn sim_config(path: &Option<PathBuf>) -> anyhow::Result<SimConfig> {
    let cfg = match path {
        Some(p) => load_json::<SimConfig>(p, "simulator config")?,
        None => SimConfig::default(),
    };
    cfg.validate().with_context(|| {
        format!(
            "simulator config {}",
            path.as_deref()
                .unwrap_or(std::path::Path::new("(default)"))
                .display()
        )
    })?;
    Ok(cfg)
}

/// How long a resuming process waits for anyone to answer with the trial
/// history (a session just opened takes a moment to reach the others).
const RESUME_ASK: std::time::Duration = std::time::Duration::from_secs(5);

fn topic_path(s: &str) -> Result<Topic, String> {
    s.parse()
}

fn object_kind(s: &str) -> Result<ObjectKind, String> {
    s.parse()
}

fn fingers3(s: &str) -> Result<[f64; 3], String> {
    parse_list(s, "the 3 finger pre-shape angles (F1, F2, F3)")
}

fn offset2(s: &str) -> Result<[f64; 2], String> {
    parse_list(s, "the hand offset x,y")
}

fn joints7(s: &str) -> Result<[f64; 7], String> {
    parse_list(
        s,
        "the 7 hand joints (spread, f1_inner, f1_outer, f2_inner, f2_outer, f3_inner, f3_outer)",
    )
}

fn joints6(s: &str) -> Result<[f64; 6], String> {
    parse_list(s, "the 6 arm joints")
}

fn pose6(s: &str) -> Result<UrPose, String> {
    parse_list(
        s,
        "a pose (x, y, z in m, rotation vector rx, ry, rz in rad)",
    )
}

/// Writes to stdout; a closed pipe (`| head`) ends the output quietly.
fn out(text: &str) -> anyhow::Result<()> {
    let mut stdout = std::io::stdout().lock();
    match stdout
        .write_all(text.as_bytes())
        .and_then(|_| stdout.flush())
    {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
        _ => Ok(()),
    }
}

/// A line to stderr for the processes' logs: a closed pipe (`2>&1 | head`)
/// drops it instead of panicking the thread that relays them (which left
/// `up` waiting for it with its processes running).
fn err_line(line: &str) {
    let _ = writeln!(std::io::stderr().lock(), "{line}");
}

fn print<T: serde::Serialize + std::fmt::Display>(value: &T, json: bool) -> anyhow::Result<()> {
    if json {
        out(&(serde_json::to_string_pretty(value)? + "\n"))
    } else {
        out(&value.to_string())
    }
}

fn unit(deg: bool) -> AngleUnit {
    if deg {
        AngleUnit::Deg
    } else {
        AngleUnit::Rad
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Demo(c) => view::cmd_demo(c),
        Command::Model(c) => model::cmd_model(c),
        Command::Schema(c) => model::cmd_schema(c),
        Command::Sim(c) => sim::cmd_sim(c),
        Command::Inspect(c) => data::cmd_inspect(c),
        Command::Recover(c) => data::cmd_recover(c),
        Command::Collect(c) => data::cmd_collect(c),
        Command::Pick(c) => pick::cmd_pick(c),
        Command::Bridge(c) => bridge::cmd_bridge(c),
        Command::Record(c) => bus::cmd_record(c),
        Command::Gateway(c) => bus::cmd_gateway(c),
        Command::Ros2(c) => bus::cmd_ros2(c),
        Command::Up(c) => bus::cmd_up(c),
        Command::Echo(c) => bus::cmd_echo(c),
        Command::Hz(c) => bus::cmd_hz(c),
        Command::Label(c) => bus::cmd_label(c),
        Command::Ps(c) => bus::cmd_ps(c),
        Command::Estimator(c) => bus::cmd_estimator(c),
        Command::Reestimate(c) => data::cmd_reestimate(c),
        Command::Train(c) => data::cmd_train(c),
        Command::Evaluate(c) => data::cmd_evaluate(c),
        Command::Export(c) => data::cmd_export(c),
        Command::View(c) => view::cmd_view(c),
        Command::Hand(c) => bridge::cmd_hand(c),
        Command::Trials(c) => trials::cmd_trials(c),
        Command::Plot(c) => view::cmd_plot(c),
        Command::Bench(c) => bench::cmd_bench(c),
    }
}

/// Parses the command line, sets up logging, runs the command.
pub fn main() -> ExitCode {
    // The estimators' networks are small: candle's matrix products run
    // fastest on one thread each, and training puts independent parts on
    // the cores instead (docs/benchmarks.md). An explicit setting wins.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    let cli = Cli::parse();
    if let Err(e) = cli.log.init() {
        eprintln!("handful: {e:#}");
        return ExitCode::from(2);
    }
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            err_line(&format!("handful: error: {e:#}"));
            ExitCode::FAILURE
        }
    }
}
