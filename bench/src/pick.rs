//! `handful bench pick`: every pick protocol and goal of the benchmark
//! (OPO n = 1 to 4 on each object kind; APT N = 10, K = 2 and 3, and PTA
//! on balls), every policy side by side on the same fresh piles, the
//! `lift` baseline being the reference each policy is read against. Writes
//! a Markdown report, its JSON and two plots.

use std::path::{Path, PathBuf};

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use serde::{Deserialize, Serialize};

use handful_collect::PreGraspTable;
use handful_core::font::ensure_font;
use handful_core::msg::ObjectKind;
use handful_estimator::model::Model;
use handful_pick::policy::PreGraspChoice;
use handful_pick::{
    load_stats, pile_for, run_pick, PickReport, PickRequest, PolicyName, PolicySettings, Protocol,
    FIRST_PASS_FILE,
};

/// One protocol and goal of the suite.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Case {
    pub protocol: Protocol,
    pub goal: u32,
    pub per_round: u32,
    pub objects: ObjectKind,
}

impl Case {
    /// `OPO 2 ball`, `APT 10/2 ball`.
    pub fn label(&self) -> String {
        match self.protocol {
            Protocol::Opo => format!("OPO {} {}", self.goal, self.objects.name()),
            p => format!(
                "{} {}/{} {}",
                p.name().to_uppercase(),
                self.goal,
                self.per_round,
                self.objects.name()
            ),
        }
    }

    /// Where its piles come from, from the run's seed: the same for a case
    /// whichever others run beside it (OPO: 10 x kind + n; APT: 100 + K;
    /// PTA: 200).
    pub fn seed_offset(&self) -> u64 {
        let kind = ObjectKind::ALL
            .iter()
            .position(|k| *k == self.objects)
            .unwrap_or(0) as u64;
        match self.protocol {
            Protocol::Opo => 10 * kind + self.goal as u64,
            Protocol::Apt => 100 + self.per_round as u64,
            Protocol::Pta => 200,
        }
    }

    /// The ideal number of lifts a trial (ceil(N / K); OPO: one).
    pub fn ideal_lifts(&self) -> u32 {
        match self.protocol {
            Protocol::Opo => 1,
            _ => self.goal.div_ceil(self.per_round),
        }
    }
}

/// PTA's bin and its objects a round.
pub const PTA_GOAL: u32 = 20;
pub const PTA_PER_ROUND: u32 = 3;
/// APT's total.
pub const APT_GOAL: u32 = 10;

/// The suite for `objects`: OPO n = 1 to 4 for each kind; APT (K = 2, 3)
/// and PTA for balls; of `protocols` only.
pub fn cases(objects: &[ObjectKind], protocols: &[Protocol]) -> Vec<Case> {
    let mut out = Vec::new();
    for &kind in objects
        .iter()
        .filter(|_| protocols.contains(&Protocol::Opo))
    {
        for n in 1..=4 {
            out.push(Case {
                protocol: Protocol::Opo,
                goal: n,
                per_round: n,
                objects: kind,
            });
        }
    }
    if objects.contains(&ObjectKind::Ball) && protocols.contains(&Protocol::Apt) {
        for k in [2, 3] {
            out.push(Case {
                protocol: Protocol::Apt,
                goal: APT_GOAL,
                per_round: k,
                objects: ObjectKind::Ball,
            });
        }
    }
    if objects.contains(&ObjectKind::Ball) && protocols.contains(&Protocol::Pta) {
        out.push(Case {
            protocol: Protocol::Pta,
            goal: PTA_GOAL,
            per_round: PTA_PER_ROUND,
            objects: ObjectKind::Ball,
        });
    }
    out
}

