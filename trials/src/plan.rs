//! What one trial does, worked out before anything moves: the bin, the
//! pre-grasp, the wrist poses of the paper's protocol (above the bin,
//! down to the grasp, the lift), the URScript motions between them, each
//! checked against the safety envelope ([`SafetyLimits`]). `--dry-run`
//! prints this and nothing else.

use std::fmt;

use nalgebra::Isometry3;
use serde::Serialize;

use handful_bridge::barrett::can::HandCommand;
use handful_bridge::sim::config::{BinSpec, ProtocolSpec};
use handful_bridge::sim::hand::{preshape, SimHand};
use handful_bridge::ur::script::{Motion, SafetyError, SafetyLimits, Workspace, JOINT_SPEED_MAX};
use handful_core::arm::{hand_down, iso_to_pose, pose_to_iso, ArmModel, UrPose};
use handful_core::hand::HandModel;

/// The bin the trials grasp in: the centre of its floor, its inner size and
/// wall height, m, in the arm's base frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Bin {
    pub centre: [f64; 3],
    pub inner: [f64; 2],
    pub height: f64,
}

impl Bin {
    /// The simulator's bin (what a commanded cell grasps in).
    pub fn of_sim(b: &BinSpec) -> Bin {
        Bin {
            centre: b.origin,
            inner: [b.inner[0], b.inner[1]],
            height: b.inner[2],
        }
    }

    /// `X,Y,Z,W,D`: the floor's centre, the inner width (x) and depth (y);
    /// the wall height is `height`'s.
    pub fn parse(text: &str, height: f64) -> Result<Bin, PlanError> {
        let v: Vec<f64> = text
            .split(',')
            .map(|s| s.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| PlanError::Bin(format!("{text:?} is not five numbers X,Y,Z,W,D (m)")))?;
        if v.len() != 5 || v.iter().any(|x| !x.is_finite()) {
            return Err(PlanError::Bin(format!(
                "{text:?}: give five numbers X,Y,Z,W,D (m): the floor's centre, inner width and depth"
            )));
        }
        if v[3] <= 0.0 || v[4] <= 0.0 {
            return Err(PlanError::Bin(format!(
                "{text:?}: width and depth must be positive"
            )));
        }
        Ok(Bin {
            centre: [v[0], v[1], v[2]],
            inner: [v[3], v[4]],
            height,
        })
    }

    pub fn rim_z(&self) -> f64 {
        self.centre[2] + self.height
    }
}

/// A pre-grasp: spread and the inner-link angles of F1, F2, F3, degrees.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PreGraspDeg {
    pub spread: f64,
    pub fingers: [f64; 3],
}

impl PreGraspDeg {
    /// `S,A,B,C` in degrees, checked against the hand's joint ranges.
    pub fn parse(text: &str) -> Result<PreGraspDeg, PlanError> {
        let v: Vec<f64> = text
            .split(',')
            .map(|s| s.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| {
                PlanError::PreGrasp(format!("{text:?} is not four numbers S,A,B,C (deg)"))
            })?;
        let [spread, a, b, c] = v[..] else {
            return Err(PlanError::PreGrasp(format!(
                "{text:?}: give four numbers S,A,B,C (deg): spread and F1, F2, F3's inner links"
            )));
        };
        let p = PreGraspDeg {
            spread,
            fingers: [a, b, c],
        };
        p.command()?;
        Ok(p)
    }

    /// The pucks' pre-shape command (checked against the joint ranges).
    pub fn command(&self) -> Result<HandCommand, PlanError> {
        HandCommand::preshape_deg(self.spread, self.fingers)
            .map_err(|e| PlanError::PreGrasp(e.to_string()))
    }

    fn joints(&self, hand: &HandModel) -> [f64; 7] {
        preshape(
            hand,
            self.spread.to_radians(),
            self.fingers.map(f64::to_radians),
        )
    }
}

impl fmt::Display for PreGraspDeg {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{},{},{},{}",
            self.spread, self.fingers[0], self.fingers[1], self.fingers[2]
        )
    }
}

