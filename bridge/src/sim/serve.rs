//! `handful bridge sim` on the bus: the simulator's trials published on
//! this host's iceoryx2 services, the bridge's trial history answered on
//! Zenoh (for a recorder or bridge that restarts), operators' labels
//! noted, optionally the arm served over RTDE as a UR controller would and
//! the hand read through virtual Barrett pucks, optionally the
//! goal-seeking grasp ([`crate::sim::goal`]).

use std::cell::RefCell;
use std::rc::Rc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;

use handful_bus::ipc::{Delivery, IpcNode, IpcSink, LINGER};
use handful_bus::trials::{self, Noting, TrialBook};
use handful_core::sink::{Decides, MessageSink, NullSink, Tee};
use handful_core::topic::RobotName;

use handful_core::hand::FingerDrive;

use crate::barrett::hand::{PuckCommand, PuckReadings, Scales};
use crate::barrett::tcp::PuckServer;
use crate::sim::cell::{HandOrder, SimCell};
use crate::sim::goal::GoalPolicy;
use crate::sim::live::{run_live_with, LiveReport, LiveRequest, Paced, Rate};
use crate::sim::SensorProfile;
use crate::ur::script_port::ScriptPort;

#[derive(Clone, Debug)]
pub struct SimBridgeRequest {
    pub live: LiveRequest,
    /// Serve the simulated arm over RTDE on this address (the process
    /// then stays up after its trials until stopped).
    pub rtde_listen: Option<String>,
    /// Read the simulated hand through virtual Barrett pucks.
    pub barrett_pucks: bool,
    /// Serve URScript on this address (the controller's secondary
    /// interface) and the hand's virtual pucks on `pucks_listen`: the cell
    /// then runs no trials of its own and moves only as commanded
    /// ([`crate::sim::cell`]).
    pub script_listen: Option<String>,
    pub pucks_listen: Option<String>,
    /// Go on after the last trial the bus knows of this robot (its
    /// `first_trial` is then asked, not taken from `live`).
    pub resume: bool,
    /// How long to ask the bus for the trial history when resuming.
    pub resume_ask: Duration,
}

/// The goal-seeking grasp: the policy and who decides for it.
pub struct GoalSeeking<'a> {
    pub policy: GoalPolicy,
    /// Sees every message the bridge sends, and decides.
    pub decider: &'a mut dyn Decides,
}

