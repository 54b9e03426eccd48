//! URScript motions: the few a trial needs (`movej`, `movel`, `stopj`,
//! `stopl`), written as the UR manuals spell them and read back by the
//! virtual controller, which accepts this subset and names what it does
//! not; and the safety envelope every motion is checked against before it
//! is sent.
//!
//! Units as URScript's: joint positions rad, speeds rad/s and
//! accelerations rad/s^2 for `movej`/`stopj`; poses `p[x, y, z, rx, ry,
//! rz]` (m, rotation vector in rad), speeds m/s and accelerations m/s^2
//! for `movel`/`stopl`.

use std::fmt;

use handful_core::arm::{pose_to_iso, ArmModel, UrPose};

/// The manuals' defaults for a `movej` (rad/s^2, rad/s).
pub const MOVEJ_DEFAULT: (f64, f64) = (1.4, 1.05);
/// The manuals' defaults for a `movel` (m/s^2, m/s).
pub const MOVEL_DEFAULT: (f64, f64) = (1.2, 0.25);
/// The UR5e's joint speed limit, 180 deg/s.
pub const JOINT_SPEED_MAX: f64 = std::f64::consts::PI;

/// One motion command.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Motion {
    /// Move to joint positions `q`, linear in joint space.
    MoveJ { q: [f64; 6], a: f64, v: f64 },
    /// Move the TCP to `pose` along a straight line.
    MoveL { pose: UrPose, a: f64, v: f64 },
    /// Stop, decelerating the joints at `a`.
    StopJ { a: f64 },
    /// Stop, decelerating the TCP at `a`.
    StopL { a: f64 },
}

fn list(v: &[f64]) -> String {
    let items: Vec<String> = v.iter().map(|x| format!("{x:.6}")).collect();
    items.join(", ")
}

impl fmt::Display for Motion {
    /// One line of URScript.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Motion::MoveJ { q, a, v } => write!(f, "movej([{}], a={a:.6}, v={v:.6})", list(q)),
            Motion::MoveL { pose, a, v } => {
                write!(f, "movel(p[{}], a={a:.6}, v={v:.6})", list(pose))
            }
            Motion::StopJ { a } => write!(f, "stopj({a:.6})"),
            Motion::StopL { a } => write!(f, "stopl({a:.6})"),
        }
    }
}

/// Why a line of URScript was not taken.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScriptError {
    #[error("line {line}: {what} is not accepted by the virtual controller (it takes movej, movel, stopj and stopl)")]
    Unsupported { line: usize, what: String },
    #[error("line {line}: {why}: {text}")]
    Malformed {
        line: usize,
        why: String,
        text: String,
    },
}

/// A call's arguments: positional, then `name=value`.
struct Args {
    positional: Vec<Value>,
    named: Vec<(String, Value)>,
}

#[derive(Clone, Debug, PartialEq)]
enum Value {
    Number(f64),
    /// `[..]` (joints) or `p[..]` (a pose).
    List {
        pose: bool,
        items: Vec<f64>,
    },
}

/// Splits at top-level commas (not inside brackets).
fn split_args(s: &str) -> Vec<&str> {
    let (mut depth, mut start, mut out) = (0i32, 0usize, Vec::new());
    for (i, c) in s.char_indices() {
        match c {
            '[' => depth += 1,
            ']' => depth -= 1,
            ',' if depth == 0 => {
                out.push(s[start..i].trim());
                start = i + 1;
            }
            _ => {}
        }
    }
    let last = s[start..].trim();
    if !last.is_empty() || !out.is_empty() {
        out.push(last);
    }
    out
}

fn value(s: &str) -> Result<Value, String> {
    let (pose, rest) = match s.strip_prefix('p') {
        Some(r) if r.trim_start().starts_with('[') => (true, r.trim_start()),
        _ => (false, s),
    };
    if let Some(inner) = rest.strip_prefix('[').and_then(|r| r.strip_suffix(']')) {
        let items = inner
            .split(',')
            .map(|x| {
                x.trim()
                    .parse::<f64>()
                    .map_err(|_| format!("{x:?} is not a number"))
            })
            .collect::<Result<Vec<_>, _>>()?;
        return Ok(Value::List { pose, items });
    }
    s.parse::<f64>()
        .map(Value::Number)
        .map_err(|_| format!("{s:?} is not a number or a list"))
}

