//! What `handful model hand` and `handful model arm` print: the models'
//! answers as serialisable reports with a text form for people.

use std::fmt;

use serde::Serialize;

use crate::arm::{iso_to_pose, pose_to_iso, ArmModel, IkError, UrPose};
use crate::hand::{joint, HandModel, JointRangeError, Pad, PlacedCell};
use crate::msg::{ARM_JOINTS, HAND_JOINTS};

/// The `p` quantile (0..=1) of `sorted` by nearest rank; None when empty.
pub fn percentile(sorted: &[f64], p: f64) -> Option<f64> {
    (!sorted.is_empty()).then(|| sorted[((sorted.len() - 1) as f64 * p).round() as usize])
}

/// The Wilson score interval at 95 % for `successes` of `trials`
/// (a proportion's interval that stays inside 0..1 and is sound for small
/// counts); [0, 1] when there are no trials.
pub fn wilson95(successes: u64, trials: u64) -> [f64; 2] {
    if trials == 0 {
        return [0.0, 1.0];
    }
    let z = 1.959_963_984_540_054_f64;
    let n = trials as f64;
    let p = successes.min(trials) as f64 / n;
    let centre = p + z * z / (2.0 * n);
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt();
    let d = 1.0 + z * z / n;
    // At none and at all the bound is exactly 0 or 1 (rounding aside).
    let lo = if successes == 0 {
        0.0
    } else {
        ((centre - half) / d).max(0.0)
    };
    let hi = if successes >= trials {
        1.0
    } else {
        ((centre + half) / d).min(1.0)
    };
    [lo, hi]
}

/// Parses `N` comma-separated numbers, e.g. a joint vector on the command
/// line, naming what was expected when it fails.
pub fn parse_list<const N: usize>(text: &str, what: &str) -> Result<[f64; N], String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != N {
        return Err(format!(
            "expected {N} comma-separated values for {what}, got {}: {text:?}",
            parts.len()
        ));
    }
    let mut out = [0.0; N];
    for (i, p) in parts.iter().enumerate() {
        out[i] = p
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("value {} of {what} is not a finite number: {p:?}", i + 1))?;
    }
    Ok(out)
}

/// Angles as given on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum AngleUnit {
    Rad,
    Deg,
}

impl AngleUnit {
    pub fn to_rad<const N: usize>(self, v: [f64; N]) -> [f64; N] {
        match self {
            AngleUnit::Rad => v,
            AngleUnit::Deg => v.map(f64::to_radians),
        }
    }
}

/// One finger's grasp-volume points in the hand frame.
#[derive(Clone, Debug, Serialize)]
pub struct FingerPoints {
    pub finger: &'static str,
    /// Inner joint (metacarpophalangeal), m.
    pub m: [f64; 3],
    /// Outer joint (distal), m.
    pub d: [f64; 3],
    /// Fingertip, m.
    pub p: [f64; 3],
}

