//! The default layout a person sees on opening a recording: the 3D scene
//! on the left; on the right the four pads, the time series in tabs, and
//! the trial log.

use crate::rerun::blueprint::{
    Blueprint, ContainerLike, Grid, Horizontal, Spatial2DView, Spatial3DView, Tabs, TextLogView,
    TimeSeriesView, Vertical,
};

use crate::paint::{path, PAD_NAMES};

fn series(name: &str, origin: &str) -> ContainerLike {
    TimeSeriesView::new(name).with_origin(origin).into()
}

pub fn blueprint() -> Blueprint {
    let pads: Vec<ContainerLike> = PAD_NAMES
        .iter()
        .map(|p| {
            Spatial2DView::new(format!("tactile {p}"))
                .with_origin(path::pad_image(p))
                .into()
        })
        .collect();
    let sensors = Tabs::new([
        series("joints (deg)", path::JOINTS),
        series("strain (N m)", path::STRAIN),
        series("wrist force (N)", path::FORCE),
        series("wrist torque (N m)", path::TORQUE),
        series("tactile sum per pad (N/cm^2)", path::TACTILE_SUM),
    ]);
    let estimates = Tabs::new([
        series("count per method vs label", path::COUNT),
        series("class probabilities", path::PROBS),
    ]);
    let right = Vertical::new([
        Grid::new(pads).with_grid_columns(4).into(),
        sensors.into(),
        estimates.into(),
        TextLogView::new("trial log").with_origin(path::LOG).into(),
    ])
    .with_row_shares([1.0, 1.2, 1.2, 0.8]);
    Blueprint::new(Horizontal::new([
        Spatial3DView::new("hand in the pile")
            .with_origin(path::WORLD)
            .into(),
        right.into(),
    ]))
    .with_auto_views(false)
}
