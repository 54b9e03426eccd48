//! Sources: the simulator, a UR controller and a Barrett hand as
//! bridges; moving a real hand between trials.

use super::*;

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
pub(super) struct HandCommandArgs {
    #[command(subcommand)]
    command: HandAction,
    /// The SocketCAN interface, up at 1 Mbit/s.
    #[arg(long, value_name = "IFACE", default_value = "can0", global = true)]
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

/// The goal-seeking grasp's estimator, shared with its policy.
pub(super) struct SharedDecider<'a>(&'a std::cell::RefCell<handful_estimator::live::Decider>);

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
    let mut can = bcan::SocketCanBus::open(&a.can)?;
    bcan::command(
        &mut can,
        &cmd,
        &handful_bridge::barrett::hand::Scales::default(),
        &handful_core::hand::FingerDrive::default(),
    )?;
    Ok(())
}