/// Runs the bridge of `robot` until its trials are done (then, serving
/// RTDE, until `stop`) or `stop` is set. `session` is the process's Zenoh
/// session; `on_ready` is called once its ports exist.
pub fn run_sim_bridge(
    req: &SimBridgeRequest,
    robot: &RobotName,
    session: &zenoh::Session,
    stop: &AtomicBool,
    goal: Option<GoalSeeking<'_>>,
    on_ready: &mut dyn FnMut(),
) -> anyhow::Result<LiveReport> {
    let mut live = req.live.clone();
    // What the bus already knows of this robot's trials (a recorder still
    // running from an earlier bridge answers for them), asked before this
    // bridge answers too: its own empty book would end the asking before
    // a slower answer came.
    let known = trials::ask(
        session,
        robot,
        if req.resume {
            req.resume_ask
        } else {
            Duration::ZERO
        },
    )?;
    if req.resume {
        live.first_trial = known.keys().next_back().map_or(0, |last| last + 1);
        tracing::info!(
            known = known.len(),
            first_trial = live.first_trial,
            "resuming"
        );
    } else if let (Some(first), Some(last)) = (known.keys().next(), known.keys().next_back()) {
        anyhow::bail!(
            "robot {robot}'s bus already holds trials {first} to {last} (a recorder still running answers for them): \
             these trial ids would be used again and the recorder would file the new trials over them. \
             Run with --resume to go on after them, or use another --robot"
        );
    }
    // The trials this bridge runs, for whoever restarts after a crash (a
    // recorder asks for the labels it missed).
    let book = TrialBook::default();
    let _trials = book.serve(session, robot, "bridge")?;
    // Operators' labels too, given while no recorder may run.
    let labels_done = Arc::new(AtomicBool::new(false));
    let labels = trials::watch_labels(book.clone(), robot.clone(), labels_done.clone());
    let node = IpcNode::new(robot, "bridge-sim")?;
    let mut sink = IpcSink::new(&node, Delivery::Reliable)?;
    let controller = match &req.rtde_listen {
        Some(addr) => {
            let model = super::trial::Simulator::new(req.live.config.clone()).controller_model();
            let vc = crate::ur::server::VirtualController::bind(addr, model)
                .with_context(|| format!("--rtde-listen {addr}"))?;
            tracing::info!(addr = %vc.local_addr(), "virtual UR controller serving RTDE");
            Some(vc)
        }
        None => None,
    };
    let mut to_controller: Box<dyn MessageSink> = match &controller {
        Some(vc) => Box::new(crate::ur::server::ControllerSink(vc)),
        None => Box::new(NullSink),
    };
    let mut noting = Noting { book: &book };
    let mut to_book = Tee {
        a: &mut *to_controller,
        b: &mut noting,
    };
    let mut both = Tee {
        a: &mut sink,
        b: &mut to_book,
    };
    if let Some(pucks) = &req.pucks_listen {
        let script = req.script_listen.as_deref().context(
            "--pucks-listen needs --script-listen (and --rtde-listen): a commanded cell needs its arm's interfaces too",
        )?;
        let Some(vc) = &controller else {
            anyhow::bail!(
                "--pucks-listen needs --rtde-listen: the commander reads the arm back over RTDE"
            );
        };
        let report = run_commanded(&live, pucks, script, vc, &mut both, stop, on_ready)?;
        std::thread::sleep(LINGER);
        labels_done.store(true, Ordering::Relaxed);
        let _ = labels.join();
        return Ok(report);
    }
    let mut relay = None;
    let both: &mut dyn MessageSink = if req.barrett_pucks {
        let r = crate::barrett::relay::PuckRelay::start(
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
    tracing::info!(robot = %robot, "bridge sim publishing");
    on_ready();
    let mut on_trial = |trial: u64, label: u32| tracing::info!(trial, label, "trial done");
    let report = match goal {
        None => run_live_with(&live, both, stop, &mut on_trial, None)?,
        Some(GoalSeeking {
            mut policy,
            decider,
        }) => {
            // Seen by the sinks and asked by the policy in turn.
            let decider = Rc::new(RefCell::new(decider));
            let mut watching = decider.clone();
            let mut tee = Tee {
                a: both,
                b: &mut watching,
            };
            let goal = policy.goal;
            let mut next = |trial: u64, attempt: u32| -> Option<f64> {
                let count = decider.borrow().decided(trial);
                tracing::info!(trial, attempt, count, goal, "decision");
                policy.next(attempt, count)
            };
            let report = run_live_with(&live, &mut tee, stop, &mut on_trial, Some(&mut next))?;
            if let Some(e) = decider.borrow().failure() {
                anyhow::bail!("the goal-seeking grasp's estimator: {e}");
            }
            report
        }
    };
    if let Some(vc) = &controller {
        // A controller stays on after the trials: clients keep reading
        // the arm where it stopped.
        tracing::info!(addr = %vc.local_addr(), "trials done; serving RTDE until stopped");
        while !stop.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(50));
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
    std::thread::sleep(LINGER);
    labels_done.store(true, Ordering::Relaxed);
    let _ = labels.join();
    if let Some(e) = &sink.first_error {
        anyhow::bail!(
            "{} messages could not be published; the first: {e}",
            sink.errors
        );
    }
    Ok(report)
}

/// Passes hand states on to the virtual pucks (what they report next).
struct PuckFeed<'a>(&'a crate::barrett::hand::VirtualPucks);

impl MessageSink for PuckFeed<'_> {
    fn hand_state(&mut self, h: &handful_core::msg::HandState) {
        let (s, d) = (Scales::default(), FingerDrive::default());
        self.0.update(PuckReadings::of(h, &d, &s));
    }
}

