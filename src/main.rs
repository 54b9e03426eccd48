//! The `handful` command line: parses and dispatches, nothing more. Every
//! behaviour lives in a library crate, with its tests.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{ArgGroup, Args, Parser, Subcommand};

use handful_bench::trial_log::bench_trial_log;
use handful_bridge::sim::config::DEFAULT_PILE_COUNT;
use handful_bridge::sim::live::{rates, run_live, LiveRequest, Rate};
use handful_bridge::sim::report::{self as sim_report, TrialRequest};
use handful_bridge::sim::sweep::{run_sweep, SweepRequest};
use handful_bridge::sim::{PileSnapshot, SimConfig};
use handful_bus::gateway::run_gateway;
use handful_bus::ipc::{Delivery, IpcNode, IpcSink};
use handful_bus::logging::LogArgs;
use handful_bus::net::open_session;
use handful_bus::presence::{join, status};
use handful_bus::signals::stop_flag;
use handful_bus::tools::{echo, hz, label, EchoFormat};
use handful_bus::BusArgs;
use handful_collect::{collect, select_pre_grasps, CollectRequest, Grid, Shard};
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
use handful_recorder::live::{record, RecordRequest, SplitFiles};
use handful_recorder::recover::recover;
use handful_recorder::{Compression, SessionInfo, TrialLogWriter};
use handful_viewer::plot::plot_trial;
use handful_viewer::{view_files, view_live, PaintOptions, ViewRequest};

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
    Demo(DemoArgs),
    /// Ask the hand and arm models: forward and inverse kinematics,
    /// grasp-volume points, tactile cell poses.
    #[command(subcommand)]
    Model(ModelCommand),
    /// Print (or write) the JSON Schema of every message, or of one topic's.
    Schema(SchemaArgs),
    /// The embedded grasping simulator.
    #[command(subcommand)]
    Sim(SimCommand),
    /// Summarise trial logs: channels, message counts, duration, trials
    /// with labels, label histogram, problems found.
    Inspect(InspectArgs),
    /// Rewrite a truncated or unindexed trial log (a recorder killed
    /// mid-write) into a complete one with every readable message.
    Recover(RecoverArgs),
    /// Run the paper's data collection with the simulator in-process on all
    /// cores, into rolling MCAP trial logs and a manifest.json.
    Collect(CollectArgs),
    /// Sources of hand and arm data, publishing on the bus.
    #[command(subcommand)]
    Bridge(BridgeCommand),
    /// Write the bus (this host's, for one robot) into an MCAP trial log;
    /// a clean finish on SIGINT or SIGTERM.
    Record(RecordArgs),
    /// Bridge this host's iceoryx2 topics and Zenoh, both ways, with loop
    /// prevention (one per host and robot).
    Gateway(GatewayArgs),
    /// Start the processes a launch file lists, and this host's gateway;
    /// forward their logs; stop them all on Ctrl-C; report one that dies.
    Up(UpArgs),
    /// Print one topic's messages on this host's bus, as ros2 topic echo.
    Echo(EchoArgs),
    /// Measure one topic's rate on this host's bus, as ros2 topic hz.
    Hz(HzArgs),
    /// Publish an operator's label for a trial (how many objects stayed);
    /// the recorder attaches it to that trial, late labels included.
    Label(LabelArgs),
    /// List the live handful processes the bus reaches (host, role, pid).
    Ps(PsArgs),
    /// The live estimator: estimate/count for this host's hand states,
    /// and each trial's decision at its `closed` phase (SIGHUP reloads
    /// the model).
    Estimator(EstimatorArgs),
    /// Replays recordings through a model on the live estimator's code
    /// path: copies with the new estimates, and the evaluate tables.
    Reestimate(ReestimateArgs),
    /// Train every estimator of a model (force, volume, the paper's
    /// ensemble, ours) on labelled trial logs; --from fine-tunes a model.
    Train(TrainArgs),
    /// Score a model's methods on labelled trial logs: the paper's tables,
    /// confusion matrices, a Markdown report.
    Evaluate(EvaluateArgs),
    /// Write labelled trials as CSV (one row per trial: split, label, the
    /// paper's 106 inputs, the wrist, the closing phase) for other tools.
    Export(ExportArgs),
    /// Write a Rerun recording (.rrd, no window): live from this host's
    /// bus until Ctrl-C or --trials, or offline from trial logs (--from).
    View(ViewArgs),
    /// Move or tare a real Barrett hand over CAN, e.g. between collected
    /// trials.
    Hand(HandCommandArgs),
    /// Pictures (PNG) of recorded data.
    #[command(subcommand)]
    Plot(PlotCommand),
    /// Benchmarks, each beside its reference in the same run.
    #[command(subcommand)]
    Bench(BenchCommand),
}

