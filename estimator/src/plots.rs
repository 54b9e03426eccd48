//! Pictures of training and evaluation (plotters, PNG): loss curves,
//! confusion matrices, and the Markdown report that shows them.
//!
//! Text is drawn with a TrueType font from the system (DejaVu Sans, Debian
//! package fonts-dejavu-core) or the file `HANDFUL_FONT` names.

use std::path::Path;
use std::sync::OnceLock;

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use handful_core::msg::COUNT_CLASSES;

use crate::evaluate::{Evaluation, METHODS};
use crate::model::ModelCard;

/// Registers the system font with plotters once.
pub fn ensure_font() -> Result<(), String> {
    static FONT: OnceLock<Result<(), String>> = OnceLock::new();
    FONT.get_or_init(|| {
        let bytes = handful_core::font::system_font()?;
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| "the plot font is not a TrueType font".to_string())
    })
    .clone()
}

fn e2s<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// Loss per epoch of each part, and its validation score where the name
/// says so, on a log scale, one panel per kind of part (the autoencoders'
/// MSE; the classifiers' cross-entropy and validation class RMSE, the
/// regression's MSE).
pub fn loss_curves(path: &Path, losses: &[(String, Vec<f32>)]) -> Result<(), String> {
    ensure_font()?;
    let root = BitMapBackend::new(path, (1200, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(e2s)?;
    let panels = root.split_evenly((1, 2));
    type Pick = fn(&str) -> bool;
    let groups: [(&str, Pick); 2] = [
        ("autoencoders (MSE)", |n| n.starts_with("autoencoder")),
        ("classifiers, regression, trees (per round)", |n| {
            !n.starts_with("autoencoder")
        }),
    ];
    for (panel, (title, pick)) in panels.iter().zip(groups) {
        let series: Vec<&(String, Vec<f32>)> = losses
            .iter()
            .filter(|(n, l)| pick(n) && !l.is_empty())
            .collect();
        let epochs = series.iter().map(|s| s.1.len()).max().unwrap_or(1).max(2);
        let vals = series
            .iter()
            .flat_map(|s| s.1.iter().copied())
            .filter(|v| *v > 0.0 && v.is_finite());
        let (lo, hi) = vals.fold((f32::MAX, f32::MIN), |(a, b), v| (a.min(v), b.max(v)));
        let (lo, hi) = if lo <= hi {
            (lo * 0.8, hi * 1.25)
        } else {
            (1e-3, 1.0)
        };
        let mut chart = ChartBuilder::on(panel)
            .caption(title, ("sans-serif", 20))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(60)
            .build_cartesian_2d(0..epochs, (lo..hi).log_scale())
            .map_err(e2s)?;
        chart
            .configure_mesh()
            .x_desc("epoch")
            .y_desc("training loss; validation score where named")
            .draw()
            .map_err(e2s)?;
        for (k, (name, l)) in series.iter().enumerate() {
            let color = Palette99::pick(k).to_rgba();
            chart
                .draw_series(LineSeries::new(
                    l.iter()
                        .enumerate()
                        .filter(|(_, v)| **v > 0.0)
                        .map(|(i, v)| (i, *v)),
                    color.stroke_width(2),
                ))
                .map_err(e2s)?
                .label(name.as_str())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(e2s)?;
    }
    root.present().map_err(e2s)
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
            if m == "volume" || m.starts_with("force") {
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