fn args(s: &str) -> Result<Args, String> {
    let mut a = Args {
        positional: Vec::new(),
        named: Vec::new(),
    };
    for part in split_args(s) {
        if part.is_empty() {
            return Err("an empty argument".into());
        }
        match part.split_once('=') {
            Some((name, v)) if !name.contains('[') => {
                a.named.push((name.trim().to_string(), value(v.trim())?))
            }
            _ => {
                if !a.named.is_empty() {
                    return Err("a positional argument after a named one".into());
                }
                a.positional.push(value(part)?)
            }
        }
    }
    Ok(a)
}

impl Args {
    /// Argument `i` by position or `name`, else `default`.
    fn number(&self, i: usize, name: &str, default: Option<f64>) -> Result<f64, String> {
        let v = self
            .named
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v)
            .or(self.positional.get(i));
        match (v, default) {
            (Some(Value::Number(x)), _) if x.is_finite() => Ok(*x),
            (Some(_), _) => Err(format!("{name} must be a finite number")),
            (None, Some(d)) => Ok(d),
            (None, None) => Err(format!("{name} is missing")),
        }
    }

    fn six(&self, pose: bool) -> Result<[f64; 6], String> {
        match self.positional.first() {
            Some(Value::List { pose: p, items })
                if *p == pose && items.len() == 6 && items.iter().all(|x| x.is_finite()) =>
            {
                let mut out = [0.0; 6];
                out.copy_from_slice(items);
                Ok(out)
            }
            Some(Value::List { pose: true, .. }) if !pose => {
                Err("movej takes joint positions [..], not a pose p[..]".into())
            }
            Some(Value::List { pose: false, .. }) if pose => {
                Err("movel takes a pose p[..], not joint positions".into())
            }
            _ => Err("the target must be six finite numbers".into()),
        }
    }

    /// Refuses names the call does not take, and a nonzero time or blend
    /// radius (the virtual controller moves by speed and acceleration
    /// only, stopping at each target).
    fn only(&self, names: &[&str], positional: usize) -> Result<(), String> {
        if self.positional.len() > positional {
            return Err(format!(
                "{} arguments, at most {positional} by position",
                self.positional.len()
            ));
        }
        for (n, v) in &self.named {
            if names.contains(&n.as_str()) {
                continue;
            }
            match (n.as_str(), v) {
                ("t" | "r", Value::Number(x)) if *x == 0.0 => {}
                ("t", _) => return Err("a move by time t is not accepted; give a and v".into()),
                ("r", _) => {
                    return Err(
                        "a blend radius r is not accepted; moves stop at their targets".into(),
                    )
                }
                _ => return Err(format!("no argument {n}")),
            }
        }
        Ok(())
    }
}

