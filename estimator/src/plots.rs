//! Pictures of training and evaluation (plotters, PNG): loss curves,
//! confusion matrices, and the Markdown report that shows them.
//!
//! Text is drawn with a TrueType font from the system (DejaVu Sans, Debian
//! package fonts-dejavu-core) or the file `HANDFUL_FONT` names.

use std::path::Path;

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use handful_core::font::ensure_font;
use handful_core::msg::{Method, COUNT_CLASSES};

use crate::ensemble::{ENSEMBLE_PARTS, VALIDATION_SUFFIX};
use crate::evaluate::{Evaluation, Row, METHODS};
use crate::model::ModelCard;

/// The ensemble's regression part, whose validation curve is an MSE.
const REGRESSION_PART: &str = ENSEMBLE_PARTS[5];

fn e2s<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// Loss per epoch of each part and the networks' validation scores, one
/// panel per unit: the autoencoders' MSE (training and validation); the
/// training losses of the classifiers (cross-entropy), the regression
/// (MSE) and the trees (per round), on a log scale; and the validation
/// RMSE in objects, on a linear scale: the classifiers' likeliest class
/// and the regression's value (its curve is stored as MSE, drawn as its
/// square root), so the three can be read against each other.
pub fn loss_curves(path: &Path, losses: &[(String, Vec<f32>)]) -> Result<(), String> {
    ensure_font()?;
    let root = BitMapBackend::new(path, (1800, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(e2s)?;
    let panels = root.split_evenly((1, 3));
    for (panel, group) in panels.iter().zip(loss_panels(losses)) {
        draw_curves(panel, &group)?;
    }
    root.present().map_err(e2s)
}

/// One panel of `losses.png`: its curves, in one unit.
#[derive(Debug)]
struct LossPanel<'a> {
    title: &'static str,
    y_desc: &'static str,
    log: bool,
    series: Vec<(&'a str, Vec<f32>)>,
}

/// Sorts the curves into the three panels by their names.
fn loss_panels(losses: &[(String, Vec<f32>)]) -> [LossPanel<'_>; 3] {
    let validation = |n: &str| n.ends_with(VALIDATION_SUFFIX);
    let autoencoder = |n: &str| n.starts_with("autoencoder");
    let pick = |keep: &dyn Fn(&str) -> bool| -> Vec<(&str, Vec<f32>)> {
        losses
            .iter()
            .filter(|(n, l)| keep(n) && !l.is_empty())
            .map(|(n, l)| (n.as_str(), l.clone()))
            .collect()
    };
    let mut in_objects = pick(&|n| !autoencoder(n) && validation(n));
    for (name, curve) in &mut in_objects {
        // The regression's validation curve is its MSE: drawn in objects
        // beside the classifiers' RMSE.
        if name.starts_with(REGRESSION_PART) {
            curve.iter_mut().for_each(|v| *v = v.sqrt());
        }
    }
    [
        LossPanel {
            title: "autoencoders: MSE",
            y_desc: "MSE",
            log: true,
            series: pick(&|n| autoencoder(n)),
        },
        LossPanel {
            title:
                "training loss: classifiers (cross-entropy), regression (MSE), trees (per round)",
            y_desc: "training loss",
            log: true,
            series: pick(&|n| !autoencoder(n) && !validation(n)),
        },
        LossPanel {
            title: "validation RMSE (objects): classifiers' likeliest class, regression",
            y_desc: "RMSE on the validation split",
            log: false,
            series: in_objects,
        },
    ]
}

fn draw_curves(
    panel: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    group: &LossPanel<'_>,
) -> Result<(), String> {
    let LossPanel {
        title,
        y_desc,
        log,
        series,
    } = group;
    let log = *log;
    let epochs = series.iter().map(|s| s.1.len()).max().unwrap_or(1).max(2);
    let vals = series
        .iter()
        .flat_map(|s| s.1.iter().copied())
        .filter(|v| *v > 0.0 && v.is_finite());
    let (lo, hi) = vals.fold((f32::MAX, f32::MIN), |(a, b), v| (a.min(v), b.max(v)));
    let (lo, hi) = match (lo <= hi, log) {
        (true, true) => (lo * 0.8, hi * 1.25),
        (true, false) => (0.0, hi * 1.1),
        (false, _) => (1e-3, 1.0),
    };
    let mut chart = ChartBuilder::on(panel);
    chart
        .caption(title, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(60);
    // The two scales are two coordinate types: one drawing routine for both.
    macro_rules! draw {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_desc("epoch")
                .y_desc(*y_desc)
                .draw()
                .map_err(e2s)?;
            // A part's validation curve takes its training curve's colour,
            // drawn thinner, where both share a panel.
            let mut parts: Vec<&str> = Vec::new();
            for (name, l) in series.iter() {
                let part = name.strip_suffix(VALIDATION_SUFFIX).unwrap_or(name);
                let k = parts.iter().position(|p| *p == part).unwrap_or_else(|| {
                    parts.push(part);
                    parts.len() - 1
                });
                let color = Palette99::pick(k).to_rgba();
                let beside_training = *name != part && series.iter().any(|(n, _)| *n == part);
                let width = if beside_training { 1 } else { 2 };
                chart
                    .draw_series(LineSeries::new(
                        l.iter()
                            .enumerate()
                            .filter(|(_, v)| **v > 0.0 && v.is_finite())
                            .map(|(i, v)| (i, *v)),
                        color.stroke_width(width),
                    ))
                    .map_err(e2s)?
                    .label(*name)
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(width))
                    });
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(e2s)?;
        }};
    }
    if log {
        draw!(chart
            .build_cartesian_2d(0..epochs, (lo..hi).log_scale())
            .map_err(e2s)?);
    } else {
        draw!(chart.build_cartesian_2d(0..epochs, lo..hi).map_err(e2s)?);
    }
    Ok(())
}