/// Forward kinematics of the hand for one reading.
#[derive(Clone, Debug, Serialize)]
pub struct HandReport {
    /// The reading, rad, in `HandState::joints` order.
    pub joints: [f64; HAND_JOINTS],
    pub joint_names: [&'static str; HAND_JOINTS],
    pub fingers: Vec<FingerPoints>,
    /// The seven bodies (palm, then inner and outer link of F1, F2, F3):
    /// each link's frame in the hand frame (its joint turns about the
    /// frame's z axis at its origin) and its box in that frame.
    pub links: Vec<PlacedLink>,
    /// All 96 tactile cells in the hand frame, pad by pad.
    pub cells: Vec<PlacedCell>,
    /// Whether the text form lists every cell.
    #[serde(skip)]
    pub list_cells: bool,
}

/// A body of the hand model where a reading puts it.
#[derive(Clone, Debug, Serialize)]
pub struct PlacedLink {
    pub name: &'static str,
    /// The link frame's origin in the hand frame, m.
    pub position: [f64; 3],
    /// The link frame's orientation, quaternion x, y, z, w.
    pub orientation: [f64; 4],
    /// The body's box in the link frame: centre and half extents, m.
    pub box_centre: [f64; 3],
    pub box_half_extents: [f64; 3],
}

pub fn hand_report(
    model: &HandModel,
    joints: [f64; HAND_JOINTS],
    list_cells: bool,
) -> Result<HandReport, JointRangeError> {
    model.check_joints(&joints)?;
    let pose = model.forward(&joints);
    let fingers = ["f1", "f2", "f3"]
        .iter()
        .zip(pose.fingers.iter())
        .map(|(name, f)| FingerPoints {
            finger: name,
            m: f.m().coords.into(),
            d: f.d().coords.into(),
            p: f.p().coords.into(),
        })
        .collect();
    Ok(HandReport {
        joints,
        joint_names: joint::NAMES,
        fingers,
        links: placed_links(model, &pose),
        cells: model.tactile_cells(&pose),
        list_cells,
    })
}

fn placed_links(model: &HandModel, pose: &crate::hand::HandPose) -> Vec<PlacedLink> {
    let (palm, inner, outer) = (model.palm_body(), model.inner_body(), model.outer_body());
    let mut frames = vec![(pose.palm, palm)];
    for f in &pose.fingers {
        frames.push((f.inner, inner));
        frames.push((f.outer, outer));
    }
    frames
        .into_iter()
        .zip(
            joint::NAMES
                .iter()
                .map(|n| if *n == "spread" { "palm" } else { n }),
        )
        .map(|((frame, body), name)| {
            let q = frame.rotation.quaternion();
            PlacedLink {
                name,
                position: frame.translation.vector.into(),
                orientation: [q.i, q.j, q.k, q.w],
                box_centre: body.centre,
                box_half_extents: body.half_extents,
            }
        })
        .collect()
}

fn v3(v: &[f64; 3]) -> String {
    format!("({:+.4}, {:+.4}, {:+.4})", v[0], v[1], v[2])
}

impl fmt::Display for HandReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "Barrett BH8-282, hand frame (m); joints:")?;
        for (name, v) in self.joint_names.iter().zip(self.joints) {
            writeln!(f, "  {name:<9} {v:+.4} rad  {:+8.2} deg", v.to_degrees())?;
        }
        writeln!(
            f,
            "\n{:<6}{:<28}{:<28}{:<28}",
            "", "M (inner joint)", "D (outer joint)", "P (fingertip)"
        )?;
        for p in &self.fingers {
            writeln!(
                f,
                "{:<6}{:<28}{:<28}{:<28}",
                p.finger,
                v3(&p.m),
                v3(&p.d),
                v3(&p.p)
            )?;
        }
        writeln!(f, "\ntactile cells: {} (24 per pad)", self.cells.len())?;
        let shown: Vec<&PlacedCell> = if self.list_cells {
            self.cells.iter().collect()
        } else {
            Pad::ALL
                .iter()
                .filter_map(|pad| self.cells.iter().find(|c| c.pad == *pad))
                .collect()
        };
        writeln!(
            f,
            "  {:<5}{:>5}{:>5}{:>5}  {:<28}{:<28}",
            "pad", "cell", "row", "col", "centre", "normal"
        )?;
        for c in shown {
            writeln!(
                f,
                "  {:<5}{:>5}{:>5}{:>5}  {:<28}{:<28}",
                c.pad.name(),
                c.index,
                c.row,
                c.col,
                v3(&c.centre),
                v3(&c.normal)
            )?;
        }
        if !self.list_cells {
            writeln!(f, "  (first cell of each pad; --cells lists all 96)")?;
        }
        Ok(())
    }
}

/// Forward kinematics of the arm.
#[derive(Clone, Debug, Serialize)]
pub struct ArmFkReport {
    pub q: [f64; ARM_JOINTS],
    /// Origin of each DH frame 1..6, base frame, m.
    pub link_origins: Vec<[f64; 3]>,
    pub flange: UrPose,
    pub tcp: UrPose,
    pub hand: UrPose,
}