/// Reads one line of URScript: a motion, or None for a blank line or a
/// comment.
pub fn parse_line(text: &str, line: usize) -> Result<Option<Motion>, ScriptError> {
    let code = text.split('#').next().unwrap_or_default().trim();
    if code.is_empty() {
        return Ok(None);
    }
    let malformed = |why: String| ScriptError::Malformed {
        line,
        why,
        text: code.to_string(),
    };
    let Some((name, rest)) = code.split_once('(') else {
        return Err(ScriptError::Unsupported {
            line,
            what: format!("{code:?}"),
        });
    };
    let name = name.trim();
    if !["movej", "movel", "stopj", "stopl"].contains(&name) {
        return Err(ScriptError::Unsupported {
            line,
            what: format!("{name}()"),
        });
    }
    let Some(inner) = rest.trim_end().strip_suffix(')') else {
        return Err(malformed("no closing parenthesis".into()));
    };
    let a = args(inner).map_err(&malformed)?;
    let motion = match name {
        "movej" => {
            a.only(&["a", "v"], 3).map_err(&malformed)?;
            Motion::MoveJ {
                q: a.six(false).map_err(&malformed)?,
                a: a.number(1, "a", Some(MOVEJ_DEFAULT.0))
                    .map_err(&malformed)?,
                v: a.number(2, "v", Some(MOVEJ_DEFAULT.1))
                    .map_err(&malformed)?,
            }
        }
        "movel" => {
            a.only(&["a", "v"], 3).map_err(&malformed)?;
            Motion::MoveL {
                pose: a.six(true).map_err(&malformed)?,
                a: a.number(1, "a", Some(MOVEL_DEFAULT.0))
                    .map_err(&malformed)?,
                v: a.number(2, "v", Some(MOVEL_DEFAULT.1))
                    .map_err(&malformed)?,
            }
        }
        "stopj" | "stopl" => {
            a.only(&["a"], 1).map_err(&malformed)?;
            let acc = a.number(0, "a", None).map_err(&malformed)?;
            if name == "stopj" {
                Motion::StopJ { a: acc }
            } else {
                Motion::StopL { a: acc }
            }
        }
        _ => unreachable!("the names are checked above"),
    };
    Ok(Some(motion))
}

/// Reads what a client sends the controller: lines of motions, or one
/// program `def name():` ... `end` of them.
pub fn parse_program(text: &str) -> Result<Vec<Motion>, ScriptError> {
    let mut out = Vec::new();
    let mut in_def = false;
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let code = raw.split('#').next().unwrap_or_default().trim();
        if let Some(head) = code.strip_prefix("def ") {
            if in_def || !head.trim_end().ends_with("):") {
                return Err(ScriptError::Malformed {
                    line,
                    why: "a program is one `def name():` block".into(),
                    text: code.to_string(),
                });
            }
            in_def = true;
            continue;
        }
        if code == "end" && in_def {
            in_def = false;
            continue;
        }
        if let Some(m) = parse_line(raw, line)? {
            out.push(m);
        }
    }
    if in_def {
        return Err(ScriptError::Malformed {
            line: text.lines().count(),
            why: "the program has no `end`".into(),
            text: String::new(),
        });
    }
    Ok(out)
}

/// A box in the arm's base frame, m.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Workspace {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl Workspace {
    pub fn contains(&self, p: [f64; 3]) -> bool {
        (0..3).all(|i| p[i] >= self.min[i] && p[i] <= self.max[i])
    }
}

/// What a motion may do: where the TCP may go, and the speed and
/// acceleration caps (below the arm's own limits: a first run on a real
/// robot goes slower than the manuals' defaults).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SafetyLimits {
    pub workspace: Workspace,
    /// rad/s and rad/s^2, for movej and stopj.
    pub joint_speed: f64,
    pub joint_acc: f64,
    /// m/s and m/s^2, for movel and stopl.
    pub tcp_speed: f64,
    pub tcp_acc: f64,
}

/// Why a motion was not sent.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SafetyError {
    #[error("{motion}: {what} {value:.3} exceeds the cap {cap:.3}")]
    OverCap {
        motion: String,
        what: &'static str,
        value: f64,
        cap: f64,
    },
    #[error("{motion}: {what} must be positive, not {value}")]
    NotPositive {
        motion: String,
        what: &'static str,
        value: f64,
    },
    #[error("{motion}: the TCP would pass ({x:.3}, {y:.3}, {z:.3}) m, outside the workspace {min:?} to {max:?}")]
    OutOfWorkspace {
        motion: String,
        x: f64,
        y: f64,
        z: f64,
        min: [f64; 3],
        max: [f64; 3],
    },
}

/// Points checked along a motion's path.
const PATH_SAMPLES: usize = 64;