const CLASS_NAMES: [&str; COUNT_CLASSES] = ["0", "1", "2", "3", ">=4"];

/// A confusion matrix (rows: true class, columns: estimated), each cell
/// shaded by its share of its row and labelled with its count.
pub fn confusion_png(
    path: &Path,
    title: &str,
    m: &[[u32; COUNT_CLASSES]; COUNT_CLASSES],
) -> Result<(), String> {
    ensure_font()?;
    let root = BitMapBackend::new(path, (520, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(e2s)?;
    let n = COUNT_CLASSES as i32;
    // Segmented axes: a class is a cell, its label and count at the centre.
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(50)
        // An integer range includes its end: classes 0..=n-1.
        .build_cartesian_2d((0..n - 1).into_segmented(), (0..n - 1).into_segmented())
        .map_err(e2s)?;
    let class_at = |v: &SegmentValue<i32>, row: bool| match v {
        SegmentValue::CenterOf(c) => {
            let i = if row { n - 1 - c } else { *c };
            CLASS_NAMES.get(i as usize).unwrap_or(&"").to_string()
        }
        _ => String::new(),
    };
    chart
        .configure_mesh()
        .disable_mesh()
        .x_labels(COUNT_CLASSES)
        .y_labels(COUNT_CLASSES)
        .x_label_formatter(&|v| class_at(v, false))
        .y_label_formatter(&|v| class_at(v, true))
        .x_desc("estimated")
        .y_desc("true")
        .draw()
        .map_err(e2s)?;
    let centred = ("sans-serif", 18)
        .into_font()
        .into_text_style(&root)
        .pos(Pos::new(HPos::Center, VPos::Center));
    for (t, row) in m.iter().enumerate() {
        let total: u32 = row.iter().sum();
        for (e, &count) in row.iter().enumerate() {
            let share = if total > 0 {
                count as f64 / total as f64
            } else {
                0.0
            };
            let (x, y) = (e as i32, n - 1 - t as i32);
            let shade = RGBColor(
                (255.0 - 200.0 * share) as u8,
                (255.0 - 140.0 * share) as u8,
                255,
            );
            // The far edge of the last cell is the axis' end.
            let edge = |v: i32| match v {
                v if v == n => SegmentValue::Last,
                v => SegmentValue::Exact(v),
            };
            chart
                .draw_series([Rectangle::new(
                    [(edge(x), edge(y)), (edge(x + 1), edge(y + 1))],
                    shade.filled(),
                )])
                .map_err(e2s)?;
            chart
                .draw_series([Text::new(
                    count.to_string(),
                    (SegmentValue::CenterOf(x), SegmentValue::CenterOf(y)),
                    centred.clone(),
                )])
                .map_err(e2s)?;
        }
    }
    root.present().map_err(e2s)
}

/// `report.md` in `dir` with the tables and a confusion matrix per method
/// (`confusion-<method>.png`).
pub fn write_report(
    dir: &Path,
    title: &str,
    ev: &Evaluation,
    card: Option<&ModelCard>,
) -> Result<(), String> {
    std::fs::create_dir_all(dir).map_err(e2s)?;
    let mut md = format!("# Evaluation: {title}\n\n");
    if let Some(c) = card {
        md += &format!(
            "Model `{}` for {} objects; trained on {} trials ({} validation, {} test){}.\n\n",
            c.name,
            c.object_kind.name(),
            c.training.trials.train,
            c.training.trials.validation,
            c.training.trials.test,
            c.training
                .from
                .as_ref()
                .map_or(String::new(), |f| format!(", fine-tuned from `{f}`"))
        );
    }
    md += &ev.markdown();
    md += "\n## Confusion matrices (rows: true count, columns: estimated)\n\n";
    for m in METHODS {
        if let Some(s) = ev.methods.get(m) {
            if Row::by_name(m).is_some_and(|r| matches!(r.method(), Method::Volume | Method::Force))
            {
                continue;
            }
            let file = format!("confusion-{m}.png");
            confusion_png(&dir.join(&file), m, &s.confusion)?;
            md += &format!("![{m}]({file})\n");
        }
    }
    if dir.join("losses.png").exists() {
        md += "\n![training losses](losses.png)\n";
    }
    std::fs::write(dir.join("report.md"), md).map_err(e2s)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn curve(name: &str, v: &[f32]) -> (String, Vec<f32>) {
        (name.to_string(), v.to_vec())
    }

    #[test]
    fn training_losses_and_validation_scores_go_to_panels_of_their_own_unit() {
        let losses = vec![
            curve("autoencoder palm", &[0.5, 0.2]),
            curve("naive", &[1.6, 0.9]),
            curve("encoder-regression", &[0.8, 0.4]),
            curve("closing count (MSE)", &[0.6]),
            curve("autoencoder palm (validation)", &[0.6, 0.3]),
            curve("naive (validation)", &[0.9, 0.7]),
            curve("encoder (validation)", &[1.0, 0.8]),
            curve("encoder-regression (validation)", &[0.49, 0.36]),
            curve("encoder", &[]),
        ];
        let [ae, train, val] = loss_panels(&losses);
        fn names<'a>(p: &LossPanel<'a>) -> Vec<&'a str> {
            p.series.iter().map(|s| s.0).collect()
        }
        assert_eq!(
            names(&ae),
            ["autoencoder palm", "autoencoder palm (validation)"]
        );
        assert_eq!(
            names(&train),
            ["naive", "encoder-regression", "closing count (MSE)"]
        );
        assert_eq!(
            names(&val),
            [
                "naive (validation)",
                "encoder (validation)",
                "encoder-regression (validation)"
            ]
        );
        // The classifiers' class RMSE as it is, the regression's MSE in
        // objects; training curves untouched.
        assert_eq!(val.series[0].1, [0.9, 0.7]);
        assert_eq!(val.series[2].1, [0.7, 0.6]);
        assert_eq!(train.series[1].1, [0.8, 0.4]);
        assert!(ae.log && train.log && !val.log);

        let png = std::env::temp_dir().join(format!("handful-losses-{}.png", std::process::id()));
        loss_curves(&png, &losses).unwrap();
        let bytes = std::fs::read(&png).unwrap();
        std::fs::remove_file(&png).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        // The IHDR chunk: width and height, big-endian.
        let (w, h) = (
            u32::from_be_bytes(bytes[16..20].try_into().unwrap()),
            u32::from_be_bytes(bytes[20..24].try_into().unwrap()),
        );
        assert_eq!((w, h), (1800, 500));
    }
}
