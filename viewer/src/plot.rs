//! `handful plot trial`: one trial of an MCAP trial log as PNG pictures
//! (plotters), for a reader without Rerun: the tactile pads at the
//! decision moment and after the lift, the joints over the trial, and each
//! method's estimate against the label.

use std::collections::BTreeMap;
use std::path::Path;

use plotters::prelude::*;
use serde::Serialize;

use handful_core::font::ensure_font;
use handful_core::hand::{joint, Pad};
use handful_core::msg::{
    AnyMessage, CountEstimate, HandState, TrialEvent, TrialPhase, CELLS_PER_PAD,
};
use handful_core::topic::RobotName;
use handful_recorder::reader::{scan_file, ReadError, Record};

use crate::paint::{pad_pixels, snake, PAD_NAMES};
use handful_core::colour;

#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error(transparent)]
    Read(#[from] ReadError),
    #[error("{file}: no trial {trial} (the file holds {have})")]
    NoTrial {
        file: String,
        trial: u64,
        have: String,
    },
    #[error("{file}: trial {trial} has no hand states")]
    NoFrames { file: String, trial: u64 },
    #[error("{path}: {why}")]
    Io { path: String, why: String },
    #[error("drawing {path}: {why}")]
    Draw { path: String, why: String },
}

/// What was read of one trial.
#[derive(Clone, Debug, Default)]
pub struct TrialTrace {
    pub robot: Option<RobotName>,
    pub trial_id: u64,
    pub events: Vec<TrialEvent>,
    pub hands: Vec<HandState>,
    pub estimates: Vec<CountEstimate>,
    pub label: Option<u32>,
    pub warnings: Vec<String>,
}

impl TrialTrace {
    fn phase_stamp(&self, phase: TrialPhase) -> Option<u64> {
        self.events
            .iter()
            .rev()
            .find(|e| e.phase == phase)
            .map(|e| e.stamp_ns)
    }

    /// The hand state nearest before `stamp` (the last one when none is).
    fn hand_at(&self, stamp: Option<u64>) -> Option<&HandState> {
        match stamp {
            Some(t) => self
                .hands
                .iter()
                .rev()
                .find(|h| h.stamp_ns <= t)
                .or(self.hands.first()),
            None => self.hands.last(),
        }
    }
}

/// Reads trial `trial` of `file` (of `robot`, or of the first robot that
/// has it).
pub fn read_trial(
    file: &Path,
    trial: u64,
    robot: Option<&RobotName>,
) -> Result<TrialTrace, PlotError> {
    let mut t = TrialTrace {
        trial_id: trial,
        ..TrialTrace::default()
    };
    let mut inside = false;
    let mut seen = std::collections::BTreeSet::new();
    let scan = scan_file(file, &mut |r| {
        let mine = |rb: &RobotName, t: &TrialTrace| {
            robot.is_none_or(|want| want == rb) && t.robot.as_ref().is_none_or(|have| have == rb)
        };
        let Record { robot: rb, msg } = r;
        match msg {
            AnyMessage::Event(e) => {
                if !mine(&rb, &t) {
                    return;
                }
                seen.insert(e.trial_id);
                if e.trial_id != trial {
                    if matches!(e.phase, TrialPhase::Start | TrialPhase::Approach) {
                        inside = false;
                    }
                    return;
                }
                t.robot = Some(rb);
                if matches!(e.phase, TrialPhase::Start | TrialPhase::Approach) {
                    inside = true;
                }
                if e.label.get().is_some() {
                    t.label = e.label.get();
                }
                t.events.push(e);
                if e.phase == TrialPhase::End {
                    inside = false;
                }
            }
            AnyMessage::Hand(h) if inside && mine(&rb, &t) => t.hands.push(h),
            AnyMessage::Estimate(c) if c.trial_id == trial && c.valid && mine(&rb, &t) => {
                t.estimates.push(c)
            }
            _ => {}
        }
    })?;
    // The trial record holds the final word on the label.
    if let Some(rec) = scan
        .trials
        .iter()
        .find(|((rb, id), _)| *id == trial && t.robot.as_ref().is_none_or(|r| r.as_str() == rb))
        .map(|(_, r)| r)
    {
        if rec.label.is_some() {
            t.label = rec.label;
        }
    }
    if !scan.complete {
        t.warnings.push(format!(
            "{}: truncated: the file ends before its footer; plotted what was readable",
            file.display()
        ));
    }
    if t.events.is_empty() {
        let have: Vec<String> = seen.iter().map(u64::to_string).collect();
        return Err(PlotError::NoTrial {
            file: file.display().to_string(),
            trial,
            have: if have.is_empty() {
                "no trials".into()
            } else {
                format!("trials {}", have.join(", "))
            },
        });
    }
    if t.hands.is_empty() {
        return Err(PlotError::NoFrames {
            file: file.display().to_string(),
            trial,
        });
    }
    Ok(t)
}

