//! `handful pick`: the multi-object grasping benchmark's protocols on the
//! embedded simulator (handful-pick).

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;

use handful_core::msg::ObjectKind;
use handful_estimator::evaluate::METHODS;
use handful_estimator::model::Model;
use handful_pick::live::{run_live, LiveSpec};
use handful_pick::{
    load_stats, pile_for, run_pick, Aim, PickRequest, PolicyName, PolicySettings, Protocol,
    RegraspGate, FIRST_PASS_FILE,
};

use super::{join, object_kind, print, sim_config, stop_flag, Rate};

/// How long a live run asks the bus for the trials it already knows.
const LIVE_ASK: std::time::Duration = std::time::Duration::from_secs(1);

#[derive(Args)]
pub(super) struct PickArgs {
    /// opo (one lift holds exactly --goal), apt (move exactly --goal to
    /// the second bin, --per-round at a time) or pta (empty a bin of
    /// --goal objects).
    #[arg(long, value_parser = protocol)]
    protocol: Protocol,
    #[arg(long)]
    goal: u32,
    /// APT and PTA: objects wanted per round.
    #[arg(long, default_value_t = 2)]
    per_round: u32,
    /// Object kind in the pile: ball, cube or foam-cube.
    #[arg(long, value_parser = object_kind, default_value = "ball")]
    objects: ObjectKind,
    /// Objects in the pile (OPO, APT; PTA's bin holds --goal) [default:
    /// the first pass's piles, as its table says, else 150].
    #[arg(long)]
    count: Option<usize>,
    /// Trials, each on a fresh pile (the same piles for every policy).
    #[arg(long, default_value_t = 100)]
    trials: u64,
    #[arg(long, default_value_t = handful_bridge::sim::DEFAULT_SEED)]
    seed: u64,
    /// A policy to run (repeatable): lift, table, regrasp, release,
    /// closed-loop [default: all].
    #[arg(long = "policy", value_parser = policy)]
    policies: Vec<PolicyName>,
    /// The trained model the estimate-driven policies read.
    #[arg(long, value_name = "DIR")]
    model: Option<PathBuf>,
    /// The first pass the pre-grasps are chosen from: collections'
    /// directories (their trial logs) or their pre-grasp tables
    /// (pre-grasps*.json), summed [default: the model's first-pass.json].
    #[arg(long, value_name = "PATH", num_args = 1..)]
    from: Vec<PathBuf>,
    /// Write the first pass's table (--from's, summed) to FILE: a model's
    /// first-pass.json.
    #[arg(long, value_name = "FILE")]
    save_stats: Option<PathBuf>,
    /// The method whose decision at the `closed` phase the re-grasping
    /// policies act on (a model row: closing, ensemble, ensemble_mean,
    /// force_before, volume, ...).
    #[arg(long, value_parser = method, default_value = "closing")]
    decide_with: &'static str,
    /// The method tracking the count while the hand rises (force_after:
    /// the after-lift force line on each frame).
    #[arg(long, value_parser = method, default_value = "ensemble")]
    track_with: &'static str,
    /// When a decision other than the goal re-grasps: class (always), or
    /// below:P (only when the decision gives the goal a probability below
    /// P; a probabilistic --decide-with).
    #[arg(long, default_value = "class", value_parser = |s: &str| s.parse::<RegraspGate>())]
    regrasp_gate: RegraspGate,
    /// Sensor profile: ideal or bh8-real.
    #[arg(long, default_value = handful_bridge::sim::DEFAULT_PROFILE)]
    profile: String,
    /// Simulator configuration (JSON, as `handful sim config` prints it).
    #[arg(long = "sim-config", value_name = "FILE")]
    sim_config: Option<PathBuf>,
    /// Where each round grasps: centre (the hand axis over the bin centre,
    /// as the collections grasp) or objects (over the centre of the
    /// objects left, as a camera over the bin would give).
    #[arg(long, value_parser = aim, default_value = "centre")]
    aim: Aim,
    /// Write every round as a trial, with its `handful.pick` record, into
    /// DIR/<policy>.mcap (docs/format.md).
    #[arg(long, value_name = "DIR")]
    record: Option<PathBuf>,
    /// Leave Foxglove's 3D scene (its transforms and scene channels) out
    /// of the trial logs.
    #[arg(long, requires = "record")]
    no_foxglove: bool,
    /// Worker threads (default: every core).
    #[arg(long)]
    jobs: Option<usize>,
    /// Run live on the bus instead, one policy: this process is the sim
    /// bridge of the protocol's rounds (each round's pick/round published
    /// with them), and the estimator process (`handful estimator`, with
    /// the --decide-with and --track-with methods and --every 1) decides
    /// (docs/pick.md). No model is loaded here: --model only locates the
    /// first pass.
    #[arg(long, conflicts_with_all = ["record", "jobs", "save_stats"])]
    live: bool,
    #[command(flatten)]
    bus: handful_bus::BusArgs,
    /// Live: realtime paces simulated time to wall time; max runs as fast
    /// as the subscribers and the estimator keep up.
    #[arg(long, value_enum, default_value_t = Rate::Realtime, requires = "live")]
    rate: Rate,
    /// Live: how long the closed hand waits for its decision (and the
    /// rising hand for an estimate), s. A decision late twice in a round
    /// aborts it: the hand opens and rises out empty.
    #[arg(long, default_value_t = handful_pick::live::DEFAULT_DECISION_TIMEOUT, requires = "live")]
    decision_timeout: f64,
    /// Print the report as one JSON object.
    #[arg(long)]
    json: bool,
}