/// How the arm moves through a trial: the protocol's speeds and heights
/// (the simulator's, so that a commanded cell's trials are its trials),
/// accelerations, and the safety caps.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Moves {
    /// Above the bin: the hand's lowest point this far over the rim, m.
    pub above_rim: f64,
    /// The clear pose, where the hand takes its pre-shape and opens fully
    /// to let go: the open hand's lowest point this far over the rim, m.
    /// More than an object's size: opening fingers can push what they held
    /// onto the rim, and a fingertip nearer the rim than that pins it there.
    pub clear_above_rim: f64,
    pub descend_speed: f64,
    pub lift_height: f64,
    pub lift_speed: f64,
    pub hold_time: f64,
    /// The hand's lowest point at the grasp, above the floor, m.
    pub floor_clearance: f64,
    /// movel acceleration, m/s^2; movej speed and acceleration, rad/s(^2).
    pub tcp_acc: f64,
    pub joint_speed: f64,
    pub joint_acc: f64,
    /// Caps every motion is checked against before it is sent.
    pub max_tcp_speed: f64,
    pub max_tcp_acc: f64,
    pub max_joint_speed: f64,
    pub max_joint_acc: f64,
    /// The workspace: the bin's box widened by this much on every side
    /// and up to this much over the highest pose, m.
    pub margin: f64,
}

impl Default for Moves {
    fn default() -> Self {
        let p = ProtocolSpec::default();
        Moves {
            above_rim: 0.03,
            // The rim gap above plus the largest object (a 40 mm ball) and
            // 1 cm.
            clear_above_rim: 0.08,
            descend_speed: p.descend_speed,
            lift_height: p.lift_height,
            lift_speed: p.lift_speed,
            hold_time: p.hold_time,
            floor_clearance: p.floor_clearance,
            tcp_acc: 1.2,
            joint_speed: 1.05,
            joint_acc: 1.4,
            max_tcp_speed: 0.5,
            max_tcp_acc: 2.0,
            max_joint_speed: JOINT_SPEED_MAX / 2.0,
            max_joint_acc: 2.0,
            margin: 0.1,
        }
    }
}

impl Moves {
    /// Scales every speed (and the caps stay): a first run on a real arm
    /// goes at a fraction of the protocol's speeds.
    pub fn scaled(mut self, factor: f64) -> Result<Moves, PlanError> {
        if !(factor > 0.0 && factor <= 1.0) {
            return Err(PlanError::Speed(factor));
        }
        self.descend_speed *= factor;
        self.lift_speed *= factor;
        self.joint_speed *= factor;
        Ok(self)
    }
}

/// One trial's poses and motions.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TrialPlan {
    pub pre_grasp: PreGraspDeg,
    /// TCP poses: clear over the bin (where the hand takes its pre-shape,
    /// is weighed empty and opens fully after a trial: the open hand's
    /// lowest point [`Moves::clear_above_rim`] over the rim), just above the
    /// bin (the pre-shaped hand's lowest point over the rim), at the grasp,
    /// at the top of the lift.
    pub clear: UrPose,
    pub above: UrPose,
    pub grasp: UrPose,
    pub top: UrPose,
    /// The joints of the clear pose (the movej's target).
    pub clear_q: [f64; 6],
}

/// Why a trial cannot be planned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("--bin {0}")]
    Bin(String),
    #[error("pre-grasp {0}")]
    PreGrasp(String),
    #[error("--speed {0}: give a fraction in (0, 1]")]
    Speed(f64),
    #[error("pre-grasp {pre_grasp}: the {what} pose is out of the arm's reach: {why}")]
    Unreachable {
        pre_grasp: String,
        what: &'static str,
        why: String,
    },
    #[error(
        "pre-grasp {pre_grasp}: the pre-shaped hand at the grasp reaches outside the bin's walls"
    )]
    OutsideBin { pre_grasp: String },
    #[error(transparent)]
    Safety(#[from] SafetyError),
}

/// Where a grasp is made against the planned one (over the bin floor's
/// centre, down to the floor clearance): moved across the floor by
/// `shift` (x, y), m, and `deeper` lower (negative: shallower), m. A
/// re-grasp's place, as the pick policies give it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct GraspAt {
    pub shift: [f64; 2],
    pub deeper: f64,
}

/// Works out a trial of `pre_grasp` in `bin`, the arm starting from `from`
/// (joints), and checks every motion of it against the caps and the
/// workspace before anything is sent.
pub fn plan_trial(
    arm: &ArmModel,
    hand: &HandModel,
    bin: &Bin,
    moves: &Moves,
    pre_grasp: PreGraspDeg,
    from: &[f64; 6],
) -> Result<TrialPlan, PlanError> {
    plan_trial_at(arm, hand, bin, moves, pre_grasp, from, GraspAt::default())
}