impl SafetyLimits {
    /// Checks `m`, from the joint positions `from`, before it is sent:
    /// its speed and acceleration against the caps, and every point of
    /// its path (linear in joint space for movej, a straight line for
    /// movel) against the workspace.
    pub fn check(&self, arm: &ArmModel, from: &[f64; 6], m: &Motion) -> Result<(), SafetyError> {
        let name = m.to_string();
        let cap = |what: &'static str, value: f64, cap: f64| -> Result<(), SafetyError> {
            if value.is_nan() || value <= 0.0 {
                return Err(SafetyError::NotPositive {
                    motion: name.clone(),
                    what,
                    value,
                });
            }
            if value > cap {
                return Err(SafetyError::OverCap {
                    motion: name.clone(),
                    what,
                    value,
                    cap,
                });
            }
            Ok(())
        };
        let inside = |p: [f64; 3]| -> Result<(), SafetyError> {
            if self.workspace.contains(p) {
                Ok(())
            } else {
                Err(SafetyError::OutOfWorkspace {
                    motion: name.clone(),
                    x: p[0],
                    y: p[1],
                    z: p[2],
                    min: self.workspace.min,
                    max: self.workspace.max,
                })
            }
        };
        let tcp_at = |q: &[f64; 6]| {
            let t = arm.forward(q).tcp.translation.vector;
            [t.x, t.y, t.z]
        };
        match m {
            Motion::MoveJ { q, a, v } => {
                cap(
                    "joint speed (rad/s)",
                    *v,
                    self.joint_speed.min(JOINT_SPEED_MAX),
                )?;
                cap("joint acceleration (rad/s^2)", *a, self.joint_acc)?;
                for k in 0..=PATH_SAMPLES {
                    let s = k as f64 / PATH_SAMPLES as f64;
                    let mut at = [0.0; 6];
                    for j in 0..6 {
                        at[j] = from[j] + s * (q[j] - from[j]);
                    }
                    inside(tcp_at(&at))?;
                }
            }
            Motion::MoveL { pose, a, v } => {
                cap("TCP speed (m/s)", *v, self.tcp_speed)?;
                cap("TCP acceleration (m/s^2)", *a, self.tcp_acc)?;
                let start = tcp_at(from);
                let end = pose_to_iso(pose).translation.vector;
                for k in 0..=PATH_SAMPLES {
                    let s = k as f64 / PATH_SAMPLES as f64;
                    inside([
                        start[0] + s * (end.x - start[0]),
                        start[1] + s * (end.y - start[1]),
                        start[2] + s * (end.z - start[2]),
                    ])?;
                }
            }
            // Stopping is always allowed; only its deceleration is capped
            // from below by nothing and from above by the arm's own.
            Motion::StopJ { a } => cap("joint deceleration (rad/s^2)", *a, f64::INFINITY)?,
            Motion::StopL { a } => cap("TCP deceleration (m/s^2)", *a, f64::INFINITY)?,
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn motions_read_back_as_written() {
        let all = [
            Motion::MoveJ {
                q: [0.1, -1.2, 1.3, -1.7, -1.57, 0.0],
                a: 0.5,
                v: 0.3,
            },
            Motion::MoveL {
                pose: [0.4, -0.1, 0.3, 0.0, 3.0, 0.0],
                a: 0.4,
                v: 0.05,
            },
            Motion::StopJ { a: 2.0 },
            Motion::StopL { a: 1.5 },
        ];
        for m in all {
            let text = m.to_string();
            assert_eq!(parse_line(&text, 1).unwrap(), Some(m), "{text}");
        }
    }

    #[test]
    fn the_manuals_spellings_and_defaults_are_taken() {
        let m = parse_line("  movej([0,0,0,0,0,0])  # home", 3)
            .unwrap()
            .unwrap();
        assert_eq!(
            m,
            Motion::MoveJ {
                q: [0.0; 6],
                a: MOVEJ_DEFAULT.0,
                v: MOVEJ_DEFAULT.1
            }
        );
        let m = parse_line("movel(p[0.3, 0.1, 0.2, 0, 3.0, 0], 0.3, 0.1, t=0, r=0)", 1)
            .unwrap()
            .unwrap();
        assert_eq!(
            m,
            Motion::MoveL {
                pose: [0.3, 0.1, 0.2, 0.0, 3.0, 0.0],
                a: 0.3,
                v: 0.1
            }
        );
        assert_eq!(parse_line("# nothing", 1).unwrap(), None);
        let p = parse_program("def trial():\n  movej([0,0,0,0,0,0], a=1, v=1)\n  stopl(2)\nend\n")
            .unwrap();
        assert_eq!(p.len(), 2);
    }

    #[test]
    fn what_is_not_taken_is_named() {
        let e = parse_line("speedl([0.1,0,0,0,0,0], 0.5, 1)", 7).unwrap_err();
        assert!(
            e.to_string().contains("line 7: speedl() is not accepted"),
            "{e}"
        );
        let e = parse_line("movel(p[0.3,0.1,0.2,0,3.1,0], a=1, v=0.1, r=0.02)", 1).unwrap_err();
        assert!(e.to_string().contains("blend radius"), "{e}");
        let e = parse_line("movej(p[0.3,0.1,0.2,0,3.1,0])", 1).unwrap_err();
        assert!(e.to_string().contains("not a pose"), "{e}");
        let e = parse_line("movej([0,0,0,0,0])", 1).unwrap_err();
        assert!(e.to_string().contains("six finite numbers"), "{e}");
        let e = parse_line("movej([0,0,0,0,0,0], a=nan)", 1).unwrap_err();
        assert!(e.to_string().contains("a must be a finite number"), "{e}");
        let e = parse_line("stopl()", 1).unwrap_err();
        assert!(e.to_string().contains("a is missing"), "{e}");
        let e = parse_line("set_digital_out(0, True)", 2).unwrap_err();
        assert!(
            e.to_string().contains("set_digital_out() is not accepted"),
            "{e}"
        );
        let e = parse_program("def a():\n movej([0,0,0,0,0,0])\n").unwrap_err();
        assert!(e.to_string().contains("no `end`"), "{e}");
    }

    fn limits() -> SafetyLimits {
        SafetyLimits {
            workspace: Workspace {
                min: [-0.8, -0.8, 0.05],
                max: [0.8, 0.8, 0.9],
            },
            joint_speed: 0.5,
            joint_acc: 1.0,
            tcp_speed: 0.1,
            tcp_acc: 0.5,
        }
    }

    #[test]
    fn caps_and_the_workspace_are_checked_along_the_path() {
        let arm = ArmModel::default();
        let h = std::f64::consts::FRAC_PI_2;
        let home = [0.0, -h, h, -h, -h, 0.0];
        let start = arm.forward(&home).tcp.translation.vector;
        let l = limits();
        assert!(
            l.workspace.contains([start.x, start.y, start.z]),
            "{start:?}"
        );
        let ok = Motion::MoveJ {
            q: [0.2, -1.5, 1.5, -h, -h, 0.0],
            a: 0.5,
            v: 0.4,
        };
        l.check(&arm, &home, &ok).unwrap();
        let fast = Motion::MoveJ {
            q: [0.2, -1.5, 1.5, -h, -h, 0.0],
            a: 0.5,
            v: 0.6,
        };
        assert!(matches!(
            l.check(&arm, &home, &fast),
            Err(SafetyError::OverCap { .. })
        ));
        // Down through the table: the straight line leaves the box.
        let down = Motion::MoveL {
            pose: [start.x, start.y, -0.2, 0.0, 3.0, 0.0],
            a: 0.2,
            v: 0.05,
        };
        let e = l.check(&arm, &home, &down).unwrap_err();
        assert!(matches!(e, SafetyError::OutOfWorkspace { .. }), "{e}");
        let zero = Motion::StopL { a: 0.0 };
        assert!(matches!(
            l.check(&arm, &home, &zero),
            Err(SafetyError::NotPositive { .. })
        ));
    }
}