#[derive(Args)]
struct DemoArgs {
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
    #[arg(long, default_value = "ideal")]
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

#[derive(Args)]
struct ViewArgs {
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
    /// Pressure at the top of the tactile colour scale, N/cm^2.
    #[arg(long, default_value_t = 2.0)]
    pressure_full_scale: f64,
    /// Go on from a viewer that stopped (live): an existing --out is left
    /// as it is and the next part written beside it (session.2.rrd, ...).
    #[arg(long, conflicts_with = "from")]
    resume: bool,
    /// Print the report as JSON at the end.
    #[arg(long)]
    json: bool,
}

#[derive(Subcommand)]
enum PlotCommand {
    /// One trial of a trial log: its tactile pads at the decision and after
    /// the lift, its joints, and each method's estimate against the label.
    Trial(PlotTrialArgs),
}

#[derive(Args)]
struct PlotTrialArgs {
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
struct ExportArgs {
    /// Object kind of the trials: ball, cube or foam-cube.
    #[arg(long)]
    objects: ObjectKind,
    /// Trial logs (.mcap files, or directories of them).
    #[arg(long, num_args = 1.., required = true)]
    data: Vec<PathBuf>,
    /// The CSV file to write.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Subcommand)]
enum BridgeCommand {
    /// The embedded simulator as a live source: trials round the quick
    /// grid, each on a fresh pile; HandState, ArmState, TrialEvent and
    /// SceneState on the bus.
    Sim(BridgeSimArgs),
    /// A UR controller over RTDE (protocol 2) as the arm-state source:
    /// ArmState on the bus; reconnects when the link drops.
    Ur(BridgeUrArgs),
    /// A Barrett BH8-282 on a SocketCAN interface (puck protocol): its
    /// joints, strain gauges and full tactile as HandState at --hz.
    Barrett(BridgeBarrettArgs),
}

#[derive(Args)]
struct HandCommandArgs {
    #[command(subcommand)]
    command: HandAction,
    /// The SocketCAN interface, up at 1 Mbit/s.
    #[arg(long, value_name = "IFACE", default_value = "can0", global = true)]
    can: String,
}

#[derive(Subcommand)]
enum HandAction {
    /// Close fingers until they stall.
    Close {
        /// Which fingers: 1, 2, 3 (comma-separated).
        #[arg(long, default_value = "1,2,3")]
        only: String,
    },
    /// Open fingers fully.
    Open {
        /// Which fingers: 1, 2, 3 (comma-separated).
        #[arg(long, default_value = "1,2,3")]
        only: String,
    },
    /// Move to a pre-grasp: spread and inner-link angles, degrees.
    Preshape {
        #[arg(long, allow_hyphen_values = true)]
        spread: f64,
        /// Inner-link angles of F1,F2,F3, degrees.
        #[arg(long, value_parser = fingers3, allow_hyphen_values = true)]
        fingers: [f64; 3],
    },
    /// Zero the tactile pads at their present load (hand open, touching
    /// nothing).
    Tare,
}

#[derive(Args)]
struct BridgeBarrettArgs {
    #[command(flatten)]
    bus: BusArgs,
    /// The SocketCAN interface, up at 1 Mbit/s.
    #[arg(long, value_name = "IFACE")]
    can: String,
    /// Readings per second.
    #[arg(long, default_value_t = 250.0)]
    hz: f64,
    /// Strain-gauge counts per N m and at zero torque (the hand's
    /// calibration).
    #[arg(long, default_value_t = 2000.0)]
    strain_counts_per_nm: f64,
    #[arg(long, default_value_t = 2048.0, allow_hyphen_values = true)]
    strain_offset: f64,
    /// Print the report as JSON at the end.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct BridgeUrArgs {
    #[command(flatten)]
    bus: BusArgs,
    /// The controller's address.
    #[arg(long)]
    host: String,
    #[arg(long, default_value_t = handful_bridge::ur::rtde::DEFAULT_PORT)]
    port: u16,
    /// Output rate asked of the controller, Hz (e-Series: up to 500).
    #[arg(long, default_value_t = 500.0)]
    hz: f64,
    /// Print the report as JSON at the end.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct BridgeSimArgs {
    #[command(flatten)]
    bus: BusArgs,
    #[command(flatten)]
    sim: PileArgs,
    /// Trials to run, counted by trial id: a bridge started with --resume
    /// goes on until this many have run in all (default: until stopped).
    #[arg(long)]
    trials: Option<u64>,
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// realtime paces simulated time to wall time; max runs as fast as the
    /// subscribers keep up (back-pressure, no loss).
    #[arg(long, value_enum, default_value_t = Rate::Realtime)]
    rate: Rate,
    /// Hand state rate, Hz (divides the 250 Hz physics step).
    #[arg(long, default_value_t = 250.0)]
    hand_hz: f64,
    /// Arm state rate, Hz (a multiple of 250).
    #[arg(long, default_value_t = 500.0)]
    arm_hz: f64,
    /// Sensor profile: ideal or bh8-real.
    #[arg(long, default_value = "ideal")]
    profile: String,
    /// Grasp this many objects: at each closed phase the decision estimate
    /// (of --model) decides to lift or to re-grasp (shallower when it
    /// expects more, deeper when fewer) before lifting.
    #[arg(long, requires = "model")]
    goal: Option<u32>,
    /// The model whose decision estimate the goal-seeking grasp uses.
    #[arg(long)]
    model: Option<PathBuf>,
    /// The method deciding (see `handful estimator --methods`).
    #[arg(long, default_value = "closing")]
    goal_method: String,
    /// Depth change per re-grasp, m.
    #[arg(long, default_value_t = 0.02)]
    regrasp_step: f64,
    /// Re-grasps at most per trial before lifting anyway.
    #[arg(long, default_value_t = 3)]
    max_regrasps: u32,
    /// Also serve the simulated arm over RTDE, as a UR controller would
    /// (e.g. 127.0.0.1:30004); the process then stays up after its trials
    /// until stopped.
    #[arg(long, value_name = "ADDR")]
    rtde_listen: Option<String>,
    /// Read the simulated hand through virtual Barrett pucks on an
    /// in-process CAN bus, as `bridge barrett` reads a real one: HandState
    /// carries encoder counts, 12-bit cells and strain counts.
    #[arg(long)]
    barrett_pucks: bool,
    /// Go on from a bridge of this robot that stopped (killed, restarted
    /// by `handful up`): ask the bus which trials were run and start after
    /// the last (a trial it was cut in stays unfinished: aborted).
    #[arg(long)]
    resume: bool,
}

#[derive(Args)]
struct RecordArgs {
    #[command(flatten)]
    bus: BusArgs,
    /// The trial log to write (a directory with --split per-trial).
    #[arg(long)]
    out: PathBuf,
    #[arg(long, value_enum, default_value_t = SplitFiles::None)]
    split: SplitFiles,
    /// Topics to record (default: all), e.g. hand/state arm/state.
    #[arg(long, num_args = 1.., value_parser = topic_path)]
    topics: Vec<Topic>,
    /// Further robots on this host to record into the same file, each on
    /// its own channels, comma-separated (--robot is the session's).
    #[arg(long, value_delimiter = ',')]
    more_robots: Vec<RobotName>,
    #[arg(long, default_value = "zstd")]
    compression: Compression,
    /// Go on from a recorder that stopped (killed, restarted by `handful
    /// up`): an existing file is left as it is and the next part written
    /// beside it (trials.2.mcap, ...), with the records of trials that
    /// ended in between, from the bus's history.
    #[arg(long)]
    resume: bool,
    /// The sensor profile to note in the session header.
    #[arg(long, default_value = "unknown")]
    profile: String,
    /// Print the report as JSON at the end.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct UpArgs {
    /// The launch file (TOML: [[process]] name, args, wait).
    file: PathBuf,
    /// Bus flags for every process (--listen goes to the gateway only).
    #[command(flatten)]
    bus: BusArgs,
}

#[derive(Args)]
struct EchoArgs {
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
struct HzArgs {
    #[command(flatten)]
    bus: BusArgs,
    /// The topic, e.g. hand/state.
    #[arg(value_parser = topic_path)]
    topic: Topic,
    /// Seconds per report.
    #[arg(long, default_value_t = 1.0)]
    window: f64,
    /// Stop after this many reports.
    #[arg(long)]
    windows: Option<u64>,
    /// One JSON object per report.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct LabelArgs {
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
struct PsArgs {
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
struct EstimatorArgs {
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
    #[arg(long, default_value_t = 4096)]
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

#[derive(Args)]
struct ReestimateArgs {
    /// A trained model directory.
    #[arg(long)]
    model: PathBuf,
    /// Trial logs to replay.
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// Where the copies (and the report) go.
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value = handful_estimator::live::DEFAULT_METHODS)]
    methods: String,
    /// Also write report.md and report.json into --out.
    #[arg(long)]
    report: bool,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct GatewayArgs {
    #[command(flatten)]
    bus: BusArgs,
    /// Print the per-topic counts as JSON at the end.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct TrainArgs {
    /// Object kind the model is for: ball, cube or foam-cube.
    #[arg(long)]
    objects: ObjectKind,
    /// Trial logs (.mcap files, or directories of them).
    #[arg(long, num_args = 1.., required = true)]
    data: Vec<PathBuf>,
    /// The model directory to write (must not hold a model yet).
    #[arg(long)]
    out: PathBuf,
    /// Epochs of each classifier (the paper: 3000).
    #[arg(long, default_value_t = 3000)]
    epochs: usize,
    /// Epochs of each autoencoder (default: --epochs).
    #[arg(long)]
    autoencoder_epochs: Option<usize>,
    /// Keep each network's weights from the epoch that scored best on the
    /// validation split (classifiers: the RMSE of their class; regressor,
    /// autoencoders: MSE), not the last epoch's (the paper's).
    #[arg(long)]
    keep_best: bool,
    /// Fine-tune this model (transfer learning; split 40/10/50).
    #[arg(long)]
    from: Option<PathBuf>,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[arg(long, default_value_t = 500)]
    batch: usize,
    /// Ball diameter or cube edge for the volume bound, m (default: the
    /// kind's nominal size).
    #[arg(long)]
    object_size: Option<f64>,
    /// Print the test split's evaluation as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct EvaluateArgs {
    /// The model directory.
    #[arg(long)]
    model: PathBuf,
    /// Trial logs (.mcap files, or directories of them).
    #[arg(long, num_args = 1.., required = true)]
    data: Vec<PathBuf>,
    /// Which trials: all, or one split of the model's own split.
    #[arg(long, default_value = "all")]
    split: EvalSplit,
    /// Write report.md and confusion matrices (PNG) here.
    #[arg(long)]
    report: Option<PathBuf>,
    /// Score trials from piles the model trained or validated on (refused
    /// otherwise: such a score is not held out).
    #[arg(long)]
    allow_overlap: bool,
    /// Print exactly one JSON object.
    #[arg(long)]
    json: bool,
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Trial-log write (against the raw mcap crate), read and dataset speed.
    TrialLog(BenchTrialLogArgs),
    /// HandState latency on one host (beside raw iceoryx2) and through two
    /// gateways (beside raw Zenoh), the far reader polling then sleeping,
    /// in the same run.
    Bus(BenchBusArgs),
    /// One end of `bench bus --namespaces`'s raw Zenoh reference (started
    /// by it in a namespace): puts, or receives and prints the latencies.
    #[command(hide = true)]
    BusPeer(BenchBusPeerArgs),
    /// HandState at a fixed rate through both gateways into a recorder
    /// process, counted in its file; then the ceiling at full speed.
    Throughput(BenchThroughputArgs),
    /// HandState published -> CountEstimate received through a live
    /// estimator process, on one host and across two; the re-estimation
    /// rate over recordings.
    Live(BenchLiveArgs),
    /// The far side of `bench live`'s raw iceoryx2 reference (started by
    /// it): answers pings until told to stop.
    #[command(hide = true)]
    LiveEcho(BenchLiveEchoArgs),
    /// Many robots (synthetic sources here, at a fixed rate) into one
    /// recorder and one estimator process: loss counted in the file,
    /// estimate latency, memory and CPU.
    Load(BenchLoadArgs),
    /// The viewer: MCAP -> .rrd conversion beside a plain decode, .rrd
    /// size per trial, and a live viewer's backlog on a realtime bridge.
    View(BenchViewArgs),
    /// Training time per epoch in candle beside PyTorch on the same data,
    /// and a model's per-frame inference latency.
    Estimator(BenchEstimatorArgs),
}

#[derive(Args)]
struct BenchBusArgs {
    /// Messages per path.
    #[arg(long, default_value_t = 5000)]
    messages: usize,
    /// Publish rate, Hz.
    #[arg(long, default_value_t = 1000.0)]
    rate: f64,
    /// Make the two hosts two network namespaces joined by a veth pair,
    /// with real gateway processes in them (needs root and iproute2),
    /// instead of two Zenoh sessions of this process on loopback.
    #[arg(long)]
    namespaces: bool,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct BenchBusPeerArgs {
    /// `send` listens on the endpoint and puts; `receive` connects.
    #[arg(value_parser = ["send", "receive"])]
    role: String,
    #[arg(long)]
    endpoint: String,
    #[arg(long)]
    key: String,
    #[arg(long)]
    messages: usize,
    #[arg(long)]
    rate: f64,
    #[arg(long, value_enum)]
    reading: handful_bench::bus::Reading,
}

#[derive(Args)]
struct BenchViewArgs {
    /// Trials recorded (fast sim) for the conversion.
    #[arg(long, default_value_t = 10)]
    trials: u64,
    /// Seconds of the live part.
    #[arg(long, default_value_t = 60.0)]
    live_seconds: f64,
    /// Scratch directory for the files.
    #[arg(long, default_value = "target/bench-view")]
    dir: PathBuf,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct BenchLiveEchoArgs {
    /// Service name prefix (`<service>/ping`, `/pong`, `/wake`).
    #[arg(long)]
    service: String,
    /// Poll this many us after the last ping before sleeping.
    #[arg(long, default_value_t = 0)]
    busy_poll: u64,
}

#[derive(Args)]
struct BenchLiveArgs {
    /// A trained model directory.
    #[arg(long, default_value = "models/ball")]
    model: PathBuf,
    #[arg(long, default_value = "ensemble")]
    methods: String,
    /// Hand states timed per path.
    #[arg(long, default_value_t = 2000)]
    frames: usize,
    /// Publish rate, Hz.
    #[arg(long, default_value_t = 250.0)]
    rate: f64,
    /// Recordings to time re-estimation on.
    #[arg(long, num_args = 1..)]
    recordings: Vec<PathBuf>,
    /// Scratch directory for the re-estimated copies (removed after).
    #[arg(long, default_value = "runs/bench-live")]
    out: PathBuf,
    /// The polling paths' window (the estimator's --busy-poll), us:
    /// longer than the frame period keeps them polling while frames come.
    #[arg(long, default_value_t = 10_000, value_name = "US")]
    busy_poll: u64,
    /// Make the two hosts two network namespaces joined by a veth pair
    /// (needs root and iproute2) instead of loopback.
    #[arg(long)]
    namespaces: bool,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct BenchLoadArgs {
    /// A trained model directory.
    #[arg(long, default_value = "models/ball")]
    model: PathBuf,
    #[arg(long, default_value = "ensemble")]
    methods: String,
    /// Robots (one synthetic source each).
    #[arg(long, default_value_t = 10)]
    robots: usize,
    /// Hand states (each after an arm state) per second per robot.
    #[arg(long, default_value_t = 1000.0)]
    hz: f64,
    #[arg(long, default_value_t = 60.0)]
    seconds: f64,
    /// The estimator's --every.
    #[arg(long, default_value_t = 1)]
    every: u64,
    /// The estimator's --queue (frames waiting before the oldest is
    /// dropped).
    #[arg(long, default_value_t = 4096)]
    queue: usize,
    /// One trial's events (start ... end, labelled) per this many seconds.
    #[arg(long, default_value_t = 2.0)]
    trial_seconds: f64,
    /// Where the recording goes.
    #[arg(long, default_value = "runs/bench-load")]
    out: PathBuf,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct BenchThroughputArgs {
    /// Publish rate, Hz.
    #[arg(long, default_value_t = 10_000.0)]
    rate: f64,
    /// How long to publish at that rate, seconds.
    #[arg(long, default_value_t = 60.0)]
    seconds: f64,
    /// How long the full-speed (ceiling) run lasts; 0 skips it.
    #[arg(long, default_value_t = 10.0)]
    ceiling_seconds: f64,
    /// Where the recorder's files go.
    #[arg(long, default_value = "runs/bench-throughput")]
    out: PathBuf,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct BenchEstimatorArgs {
    /// A trained model directory (for inference latency).
    #[arg(long)]
    model: PathBuf,
    /// Trial logs to train and infer on.
    #[arg(long, num_args = 1.., required = true)]
    data: Vec<PathBuf>,
    /// Training epochs timed in each framework.
    #[arg(long, default_value_t = 10)]
    epochs: usize,
    /// A Python with torch and safetensors, for the PyTorch reference.
    #[arg(long)]
    python: Option<String>,
    /// Frames timed one at a time.
    #[arg(long, default_value_t = 2000)]
    frames: usize,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct BenchTrialLogArgs {
    /// Simulated trials whose messages are written and read.
    #[arg(long, default_value_t = 20)]
    trials: usize,
    /// Timings are the best of this many runs.
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

fn grid(s: &str) -> Result<Grid, String> {
    s.parse()
}

fn shard(s: &str) -> Result<Shard, String> {
    s.parse()
}

#[derive(Args)]
struct CollectArgs {
    #[command(flatten)]
    sim: PileArgs,
    /// Output directory (created; an existing run there is resumed).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// paper (7,260 pre-grasps, docs/datasets.md) or quick (9).
    #[arg(long, value_parser = grid, default_value = "paper")]
    grid: Grid,
    /// Trials of each pre-grasp, each in another pile [default: the
    /// paper's, 10 for balls, 6 for cubes and foam cubes].
    #[arg(long)]
    repeats: Option<u32>,
    /// Trials grasping in each pile (1: a fresh pile per trial).
    #[arg(long, default_value_t = handful_collect::DEFAULT_TRIALS_PER_PILE)]
    trials_per_pile: u32,
    /// Sensor profile: ideal or bh8-real.
    #[arg(long, default_value = "ideal")]
    profile: String,
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Worker threads (default: every core).
    #[arg(long)]
    jobs: Option<usize>,
    /// This machine's part of the work, I/N.
    #[arg(long, value_parser = shard, default_value = "1/1")]
    shard: Shard,
    /// Trials per file before the next file starts.
    #[arg(long, default_value_t = 500)]
    per_file: usize,
    /// Chunk compression: zstd, lz4 or none.
    #[arg(long, default_value = "zstd")]
    compression: Compression,
    /// The paper's second pass: collect on the K pre-grasps of the
    /// collection in --from that most often held something.
    #[arg(long, value_name = "K", requires = "from")]
    select: Option<usize>,
    /// The earlier collection --select chooses from.
    #[arg(long, value_name = "DIR", requires = "select")]
    from: Option<PathBuf>,
    /// Print the manifest as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct RecoverArgs {
    /// The damaged trial log.
    input: PathBuf,
    /// Where to write the recovered one.
    output: PathBuf,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct InspectArgs {
    /// MCAP trial logs.
    #[arg(required = true)]
    files: Vec<PathBuf>,
    /// Print JSON (a list, one report per file).
    #[arg(long)]
    json: bool,
}

#[derive(Subcommand)]
enum SimCommand {
    /// Run one trial of the paper's protocol on a freshly dropped (or
    /// saved) pile and print its outcome, with where objects pressed on
    /// the hand before the lift.
    Trial(SimTrialArgs),
    /// Drop and settle a pile and save it for reuse with --pile.
    Pile(SimPileArgs),
    /// Run a grid of pre-grasps on fresh piles: label histogram, objects
    /// falling out during the lift, wrist weighing, trials per second.
    Sweep(SimSweepArgs),
    /// Print the default simulator configuration (JSON), to edit and pass
    /// back with --sim-config.
    Config,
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

#[derive(Args)]
struct SimSweepArgs {
    #[command(flatten)]
    sim: PileArgs,
    /// Fresh piles; every pre-grasp of the grid runs on each.
    #[arg(long, default_value_t = 4)]
    piles: u64,
    #[arg(long, default_value_t = 100)]
    seed: u64,
    /// Worker threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Sensor profile: ideal or bh8-real.
    #[arg(long, default_value = "ideal")]
    profile: String,
    /// Print JSON.
    #[arg(long)]
    json: bool,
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

#[derive(Args)]
struct SimTrialArgs {
    #[command(flatten)]
    sim: PileArgs,
    /// Seed of the pile and the sensor noise.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Spread angle, degrees.
    #[arg(long, default_value_t = 40.0, allow_hyphen_values = true)]
    spread: f64,
    /// Inner-link pre-shape of F1,F2,F3, degrees.
    #[arg(long, value_parser = fingers3, default_value = "60,60,60", allow_hyphen_values = true)]
    fingers: [f64; 3],
    /// Hand axis offset from the bin centre, x,y in m.
    #[arg(long, value_parser = offset2, default_value = "0,0", allow_hyphen_values = true)]
    offset: [f64; 2],
    /// Hand rotation about the vertical, degrees.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    yaw: f64,
    /// How far the hand's lowest point goes below the pile top, m (default:
    /// as deep as the floor allows).
    #[arg(long, allow_hyphen_values = true)]
    depth: Option<f64>,
    /// Sensor profile: ideal or bh8-real.
    #[arg(long, default_value = "ideal")]
    profile: String,
    /// A pile saved by `handful sim pile` (overrides --objects, --count).
    #[arg(long, value_name = "FILE")]
    pile: Option<PathBuf>,
    /// Record the trial's messages to this MCAP trial log.
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<PathBuf>,
    /// Chunk compression of the trial log: zstd, lz4 or none.
    #[arg(long, default_value = "zstd", requires = "record")]
    compression: Compression,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

fn offset2(s: &str) -> Result<[f64; 2], String> {
    parse_list(s, "the hand offset x,y")
}

#[derive(Args)]
struct SimPileArgs {
    #[command(flatten)]
    sim: PileArgs,
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Where to write the settled pile (JSON).
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
}

#[allow(clippy::large_enum_variant)]
#[derive(Subcommand)]
enum ModelCommand {
    /// Barrett BH8-282 forward kinematics: M/D/P points and the 96 tactile
    /// cells in the hand frame for one 7-joint reading.
    Hand(HandArgs),
    /// UR5e forward kinematics (--q) or inverse kinematics (--pose).
    Arm(ArmArgs),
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

#[derive(Args)]
struct HandArgs {
    /// spread,f1_inner,f1_outer,f2_inner,f2_outer,f3_inner,f3_outer.
    #[arg(long, value_parser = joints7, allow_hyphen_values = true)]
    joints: [f64; 7],
    /// Joints are in degrees (default radians).
    #[arg(long)]
    deg: bool,
    /// List all 96 cells in the text output.
    #[arg(long)]
    cells: bool,
    /// A hand model JSON file overriding the BH8-282 defaults.
    #[arg(long, value_name = "FILE")]
    model: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
#[command(group(ArgGroup::new("target").required(true).args(["q", "pose"])))]
struct ArmArgs {
    /// Joint angles q1..q6 for forward kinematics.
    #[arg(long, value_parser = joints6, allow_hyphen_values = true)]
    q: Option<[f64; 6]>,
    /// TCP pose x,y,z,rx,ry,rz (m, rotation vector in rad) for inverse
    /// kinematics.
    #[arg(long, value_parser = pose6, allow_hyphen_values = true)]
    pose: Option<UrPose>,
    /// Seed q1..q6 for picking the nearest inverse solution.
    #[arg(long, value_parser = joints6, allow_hyphen_values = true, conflicts_with = "q")]
    seed: Option<[f64; 6]>,
    /// Joint angles (--q, --seed) are in degrees (default radians).
    #[arg(long)]
    deg: bool,
    /// The hand frame on the flange, x,y,z,rx,ry,rz.
    #[arg(long, value_parser = pose6, allow_hyphen_values = true)]
    mount: Option<UrPose>,
    /// The controller's TCP on the flange, x,y,z,rx,ry,rz.
    #[arg(long, value_parser = pose6, allow_hyphen_values = true)]
    tcp: Option<UrPose>,
    /// An arm model JSON file overriding the UR5e defaults.
    #[arg(long, value_name = "FILE")]
    model: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct SchemaArgs {
    /// Only this topic's message.
    #[arg(long, value_enum)]
    topic: Option<Topic>,
    /// Write one <name>.schema.json per message into DIR instead.
    #[arg(long, value_name = "DIR", conflicts_with = "topic")]
    out: Option<PathBuf>,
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

/// The goal-seeking grasp's estimator, shared with its policy.
struct SharedDecider<'a>(&'a std::cell::RefCell<handful_estimator::live::Decider>);

impl handful_core::sink::MessageSink for SharedDecider<'_> {
    fn hand_state(&mut self, m: &handful_core::msg::HandState) {
        self.0.borrow_mut().hand_state(m);
    }
    fn arm_state(&mut self, m: &handful_core::msg::ArmState) {
        self.0.borrow_mut().arm_state(m);
    }
    fn trial_event(&mut self, m: &handful_core::msg::TrialEvent) {
        self.0.borrow_mut().trial_event(m);
    }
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
        Command::Model(ModelCommand::Hand(a)) => {
            let model = match &a.model {
                Some(p) => load_json::<HandModel>(p, "hand model")?,
                None => HandModel::default(),
            };
            let joints = unit(a.deg).to_rad(a.joints);
            print(&report::hand_report(&model, joints, a.cells)?, a.json)
        }
        Command::Model(ModelCommand::Arm(a)) => {
            let mut model = match &a.model {
                Some(p) => load_json::<ArmModel>(p, "arm model")?,
                None => ArmModel::default(),
            };
            model.mount = a.mount.unwrap_or(model.mount);
            model.tcp = a.tcp.unwrap_or(model.tcp);
            let u = unit(a.deg);
            match (a.q, a.pose) {
                (Some(q), _) => print(&report::arm_fk_report(&model, u.to_rad(q)), a.json),
                (None, Some(pose)) => {
                    let seed = u.to_rad(a.seed.unwrap_or([0.0, -1.57, 1.57, -1.57, -1.57, 0.0]));
                    print(&report::arm_ik_report(&model, pose, seed)?, a.json)
                }
                (None, None) => unreachable!("clap requires --q or --pose"),
            }
        }
        Command::Sim(SimCommand::Trial(a)) => {
            let pile = match &a.pile {
                Some(p) => Some(load_json::<PileSnapshot>(p, "pile")?),
                None => None,
            };
            let req = TrialRequest {
                kind: a.sim.objects,
                count: a.sim.count,
                seed: a.seed,
                spread_deg: a.spread,
                fingers_deg: a.fingers,
                offset: a.offset,
                yaw_deg: a.yaw,
                depth: a.depth,
                profile: a.profile,
                pile,
                config: sim_config(&a.sim.sim_config)?,
            };
            match &a.record {
                Some(path) => {
                    let session = SessionInfo::new("sim".parse()?, &req.profile, Some(req.seed));
                    let robot = session.robot.clone();
                    let mut log = TrialLogWriter::create(path, session, a.compression)?;
                    // The pile is the one its drop seed makes.
                    let drop_seed = req.pile.as_ref().map_or(req.seed, |p| p.seed);
                    log.name_pile(&robot, 0, &format!("seed{drop_seed}"));
                    let report = sim_report::run_trial(&req, &mut log)?;
                    log.finish()?;
                    print(&report, a.json)
                }
                None => print(&sim_report::run_trial(&req, &mut NullSink)?, a.json),
            }
        }
        Command::Sim(SimCommand::Config) => {
            out(&(serde_json::to_string_pretty(&SimConfig::default())? + "\n"))
        }
        Command::Sim(SimCommand::Sweep(a)) => {
            let mut req =
                SweepRequest::default_grid(a.sim.objects, a.sim.count, a.piles, a.seed, a.threads);
            req.profile = a.profile;
            req.config = sim_config(&a.sim.sim_config)?;
            let total = a.piles as usize * req.spreads_deg.len() * req.fingers_deg.len();
            let bar = indicatif::ProgressBar::new(total as u64);
            if a.json {
                bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
            }
            let report = run_sweep(&req, &|done, _| bar.set_position(done as u64))?;
            bar.finish_and_clear();
            print(&report, a.json)
        }
        Command::Sim(SimCommand::Pile(a)) => {
            let config = sim_config(&a.sim.sim_config)?;
            let summary =
                sim_report::save_pile(&config, a.sim.objects, a.sim.count, a.seed, &a.out)?;
            out(&format!("{summary}\n"))
        }
        Command::Recover(a) => print(&recover(&a.input, &a.output)?, a.json),
        Command::Bench(BenchCommand::TrialLog(a)) => {
            print(&bench_trial_log(a.trials, a.repeats)?, a.json)
        }
        Command::Bench(BenchCommand::Bus(a)) => {
            if !(a.rate > 0.0 && a.rate <= 100_000.0) || a.messages == 0 {
                anyhow::bail!("--rate must be in (0, 100000] Hz and --messages at least 1");
            }
            let exe = std::env::current_exe()?;
            let cross = if a.namespaces {
                handful_bench::bus::CrossHost::Namespaces(&exe)
            } else {
                handful_bench::bus::CrossHost::Loopback
            };
            print(
                &handful_bench::bus::bench_bus(a.messages, a.rate, cross)?,
                a.json,
            )
        }
        Command::Bench(BenchCommand::BusPeer(a)) => {
            let send = a.role == "send";
            let ready = if send { "listening" } else { "subscribed" };
            let got = handful_bench::bus::bus_peer(
                send,
                &a.endpoint,
                &a.key,
                a.messages,
                a.rate,
                a.reading,
                &mut || eprintln!("{ready}"),
            )?;
            if let Some(us) = got {
                println!("{}", serde_json::to_string(&us)?);
            }
            Ok(())
        }
        Command::Bench(BenchCommand::View(a)) => {
            anyhow::ensure!(
                a.trials > 0 && a.live_seconds > 0.0 && a.live_seconds.is_finite(),
                "--trials and --live-seconds must be positive"
            );
            let req = handful_bench::viewer::BenchViewRequest {
                exe: std::env::current_exe()?,
                dir: a.dir,
                trials: a.trials,
                live_seconds: a.live_seconds,
            };
            print(&handful_bench::viewer::bench_view(&req)?, a.json)
        }
        Command::Bench(BenchCommand::Live(a)) => {
            let req = handful_bench::live::LiveBenchRequest {
                exe: std::env::current_exe()?,
                model: a.model,
                methods: a.methods,
                frames: a.frames,
                rate_hz: a.rate,
                recordings: a.recordings,
                out: a.out,
                busy_poll_us: a.busy_poll,
                namespaces: a.namespaces,
            };
            print(&handful_bench::live::bench_live(&req)?, a.json)
        }
        Command::Bench(BenchCommand::LiveEcho(a)) => {
            handful_bench::round_trip::echo(
                &a.service,
                std::time::Duration::from_secs(30),
                std::time::Duration::from_micros(a.busy_poll),
                &mut || eprintln!("echoing"),
            )?;
            Ok(())
        }
        Command::Bench(BenchCommand::Load(a)) => {
            let req = handful_bench::load::LoadRequest {
                exe: std::env::current_exe()?,
                model: a.model,
                methods: a.methods,
                robots: a.robots,
                hz: a.hz,
                seconds: a.seconds,
                every: a.every,
                queue: a.queue,
                trial_seconds: a.trial_seconds,
                out: a.out,
            };
            print(&handful_bench::load::bench_load(&req)?, a.json)
        }
        Command::Bench(BenchCommand::Throughput(a)) => {
            anyhow::ensure!(
                a.rate > 0.0 && a.rate.is_finite(),
                "--rate {}: give a positive rate in Hz",
                a.rate
            );
            anyhow::ensure!(
                a.ceiling_seconds >= 0.0 && a.ceiling_seconds.is_finite(),
                "--ceiling-seconds {}: give 0 (skip) or a positive number",
                a.ceiling_seconds
            );
            let exe = std::env::current_exe()?;
            let run = |hz, s| handful_bench::throughput::bench_throughput(&exe, &a.out, hz, s);
            let report = handful_bench::throughput::ThroughputBench {
                at_rate: run(a.rate, a.seconds)?,
                ceiling: if a.ceiling_seconds > 0.0 {
                    Some(run(0.0, a.ceiling_seconds)?)
                } else {
                    None
                },
            };
            print(&report, a.json)
        }
        Command::Bench(BenchCommand::Estimator(a)) => {
            let req = handful_bench::estimator::EstimatorBenchRequest {
                model: a.model,
                data: a.data,
                epochs: a.epochs,
                python: a.python,
                frames: a.frames,
            };
            print(&handful_bench::estimator::bench_estimator(&req)?, a.json)
        }
        Command::Collect(a) => {
            let defaults = CollectRequest::new(a.sim.objects, a.sim.count, a.out);
            let req = CollectRequest {
                grid: a.grid,
                repeats: a.repeats.unwrap_or(defaults.repeats),
                trials_per_pile: a.trials_per_pile,
                profile: a.profile,
                seed: a.seed,
                jobs: a.jobs.unwrap_or(defaults.jobs),
                shard: a.shard,
                per_file: a.per_file,
                compression: a.compression,
                config: sim_config(&a.sim.sim_config)?,
                selected: match (a.select, &a.from) {
                    (Some(k), Some(from)) => Some(select_pre_grasps(from, k)?),
                    _ => None,
                },
                ..defaults
            };
            let bar = indicatif::ProgressBar::new(0);
            if a.json {
                bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
            }
            let manifest = collect(&req, &|done, total| {
                bar.set_length(total as u64);
                bar.set_position(done as u64);
            })?;
            bar.finish_and_clear();
            print(&manifest, a.json)
        }
        Command::Hand(a) => {
            use handful_bridge::barrett::can::{self as bcan, HandCommand};
            let pucks =
                |only: &str| bcan::finger_pucks(only).map_err(|e| anyhow::anyhow!("--only: {e}"));
            let cmd = match a.command {
                HandAction::Close { only } => HandCommand::Close {
                    fingers: pucks(&only)?,
                },
                HandAction::Open { only } => HandCommand::Open {
                    fingers: pucks(&only)?,
                },
                HandAction::Preshape { spread, fingers } => {
                    HandCommand::preshape_deg(spread, fingers)?
                }
                HandAction::Tare => HandCommand::Tare,
            };
            let mut can = bcan::SocketCanBus::open(&a.can)?;
            bcan::command(
                &mut can,
                &cmd,
                &handful_bridge::barrett::hand::Scales::default(),
                &handful_core::hand::FingerDrive::default(),
            )?;
            Ok(())
        }
        Command::Bridge(BridgeCommand::Barrett(a)) => {
            a.bus.validate()?;
            anyhow::ensure!(
                a.hz > 0.0 && a.hz <= 1000.0,
                "--hz {}: give a rate in (0, 1000] Hz",
                a.hz
            );
            anyhow::ensure!(
                a.strain_counts_per_nm.is_finite() && a.strain_counts_per_nm != 0.0,
                "--strain-counts-per-nm must be a non-zero number"
            );
            let can = handful_bridge::barrett::can::SocketCanBus::open(&a.can)?;
            let stop = stop_flag()?;
            let _bus = join(&a.bus, "bridge-barrett")?;
            let node = IpcNode::new(&a.bus.robot, "bridge-barrett")?;
            let mut sink = IpcSink::new(&node, Delivery::Reliable)?;
            let scales = handful_bridge::barrett::hand::Scales {
                strain_counts_per_nm: a.strain_counts_per_nm,
                strain_offset: a.strain_offset,
                ..Default::default()
            };
            let report = handful_bridge::barrett::can::run_barrett(
                can,
                a.hz,
                scales,
                &stop,
                &mut sink,
                &mut || tracing::info!(robot = %a.bus.robot, can = %a.can, "bridge barrett publishing"),
            )?;
            std::thread::sleep(handful_bus::ipc::LINGER);
            if a.json {
                out(&(serde_json::to_string(&report)? + "\n"))
            } else {
                out(&format!(
                    "{} readings, {} skipped\n",
                    report.readings, report.failed
                ))
            }
        }
        Command::Bridge(BridgeCommand::Ur(a)) => {
            a.bus.validate()?;
            let stop = stop_flag()?;
            let _bus = join(&a.bus, "bridge-ur")?;
            let node = IpcNode::new(&a.bus.robot, "bridge-ur")?;
            let mut sink = IpcSink::new(&node, Delivery::Reliable)?;
            let req = handful_bridge::ur::client::UrRequest::new(&a.host, a.port, a.hz);
            let report = handful_bridge::ur::client::run_ur(
                &req,
                &mut sink,
                &stop,
                &mut |c| tracing::info!(robot = %a.bus.robot, controller = c, "bridge ur publishing"),
            )?;
            std::thread::sleep(handful_bus::ipc::LINGER);
            if a.json {
                out(&(serde_json::to_string(&report)? + "\n"))
            } else {
                out(&format!(
                    "{} data packages in {} sessions ({} reconnects), controller {}\n",
                    report.packages,
                    report.sessions,
                    report.reconnects,
                    report.controller_version.as_deref().unwrap_or("unknown")
                ))
            }
        }
        Command::Bridge(BridgeCommand::Sim(a)) => {
            a.bus.validate()?;
            let mut config = sim_config(&a.sim.sim_config)?;
            rates(&mut config, a.hand_hz, a.arm_hz)?;
            let stop = stop_flag()?;
            let bus = join(&a.bus, "bridge-sim")?;
            // The trials this bridge runs, for whoever restarts after a
            // crash (a recorder asks for the labels it missed).
            let book = handful_bus::trials::TrialBook::default();
            let _trials = book.serve(&bus.session, &a.bus.robot, "bridge")?;
            // Operators' labels too, given while no recorder may run.
            let labels_done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
            let labels = handful_bus::trials::watch_labels(
                book.clone(),
                a.bus.robot.clone(),
                labels_done.clone(),
            );
            let first_trial = if a.resume {
                let known = handful_bus::trials::ask(&bus.session, &a.bus.robot, RESUME_ASK)?;
                let next = known.keys().next_back().map_or(0, |last| last + 1);
                tracing::info!(known = known.len(), first_trial = next, "resuming");
                next
            } else {
                0
            };
            let req = LiveRequest {
                objects: a.sim.objects,
                count: a.sim.count,
                trials: a.trials,
                first_trial,
                seed: a.seed,
                rate: a.rate,
                profile: a.profile,
                config,
            };
            let node = IpcNode::new(&a.bus.robot, "bridge-sim")?;
            let mut sink = IpcSink::new(&node, Delivery::Reliable)?;
            let controller = match &a.rtde_listen {
                Some(addr) => {
                    let vc = handful_bridge::ur::server::VirtualController::bind(addr)
                        .with_context(|| format!("--rtde-listen {addr}"))?;
                    tracing::info!(addr = %vc.local_addr(), "virtual UR controller serving RTDE");
                    Some(vc)
                }
                None => None,
            };
            let mut to_controller: Box<dyn handful_core::sink::MessageSink> = match &controller {
                Some(vc) => Box::new(handful_bridge::ur::server::ControllerSink(vc)),
                None => Box::new(NullSink),
            };
            let mut noting = handful_bus::trials::Noting { book: &book };
            let mut to_book = handful_core::sink::Tee {
                a: &mut *to_controller,
                b: &mut noting,
            };
            let mut both = handful_core::sink::Tee {
                a: &mut sink,
                b: &mut to_book,
            };
            let mut relay = None;
            let both: &mut dyn handful_core::sink::MessageSink = if a.barrett_pucks {
                let r = handful_bridge::barrett::relay::PuckRelay::start(
                    &mut both,
                    Default::default(),
                    Default::default(),
                )
                .context("--barrett-pucks")?;
                tracing::info!("hand read through virtual Barrett pucks");
                relay.insert(r)
            } else {
                &mut both
            };
            tracing::info!(robot = %a.bus.robot, "bridge sim publishing");
            let report = match a.goal {
                None => run_live(&req, both, &stop, &mut |trial, label| {
                    tracing::info!(trial, label, "trial done")
                })?,
                Some(goal) => {
                    anyhow::ensure!(
                        (1..=4).contains(&goal),
                        "--goal {goal}: give 1 to 4 objects"
                    );
                    anyhow::ensure!(
                        a.regrasp_step > 0.0 && a.regrasp_step < 0.2,
                        "--regrasp-step {}: give a depth change in (0, 0.2) m",
                        a.regrasp_step
                    );
                    let methods = handful_estimator::live::parse_methods(&a.goal_method)
                        .map_err(|e| anyhow::anyhow!("--goal-method {}: {e}", a.goal_method))?;
                    anyhow::ensure!(methods.len() == 1, "--goal-method: give one method");
                    let model_dir = a.model.clone().expect("clap requires --model");
                    let model = handful_estimator::serve::load_model(&model_dir)?;
                    anyhow::ensure!(
                        model.card.object_kind == a.sim.objects,
                        "--model {} is for {} objects, the pile is of {}",
                        model_dir.display(),
                        model.card.object_kind.name(),
                        a.sim.objects.name()
                    );
                    let decider = std::cell::RefCell::new(handful_estimator::live::Decider::new(
                        model, methods[0],
                    ));
                    let mut shared = SharedDecider(&decider);
                    let mut tee = handful_core::sink::Tee {
                        a: both,
                        b: &mut shared,
                    };
                    let (step, max) = (a.regrasp_step, a.max_regrasps);
                    let mut offset = 0.0f64;
                    let mut policy = |trial: u64, attempt: u32| -> Option<f64> {
                        if attempt == 0 {
                            offset = 0.0;
                        }
                        let d = decider.borrow();
                        let count = d.decided(trial)?;
                        tracing::info!(trial, attempt, count, goal, "decision");
                        if count == goal || attempt >= max {
                            return None;
                        }
                        // Expecting more than the goal: grasp shallower.
                        offset += if count > goal { -step } else { step };
                        Some(offset)
                    };
                    let report = handful_bridge::sim::live::run_live_with(
                        &req,
                        &mut tee,
                        &stop,
                        &mut |trial, label| tracing::info!(trial, label, "trial done"),
                        Some(&mut policy),
                    )?;
                    if let Some(e) = &decider.borrow().error {
                        anyhow::bail!("the goal-seeking grasp's estimator: {e}");
                    }
                    report
                }
            };
            if let Some(vc) = &controller {
                // A controller stays on after the trials: clients keep
                // reading the arm where it stopped.
                tracing::info!(addr = %vc.local_addr(), "trials done; serving RTDE until stopped");
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    std::thread::sleep(std::time::Duration::from_millis(50));
                }
            }
            if let Some(r) = relay {
                if let Some(e) = &r.first_error {
                    anyhow::bail!(
                        "{} hand readings through the virtual pucks were lost; the first: {e}",
                        r.failed
                    );
                }
            }
            // Let the subscribers take the last messages before we go.
            std::thread::sleep(handful_bus::ipc::LINGER);
            labels_done.store(true, std::sync::atomic::Ordering::Relaxed);
            let _ = labels.join();
            if let Some(e) = &sink.first_error {
                anyhow::bail!(
                    "{} messages could not be published; the first: {e}",
                    sink.errors
                );
            }
            out(&(serde_json::to_string(&report)? + "\n"))
        }
        Command::Record(a) => {
            a.bus.validate()?;
            let req = RecordRequest {
                out: a.out,
                split: a.split,
                robot: a.bus.robot.clone(),
                more_robots: a.more_robots,
                topics: a.topics,
                compression: a.compression,
                sensor_profile: a.profile,
                resume: a.resume,
            };
            let stop = stop_flag()?;
            let bus = join(&a.bus, "recorder")?;
            // Each robot's trial history, answered for all of them (a
            // bridge of any of them that restarts asks for its last trial).
            let robots = req.robots();
            let books: Vec<_> = robots
                .iter()
                .map(|_| handful_bus::trials::TrialBook::default())
                .collect();
            let _trials = robots
                .iter()
                .zip(&books)
                .map(|(r, b)| b.serve(&bus.session, r, "recorder"))
                .collect::<Result<Vec<_>, _>>()?;
            // Only a real resume asks: a first start has missed nothing.
            let resuming = req.resume
                && match req.split {
                    SplitFiles::None => req.out.exists(),
                    SplitFiles::PerTrial => {
                        std::fs::read_dir(&req.out).is_ok_and(|mut d| d.next().is_some())
                    }
                };
            let ask = || {
                handful_bus::trials::ask(&bus.session, &a.bus.robot, RESUME_ASK).unwrap_or_else(
                    |e| {
                        tracing::warn!("asking the bus for the trial history: {e}");
                        Default::default()
                    },
                )
            };
            let report = record(
                &req,
                &handful_recorder::live::Trials {
                    books: &books,
                    ask: resuming.then_some(&ask as &dyn Fn() -> _),
                },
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
        Command::Demo(a) => {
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
                        eprintln!("{line}")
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
                        eprintln!("{line}");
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
        Command::View(a) => {
            a.bus.validate()?;
            anyhow::ensure!(
                a.pressure_full_scale.is_finite() && a.pressure_full_scale > 0.0,
                "--pressure-full-scale must be a positive number of N/cm^2, got {}",
                a.pressure_full_scale
            );
            let req = ViewRequest {
                out: if a.resume {
                    handful_recorder::parts::next_part(&a.out)
                } else {
                    a.out
                },
                robot: a.bus.robot.clone(),
                paint: PaintOptions {
                    pressure_full_scale: a.pressure_full_scale,
                    ..PaintOptions::default()
                },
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
        Command::Plot(PlotCommand::Trial(a)) => {
            let report = plot_trial(&a.file, a.trial, a.robot.as_ref(), &a.out)?;
            if a.json {
                out(&(serde_json::to_string(&report)? + "\n"))
            } else {
                out(&(report.pngs.join("\n") + "\n"))
            }
        }
        Command::Up(a) => {
            a.bus.validate()?;
            let file = handful_bus::launch::LaunchFile::load(&a.file)?;
            let stop = stop_flag()?;
            let exe = std::env::current_exe()?;
            let report =
                handful_bus::launch::run(&exe, &file, &a.bus, &stop, &|line| eprintln!("{line}"))?;
            for (name, n) in &report.restarts {
                tracing::warn!(process = %name, restarts = n, "restarted after it died");
            }
            Ok(())
        }
        Command::Echo(a) => {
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
            )?;
            Ok(())
        }
        Command::Hz(a) => {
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
            )?;
            Ok(())
        }
        Command::Label(a) => {
            a.bus.validate()?;
            let _bus = join(&a.bus, "label")?;
            let n = label(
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
        Command::Ps(a) => {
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
        Command::Estimator(a) => {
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
            let stop = stop_flag()?;
            let reload = handful_bus::signals::reload_flag()?;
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
        Command::Reestimate(a) => {
            let methods = handful_estimator::live::parse_methods(&a.methods)
                .map_err(|e| anyhow::anyhow!("--methods {}: {e}", a.methods))?;
            let model = handful_estimator::serve::load_model(&a.model)?;
            let bar = indicatif::ProgressBar::new(a.inputs.len() as u64);
            if a.json {
                bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
            }
            let report = handful_estimator::reestimate::reestimate(
                &model,
                &a.inputs,
                &a.out,
                &methods,
                &mut |i, _, p| {
                    bar.set_position(i as u64);
                    bar.set_message(p.display().to_string());
                },
            )?;
            bar.finish_and_clear();
            if a.report {
                std::fs::write(a.out.join("report.md"), report.markdown())?;
                std::fs::write(
                    a.out.join("report.json"),
                    serde_json::to_string_pretty(&report)? + "\n",
                )?;
            }
            print(&report, a.json)
        }
        Command::Gateway(a) => {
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
        Command::Train(a) => {
            let mut req = TrainRequest::new(a.objects, a.data, a.out);
            req.epochs = a.epochs;
            req.autoencoder_epochs = a.autoencoder_epochs.unwrap_or(a.epochs);
            req.keep_best = a.keep_best;
            req.from = a.from;
            req.seed = a.seed;
            req.batch = a.batch;
            req.object_size = a.object_size;
            req.command = std::env::args().collect::<Vec<_>>().join(" ");
            let bar = indicatif::ProgressBar::new(0);
            bar.set_style(
                indicatif::ProgressStyle::with_template("{msg:28} {wide_bar} {pos}/{len} {eta}")
                    .expect("template"),
            );
            if a.json {
                bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
            }
            // The ensemble's six parts train two at a time: the bar counts
            // their epochs together; the trees' rounds show in the message.
            let ensemble_epochs = 3 * (req.autoencoder_epochs + req.epochs) as u64;
            let trained = train(&req, &|p| match p {
                Progress::Reading { file, files, path } => {
                    bar.set_length(files as u64);
                    bar.set_position(file as u64);
                    bar.set_message(format!("reading {}", path.display()));
                }
                Progress::Epoch {
                    part, epoch, loss, ..
                } if part.starts_with("closing") => {
                    bar.set_message(format!("{part} round {epoch} {loss:.4}"));
                }
                Progress::Epoch { part, loss, .. } => {
                    if bar.length() != Some(ensemble_epochs) {
                        bar.set_length(ensemble_epochs);
                        bar.set_position(0);
                    }
                    bar.inc(1);
                    bar.set_message(format!("{part} {loss:.4}"));
                }
            })?;
            bar.finish_and_clear();
            let card = &trained.model.card;
            if a.json {
                return out(&(serde_json::to_string(&card.metrics)? + "\n"));
            }
            let mut text = format!(
                "model {} written: {} trials ({} train, {} validation, {} test), {:.0} s\n",
                req.out.display(),
                card.training.trials.train
                    + card.training.trials.validation
                    + card.training.trials.test,
                card.training.trials.train,
                card.training.trials.validation,
                card.training.trials.test,
                card.training.wall_seconds
            );
            if let Some(line) = card.training.best_epochs_line() {
                text += &format!("{line}\n");
            }
            if let Some(ev) = &trained.test {
                text += &format!("\ntest split:\n{}", ev.markdown());
            }
            out(&text)
        }
        Command::Export(a) => {
            use handful_estimator::samples::{load_samples, write_csv};
            let loaded = load_samples(&a.data, a.objects, &mut |_, _, _| {})?;
            let volume = handful_estimator::volume::VolumeBound::new(
                a.objects,
                a.objects.volume_of(a.objects.nominal_size()),
            );
            write_csv(
                &a.out,
                &loaded.samples,
                handful_recorder::dataset::SplitFractions::SIM,
                &volume,
            )?;
            out(&format!(
                "{} trials written to {}\n",
                loaded.samples.len(),
                a.out.display()
            ))
        }
        Command::Evaluate(a) => {
            let (ev, _) = handful_estimator::evaluate::evaluate_model(
                &a.model,
                &a.data,
                a.split,
                a.allow_overlap,
            )?;
            if let Some(dir) = &a.report {
                handful_estimator::evaluate::write_evaluation_report(&a.model, dir, &ev)?;
            }
            if a.json {
                out(&(serde_json::to_string(&ev.to_json())? + "\n"))
            } else {
                out(&ev.markdown())
            }
        }
        Command::Inspect(a) => {
            let mut reports = Vec::new();
            for f in &a.files {
                reports.push(inspect_file(f)?);
            }
            if a.json {
                out(&(serde_json::to_string_pretty(&reports)? + "\n"))
            } else {
                let text: Vec<String> = reports.iter().map(|r| r.to_string()).collect();
                out(&text.join("\n"))
            }
        }
        Command::Schema(a) => {
            if let Some(dir) = a.out {
                for path in write_json_schemas(&dir)
                    .with_context(|| format!("writing schemas to {}", dir.display()))?
                {
                    out(&format!("{}\n", path.display()))?;
                }
                return Ok(());
            }
            let schemas: Vec<_> = match a.topic {
                Some(t) => vec![(MessageInfo::for_topic(t).json_schema)()],
                None => handful_core::msg::messages()
                    .iter()
                    .map(|m| (m.json_schema)())
                    .collect(),
            };
            let text = if schemas.len() == 1 {
                serde_json::to_string_pretty(&schemas[0])?
            } else {
                serde_json::to_string_pretty(&schemas)?
            };
            out(&(text + "\n"))
        }
    }
}

fn main() -> ExitCode {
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
            eprintln!("handful: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