#[derive(Clone, Debug)]
pub struct PickBenchRequest {
    pub objects: Vec<ObjectKind>,
    /// The protocols run (the suite's cases of these only).
    pub protocols: Vec<Protocol>,
    /// Trials per case, each on a fresh pile.
    pub trials: u64,
    /// A case runs on the piles of seed `seed + case.seed_offset()`.
    pub seed: u64,
    /// Holds a model directory per object kind (`ball`, `cube`, ...), each
    /// with its `first-pass.json`.
    pub models: PathBuf,
    /// Where the report goes (created; refused if a report is there,
    /// unless `resume`).
    pub out: PathBuf,
    pub jobs: usize,
    /// Keep the cases of the report in `out` that were run as this run
    /// would run them, and run only the others.
    pub resume: bool,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CaseResult {
    pub case: Case,
    pub label: String,
    pub ideal_lifts: u32,
    pub report: PickReport,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PickBench {
    pub trials: u64,
    pub seed: u64,
    pub cases: Vec<CaseResult>,
    /// The cases' wall time summed (over the runs that made them, when
    /// resumed), s.
    pub wall_seconds: f64,
    /// The files written.
    pub files: Vec<String>,
}

/// A kind's model and first-pass statistics, or why not.
fn load_kind(models: &Path, kind: ObjectKind) -> anyhow::Result<(Model, PreGraspTable)> {
    let dir = models.join(kind.name());
    let model = Model::load(&dir, kind)
        .map_err(|e| anyhow::anyhow!("{}: {e} (the {} model)", dir.display(), kind.name()))?;
    let file = dir.join(FIRST_PASS_FILE);
    let stats = load_stats(std::slice::from_ref(&file), kind).map_err(|e| {
        anyhow::anyhow!(
            "{e}: the {} policies choose from a first pass's table of pre-grasps; collect one (docs/datasets.md) and save its pre-grasps*.json, summed, with `handful pick --from TABLES... --save-stats {}`",
            kind.name(),
            file.display()
        )
    })?;
    Ok((model, stats))
}

/// The report of an earlier run in `out`, for `--resume`: every case in
/// it must have been run as this run would run it (the same trials, the
/// same piles, the same model, in the table's piles), or it is refused by
/// name rather than mixed in.
fn earlier_cases(
    path: &Path,
    req: &PickBenchRequest,
    kinds: &[(ObjectKind, Model, PreGraspTable)],
) -> anyhow::Result<Vec<CaseResult>> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| anyhow::anyhow!("--resume: {}: {e}", path.display()))?;
    let earlier: PickBench = serde_json::from_str(&text).map_err(|e| {
        anyhow::anyhow!(
            "--resume: {}: not a `handful bench pick` report ({e})",
            path.display()
        )
    })?;
    let differs = |label: &str, what: &str, was: String, now: String| {
        anyhow::anyhow!(
            "--resume: {label} in {} ran with {what} {was}, this run's is {now}; give another --out",
            path.display()
        )
    };
    for c in &earlier.cases {
        let r = &c.report;
        if r.trials != req.trials {
            return Err(differs(
                &c.label,
                "--trials",
                r.trials.to_string(),
                req.trials.to_string(),
            ));
        }
        let seed = req.seed + c.case.seed_offset();
        if r.seed != seed {
            return Err(differs(
                &c.label,
                "piles of seed",
                r.seed.to_string(),
                seed.to_string(),
            ));
        }
        // A case of a kind this run does not load is kept as it is.
        if let Some((_, model, table)) = kinds.iter().find(|(k, _, _)| *k == c.case.objects) {
            let version = model.version.clone();
            if r.model.as_deref() != Some(version.as_str()) {
                return Err(differs(
                    &c.label,
                    "the model",
                    r.model.clone().unwrap_or_else(|| "none".into()),
                    version,
                ));
            }
            // The same first-pass table: each policy grasped where it
            // would grasp now.
            let choice =
                PreGraspChoice::new(&table.pre_grasps, PolicySettings::default().min_trials);
            for (name, p) in &r.policies {
                let Ok(policy) = name.parse::<PolicyName>() else {
                    anyhow::bail!(
                        "--resume: {label} in {}: unknown policy {name:?}",
                        path.display(),
                        label = c.label
                    );
                };
                if let Some(now) = choice.choose(policy, c.case.per_round) {
                    if now != p.pre_grasp {
                        return Err(differs(
                            &c.label,
                            &format!("`{name}` grasping at pre-grasp"),
                            format!("{:?}", p.pre_grasp),
                            format!("{now:?} (another first-pass table)"),
                        ));
                    }
                }
            }
            let (count, _) = pile_for(table, None);
            if r.pile_count != count && c.case.protocol != Protocol::Pta {
                return Err(differs(
                    &c.label,
                    "piles of",
                    r.pile_count.to_string(),
                    count.to_string(),
                ));
            }
        }
    }
    Ok(earlier.cases)
}

/// Where a case stands in the whole suite's order.
fn suite_order(c: &Case) -> usize {
    cases(
        &ObjectKind::ALL,
        &[Protocol::Opo, Protocol::Apt, Protocol::Pta],
    )
    .iter()
    .position(|s| s == c)
    .unwrap_or(usize::MAX)
}

