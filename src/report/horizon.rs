//! RMSE against prediction horizon, one panel per task and one line per model (the
//! figure beside `grtp compare`'s Table II).

use crate::metrics::ErrorReport;
use anyhow::Result;
use plotters::prelude::*;
use std::path::Path;

/// One panel: a title and the named error reports drawn in it.
pub struct Panel {
    /// Caption (the task).
    pub title: String,
    /// Line label (the model) and its errors.
    pub lines: Vec<(String, ErrorReport)>,
}

/// Draws `panels` into the PNG `out`, with a legend of the first panel's line labels
/// (colours follow the line order, the same in every panel).
pub fn figure(panels: &[Panel], out: &Path) -> Result<()> {
    let labels: Vec<(&str, super::LineStyle)> = panels
        .first()
        .map(|p| {
            p.lines
                .iter()
                .enumerate()
                .map(|(k, l)| (l.0.as_str(), super::LineStyle::palette(k)))
                .collect()
        })
        .unwrap_or_default();
    super::panel_figure(out, &labels, panels.len(), |i, area| {
        let panel = &panels[i];
        let reach = panel
            .lines
            .iter()
            .flat_map(|l| l.1.horizons_s.iter().copied())
            .fold(1f64, f64::max);
        let top = panel
            .lines
            .iter()
            .flat_map(|l| l.1.rmse_m.iter().copied())
            .filter(|v| v.is_finite())
            .fold(0f64, f64::max)
            * 1.1;
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, super::caption_style())
            .margin(8)
            .x_label_area_size(32)
            .y_label_area_size(48)
            .build_cartesian_2d(0f64..reach + 0.2, 0f64..top.max(1e-3))?;
        chart
            .configure_mesh()
            .x_desc("horizon (s)")
            .y_desc("RMSE (m)")
            .draw()?;
        for (k, (_, report)) in panel.lines.iter().enumerate() {
            let points = report
                .horizons_s
                .iter()
                .copied()
                .zip(report.rmse_m.iter().copied())
                .collect();
            super::styled_line(&mut chart, points, &super::LineStyle::palette(k))?;
        }
        Ok(())
    })
}