/// [`plan_trial`] with the grasp made `at` a place off the planned one;
/// the clear pose stays over the bin's centre.
pub fn plan_trial_at(
    arm: &ArmModel,
    hand: &HandModel,
    bin: &Bin,
    moves: &Moves,
    pre_grasp: PreGraspDeg,
    from: &[f64; 6],
    at: GraspAt,
) -> Result<TrialPlan, PlanError> {
    pre_grasp.command()?;
    if !(at.shift.iter().all(|v| v.is_finite()) && at.deeper.is_finite() && at.deeper <= 0.0) {
        return Err(PlanError::PreGrasp(format!(
            "{pre_grasp}: a grasp {at:?} off the planned one (it may move across the floor and go shallower, never deeper than the floor clearance)"
        )));
    }
    let joints = pre_grasp.joints(hand);
    let [cx, cy, floor] = bin.centre;
    let (x, y) = (cx + at.shift[0], cy + at.shift[1]);
    // How far the pre-shaped hand reaches below its own frame.
    let probe = SimHand::probe_clearance(hand, &hand_down(x, y, 0.0, 0.0), &joints);
    // The clear pose keeps the hand over the rim opened fully and closed
    // fully too: a hand found still holding is closed and opened there.
    let reach = |inner: f64| {
        let shape = preshape(hand, joints[0], [inner; 3]);
        SimHand::probe_clearance(hand, &hand_down(x, y, 0.0, 0.0), &shape)
    };
    let lowest = probe.min(reach(0.0)).min(reach(hand.limits.inner.max));
    let clear_z = bin.rim_z() + moves.clear_above_rim - lowest;
    let above_z = bin.rim_z() + moves.above_rim - probe;
    let grasp_z = floor + moves.floor_clearance - probe - at.deeper;
    let top_z = grasp_z + moves.lift_height;
    let spec = BinSpec {
        inner: [bin.inner[0], bin.inner[1], bin.height],
        origin: bin.centre,
        ..BinSpec::default()
    };
    if SimHand::clearance_of(hand, &hand_down(x, y, grasp_z, 0.0), &joints, &spec).1 {
        return Err(PlanError::OutsideBin {
            pre_grasp: pre_grasp.to_string(),
        });
    }
    let tcp = |z: f64| arm.tcp_for_hand(&hand_down(x, y, z, 0.0));
    let clear_tcp = arm.tcp_for_hand(&hand_down(cx, cy, clear_z, 0.0));
    let ik = |what: &'static str, t: &Isometry3<f64>, seed: &[f64; 6]| {
        arm.inverse_nearest(t, seed)
            .map_err(|e| PlanError::Unreachable {
                pre_grasp: pre_grasp.to_string(),
                what,
                why: e.to_string(),
            })
    };
    let clear_q = ik("clear", &clear_tcp, from)?;
    let above_q = ik("above-bin", &tcp(above_z), &clear_q)?;
    let grasp_q = ik("grasp", &tcp(grasp_z), &above_q)?;
    let top_q = ik("lift", &tcp(top_z), &grasp_q)?;
    let plan = TrialPlan {
        pre_grasp,
        clear: iso_to_pose(&clear_tcp),
        above: iso_to_pose(&tcp(above_z)),
        grasp: iso_to_pose(&tcp(grasp_z)),
        top: iso_to_pose(&tcp(top_z)),
        clear_q,
    };
    let limits = safety(bin, moves, &plan);
    let mut q = *from;
    for (m, to) in motions(&plan, moves)
        .iter()
        .zip([clear_q, above_q, grasp_q, top_q, clear_q])
    {
        limits.check(arm, &q, m)?;
        q = to;
    }
    Ok(plan)
}

/// Where a re-grasp goes from `at` when the policy asks to move by `shift`
/// and grasp `deeper` than planned: there, or, where the pre-shaped hand
/// would reach outside the bin's walls, at `at`'s place again (the
/// simulator's re-grasp does the same). The place and its plan.
#[allow(clippy::too_many_arguments)]
pub fn regrasp_place(
    arm: &ArmModel,
    hand: &HandModel,
    bin: &Bin,
    moves: &Moves,
    pre_grasp: PreGraspDeg,
    from: &[f64; 6],
    at: GraspAt,
    shift: [f64; 2],
    deeper: f64,
) -> Result<(GraspAt, TrialPlan), PlanError> {
    let moved = GraspAt {
        shift: [at.shift[0] + shift[0], at.shift[1] + shift[1]],
        deeper,
    };
    match plan_trial_at(arm, hand, bin, moves, pre_grasp, from, moved) {
        Ok(p) => Ok((moved, p)),
        Err(PlanError::OutsideBin { .. }) if shift != [0.0; 2] => {
            let here = GraspAt { deeper, ..at };
            plan_trial_at(arm, hand, bin, moves, pre_grasp, from, here).map(|p| (here, p))
        }
        Err(e) => Err(e),
    }
}

