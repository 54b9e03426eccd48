//! A sweep over a grid of pre-grasps on fresh piles: the label histogram,
//! how often objects fall out during the lift, how well the wrist sensor
//! weighs what stays, and how fast trials run. `handful sim sweep` prints
//! it; docs/simulator.md and docs/benchmarks.md quote it.

use std::fmt;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use serde::Serialize;

use handful_core::hand::{JointLimits, RangeTally};
use handful_core::msg::ObjectKind;

use super::config::SimConfig;
use super::trial::{GraspPlan, Simulator, TrialOutcome, TrialStart};
use super::world::{PileSnapshot, SimWorld};
use super::{SensorProfile, SimError};
use handful_core::sink::NullSink;

/// What to sweep.
#[derive(Clone, Debug)]
pub struct SweepRequest {
    pub kind: ObjectKind,
    pub count: usize,
    /// Fresh piles, each seeded from `seed`; every pre-grasp runs on each.
    pub piles: u64,
    pub seed: u64,
    /// Worker threads (trials are independent).
    pub threads: usize,
    /// Spread angles and finger angles of the grid, degrees.
    pub spreads_deg: Vec<f64>,
    pub fingers_deg: Vec<f64>,
    pub profile: String,
    /// Everything else (bin, physics, drive, protocol).
    pub config: SimConfig,
}