fn protocol(s: &str) -> Result<Protocol, String> {
    s.parse()
}

fn aim(s: &str) -> Result<Aim, String> {
    s.parse()
}

fn policy(s: &str) -> Result<PolicyName, String> {
    s.parse()
}

fn method(s: &str) -> Result<&'static str, String> {
    METHODS
        .iter()
        .find(|m| **m == s)
        .copied()
        .ok_or_else(|| format!("unknown method {s:?} (known: {})", METHODS.join(", ")))
}

pub(super) fn cmd_pick(a: PickArgs) -> anyhow::Result<()> {
    let model = match &a.model {
        Some(dir) if !a.live => Some(
            Model::load(dir, a.objects).with_context(|| format!("--model {}", dir.display()))?,
        ),
        _ => None,
    };
    let from = match (&a.from[..], &a.model) {
        ([], Some(dir)) => vec![dir.join(FIRST_PASS_FILE)],
        ([], None) => {
            anyhow::bail!("give --from (a first pass) or --model (with its first-pass.json)")
        }
        (from, _) => from.to_vec(),
    };
    let shown: Vec<String> = from.iter().map(|p| p.display().to_string()).collect();
    let table =
        load_stats(&from, a.objects).with_context(|| format!("--from {}", shown.join(" ")))?;
    if let Some(out) = &a.save_stats {
        table
            .write(out)
            .with_context(|| format!("--save-stats {}", out.display()))?;
    }
    let (count, warning) = pile_for(&table, a.count);
    if let Some(w) = warning {
        tracing::warn!("--count {count}: {w}");
    }
    let stats = table.pre_grasps;
    let defaults = PickRequest::new(a.protocol, a.goal);
    let req = PickRequest {
        per_round: a.per_round,
        objects: a.objects,
        count,
        trials: a.trials,
        seed: a.seed,
        policies: if a.policies.is_empty() {
            defaults.policies.clone()
        } else {
            let mut p: Vec<PolicyName> = Vec::new();
            for name in &a.policies {
                if !p.contains(name) {
                    p.push(*name);
                }
            }
            p
        },
        settings: PolicySettings {
            decide_with: a.decide_with,
            track_with: a.track_with,
            regrasp_gate: a.regrasp_gate,
            ..PolicySettings::default()
        },
        profile: a.profile,
        config: sim_config(&a.sim_config)?,
        jobs: a.jobs.unwrap_or(defaults.jobs),
        record: a.record,
        foxglove: !a.no_foxglove,
        aim: a.aim,
        ..defaults
    };
    let bar = indicatif::ProgressBar::new(0);
    if a.json {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let progress = |done, total| {
        bar.set_length(total);
        bar.set_position(done);
    };
    let report = if a.live {
        anyhow::ensure!(
            a.decision_timeout > 0.0 && a.decision_timeout.is_finite(),
            "--decision-timeout {}: give a time in seconds above 0",
            a.decision_timeout
        );
        let stop = stop_flag()?;
        let bus = join(&a.bus, "pick")?;
        // Trial ids go on after the last one this robot's bus knows of (a
        // recorder's or a bridge's), so that runs into one recording never
        // share one.
        let known = handful_bus::trials::ask(&bus.session, &a.bus.robot, LIVE_ASK)?;
        let spec = LiveSpec {
            robot: a.bus.robot.clone(),
            rate: a.rate,
            timeout: std::time::Duration::from_secs_f64(a.decision_timeout),
            first_trial: known.keys().next_back().map_or(0, |last| last + 1),
        };
        run_live(
            &req,
            &stats,
            &spec,
            &stop,
            &mut || tracing::info!(robot = %spec.robot, "pick live publishing"),
            &progress,
        )?
    } else {
        run_pick(&req, &stats, model.as_ref(), &progress)?
    };
    bar.finish_and_clear();
    print(&report, a.json)
}