/// A re-grasp from `from`'s grasp (the hand opened to its pre-shape) to
/// `to`'s: straight up to `from`'s pose above the bin, across to `to`'s,
/// down to its grasp (movels), each checked against `to`'s envelope from
/// the joints `q` the arm is at.
pub fn regrasp_motions(
    arm: &ArmModel,
    bin: &Bin,
    moves: &Moves,
    from: &TrialPlan,
    to: &TrialPlan,
    q: &[f64; 6],
) -> Result<[Motion; 3], PlanError> {
    let movel = |pose: UrPose, v: f64| Motion::MoveL {
        pose,
        a: moves.tcp_acc,
        v,
    };
    let out = [
        movel(from.above, moves.lift_speed),
        movel(to.above, moves.lift_speed),
        movel(to.grasp, moves.descend_speed),
    ];
    let limits = safety(bin, moves, to);
    let mut at = *q;
    for m in &out {
        limits.check(arm, &at, m)?;
        let Motion::MoveL { pose, .. } = m else {
            unreachable!("movels only")
        };
        at = arm
            .inverse_nearest(&pose_to_iso(pose), &at)
            .map_err(|e| PlanError::Unreachable {
                pre_grasp: to.pre_grasp.to_string(),
                what: "re-grasp",
                why: e.to_string(),
            })?;
    }
    Ok(out)
}

/// The safety envelope of a plan: the bin's box and the highest pose,
/// widened by the margin; the caps of `moves`.
pub fn safety(bin: &Bin, moves: &Moves, plan: &TrialPlan) -> SafetyLimits {
    let m = moves.margin;
    let top = plan.top[2].max(plan.clear[2]);
    SafetyLimits {
        workspace: Workspace {
            min: [
                bin.centre[0] - bin.inner[0] / 2.0 - m,
                bin.centre[1] - bin.inner[1] / 2.0 - m,
                bin.centre[2],
            ],
            max: [
                bin.centre[0] + bin.inner[0] / 2.0 + m,
                bin.centre[1] + bin.inner[1] / 2.0 + m,
                top + m,
            ],
        },
        joint_speed: moves.max_joint_speed,
        joint_acc: moves.max_joint_acc,
        tcp_speed: moves.max_tcp_speed,
        tcp_acc: moves.max_tcp_acc,
    }
}

/// The trial's five arm motions, in order: to the clear pose over the bin
/// (a movej), down to just above it, down to the grasp, the lift (movels),
/// and back to the clear pose to let go (the same movej).
pub fn motions(plan: &TrialPlan, moves: &Moves) -> [Motion; 5] {
    let to_clear = Motion::MoveJ {
        q: plan.clear_q,
        a: moves.joint_acc,
        v: moves.joint_speed,
    };
    [
        to_clear,
        Motion::MoveL {
            pose: plan.above,
            a: moves.tcp_acc,
            v: moves.lift_speed,
        },
        Motion::MoveL {
            pose: plan.grasp,
            a: moves.tcp_acc,
            v: moves.descend_speed,
        },
        Motion::MoveL {
            pose: plan.top,
            a: moves.tcp_acc,
            v: moves.lift_speed,
        },
        to_clear,
    ]
}