/// The report's files: the Markdown, its JSON and the two plots. The JSON
/// goes last and by a rename, so that an interrupted write leaves the
/// previous complete report for `--resume`.
fn write_report(out: &Path, bench: &mut PickBench) -> anyhow::Result<()> {
    std::fs::create_dir_all(out)?;
    let report_md = out.join("report.md");
    let json = out.join("report.json");
    let success = out.join("success.png");
    let lifts = out.join("lifts.png");
    success_plot(&success, &bench.cases)
        .map_err(|e| anyhow::anyhow!("{}: {e}", success.display()))?;
    lifts_plot(&lifts, &bench.cases).map_err(|e| anyhow::anyhow!("{}: {e}", lifts.display()))?;
    bench.files = [&report_md, &json, &success, &lifts]
        .iter()
        .map(|p| p.display().to_string())
        .collect();
    std::fs::write(&report_md, bench.to_string())?;
    let part = out.join("report.json.part");
    std::fs::write(&part, serde_json::to_string_pretty(&bench)? + "\n")?;
    std::fs::rename(&part, &json)?;
    Ok(())
}

/// Runs the suite; `progress(case, done, total)` as each case goes. The
/// report is written again after every case, so that a long run stopped
/// part way keeps what it finished (`resume` runs the rest).
pub fn bench_pick(
    req: &PickBenchRequest,
    progress: &(dyn Fn(&str, u64, u64) + Sync),
) -> anyhow::Result<PickBench> {
    anyhow::ensure!(req.trials > 0, "--trials must be at least 1");
    anyhow::ensure!(!req.objects.is_empty(), "--objects: give at least one kind");
    let report_json = req.out.join("report.json");
    let report_md = req.out.join("report.md");
    if !req.resume {
        for there in [&report_json, &report_md] {
            anyhow::ensure!(
                !there.exists(),
                "{}: a report is there already; give another --out, or --resume to run only the cases it lacks",
                there.display()
            );
        }
    }
    let suite = cases(&req.objects, &req.protocols);
    anyhow::ensure!(
        !suite.is_empty(),
        "no case to run: APT and PTA run on balls only (--objects ball)"
    );
    // Every kind's model and statistics before anything runs.
    let kinds: Vec<(ObjectKind, Model, PreGraspTable)> = req
        .objects
        .iter()
        .map(|&k| load_kind(&req.models, k).map(|(m, s)| (k, m, s)))
        .collect::<anyhow::Result<_>>()?;
    let earlier = if req.resume && report_json.exists() {
        earlier_cases(&report_json, req, &kinds)?
    } else {
        Vec::new()
    };
    let mut bench = PickBench {
        trials: req.trials,
        seed: req.seed,
        wall_seconds: earlier.iter().map(|c| c.report.wall_seconds).sum(),
        cases: earlier,
        files: Vec::new(),
    };
    for case in suite {
        if bench.cases.iter().any(|c| c.case == case) {
            tracing::info!(case = %case.label(), "in the report already");
            continue;
        }
        let (_, model, table) = kinds
            .iter()
            .find(|(k, _, _)| *k == case.objects)
            .expect("loaded above");
        // The piles the first pass grasped in (PTA's bin holds its goal).
        let (count, _) = pile_for(table, None);
        let pick = PickRequest {
            count,
            per_round: case.per_round,
            objects: case.objects,
            trials: req.trials,
            seed: req.seed + case.seed_offset(),
            policies: PolicyName::ALL.to_vec(),
            jobs: req.jobs,
            ..PickRequest::new(case.protocol, case.goal)
        };
        let label = case.label();
        tracing::info!(case = %label, trials = req.trials, seed = pick.seed, "running");
        let report = run_pick(&pick, &table.pre_grasps, Some(model), &|done, total| {
            progress(&label, done, total)
        })
        .map_err(|e| anyhow::anyhow!("{label}: {e}"))?;
        bench.wall_seconds += report.wall_seconds;
        bench.cases.push(CaseResult {
            case,
            label,
            ideal_lifts: case.ideal_lifts(),
            report,
        });
        bench.cases.sort_by_key(|c| suite_order(&c.case));
        write_report(&req.out, &mut bench)?;
    }
    // A resumed report with nothing left to run is written again as well
    // (its tables and plots from its JSON).
    write_report(&req.out, &mut bench)?;
    Ok(bench)
}

