//! Sources: the simulator, a UR controller and a Barrett hand as
//! bridges; moving a real hand between trials.

use super::*;
use handful_bridge::sim::goal::{
    GoalError, GoalPolicy, DEFAULT_MAX_REGRASPS, DEFAULT_REGRASP_STEP,
};
use handful_bridge::sim::serve::{run_sim_bridge, GoalSeeking, SimBridgeRequest};

#[derive(Subcommand)]
pub(super) enum BridgeCommand {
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
pub(super) struct BridgeBarrettArgs {
    #[command(flatten)]
    bus: BusArgs,
    /// The SocketCAN interface, up at 1 Mbit/s, or HOST:PORT of virtual
    /// pucks (`bridge sim --pucks-listen`).
    #[arg(long, value_name = "IFACE|ADDR")]
    can: String,
    /// Readings per second.
    #[arg(long, default_value_t = 250.0)]
    hz: f64,
    /// Strain-gauge counts per N m and at zero torque (the hand's
    /// calibration).
    #[arg(long, default_value_t = handful_bridge::barrett::hand::DEFAULT_STRAIN_COUNTS_PER_NM)]
    strain_counts_per_nm: f64,
    #[arg(
        long,
        default_value_t = handful_bridge::barrett::hand::DEFAULT_STRAIN_OFFSET,
        allow_hyphen_values = true
    )]
    strain_offset: f64,
    /// Print the report as JSON at the end.
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
pub(super) struct BridgeUrArgs {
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
pub(super) struct BridgeSimArgs {
    #[command(flatten)]
    bus: BusArgs,
    #[command(flatten)]
    sim: PileArgs,
    /// Trials to run, counted by trial id: a bridge started with --resume
    /// goes on until this many have run in all (default: until stopped).
    #[arg(long)]
    trials: Option<u64>,
    #[arg(long, default_value_t = DEFAULT_SEED)]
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
    #[arg(long, default_value = DEFAULT_PROFILE)]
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
    #[arg(long, default_value_t = DEFAULT_REGRASP_STEP)]
    regrasp_step: f64,
    /// Re-grasps at most per trial before lifting anyway.
    #[arg(long, default_value_t = DEFAULT_MAX_REGRASPS)]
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
    /// Run the cell as commanded from outside, as the real arm and hand
    /// are (no trials of its own): serve the hand's virtual Barrett pucks
    /// on this TCP address (CAN frames as SocketCAN's can_frame; `handful
    /// hand --can ADDR` and `bridge barrett --can ADDR` connect to it),
    /// take URScript on --script-listen and serve RTDE on --rtde-listen.
    #[arg(long, value_name = "ADDR", requires_all = ["script_listen", "rtde_listen"], conflicts_with_all = ["goal", "trials", "barrett_pucks", "resume"])]
    pucks_listen: Option<String>,
    /// With --pucks-listen: take URScript programs on this address, as a
    /// UR controller's secondary interface does (port 30002 on a real one).
    #[arg(long, value_name = "ADDR", requires = "pucks_listen")]
    script_listen: Option<String>,
    /// Go on from a bridge of this robot that stopped (killed, restarted
    /// by `handful up`): ask the bus which trials were run and start after
    /// the last (a trial it was cut in stays unfinished: aborted).
    #[arg(long)]
    resume: bool,
}

#[derive(Args)]
pub(super) struct HandCommandArgs {
    #[command(subcommand)]
    command: HandAction,
    /// The SocketCAN interface, up at 1 Mbit/s, or HOST:PORT of virtual
    /// pucks (`bridge sim --pucks-listen`).
    #[arg(long, value_name = "IFACE|ADDR", default_value = "can0", global = true)]
    can: String,
}

#[derive(Subcommand)]
pub(super) enum HandAction {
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

pub(super) fn cmd_bridge(command: BridgeCommand) -> anyhow::Result<()> {
    match command {
        BridgeCommand::Barrett(a) => {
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
            let can = handful_bridge::barrett::tcp::open_bus(&a.can)?;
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
        BridgeCommand::Ur(a) => {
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
        BridgeCommand::Sim(a) => {
            a.bus.validate()?;
            let mut config = sim_config(&a.sim.sim_config)?;
            rates(&mut config, a.hand_hz, a.arm_hz)?;
            let stop = stop_flag()?;
            let bus = join(&a.bus, "bridge-sim")?;
            let req = SimBridgeRequest {
                live: LiveRequest {
                    objects: a.sim.objects,
                    count: a.sim.count,
                    trials: a.trials,
                    first_trial: 0,
                    seed: a.seed,
                    rate: a.rate,
                    profile: a.profile,
                    config,
                },
                rtde_listen: a.rtde_listen,
                barrett_pucks: a.barrett_pucks,
                script_listen: a.script_listen,
                pucks_listen: a.pucks_listen,
                resume: a.resume,
                resume_ask: RESUME_ASK,
            };
            let mut decider = match a.goal {
                None => None,
                Some(goal) => {
                    let policy = GoalPolicy::new(goal, a.regrasp_step, a.max_regrasps).map_err(
                        |e| match e {
                            GoalError::Goal(g) => {
                                anyhow::anyhow!("--goal {g}: give 1 to 4 objects")
                            }
                            GoalError::Step(s) => anyhow::anyhow!(
                                "--regrasp-step {s}: give a depth change in (0, 0.2) m"
                            ),
                        },
                    )?;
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
                    Some((
                        policy,
                        handful_estimator::live::Decider::new(model, methods[0]),
                    ))
                }
            };
            let goal = decider.as_mut().map(|(policy, decider)| GoalSeeking {
                policy: policy.clone(),
                decider,
            });
            let report = run_sim_bridge(&req, &a.bus.robot, &bus.session, &stop, goal, &mut || {})?;
            out(&(serde_json::to_string(&report)? + "\n"))
        }
    }
}

pub(super) fn cmd_hand(a: HandCommandArgs) -> anyhow::Result<()> {
    use handful_bridge::barrett::can::{self as bcan, HandCommand};
    let pucks = |only: &str| bcan::finger_pucks(only).map_err(|e| anyhow::anyhow!("--only: {e}"));
    let cmd = match a.command {
        HandAction::Close { only } => HandCommand::Close {
            fingers: pucks(&only)?,
        },
        HandAction::Open { only } => HandCommand::Open {
            fingers: pucks(&only)?,
        },
        HandAction::Preshape { spread, fingers } => HandCommand::preshape_deg(spread, fingers)?,
        HandAction::Tare => HandCommand::Tare,
    };
    let mut can = handful_bridge::barrett::tcp::open_bus(&a.can)?;
    bcan::command(
        &mut can,
        &cmd,
        &handful_bridge::barrett::hand::Scales::default(),
        &handful_core::hand::FingerDrive::default(),
    )?;
    Ok(())
}