/// What `--dry-run` prints of one trial: every arm motion as the URScript
/// line sent, every hand command, every wait, in order.
/// `decide`: with a goal, what the closed hand waits for and does.
pub fn dry_run_lines(
    trial_id: u64,
    plan: &TrialPlan,
    moves: &Moves,
    decide: Option<&str>,
) -> Vec<String> {
    let [to_clear, to_above, down, lift, back] = motions(plan, moves);
    let p = &plan.pre_grasp;
    let preshape = format!(
        "pre-shape (M: spread {} deg, inner links {}/{}/{} deg)",
        p.spread, p.fingers[0], p.fingers[1], p.fingers[2]
    );
    let mut lines = vec![
        format!("trial {trial_id}: pre-grasp {p}"),
        format!("  arm:  {to_clear}"),
        format!("  hand: {preshape}, wait until still, check it is reached"),
        "  weigh: the wrist's vertical force, hand empty".into(),
        format!("  arm:  {to_above}"),
        "  event: start, approach".into(),
        format!("  arm:  {down}"),
        "  hand: close (CMD CLOSE on F1, F2, F3), wait until every finger stalls".into(),
        "  event: closed".into(),
        "  event: lift".into(),
        format!("  arm:  {lift}"),
        format!("  hold: {} s", moves.hold_time),
        "  event: settled; weigh; label".into(),
        "  event: end".into(),
        format!("  hand: {preshape} again: what it holds falls back into the bin"),
        format!("  arm:  {back}"),
        "  hand: open (CMD OPEN on F1, F2, F3): frees what the pre-shape left wedged".into(),
    ];
    if let Some(d) = decide {
        let at = lines
            .iter()
            .position(|l| l == "  event: closed")
            .expect("a closed event")
            + 1;
        lines.insert(at, format!("  decide: {d}"));
    }
    lines
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sim_bin() -> Bin {
        Bin::of_sim(&BinSpec::default())
    }

    fn home() -> [f64; 6] {
        handful_bridge::sim::SimConfig::default().arm_home
    }

    #[test]
    fn a_trial_goes_over_the_bin_down_to_the_floor_clearance_and_up_the_lift_height() {
        let (arm, hand) = (ArmModel::default(), HandModel::default());
        let pre = PreGraspDeg::parse("40,60,60,60").unwrap();
        let m = Moves::default();
        let p = plan_trial(&arm, &hand, &sim_bin(), &m, pre, &home()).unwrap();
        assert!((p.top[2] - p.grasp[2] - m.lift_height).abs() < 1e-9);
        assert!(p.above[2] > p.grasp[2]);
        for pose in [p.above, p.grasp, p.top] {
            assert!((pose[0] - sim_bin().centre[0]).abs() < 1e-9);
            assert!((pose[1] - sim_bin().centre[1]).abs() < 1e-9);
        }
        let lines = dry_run_lines(4, &p, &m, None);
        assert!(lines[1].contains("movej("), "{lines:?}");
        assert_eq!(lines.iter().filter(|l| l.contains("movel(p[")).count(), 3);
        assert_eq!(lines.iter().filter(|l| l.contains("movej(")).count(), 2);
        assert!(lines.last().unwrap().contains("CMD OPEN"), "{lines:?}");
    }

    #[test]
    fn at_the_clear_pose_the_hand_open_closed_or_pre_shaped_stays_over_the_rim() {
        let (arm, hand) = (ArmModel::default(), HandModel::default());
        let (m, bin) = (Moves::default(), sim_bin());
        for s in ["40,60,60,60", "0,30,30,30", "180,100,100,100"] {
            let pre = PreGraspDeg::parse(s).unwrap();
            let p = plan_trial(&arm, &hand, &bin, &m, pre, &home()).unwrap();
            let at_hand = arm.forward(&p.clear_q).hand;
            let spread = pre.spread.to_radians();
            let shapes = [
                pre.joints(&hand),
                preshape(&hand, spread, [0.0; 3]),
                preshape(&hand, spread, [hand.limits.inner.max; 3]),
            ];
            let lowest = shapes
                .iter()
                .map(|j| SimHand::probe_clearance(&hand, &at_hand, j))
                .fold(f64::INFINITY, f64::min);
            assert!(
                (lowest - bin.rim_z() - m.clear_above_rim).abs() < 1e-5,
                "{s}: the hand's lowest point {lowest} at the clear pose, the rim {}",
                bin.rim_z()
            );
        }
    }

    #[test]
    fn a_re_grasp_moves_across_the_floor_or_shallower_and_is_checked() {
        let (arm, hand) = (ArmModel::default(), HandModel::default());
        let pre = PreGraspDeg::parse("40,60,60,60").unwrap();
        let (m, bin) = (Moves::default(), sim_bin());
        let p = plan_trial(&arm, &hand, &bin, &m, pre, &home()).unwrap();
        let at = GraspAt {
            shift: [0.04, -0.04],
            deeper: -0.02,
        };
        let r = plan_trial_at(&arm, &hand, &bin, &m, pre, &home(), at).unwrap();
        // The clear pose stays over the centre; the grasp moves.
        assert_eq!(r.clear, p.clear);
        assert!((r.grasp[0] - p.grasp[0] - 0.04).abs() < 1e-9);
        assert!((r.grasp[1] - p.grasp[1] + 0.04).abs() < 1e-9);
        assert!((r.grasp[2] - p.grasp[2] - 0.02).abs() < 1e-9);
        assert!((r.above[2] - p.above[2]).abs() < 1e-9);
        assert!((r.top[2] - r.grasp[2] - m.lift_height).abs() < 1e-9);
        // From the first grasp: up, across, down.
        let q = arm
            .inverse_nearest(&pose_to_iso(&p.grasp), &p.clear_q)
            .unwrap();
        let [up, across, down] = regrasp_motions(&arm, &bin, &m, &p, &r, &q).unwrap();
        assert!(matches!(up, Motion::MoveL { pose, .. } if pose == p.above));
        assert!(matches!(across, Motion::MoveL { pose, .. } if pose == r.above));
        assert!(matches!(down, Motion::MoveL { pose, .. } if pose == r.grasp));
        // Deeper than the floor clearance, or a place whose hand leaves
        // the bin, is refused.
        let deeper = GraspAt {
            deeper: 0.01,
            ..GraspAt::default()
        };
        let e = plan_trial_at(&arm, &hand, &bin, &m, pre, &home(), deeper).unwrap_err();
        assert!(e.to_string().contains("never deeper"), "{e}");
        let out = GraspAt {
            shift: [bin.inner[0] / 2.0, 0.0],
            deeper: 0.0,
        };
        let e = plan_trial_at(&arm, &hand, &bin, &m, pre, &home(), out).unwrap_err();
        assert!(matches!(e, PlanError::OutsideBin { .. }), "{e}");
        // Asked to go there, the re-grasp stays where it is, at the depth
        // asked; a place that fits is gone to.
        let (here, plan) =
            regrasp_place(&arm, &hand, &bin, &m, pre, &home(), at, out.shift, -0.01).unwrap();
        assert_eq!(here.shift, at.shift);
        assert_eq!(here.deeper, -0.01);
        assert!((plan.grasp[0] - r.grasp[0]).abs() < 1e-9);
        let (there, _) =
            regrasp_place(&arm, &hand, &bin, &m, pre, &home(), at, [-0.04, 0.0], 0.0).unwrap();
        assert_eq!(there.shift, [0.0, -0.04]);
    }

    #[test]
    fn bad_bins_pre_grasps_and_speeds_are_named() {
        assert!(Bin::parse("0.1,-0.5,0", 0.15)
            .unwrap_err()
            .to_string()
            .contains("five numbers"));
        assert!(Bin::parse("0.1,-0.5,0,0,0.3", 0.15)
            .unwrap_err()
            .to_string()
            .contains("positive"));
        assert!(PreGraspDeg::parse("40,60,60")
            .unwrap_err()
            .to_string()
            .contains("four numbers"));
        let e = PreGraspDeg::parse("40,160,60,60").unwrap_err().to_string();
        assert!(e.contains("f1_inner"), "{e}");
        assert!(Moves::default().scaled(1.5).is_err());
    }

    #[test]
    fn a_motion_over_the_caps_or_out_of_the_workspace_is_refused_before_it_is_sent() {
        let (arm, hand) = (ArmModel::default(), HandModel::default());
        let pre = PreGraspDeg::parse("40,60,60,60").unwrap();
        let fast = Moves {
            lift_speed: 0.8,
            ..Moves::default()
        };
        let e = plan_trial(&arm, &hand, &sim_bin(), &fast, pre, &home()).unwrap_err();
        assert!(
            matches!(e, PlanError::Safety(SafetyError::OverCap { .. })),
            "{e}"
        );
        // A start far from the bin: the first movej's path leaves the box.
        let mut away = home();
        away[0] += 1.5;
        let e = plan_trial(&arm, &hand, &sim_bin(), &Moves::default(), pre, &away).unwrap_err();
        assert!(
            matches!(e, PlanError::Safety(SafetyError::OutOfWorkspace { .. })),
            "{e}"
        );
        // A pre-shape too wide for the bin at the grasp depth.
        let narrow = Bin {
            inner: [0.08, 0.08],
            ..sim_bin()
        };
        let e = plan_trial(&arm, &hand, &narrow, &Moves::default(), pre, &home()).unwrap_err();
        assert!(matches!(e, PlanError::OutsideBin { .. }), "{e}");
    }
}
