//! `handful trials run`: the paper's protocol on a real (or the simulated
//! commanded) arm and hand.

use super::*;
use handful_pick::live::DEFAULT_DECISION_TIMEOUT;
use handful_pick::PolicySettings;
use handful_trials::plan::{dry_run_lines, plan_trial, Bin, Moves, PreGraspDeg};
use handful_trials::run::{BusSide, Goal, LabelMode, RunRequest, Runner, UrArm};
use handful_trials::schedule::{goal_pre_grasp, selected_pre_grasps};

#[derive(Subcommand)]
pub(super) enum TrialsCommand {
    /// Run trials on a UR arm and a Barrett hand through their own
    /// interfaces (URScript and RTDE, the pucks), each labelled and
    /// published on the bus for the recorder.
    Run(TrialsRunArgs),
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum Label {
    /// Ask in the terminal, the weighing shown as the suggestion.
    Prompt,
    /// Wait for `handful label --trial N --count K` from anywhere.
    Bus,
    /// Take the weighing (the wrist's vertical force before and after,
    /// over the object's weight): unattended runs on the simulated cell (a
    /// real UR5e's wrist cannot weigh objects this light).
    Weigh,
}

#[derive(Args)]
#[command(group(ArgGroup::new("which").required(true).multiple(true).args(["select", "pre_grasp", "goal"])))]
pub(super) struct TrialsRunArgs {
    #[command(flatten)]
    bus: BusArgs,
    /// The UR controller's host (RTDE on --rtde-port, URScript on
    /// --script-port). Without it, --dry-run plans from the simulator's
    /// home joints.
    #[arg(long, required_unless_present = "dry_run")]
    arm: Option<String>,
    #[arg(long, default_value_t = handful_bridge::ur::rtde::DEFAULT_PORT)]
    rtde_port: u16,
    #[arg(long, default_value_t = handful_bridge::ur::script_port::SCRIPT_PORT)]
    script_port: u16,
    /// The hand's CAN bus: a SocketCAN interface (can0) or HOST:PORT of
    /// virtual pucks (`bridge sim --pucks-listen`).
    #[arg(long, value_name = "IFACE|ADDR", required_unless_present = "dry_run")]
    hand: Option<String>,
    /// Object kind in the bin: ball, cube or foam-cube.
    #[arg(long, value_parser = object_kind)]
    objects: ObjectKind,
    /// Objects in the bin.
    #[arg(long)]
    count: u32,
    /// The pre-grasps a second pass selected (its manifest.json, from
    /// `handful collect --select K`).
    #[arg(long, value_name = "FILE", conflicts_with = "pre_grasp")]
    select: Option<PathBuf>,
    /// A pre-grasp: spread and F1, F2, F3's inner links, degrees
    /// (repeatable).
    #[arg(long, value_name = "S,A,B,C")]
    pre_grasp: Vec<String>,
    /// Trials of each pre-grasp, in a row.
    #[arg(long, default_value_t = 1)]
    repeats: u32,
    /// The bin: its floor's centre X,Y,Z and inner width and depth W,D, m,
    /// in the arm's base frame (default: the simulator's bin).
    #[arg(long, value_name = "X,Y,Z,W,D", allow_hyphen_values = true)]
    bin: Option<String>,
    /// The bin's wall height, m.
    #[arg(long, default_value_t = handful_bridge::sim::config::BinSpec::default().inner[2])]
    bin_height: f64,
    /// Pick exactly K: the closed hand waits for the live estimator's
    /// decision and grasps again (shallower for too many, elsewhere for too
    /// few) until it says K, as the `regrasp` pick policy does.
    #[arg(long, value_name = "K", requires = "model")]
    goal: Option<u32>,
    /// The model `handful estimator` runs for --goal: without --select or
    /// --pre-grasp every trial starts from the pre-grasp its
    /// first-pass.json gives for K.
    #[arg(long, value_name = "DIR", requires = "goal")]
    model: Option<PathBuf>,
    /// How long the closed hand waits for a decision, s (--goal).
    #[arg(long, default_value_t = DEFAULT_DECISION_TIMEOUT)]
    decision_timeout: f64,
    /// Where each trial's label comes from.
    #[arg(long, value_enum, default_value_t = Label::Prompt)]
    label: Label,
    /// Every speed of the protocol times this (a first run on a real arm:
    /// 0.25).
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// Go on after the last trial the bus knows of this robot.
    #[arg(long)]
    resume: bool,
    /// Print every motion and hand command of every trial, send nothing.
    #[arg(long)]
    dry_run: bool,
    /// Print the report as JSON at the end.
    #[arg(long)]
    json: bool,
}

pub(super) fn cmd_trials(c: TrialsCommand) -> anyhow::Result<()> {
    match c {
        TrialsCommand::Run(a) => run(a),
    }
}

fn run(a: TrialsRunArgs) -> anyhow::Result<()> {
    a.bus.validate()?;
    anyhow::ensure!(a.repeats >= 1, "--repeats {}: give 1 or more", a.repeats);
    anyhow::ensure!(
        a.count >= 1,
        "--count {}: the bin holds no objects",
        a.count
    );
    anyhow::ensure!(
        a.decision_timeout.is_finite() && a.decision_timeout > 0.0,
        "--decision-timeout {}: give a positive number of seconds",
        a.decision_timeout
    );
    let goal = match a.goal {
        Some(want) => {
            anyhow::ensure!(
                (1..=4).contains(&want) && want <= a.count,
                "--goal {want}: give 1 to 4 objects (the estimators count up to 4 or more), no more than --count {}",
                a.count
            );
            Some(Goal {
                want,
                settings: PolicySettings::default(),
                timeout: std::time::Duration::from_secs_f64(a.decision_timeout),
            })
        }
        None => None,
    };
    let pre_grasps = match (&a.select, &goal, &a.model) {
        (Some(path), _, _) => selected_pre_grasps(path)?,
        (None, Some(g), Some(dir)) if a.pre_grasp.is_empty() => {
            let p = goal_pre_grasp(dir, a.objects, g.want, g.settings.min_trials, a.count)?;
            tracing::info!(pre_grasp = %p, goal = g.want, "the model's first pass gives the pre-grasp");
            vec![p]
        }
        _ => a
            .pre_grasp
            .iter()
            .map(|s| PreGraspDeg::parse(s).map_err(|e| anyhow::anyhow!("--{e}")))
            .collect::<anyhow::Result<_>>()?,
    };
    let bin = match &a.bin {
        Some(s) => Bin::parse(s, a.bin_height)?,
        None => Bin {
            height: a.bin_height,
            ..Bin::of_sim(&handful_bridge::sim::config::BinSpec::default())
        },
    };
    let moves = Moves::default().scaled(a.speed)?;
    let (arm_model, hand_model) = (ArmModel::default(), HandModel::default());
    if a.dry_run {
        let from = match &a.arm {
            Some(host) => UrArm::connect(host, a.rtde_port, a.script_port)?
                .state()
                .map(|s| s.q)
                .unwrap_or(SimConfig::default().arm_home),
            None => SimConfig::default().arm_home,
        };
        let mut text = String::new();
        let mut trials = Vec::new();
        let total = pre_grasps.len() as u64 * a.repeats as u64;
        for trial_id in 0..total {
            let pre = pre_grasps[(trial_id / a.repeats as u64) as usize];
            let plan = plan_trial(&arm_model, &hand_model, &bin, &moves, pre, &from)?;
            let decide = goal.as_ref().map(|g| g.describe());
            let lines = dry_run_lines(trial_id, &plan, &moves, decide.as_deref());
            for line in &lines {
                text.push_str(line);
                text.push('\n');
            }
            trials.push(serde_json::json!({"trial_id": trial_id, "plan": plan, "steps": lines}));
        }
        return if a.json {
            out(&(serde_json::to_string(&trials)? + "\n"))
        } else {
            out(&text)
        };
    }
    let (arm_host, hand) = (
        a.arm.clone().expect("clap requires --arm"),
        a.hand.clone().expect("clap requires --hand"),
    );
    let on_bus = join(&a.bus, "trials")?;
    let mut first_trial = 0;
    if a.resume {
        let known = handful_bus::trials::ask(&on_bus.session, &a.bus.robot, RESUME_ASK)?;
        first_trial = known.keys().next_back().map_or(0, |last| last + 1);
        tracing::info!(known = known.len(), first_trial, "resuming");
    }
    let req = RunRequest {
        robot: a.bus.robot.clone(),
        arm_host: arm_host.clone(),
        rtde_port: a.rtde_port,
        script_port: a.script_port,
        objects: a.objects,
        count: a.count,
        bin,
        moves,
        pre_grasps,
        repeats: a.repeats,
        label: match a.label {
            Label::Prompt => LabelMode::Prompt,
            Label::Bus => LabelMode::Bus,
            Label::Weigh => LabelMode::Weigh,
        },
        first_trial,
        hand_timeout: std::time::Duration::from_secs(1),
        goal: goal.clone(),
    };
    let stop = stop_flag()?;
    let arm = UrArm::connect(&arm_host, a.rtde_port, a.script_port)?;
    let mut can = handful_bridge::barrett::tcp::open_bus(&hand)?;
    let book = handful_bus::trials::TrialBook::default();
    let _answering = book.serve(&on_bus.session, &a.bus.robot, "trials")?;
    let mut bus = BusSide::open(&a.bus.robot, book)?;
    if let Some(g) = &goal {
        bus = bus.with_decisions(g)?;
    }
    let (stdin, mut stderr) = (std::io::stdin(), std::io::stderr());
    let mut input = stdin.lock();
    let mut runner = Runner {
        req: &req,
        arm: &arm,
        hand: &mut *can,
        bus: &mut bus,
        stop: &stop,
        prompt_in: &mut input,
        prompt_out: &mut stderr,
    };
    tracing::info!(robot = %req.robot, arm = %arm_host, hand = %hand, "running trials");
    let report = runner.run(&mut |t| {
        tracing::info!(
            trial = t.trial_id,
            label = t.label,
            source = t.source,
            "trial labelled"
        )
    });
    if a.json {
        out(&(serde_json::to_string(&report)? + "\n"))?;
    }
    if let Some(why) = &report.stopped {
        anyhow::bail!("{why} ({} trials completed)", report.trials.len());
    }
    Ok(())
}