/// The policies in the suite's order.
fn policy_names() -> Vec<&'static str> {
    PolicyName::ALL.iter().map(|p| p.name()).collect()
}

const COLOURS: [RGBColor; 5] = [
    RGBColor(120, 120, 120),
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
];

fn e2s<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;
type Chart<'a, 'b> = ChartContext<
    'a,
    BitMapBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

/// Each case's name under the middle of its group of bars.
fn label_cases(root: &Area<'_>, chart: &Chart<'_, '_>, cases: &[CaseResult]) -> Result<(), String> {
    let style = ("sans-serif", 15)
        .into_font()
        .color(&BLACK)
        .pos(Pos::new(HPos::Center, VPos::Top));
    for (i, c) in cases.iter().enumerate() {
        let (x, y) = chart.backend_coord(&(i as f64 + 0.5, 0.0));
        root.draw(&Text::new(c.label.clone(), (x, y + 8), style.clone()))
            .map_err(e2s)?;
    }
    Ok(())
}

/// A bar's height and, if it has one, its interval.
type Bar = (f64, Option<[f64; 2]>);

/// One group of bars per case, one bar per policy, an interval as a
/// whisker, a reference line if given.
fn grouped_bars(
    path: &Path,
    caption: &str,
    y_desc: &str,
    top: f64,
    cases: &[CaseResult],
    value: &dyn Fn(&CaseResult, &str) -> Option<Bar>,
    line: Option<(f64, &str)>,
) -> Result<(), String> {
    ensure_font()?;
    let names = policy_names();
    let root = BitMapBackend::new(path, (1400, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(e2s)?;
    let n = cases.len().max(1) as f64;
    let mut chart = ChartBuilder::on(&root)
        .caption(caption, ("sans-serif", 24))
        .margin(16)
        .x_label_area_size(60)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..n, 0.0..top)
        .map_err(e2s)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(0)
        .y_desc(y_desc)
        .draw()
        .map_err(e2s)?;
    label_cases(&root, &chart, cases)?;
    if let Some((y, name)) = line {
        chart
            .draw_series(std::iter::once(PathElement::new(
                vec![(0.0, y), (n, y)],
                BLACK.stroke_width(1),
            )))
            .map_err(e2s)?
            .label(name)
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 10, y)], BLACK));
    }
    let width = 0.8 / names.len() as f64;
    for (k, name) in names.iter().enumerate() {
        let colour = COLOURS[k % COLOURS.len()];
        let mut bars = Vec::new();
        let mut whiskers = Vec::new();
        for (i, c) in cases.iter().enumerate() {
            let Some((height, interval)) = value(c, name) else {
                continue;
            };
            let x0 = i as f64 + 0.1 + k as f64 * width;
            let x1 = x0 + width * 0.9;
            bars.push(Rectangle::new([(x0, 0.0), (x1, height)], colour.filled()));
            if let Some([lo, hi]) = interval {
                let xm = (x0 + x1) / 2.0;
                whiskers.push(PathElement::new(
                    vec![(xm, lo), (xm, hi)],
                    BLACK.stroke_width(2),
                ));
            }
        }
        chart
            .draw_series(bars)
            .map_err(e2s)?
            .label(*name)
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 10, y + 5)], colour.filled()));
        chart.draw_series(whiskers).map_err(e2s)?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .position(legend_corner(cases, &names, value))
        .draw()
        .map_err(e2s)?;
    root.present().map_err(e2s)
}

/// The upper corner whose end case has the lower bars (whiskers
/// included), so that the legend covers none.
fn legend_corner(
    cases: &[CaseResult],
    names: &[&str],
    value: &dyn Fn(&CaseResult, &str) -> Option<Bar>,
) -> SeriesLabelPosition {
    let peak = |c: &CaseResult| {
        names
            .iter()
            .filter_map(|n| value(c, n))
            .map(|(h, interval)| interval.map_or(h, |[_, hi]| hi.max(h)))
            .fold(0.0, f64::max)
    };
    match (cases.first(), cases.last()) {
        (Some(first), Some(last)) if peak(first) < peak(last) => SeriesLabelPosition::UpperLeft,
        _ => SeriesLabelPosition::UpperRight,
    }
}