/// Forward kinematics of `q`, refused where a joint lies outside the
/// arm's limits (or is not a number).
pub fn arm_fk_report(model: &ArmModel, q: [f64; ARM_JOINTS]) -> Result<ArmFkReport, IkError> {
    if let Some(k) = q
        .iter()
        .position(|v| v.is_nan() || v.abs() > model.joint_limit + 1e-12)
    {
        return Err(IkError::JointOutOfLimits {
            joint: k + 1,
            deg: q[k].to_degrees(),
            limit_deg: model.joint_limit.to_degrees(),
        });
    }
    let pose = model.forward(&q);
    Ok(ArmFkReport {
        q,
        link_origins: pose
            .links
            .iter()
            .map(|l| l.translation.vector.into())
            .collect(),
        flange: iso_to_pose(&pose.flange),
        tcp: iso_to_pose(&pose.tcp),
        hand: iso_to_pose(&pose.hand),
    })
}

fn pose6(p: &UrPose) -> String {
    format!(
        "xyz ({:+.4}, {:+.4}, {:+.4}) m  rotvec ({:+.4}, {:+.4}, {:+.4}) rad",
        p[0], p[1], p[2], p[3], p[4], p[5]
    )
}

fn q6(q: &[f64; ARM_JOINTS]) -> String {
    let deg: Vec<String> = q
        .iter()
        .map(|v| format!("{:+8.2}", v.to_degrees()))
        .collect();
    format!("[{}] deg", deg.join(","))
}

impl fmt::Display for ArmFkReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "UR5e forward kinematics, base frame")?;
        writeln!(f, "  q       {}", q6(&self.q))?;
        writeln!(f, "  flange  {}", pose6(&self.flange))?;
        writeln!(f, "  tcp     {}", pose6(&self.tcp))?;
        writeln!(f, "  hand    {}", pose6(&self.hand))?;
        for (i, o) in self.link_origins.iter().enumerate() {
            writeln!(f, "  frame {} origin {}", i + 1, v3(o))?;
        }
        Ok(())
    }
}

/// Inverse kinematics of the arm.
#[derive(Clone, Debug, Serialize)]
pub struct ArmIkReport {
    pub target_tcp: UrPose,
    pub seed: [f64; ARM_JOINTS],
    /// Every solution, each joint in (-pi, pi].
    pub solutions: Vec<[f64; ARM_JOINTS]>,
    /// The solution nearest the seed, unwrapped towards it.
    pub nearest: [f64; ARM_JOINTS],
    /// Position error of `nearest` through forward kinematics, m.
    pub residual_m: f64,
}

pub fn arm_ik_report(
    model: &ArmModel,
    tcp: UrPose,
    seed: [f64; ARM_JOINTS],
) -> Result<ArmIkReport, IkError> {
    let target = pose_to_iso(&tcp);
    let solutions = model.inverse_tcp(&target, seed[5])?;
    let nearest = model.inverse_nearest(&target, &seed)?;
    let reached = model.forward(&nearest).tcp;
    Ok(ArmIkReport {
        target_tcp: tcp,
        seed,
        solutions,
        nearest,
        residual_m: (reached.translation.vector - target.translation.vector).norm(),
    })
}