/// What a puck's command asks of the simulated hand, if it moves it (CMD
/// CLOSE and OPEN, M); other sets (a TARE) are the pucks' own.
pub fn hand_order_of(c: &PuckCommand, scales: &Scales, drive: &FingerDrive) -> Option<HandOrder> {
    use crate::barrett::props::cmd;
    use crate::barrett::puck::{F1, SPREAD};
    let finger = (F1..F1 + 3)
        .contains(&c.puck)
        .then(|| (c.puck - F1) as usize);
    match (c.property, finger) {
        ("CMD", Some(f)) if c.value == cmd::CLOSE as i64 => Some(HandOrder::Close(f)),
        ("CMD", Some(f)) if c.value == cmd::OPEN as i64 => Some(HandOrder::Open(f)),
        ("M", Some(f)) => Some(HandOrder::Inner(
            f,
            c.value as f64 / scales.motor_counts_per_rad / drive.inner_ratio,
        )),
        ("M", None) if c.puck == SPREAD => Some(HandOrder::Spread(
            c.value as f64 / scales.spread_counts_per_rad,
        )),
        _ => None,
    }
}

/// The commanded cell: its arm over RTDE (already serving, in `sink`) and
/// the script port, its hand through virtual pucks on a socket, the
/// physics at real time until `stop`.
fn run_commanded(
    live: &LiveRequest,
    pucks_addr: &str,
    script_addr: &str,
    controller: &crate::ur::server::VirtualController,
    sink: &mut dyn MessageSink,
    stop: &AtomicBool,
    on_ready: &mut dyn FnMut(),
) -> anyhow::Result<LiveReport> {
    if live.rate != Rate::Realtime {
        anyhow::bail!("--rate max: a commanded cell runs at real time (its commander waits on the arm and hand as on real ones)");
    }
    let profile = SensorProfile::by_name(&live.profile)?;
    let config = live.config.with_pile(live.objects, live.count);
    let epoch_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    let mut cell = SimCell::new(config, profile, live.seed, epoch_ns)?;
    let (scales, drive) = (Scales::default(), FingerDrive::default());
    let first = PuckReadings::of(&handful_core::msg::HandState::default(), &drive, &scales);
    let pucks = PuckServer::bind(pucks_addr, first, scales, drive)
        .with_context(|| format!("--pucks-listen {pucks_addr}"))?;
    let script =
        ScriptPort::bind(script_addr).with_context(|| format!("--script-listen {script_addr}"))?;
    tracing::info!(
        pucks = %pucks.local_addr(),
        script = %script.local_addr(),
        "commanded cell: the arm takes URScript, the hand its pucks' commands"
    );
    let started = std::time::Instant::now();
    let mut feed = PuckFeed(&pucks.pucks);
    let mut out = Tee {
        a: sink,
        b: &mut feed,
    };
    let mut paced = Paced::new(&mut out, Rate::Realtime, stop);
    on_ready();
    while !stop.load(Ordering::Relaxed) {
        for p in script.take() {
            cell.run_program(p);
        }
        for c in pucks.pucks.take_commands() {
            if let Some(order) = hand_order_of(&c, &scales, &drive) {
                if let Err(e) = cell.hand_order(order) {
                    tracing::warn!("hand command not taken: {e}");
                }
            }
        }
        cell.step(&mut paced);
        use crate::ur::outputs::constants::{SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP};
        controller.set_safety_mode(if cell.protective_stop() {
            SAFETY_PROTECTIVE_STOP
        } else {
            SAFETY_NORMAL
        });
    }
    Ok(LiveReport {
        messages: paced.sent(),
        sim_seconds: cell.time(),
        wall_seconds: started.elapsed().as_secs_f64(),
        ..LiveReport::default()
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::SimConfig;
    use handful_bus::BusArgs;
    use handful_core::msg::{ObjectKind, TrialEvent, TrialPhase};

    /// Says `count` for every trial once its `closed` phase was seen.
    struct Always {
        count: u32,
        closed: Vec<u64>,
        broken: Option<String>,
    }

    impl MessageSink for Always {
        fn trial_event(&mut self, m: &TrialEvent) {
            if m.phase == TrialPhase::Closed {
                self.closed.push(m.trial_id);
            }
        }
    }

    impl Decides for Always {
        fn decided(&self, trial_id: u64) -> Option<u32> {
            self.closed.contains(&trial_id).then_some(self.count)
        }
        fn failure(&self) -> Option<String> {
            self.broken.clone()
        }
    }

    fn request(trials: u64) -> SimBridgeRequest {
        SimBridgeRequest {
            live: LiveRequest {
                objects: ObjectKind::Ball,
                count: 30,
                trials: Some(trials),
                first_trial: 0,
                seed: 5,
                rate: Rate::Max,
                profile: "ideal".into(),
                config: SimConfig::default(),
            },
            rtde_listen: None,
            barrett_pucks: false,
            script_listen: None,
            pucks_listen: None,
            resume: false,
            resume_ask: Duration::from_millis(200),
        }
    }

    fn session() -> zenoh::Session {
        let args = BusArgs {
            no_multicast_scouting: true,
            ..BusArgs::default()
        };
        handful_bus::net::open_session(&args).expect("a Zenoh session")
    }

    fn robot(tag: &str) -> RobotName {
        format!("simbridge-{tag}-{}", std::process::id())
            .parse()
            .expect("valid")
    }

    #[test]
    fn a_goal_never_met_regrasps_as_often_as_allowed_then_lifts() {
        let mut decider = Always {
            count: 4,
            closed: Vec::new(),
            broken: None,
        };
        let stop = AtomicBool::new(false);
        let mut ready = 0;
        let report = run_sim_bridge(
            &request(2),
            &robot("goal"),
            &session(),
            &stop,
            Some(GoalSeeking {
                policy: GoalPolicy::new(1, 0.01, 2).unwrap(),
                decider: &mut decider,
            }),
            &mut || ready += 1,
        )
        .expect("the bridge runs");
        assert_eq!(ready, 1);
        assert_eq!(report.trials, 2);
        assert_eq!(report.regrasps, [2, 2]);
        // Three grasps of each trial were decided on.
        assert_eq!(decider.closed, [0, 0, 0, 1, 1, 1]);
    }

    #[test]
    fn without_a_goal_each_trial_is_one_grasp_and_a_failed_decider_is_an_error() {
        let stop = AtomicBool::new(false);
        let report = run_sim_bridge(
            &request(1),
            &robot("plain"),
            &session(),
            &stop,
            None,
            &mut || {},
        )
        .expect("the bridge runs");
        assert_eq!((report.trials, report.regrasps.as_slice()), (1, &[0][..]));
        let mut broken = Always {
            count: 1,
            closed: Vec::new(),
            broken: Some("no model".into()),
        };
        let err = run_sim_bridge(
            &request(1),
            &robot("broken"),
            &session(),
            &stop,
            Some(GoalSeeking {
                policy: GoalPolicy::new(1, 0.01, 2).unwrap(),
                decider: &mut broken,
            }),
            &mut || {},
        )
        .expect_err("a decider that failed fails the run");
        assert!(err.to_string().contains("no model"), "{err}");
    }

    #[test]
    fn a_bad_rtde_address_is_named() {
        let mut req = request(1);
        req.rtde_listen = Some("not-an-address".into());
        let stop = AtomicBool::new(false);
        let err = run_sim_bridge(&req, &robot("rtde"), &session(), &stop, None, &mut || {})
            .expect_err("refused");
        assert!(
            format!("{err:#}").contains("--rtde-listen not-an-address"),
            "{err:#}"
        );
    }
}