#[derive(Clone, Debug, Serialize)]
pub struct PlotReport {
    pub file: String,
    pub trial_id: u64,
    pub label: Option<u32>,
    pub hand_states: usize,
    pub estimates: usize,
    pub pngs: Vec<String>,
    pub warnings: Vec<String>,
}

/// Renders trial `trial` of `file` into `out` (created if missing):
/// `trial-<id>-tactile.png`, `-joints.png` and, when the file has
/// estimates, `-estimates.png`.
pub fn plot_trial(
    file: &Path,
    trial: u64,
    robot: Option<&RobotName>,
    out: &Path,
) -> Result<PlotReport, PlotError> {
    let t = read_trial(file, trial, robot)?;
    std::fs::create_dir_all(out).map_err(|e| PlotError::Io {
        path: out.display().to_string(),
        why: e.to_string(),
    })?;
    let draw = |name: &str, f: &dyn Fn(&Path) -> Result<(), String>| {
        let path = out.join(format!("trial-{trial}-{name}.png"));
        f(&path).map_err(|why| PlotError::Draw {
            path: path.display().to_string(),
            why,
        })?;
        Ok::<String, PlotError>(path.display().to_string())
    };
    let mut pngs = vec![
        draw("tactile", &|p| tactile_png(p, &t))?,
        draw("joints", &|p| joints_png(p, &t))?,
    ];
    if !t.estimates.is_empty() {
        pngs.push(draw("estimates", &|p| estimates_png(p, &t))?);
    }
    Ok(PlotReport {
        file: file.display().to_string(),
        trial_id: trial,
        label: t.label,
        hand_states: t.hands.len(),
        estimates: t.estimates.len(),
        pngs,
        warnings: t.warnings.clone(),
    })
}

fn e2s<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

fn pads_of(h: &HandState) -> [&[f64; CELLS_PER_PAD]; 4] {
    [&h.tactile.palm, &h.tactile.f1, &h.tactile.f2, &h.tactile.f3]
}

/// The four pads in their real layouts at the decision (closed) and once
/// the lift has settled, on one colour scale.
fn tactile_png(path: &Path, t: &TrialTrace) -> Result<(), String> {
    ensure_font()?;
    let moments = [
        (
            "closed (decision)",
            t.hand_at(t.phase_stamp(TrialPhase::Closed)),
        ),
        (
            "after the lift",
            t.hand_at(
                t.phase_stamp(TrialPhase::Settled)
                    .or(t.phase_stamp(TrialPhase::End)),
            ),
        ),
    ];
    let full = moments
        .iter()
        .filter_map(|(_, h)| *h)
        .flat_map(|h| pads_of(h).into_iter().flatten().copied())
        .fold(0.0f64, f64::max)
        .max(1e-3);
    let root = BitMapBackend::new(path, (900, 620)).into_drawing_area();
    root.fill(&WHITE).map_err(e2s)?;
    let label = t
        .label
        .map_or("no label".to_string(), |n| format!("label {n}"));
    let root = root
        .titled(
            &format!(
                "trial {}: tactile pads (N/cm^2, full scale {full:.2}), {label}",
                t.trial_id
            ),
            ("sans-serif", 20),
        )
        .map_err(e2s)?;
    let rows = root.split_evenly((2, 1));
    for ((title, hand), row) in moments.iter().zip(rows.iter()) {
        let row = row.titled(title, ("sans-serif", 16)).map_err(e2s)?;
        let cols = row.split_evenly((1, 4));
        let Some(h) = hand else { continue };
        for (pad, area) in Pad::ALL.into_iter().zip(cols.iter()) {
            let values = pads_of(h)[pad.index()];
            let (pixels, [w, hgt]) = pad_pixels(pad);
            let (aw, ah) = area.dim_in_pixel();
            // Square cells, centred in the panel, a name above.
            let cell = ((aw as f64 - 20.0) / w as f64)
                .min((ah as f64 - 40.0) / hgt as f64)
                .floor() as i32;
            let x0 = (aw as i32 - cell * w as i32) / 2;
            let y0 = 28;
            area.draw(&Text::new(
                PAD_NAMES[pad.index()],
                (x0, 6),
                ("sans-serif", 15).into_font(),
            ))
            .map_err(e2s)?;
            for (&v, &(r, c)) in values.iter().zip(&pixels) {
                let [cr, cg, cb] = colour::pressure(v / full);
                let (x, y) = (x0 + c as i32 * cell, y0 + r as i32 * cell);
                area.draw(&Rectangle::new(
                    [(x + 1, y + 1), (x + cell - 1, y + cell - 1)],
                    RGBColor(cr, cg, cb).filled(),
                ))
                .map_err(e2s)?;
            }
        }
    }
    root.present().map_err(e2s)
}

/// Seconds since the trial's first event.
fn secs(t: &TrialTrace, stamp: u64) -> f64 {
    let t0 = t.events.first().map_or(0, |e| e.stamp_ns);
    (stamp as f64 - t0 as f64) * 1e-9
}

