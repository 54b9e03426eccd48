//! `handful sim trial`: one trial from the command line, as a report.

use std::fmt;

use serde::Serialize;

use handful_core::msg::ObjectKind;

use super::config::SimConfig;
use super::hand::{pad_sum, LinkContact, LinkFace};
use super::trial::{GraspPlan, Simulator, TrialOutcome, TrialStart};
use super::world::{PileSnapshot, SimWorld};
use super::{SensorProfile, SimError};
use handful_core::sink::MessageSink;

/// What one trial on the command line asks for.
#[derive(Clone, Debug)]
pub struct TrialRequest {
    pub kind: ObjectKind,
    pub count: usize,
    pub seed: u64,
    /// Spread, degrees.
    pub spread_deg: f64,
    /// Inner-link pre-shape of F1, F2, F3, degrees.
    pub fingers_deg: [f64; 3],
    /// Hand axis offset from the bin centre, m.
    pub offset: [f64; 2],
    pub yaw_deg: f64,
    pub depth: Option<f64>,
    pub profile: String,
    /// A settled pile to reuse instead of dropping a fresh one.
    pub pile: Option<PileSnapshot>,
    /// Everything else (bin, physics, drive, protocol).
    pub config: SimConfig,
}

/// A frame's summary, for people.
#[derive(Clone, Debug, Serialize)]
pub struct FrameSummary {
    /// Sum of each pad's cells (palm, f1, f2, f3), N/cm^2.
    pub tactile_sum: [f64; 4],
    pub cells_pressed: usize,
    pub joints_deg: [f64; 7],
    pub strain: [f64; 3],
    pub wrench_force: [f64; 3],
}

