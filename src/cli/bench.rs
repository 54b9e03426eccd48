//! Benchmarks, each beside its reference.

use super::*;

#[derive(Subcommand)]
pub(super) enum BenchCommand {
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
    /// Every pick protocol and goal (OPO n = 1 to 4 per object kind; APT
    /// N = 10 with K = 2 and 3, PTA, on balls), every policy beside the
    /// `lift` baseline on the same fresh piles: a report with plots.
    Pick(BenchPickArgs),
}

#[derive(Args)]
pub(super) struct BenchPickArgs {
    /// Object kinds, comma-separated.
    #[arg(long, value_delimiter = ',', value_parser = super::object_kind, default_value = "ball,cube")]
    objects: Vec<ObjectKind>,
    /// Protocols, comma-separated (opo, apt, pta).
    #[arg(long, value_delimiter = ',', value_parser = protocol, default_value = "opo,apt,pta")]
    protocols: Vec<handful_pick::Protocol>,
    /// Trials per case, each on a fresh pile.
    #[arg(long, default_value_t = 200)]
    trials: u64,
    /// Each case runs on the piles of this seed plus its own offset (keep
    /// it apart from the seeds the models and first passes came from).
    #[arg(long, default_value_t = 1000)]
    seed: u64,
    /// The directory holding a model per object kind (ball/, cube/), each
    /// with its first-pass.json.
    #[arg(long, default_value = "models")]
    models: PathBuf,
    /// Where the report, its JSON and the plots go (written again after
    /// every case).
    #[arg(long, default_value = "reports/pick")]
    out: PathBuf,
    /// Keep the cases already in --out's report (run with the same
    /// trials, seed, models and tables) and run only the others.
    #[arg(long)]
    resume: bool,
    /// Worker threads (default: every core).
    #[arg(long)]
    jobs: Option<usize>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub(super) struct BenchBusArgs {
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
pub(super) struct BenchBusPeerArgs {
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
pub(super) struct BenchViewArgs {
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
pub(super) struct BenchLiveEchoArgs {
    /// Service name prefix (`<service>/ping`, `/pong`, `/wake`).
    #[arg(long)]
    service: String,
    /// Poll this many us after the last ping before sleeping.
    #[arg(long, default_value_t = 0)]
    busy_poll: u64,
}

#[derive(Args)]
pub(super) struct BenchLiveArgs {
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
pub(super) struct BenchLoadArgs {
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
pub(super) struct BenchThroughputArgs {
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
pub(super) struct BenchEstimatorArgs {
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
pub(super) struct BenchTrialLogArgs {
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

pub(super) fn cmd_bench(command: BenchCommand) -> anyhow::Result<()> {
    match command {
        BenchCommand::TrialLog(a) => print(&bench_trial_log(a.trials, a.repeats)?, a.json),
        BenchCommand::Bus(a) => {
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
        BenchCommand::BusPeer(a) => {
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
        BenchCommand::View(a) => {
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
        BenchCommand::Live(a) => {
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
        BenchCommand::LiveEcho(a) => {
            handful_bench::round_trip::echo(
                &a.service,
                std::time::Duration::from_secs(30),
                std::time::Duration::from_micros(a.busy_poll),
                &mut || eprintln!("echoing"),
            )?;
            Ok(())
        }
        BenchCommand::Load(a) => {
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
        BenchCommand::Throughput(a) => {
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
        BenchCommand::Estimator(a) => {
            let req = handful_bench::estimator::EstimatorBenchRequest {
                model: a.model,
                data: a.data,
                epochs: a.epochs,
                python: a.python,
                frames: a.frames,
            };
            print(&handful_bench::estimator::bench_estimator(&req)?, a.json)
        }
        BenchCommand::Pick(a) => {
            let req = handful_bench::pick::PickBenchRequest {
                objects: a.objects,
                protocols: a.protocols,
                trials: a.trials,
                seed: a.seed,
                models: a.models,
                out: a.out,
                jobs: a
                    .jobs
                    .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())),
                resume: a.resume,
            };
            let bar = indicatif::ProgressBar::new(0);
            if a.json {
                bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
            }
            bar.set_style(
                indicatif::ProgressStyle::with_template("{msg} {bar:40} {pos}/{len} {elapsed}")
                    .expect("a valid template"),
            );
            let report = handful_bench::pick::bench_pick(&req, &|case, done, total| {
                bar.set_message(case.to_string());
                bar.set_length(total);
                bar.set_position(done);
            })?;
            bar.finish_and_clear();
            print(&report, a.json)
        }
    }
}

fn protocol(s: &str) -> Result<handful_pick::Protocol, String> {
    s.parse()
}