fn phase_lines<DB: DrawingBackend>(
    chart: &mut ChartContext<
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    t: &TrialTrace,
    y: (f64, f64),
) -> Result<(), String> {
    let span = t
        .events
        .last()
        .map_or(1.0, |e| secs(t, e.stamp_ns))
        .max(1e-3);
    let line = (y.1 - y.0) * 0.045;
    let (mut last_x, mut depth) = (f64::NEG_INFINITY, 0);
    for e in &t.events {
        let x = secs(t, e.stamp_ns);
        chart
            .draw_series(LineSeries::new([(x, y.0), (x, y.1)], BLACK.mix(0.25)))
            .map_err(e2s)?;
        // Names along the bottom; phases close together stack upwards.
        depth = if x - last_x < span * 0.06 {
            depth + 1
        } else {
            0
        };
        last_x = x;
        chart
            .draw_series([Text::new(
                format!(" {}", snake(&e.phase)),
                (x, y.0 + line * (depth + 1) as f64),
                ("sans-serif", 13).into_font(),
            )])
            .map_err(e2s)?;
    }
    Ok(())
}

fn joints_png(path: &Path, t: &TrialTrace) -> Result<(), String> {
    ensure_font()?;
    let end = t
        .events
        .last()
        .map(|e| secs(t, e.stamp_ns))
        .unwrap_or(1.0)
        .max(secs(t, t.hands.last().map_or(0, |h| h.stamp_ns)))
        .max(1e-3);
    let (lo, hi) = t
        .hands
        .iter()
        .flat_map(|h| h.joints.map(f64::to_degrees))
        .fold((0.0f64, 10.0f64), |(a, b), v| (a.min(v), b.max(v)));
    let root = BitMapBackend::new(path, (1000, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(e2s)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("trial {}: joints", t.trial_id), ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..end * 1.08, lo - 15.0..hi + 5.0)
        .map_err(e2s)?;
    chart
        .configure_mesh()
        .x_desc("s since the trial's start")
        .y_desc("deg")
        .draw()
        .map_err(e2s)?;
    for j in 0..joint::NAMES.len() {
        let c = Palette99::pick(j).to_rgba();
        chart
            .draw_series(LineSeries::new(
                t.hands
                    .iter()
                    .map(|h| (secs(t, h.stamp_ns), h.joints[j].to_degrees())),
                c.stroke_width(2),
            ))
            .map_err(e2s)?
            .label(joint::NAMES[j])
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], c.stroke_width(2)));
    }
    phase_lines(&mut chart, t, (lo - 15.0, hi + 5.0))?;
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(e2s)?;
    root.present().map_err(e2s)
}

fn estimates_png(path: &Path, t: &TrialTrace) -> Result<(), String> {
    ensure_font()?;
    let mut by_method: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    let mut decisions: Vec<(String, f64, u32)> = Vec::new();
    for c in &t.estimates {
        let m = snake(&c.method);
        by_method
            .entry(m.clone())
            .or_default()
            .push((secs(t, c.stamp_ns), c.expected));
        if c.decision {
            decisions.push((m, secs(t, c.stamp_ns), c.count));
        }
    }
    let end = t
        .events
        .last()
        .map(|e| secs(t, e.stamp_ns))
        .unwrap_or(1.0)
        .max(1e-3);
    let top = by_method
        .values()
        .flatten()
        .map(|p| p.1)
        .chain(t.label.map(f64::from))
        .fold(4.0f64, f64::max)
        + 0.5;
    let root = BitMapBackend::new(path, (1000, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(e2s)?;
    let label = t
        .label
        .map_or("no label".to_string(), |n| format!("label {n}"));
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("trial {}: expected count per method, {label}", t.trial_id),
            ("sans-serif", 20),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(45)
        .build_cartesian_2d(0.0..end * 1.08, -0.8..top)
        .map_err(e2s)?;
    chart
        .configure_mesh()
        .x_desc("s since the trial's start")
        .y_desc("objects")
        .draw()
        .map_err(e2s)?;
    for (i, (m, pts)) in by_method.iter().enumerate() {
        let c = Palette99::pick(i).to_rgba();
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))
            .map_err(e2s)?
            .label(m.as_str())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], c.stroke_width(2)));
        // The decision: the count acted on, at the closed phase.
        for (_, x, n) in decisions.iter().filter(|d| &d.0 == m) {
            chart
                .draw_series([Circle::new((*x, *n as f64), 6, c.filled())])
                .map_err(e2s)?;
        }
    }
    if let Some(n) = t.label {
        chart
            .draw_series(LineSeries::new(
                [(0.0, n as f64), (end * 1.08, n as f64)],
                BLACK.stroke_width(3),
            ))
            .map_err(e2s)?
            .label("label")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 18, y)], BLACK.stroke_width(3)));
    }
    phase_lines(&mut chart, t, (-0.8, top))?;
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(e2s)?;
    root.present().map_err(e2s)
}