impl FrameSummary {
    fn of(f: &super::trial::Frame) -> Self {
        let t = &f.hand.tactile;
        let pads = [&t.palm, &t.f1, &t.f2, &t.f3];
        FrameSummary {
            tactile_sum: pads.map(pad_sum),
            cells_pressed: pads
                .iter()
                .flat_map(|p| p.iter())
                .filter(|v| **v > 0.0)
                .count(),
            joints_deg: f.hand.joints.map(f64::to_degrees),
            strain: f.hand.strain,
            wrench_force: [f.arm.wrench[0], f.arm.wrench[1], f.arm.wrench[2]],
        }
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct TrialReport {
    pub label: u32,
    pub in_contact_before_lift: u32,
    pub objects: String,
    pub pile_count: u32,
    pub profile: String,
    pub seed: u64,
    pub before_lift: FrameSummary,
    pub after_lift: FrameSummary,
    pub support_after_lift_n: f64,
    pub held_weight_n: f64,
    pub sim_seconds: f64,
    pub wall_seconds: f64,
    pub pile_settle_sim_seconds: f64,
    pub live_objects: usize,
    /// Each object pressing on each link face before the lift, N.
    pub contacts_before_lift: Vec<LinkContact>,
    /// The objects held after the lift (pile indices).
    pub held_after_lift: Vec<u32>,
    #[serde(skip)]
    pub outcome: TrialOutcome,
}

/// One row of a contact census: the objects pressing on one face of one
/// kind of link (palm, inner or outer) before the lift.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CensusRow {
    /// `palm`, `inner` or `outer`.
    pub links: &'static str,
    pub face: LinkFace,
    /// Distinct objects pressing there, and how many of them stay held.
    pub objects: usize,
    pub held: usize,
    /// Their force on those faces, N.
    pub force: f64,
}

/// The census by kind of link and face (rows in that order, empty ones
/// left out), and how many held objects touched nothing before the lift.
pub fn census(contacts: &[LinkContact], held: &[u32]) -> (Vec<CensusRow>, usize) {
    let kind = |link: &str| match link {
        "palm" => "palm",
        l if l.ends_with("inner") => "inner",
        _ => "outer",
    };
    let faces = [
        LinkFace::Front,
        LinkFace::Back,
        LinkFace::Side,
        LinkFace::Tip,
        LinkFace::Base,
    ];
    let mut rows = Vec::new();
    for links in ["palm", "inner", "outer"] {
        for face in faces {
            let here: Vec<&LinkContact> = contacts
                .iter()
                .filter(|c| kind(c.link) == links && c.face == face)
                .collect();
            let mut objects: Vec<u32> = here.iter().map(|c| c.object).collect();
            objects.sort_unstable();
            objects.dedup();
            if objects.is_empty() {
                continue;
            }
            rows.push(CensusRow {
                links,
                face,
                objects: objects.len(),
                held: objects.iter().filter(|o| held.contains(o)).count(),
                force: here.iter().map(|c| c.force).sum(),
            });
        }
    }
    let untouched = held
        .iter()
        .filter(|o| !contacts.iter().any(|c| c.object == **o))
        .count();
    (rows, untouched)
}

/// Drops (or reuses) the pile and runs the trial, publishing its messages
/// to `sink`.
pub fn run_trial(req: &TrialRequest, sink: &mut dyn MessageSink) -> Result<TrialReport, SimError> {
    let profile = SensorProfile::by_name(&req.profile)?;
    let mut config = req.config.with_pile(req.kind, req.count);
    if let Some(p) = &req.pile {
        config.pile = p.pile;
        config.bin = p.bin;
    }
    let sim = Simulator::new(config.clone());
    let plan = GraspPlan {
        spread: req.spread_deg.to_radians(),
        fingers: req.fingers_deg.map(f64::to_radians),
        x: config.bin.origin[0] + req.offset[0],
        y: config.bin.origin[1] + req.offset[1],
        yaw: req.yaw_deg.to_radians(),
        depth: req.depth,
    };
    config.validate()?;
    SimWorld::check_fits(&config.bin, &config.pile)?;
    let snapshot = match &req.pile {
        Some(p) => p.clone(),
        None => SimWorld::drop_pile(config.bin, config.pile, config.physics, req.seed)?.1,
    };
    let start = TrialStart::new(0, req.seed, 0);
    let out = sim.run_trial(&snapshot, &plan, &profile, start, sink)?;
    Ok(TrialReport {
        label: out.label,
        in_contact_before_lift: out.in_contact_before_lift,
        objects: format!("{:?}", snapshot.pile.object.kind).to_lowercase(),
        pile_count: out.pile_count,
        profile: profile.name.clone(),
        seed: req.seed,
        before_lift: FrameSummary::of(&out.before_lift),
        after_lift: FrameSummary::of(&out.after_lift),
        support_after_lift_n: out.support_after_lift,
        held_weight_n: out.held_weight,
        sim_seconds: out.sim_seconds,
        wall_seconds: out.wall_seconds,
        pile_settle_sim_seconds: snapshot.settle_seconds,
        live_objects: out.live_objects,
        contacts_before_lift: out.contacts_before_lift.clone(),
        held_after_lift: out.held_after_lift.clone(),
        outcome: out,
    })
}

fn frame(f: &mut fmt::Formatter<'_>, name: &str, s: &FrameSummary) -> fmt::Result {
    writeln!(
        f,
        "  {name:<12} tactile sum palm {:.2} f1 {:.2} f2 {:.2} f3 {:.2} N/cm^2 ({} cells pressed)",
        s.tactile_sum[0], s.tactile_sum[1], s.tactile_sum[2], s.tactile_sum[3], s.cells_pressed
    )?;
    let j: Vec<String> = s.joints_deg.iter().map(|v| format!("{v:.1}")).collect();
    writeln!(f, "  {:<12} joints [{}] deg", "", j.join(", "))?;
    writeln!(
        f,
        "  {:<12} strain [{:.3}, {:.3}, {:.3}] N m, wrist force [{:.3}, {:.3}, {:.3}] N",
        "",
        s.strain[0],
        s.strain[1],
        s.strain[2],
        s.wrench_force[0],
        s.wrench_force[1],
        s.wrench_force[2]
    )
}

impl fmt::Display for TrialReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "trial: {} {}s, profile {}, seed {}",
            self.pile_count, self.objects, self.profile, self.seed
        )?;
        writeln!(f, "  label (held after lift)   {}", self.label)?;
        writeln!(
            f,
            "  in contact before lift    {}",
            self.in_contact_before_lift
        )?;
        let (rows, untouched) = census(&self.contacts_before_lift, &self.held_after_lift);
        for r in &rows {
            writeln!(
                f,
                "    on {:<5} {:<5} {:>3} objects pressing {:>7.3} N, {} held after lift",
                r.links,
                r.face.name(),
                r.objects,
                r.force,
                r.held
            )?;
        }
        if untouched > 0 {
            writeln!(
                f,
                "    held after lift, touching nothing before: {untouched}"
            )?;
        }
        frame(f, "before lift", &self.before_lift)?;
        frame(f, "after lift", &self.after_lift)?;
        writeln!(
            f,
            "  support after lift {:.4} N for {:.4} N held",
            self.support_after_lift_n, self.held_weight_n
        )?;
        writeln!(
            f,
            "  time: {:.2} s simulated in {:.3} s wall ({:.0}x real time); pile settled in {:.2} s; {} objects live",
            self.sim_seconds,
            self.wall_seconds,
            self.sim_seconds / self.wall_seconds.max(1e-9),
            self.pile_settle_sim_seconds,
            self.live_objects
        )
    }
}