impl SweepRequest {
    /// The paper's grid, thinned: spread 0..180 deg in steps of 40, the
    /// three fingers alike from 30 to 90 deg in steps of 15.
    pub fn default_grid(
        kind: ObjectKind,
        count: usize,
        piles: u64,
        seed: u64,
        threads: usize,
    ) -> Self {
        SweepRequest {
            kind,
            count,
            piles,
            seed,
            threads,
            spreads_deg: (0..=4).map(|i| 40.0 * i as f64).collect(),
            fingers_deg: (0..=4).map(|i| 30.0 + 15.0 * i as f64).collect(),
            profile: crate::sim::DEFAULT_PROFILE.into(),
            config: SimConfig::default(),
        }
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct SweepReport {
    pub objects: String,
    pub count: usize,
    pub piles: u64,
    pub pre_grasps: usize,
    pub threads: usize,
    pub trials: usize,
    /// Trials whose plan was refused before simulating (on the default
    /// grid: pre-grasps whose hand would not fit the bin), and the first
    /// one's reason.
    pub refused: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub first_refusal: Option<String>,
    /// Trials that ended with 0, 1, 2, 3 and >= 4 objects held.
    pub histogram: [usize; 5],
    pub held_share: f64,
    /// Trials where fewer objects stayed than touched the hand before the
    /// lift.
    pub fell_out: usize,
    /// Relative error of the wrist's support after the lift against the
    /// held weight, over trials that held something: median and the share
    /// within 10 %.
    pub support_error_median: f64,
    pub support_within_10pct: f64,
    pub trials_per_second: f64,
    pub sim_seconds_per_trial: f64,
    pub real_time_factor: f64,
    pub pile_drop_seconds: f64,
    pub wall_seconds: f64,
    /// Share of the trials' time spent inside rapier's step (the rest: pile
    /// restore, inverse kinematics, sensing, messages).
    pub physics_share: f64,
    /// Where the physics time goes, per phase of the trials
    /// ([`super::trial::PHASE_NAMES`]): its share of the physics time and
    /// the mean time of one of its steps, ms.
    pub phase_share: [f64; 4],
    pub phase_ms_per_step: [f64; 4],
    /// The closed frames' true joint angles (before any sensor profile)
    /// against the hand's ranges: how well the hand kept its stops.
    pub closed_range: RangeTally,
}

/// Runs the sweep; `progress` is told each finished trial.
pub fn run_sweep(
    req: &SweepRequest,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<SweepReport, SimError> {
    let profile = SensorProfile::by_name(&req.profile)?;
    if req.threads == 0
        || req.piles == 0
        || req.spreads_deg.is_empty()
        || req.fingers_deg.is_empty()
    {
        return Err(SimError::BadConfig(format!(
            "a sweep needs at least one pile (--piles {}), thread (--threads {}) and pre-grasp ({} spreads, {} finger angles)",
            req.piles,
            req.threads,
            req.spreads_deg.len(),
            req.fingers_deg.len()
        )));
    }
    let cfg = req.config.with_pile(req.kind, req.count);
    cfg.validate()?;
    SimWorld::check_fits(&cfg.bin, &cfg.pile)?;
    let wall = Instant::now();
    let snaps: Vec<PileSnapshot> = (0..req.piles)
        .map(|i| SimWorld::drop_pile(cfg.bin, cfg.pile, cfg.physics, req.seed + i).map(|(_, s)| s))
        .collect::<Result<_, _>>()?;
    let pile_drop_seconds = wall.elapsed().as_secs_f64() / req.piles as f64;
    let mut grid = Vec::new();
    for &s in &req.spreads_deg {
        for &f in &req.fingers_deg {
            grid.push((s, f));
        }
    }
    let jobs: Vec<(usize, f64, f64)> = (0..snaps.len())
        .flat_map(|p| grid.iter().map(move |&(s, f)| (p, s, f)))
        .collect();
    let sim = Simulator::new(cfg.clone());
    let done = AtomicUsize::new(0);
    let t = Instant::now();
    let results: Vec<Result<TrialOutcome, SimError>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..req.threads)
            .map(|worker| {
                let (sim, snaps, jobs, done, profile, cfg) =
                    (&sim, &snaps, &jobs, &done, &profile, &cfg);
                scope.spawn(move || {
                    jobs.iter()
                        .enumerate()
                        .skip(worker)
                        .step_by(req.threads)
                        .map(|(i, &(p, spread, finger))| {
                            let plan = GraspPlan {
                                spread: spread.to_radians(),
                                fingers: [finger.to_radians(); 3],
                                x: cfg.bin.origin[0],
                                y: cfg.bin.origin[1],
                                yaw: 0.0,
                                depth: None,
                            };
                            let start = TrialStart::new(i as u64, req.seed + i as u64, 0);
                            let out =
                                sim.run_trial(&snaps[p], &plan, profile, start, &mut NullSink);
                            progress(done.fetch_add(1, Ordering::Relaxed) + 1, jobs.len());
                            out
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("sweep worker"))
            .collect()
    });
    let run_wall = t.elapsed().as_secs_f64();
    let ok: Vec<&TrialOutcome> = results.iter().flatten().collect();
    let first_refusal = results
        .iter()
        .find_map(|r| r.as_ref().err().map(|e| e.to_string()));
    let n = ok.len();
    let mut histogram = [0usize; 5];
    let mut errors = Vec::new();
    let mut sim_seconds = 0.0;
    let (mut physics, mut trial_wall) = (0.0, 0.0);
    let mut phases = [(0.0, 0u64); 4];
    let (mut closed_range, limits) = (RangeTally::default(), JointLimits::default());
    for r in &ok {
        closed_range.add(&limits, &r.joints_before_lift);
        for (p, t) in phases.iter_mut().zip(r.phases) {
            p.0 += t.physics_seconds;
            p.1 += t.steps;
        }
        histogram[(r.label as usize).min(4)] += 1;
        sim_seconds += r.sim_seconds;
        physics += r.physics_seconds;
        trial_wall += r.wall_seconds;
        if r.label > 0 {
            errors.push((r.support_after_lift - r.held_weight) / r.held_weight);
        }
    }
    errors.sort_by(f64::total_cmp);
    let nf = n.max(1) as f64;
    Ok(SweepReport {
        objects: req.kind.name().into(),
        count: req.count,
        piles: req.piles,
        pre_grasps: grid.len(),
        threads: req.threads,
        trials: n,
        refused: jobs.len() - n,
        histogram,
        held_share: (n - histogram[0]) as f64 / nf,
        fell_out: ok
            .iter()
            .filter(|r| r.in_contact_before_lift > r.label)
            .count(),
        support_error_median: errors.get(errors.len() / 2).copied().unwrap_or(f64::NAN),
        support_within_10pct: errors.iter().filter(|e| e.abs() <= 0.1).count() as f64
            / errors.len().max(1) as f64,
        trials_per_second: n as f64 / run_wall,
        sim_seconds_per_trial: sim_seconds / nf,
        real_time_factor: sim_seconds / run_wall,
        pile_drop_seconds,
        wall_seconds: wall.elapsed().as_secs_f64(),
        physics_share: physics / trial_wall.max(1e-12),
        phase_share: phases.map(|(t, _)| t / physics.max(1e-12)),
        phase_ms_per_step: phases.map(|(t, n)| 1e3 * t / n.max(1) as f64),
        closed_range,
        first_refusal,
    })
}

impl fmt::Display for SweepReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let pct = |k: usize| 100.0 * k as f64 / self.trials.max(1) as f64;
        writeln!(
            f,
            "sweep: {} trials ({} piles of {} {}s x {} pre-grasps; {} refused before simulating)",
            self.trials, self.piles, self.count, self.objects, self.pre_grasps, self.refused
        )?;
        if let Some(why) = &self.first_refusal {
            writeln!(f, "  first refused: {why}")?;
        }
        writeln!(f, "  held after lift   0      1      2      3      4+")?;
        write!(f, "  trials         ")?;
        for h in self.histogram {
            write!(f, "{h:>6} ")?;
        }
        write!(f, "\n  share          ")?;
        for h in self.histogram {
            write!(f, "{:>5.1}% ", pct(h))?;
        }
        writeln!(f, "\n  held one or more: {:.1}%", 100.0 * self.held_share)?;
        writeln!(
            f,
            "  objects fell out during the lift (touching before > held after): {} trials ({:.1}%)",
            self.fell_out,
            pct(self.fell_out)
        )?;
        if self.support_error_median.is_nan() {
            writeln!(f, "  wrist support after lift: no trial held anything")?;
        } else {
            writeln!(
                f,
                "  wrist support after lift vs held weight: median error {:+.1}%, {:.0}% of trials within 10%",
                100.0 * self.support_error_median,
                100.0 * self.support_within_10pct
            )?;
        }
        writeln!(f, "  closed frames: {}", self.closed_range)?;
        writeln!(
            f,
            "  time inside rapier's step: {:.0}% of the trials' wall time",
            100.0 * self.physics_share
        )?;
        write!(f, "  where it goes:")?;
        for (k, name) in super::trial::PHASE_NAMES.iter().enumerate() {
            write!(
                f,
                " {name} {:.0}% ({:.2} ms/step)",
                100.0 * self.phase_share[k],
                self.phase_ms_per_step[k]
            )?;
        }
        writeln!(f)?;
        writeln!(
            f,
            "  speed: {:.2} trials/s on {} threads, {:.2} s simulated per trial, {:.1}x real time; pile drop {:.2} s",
            self.trials_per_second, self.threads, self.sim_seconds_per_trial, self.real_time_factor, self.pile_drop_seconds
        )
    }
}