/// Success rate per case and policy, with its 95 % interval.
fn success_plot(path: &Path, cases: &[CaseResult]) -> Result<(), String> {
    grouped_bars(
        path,
        "success rate per protocol and goal, 95 % interval",
        "trials meeting the goal, %",
        100.0,
        cases,
        &|c, name| {
            let p = c.report.policies.get(name)?;
            Some((
                100.0 * p.success_rate,
                Some([100.0 * p.ci95[0], 100.0 * p.ci95[1]]),
            ))
        },
        None,
    )
}

/// Lifts per trial over the ideal number, per case and policy.
fn lifts_plot(path: &Path, cases: &[CaseResult]) -> Result<(), String> {
    let ratio = |c: &CaseResult, name: &str| {
        c.report
            .policies
            .get(name)
            .map(|p| p.lifts as f64 / (c.report.trials.max(1) as f64 * c.ideal_lifts.max(1) as f64))
    };
    let top = cases
        .iter()
        .flat_map(|c| policy_names().into_iter().filter_map(|n| ratio(c, n)))
        .fold(1.5_f64, f64::max)
        * 1.1;
    grouped_bars(
        path,
        "lifts per trial / ideal lifts (ceil(N / K))",
        "lifts per trial / ideal",
        top,
        cases,
        &|c, name| ratio(c, name).map(|r| (r, None)),
        Some((1.2, "target 1.2")),
    )
}

impl std::fmt::Display for PickBench {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let names = policy_names();
        writeln!(f, "# handful bench pick\n")?;
        writeln!(
            f,
            "{} trials a case on fresh piles (seed {} + the case's offset: OPO 10 x kind + n, \
             APT 100 + K, PTA 200), every policy on the same piles of a case. {:.0} s of wall time.\n",
            self.trials, self.seed, self.wall_seconds
        )?;
        writeln!(f, "![success](success.png)\n\n![lifts](lifts.png)\n")?;
        let header = |f: &mut std::fmt::Formatter<'_>, title: &str| -> std::fmt::Result {
            writeln!(f, "## {title}\n")?;
            write!(f, "| case |")?;
            for n in &names {
                write!(f, " `{n}` |")?;
            }
            writeln!(f)?;
            write!(f, "|---|")?;
            for _ in &names {
                write!(f, "---|")?;
            }
            writeln!(f)
        };
        type Cell<'a> = &'a dyn Fn(&CaseResult, &handful_pick::PolicyResult) -> String;
        let table = |f: &mut std::fmt::Formatter<'_>, title: &str, cell: Cell<'_>| {
            header(f, title)?;
            for c in &self.cases {
                write!(f, "| {} |", c.label)?;
                for n in &names {
                    match c.report.policies.get(*n) {
                        Some(p) => write!(f, " {} |", cell(c, p))?,
                        None => write!(f, " - |")?,
                    }
                }
                writeln!(f)?;
            }
            writeln!(f)
        };
        let per_trial = |c: &CaseResult, v: f64| v / c.report.trials.max(1) as f64;
        table(
            f,
            "Success rate, Wilson 95 % interval over trials",
            &|_, p| {
                format!(
                    "{:.1} % [{:.1}, {:.1}]",
                    100.0 * p.success_rate,
                    100.0 * p.ci95[0],
                    100.0 * p.ci95[1]
                )
            },
        )?;
        table(
            f,
            "Picking accuracy: RMSE of (count - goal) / goal (0 is perfect)",
            &|_, p| format!("{:.3}", p.picking_accuracy),
        )?;
        table(
            f,
            "Lifts per trial (ideal: 1; APT and PTA: ceil(N / K))",
            &|c, p| format!("{:.2} ({})", per_trial(c, p.lifts as f64), c.ideal_lifts),
        )?;
        table(f, "Transfers per trial, objects lost per trial", &|c, p| {
            format!(
                "{:.2}, {:.2}",
                per_trial(c, p.transfers as f64),
                per_trial(c, p.lost as f64)
            )
        })?;
        table(f, "Simulated seconds per trial", &|c, p| {
            format!("{:.1}", per_trial(c, p.sim_seconds))
        })?;
        writeln!(f, "Models: ")?;
        let mut models: Vec<String> = self
            .cases
            .iter()
            .map(|c| {
                format!(
                    "{} ({})",
                    c.report.model.as_deref().unwrap_or("-"),
                    c.case.objects.name()
                )
            })
            .collect();
        models.dedup();
        writeln!(f, "{}", models.join(", "))
    }
}