impl fmt::Display for ArmIkReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "UR5e inverse kinematics")?;
        writeln!(f, "  target tcp  {}", pose6(&self.target_tcp))?;
        writeln!(f, "  seed        {}", q6(&self.seed))?;
        writeln!(f, "  nearest     {}", q6(&self.nearest))?;
        writeln!(f, "  residual    {:.3e} m", self.residual_m)?;
        writeln!(f, "  all {} solutions:", self.solutions.len())?;
        for s in &self.solutions {
            writeln!(f, "    {}", q6(s))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_wilson_interval_matches_published_values() {
        // 8 of 10: 0.4902..0.9433 (Wilson's formula, z = 1.96).
        let [lo, hi] = wilson95(8, 10);
        assert!(
            (lo - 0.4902).abs() < 1e-4 && (hi - 0.9433).abs() < 1e-4,
            "{lo} {hi}"
        );
        // None and all of 20 stay inside 0..1 and are not degenerate.
        let [lo, hi] = wilson95(0, 20);
        assert!(lo == 0.0 && (hi - 0.1611).abs() < 1e-4, "{hi}");
        let [lo, hi] = wilson95(20, 20);
        assert!((lo - 0.8389).abs() < 1e-4 && hi == 1.0, "{lo}");
        assert_eq!(wilson95(0, 0), [0.0, 1.0]);
    }

    #[test]
    fn lists_parse_and_name_their_errors() {
        assert_eq!(parse_list::<3>("1, 2,3", "x").unwrap(), [1.0, 2.0, 3.0]);
        let e = parse_list::<7>("1,2,3", "the hand joints").unwrap_err();
        assert!(e.contains("expected 7") && e.contains("got 3"), "{e}");
        let e = parse_list::<2>("1,abc", "q").unwrap_err();
        assert!(e.contains("value 2") && e.contains("abc"), "{e}");
        assert!(parse_list::<1>("nan", "q").is_err());
        assert!(parse_list::<1>("inf", "q").is_err());
    }

    #[test]
    fn hand_report_carries_points_and_cells() {
        let r = hand_report(&HandModel::default(), [0.0; 7], false).unwrap();
        let m3 = r.fingers[2].m;
        assert!((m3[0]).abs() + (m3[1] - 0.05).abs() + (m3[2] - 0.084).abs() < 1e-12);
        assert_eq!(r.cells.len(), 96);
        let text = r.to_string();
        assert!(text.contains("f3") && text.contains("(+0.0000, +0.0500, +0.0840)"));
        assert!(text.contains("--cells lists all 96"));
        let all = hand_report(&HandModel::default(), [0.0; 7], true).unwrap();
        assert!(all.to_string().lines().count() > 96);
        let json = serde_json::to_value(&r).unwrap();
        assert_eq!(json["cells"].as_array().unwrap().len(), 96);
        assert_eq!(json["cells"][24]["pad"], "f1");
    }

    #[test]
    fn hand_report_refuses_out_of_range_joints() {
        let mut j = [0.0; 7];
        j[2] = 2.0;
        let e = hand_report(&HandModel::default(), j, false).unwrap_err();
        assert_eq!(e.name, "f1_outer");
    }

    #[test]
    fn arm_reports_agree_with_each_other() {
        let arm = ArmModel::default();
        let q = [0.3, -1.2, 1.5, -1.9, -1.6, 0.4];
        let fk = arm_fk_report(&arm, q).unwrap();
        let ik = arm_ik_report(&arm, fk.tcp, [0.0, -1.0, 1.0, -1.5, -1.5, 0.0]).unwrap();
        assert!(ik.residual_m < 1e-9);
        for (got, want) in ik.nearest.iter().zip(q) {
            assert!((got - want).abs() < 1e-6, "{ik:?}");
        }
        assert!(ik.to_string().contains("nearest"));
        assert!(fk.to_string().contains("flange"));
    }

    #[test]
    fn arm_forward_refuses_joints_beyond_the_limits() {
        let arm = ArmModel::default();
        let e = arm_fk_report(&arm, [0.0, 0.0, 100.0, 0.0, 0.0, 0.0]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "q3 = 5729.6 deg is outside the joint limits of +-360 deg"
        );
        let nan = arm_fk_report(&arm, [f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0]).unwrap_err();
        assert!(nan.to_string().starts_with("q1 = NaN deg"), "{nan}");
        let turn = std::f64::consts::TAU;
        assert!(arm_fk_report(&arm, [turn, -turn, 0.0, 0.0, 0.0, 0.0]).is_ok());
    }
}