/// Drops and settles a pile and writes it to `path`; returns a one-line
/// summary.
pub fn save_pile(
    config: &SimConfig,
    kind: ObjectKind,
    count: usize,
    seed: u64,
    path: &std::path::Path,
) -> anyhow::Result<String> {
    let config = config.with_pile(kind, count);
    let (_, snapshot) = SimWorld::drop_pile(config.bin, config.pile, config.physics, seed)?;
    let text = serde_json::to_string_pretty(&snapshot)?;
    std::fs::write(path, text)
        .map_err(|e| anyhow::anyhow!("writing pile to {}: {e}", path.display()))?;
    Ok(format!(
        "{} {}s settled in {:.2} s simulated, top at {:.3} m: {}",
        count,
        kind.name(),
        snapshot.settle_seconds,
        snapshot.top_z(),
        path.display()
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn on(object: u32, link: &'static str, face: LinkFace, force: f64) -> LinkContact {
        LinkContact {
            object,
            link,
            face,
            force,
        }
    }

    #[test]
    fn the_census_counts_objects_per_kind_of_link_and_face() {
        let contacts = [
            on(3, "f1_outer", LinkFace::Front, 0.5),
            on(3, "f2_outer", LinkFace::Front, 0.25),
            on(3, "f2_outer", LinkFace::Side, 1.0),
            on(7, "f3_outer", LinkFace::Front, 2.0),
            on(9, "f1_inner", LinkFace::Back, 0.125),
            on(4, "palm", LinkFace::Front, 1.5),
        ];
        // Object 3 and 11 stay; 11 touched nothing.
        let (rows, untouched) = census(&contacts, &[3, 11]);
        let got: Vec<(&str, LinkFace, usize, usize, f64)> = rows
            .iter()
            .map(|r| (r.links, r.face, r.objects, r.held, r.force))
            .collect();
        assert_eq!(
            got,
            [
                ("palm", LinkFace::Front, 1, 0, 1.5),
                ("inner", LinkFace::Back, 1, 0, 0.125),
                ("outer", LinkFace::Front, 2, 1, 2.75),
                ("outer", LinkFace::Side, 1, 1, 1.0),
            ]
        );
        assert_eq!(untouched, 1);
        assert_eq!(census(&[], &[]), (vec![], 0));
    }
}
