//! `grtp plot`: predicted vs. true trajectories of a few test scenes.

use crate::baseline::{self, CvParams, CvVariant};
use crate::predictor::model::TaskModel;
use crate::samples::Samples;
use crate::scenes::Split;
use crate::store::Task;
use anyhow::{anyhow, ensure, Result};
use plotters::prelude::*;
use serde::Serialize;
use std::path::Path;
use tch::Device;

/// One drawn scene.
#[derive(Debug, Clone, Serialize)]
pub struct PlottedScene {
    /// Scene index within the task.
    pub scene: usize,
    /// Vehicles in the scene.
    pub vehicles: usize,
    /// Final displacement error of the model (m).
    pub model_fde_m: f32,
    /// Final displacement error of the constant-velocity baseline (m).
    pub cv_fde_m: f32,
}

/// Draws `count` test scenes of `task` (evenly spread over the split) to a PNG at
/// `out`: neighbours' histories grey, the target's history blue, its true future
/// green, the model's prediction red and the constant-velocity baseline orange.
/// Returns what was drawn (also written as JSON beside the PNG by the command).
pub fn predictions(
    model: &TaskModel,
    task: &Task,
    device: Device,
    count: usize,
    out: &Path,
) -> Result<Vec<PlottedScene>> {
    super::register_font();
    let samples = Samples::from_tasks(&[task], Split::Test, model.config.normalisation)?;
    ensure!(
        !samples.is_empty(),
        "task {} has no test scenes",
        task.manifest.name
    );
    let count = count.clamp(1, 12).min(samples.len());
    let picks: Vec<i64> = (0..count)
        .map(|i| (i * samples.len() / count) as i64)
        .collect();
    let batch = samples.batch(&picks, device);
    let pred = tch::no_grad(|| model.forward(&batch) * batch.scale.unsqueeze(1));
    let pred = Vec::<f32>::try_from(pred.to_device(Device::Cpu).flatten(0, -1))?;
    let p = &task.manifest.scene_params;
    let first = task.split_range(Split::Test).start;
    let scenes: Vec<usize> = picks.iter().map(|&i| first + i as usize).collect();

    let cols = count.min(3);
    let rows = count.div_ceil(cols);
    let mut drawn = Vec::new();
    // Drawn to a temporary PNG, renamed into place when complete.
    crate::atomic::write_via(out, |tmp| {
        let root =
            BitMapBackend::new(tmp, (420 * cols as u32, 420 * rows as u32)).into_drawing_area();
        root.fill(&WHITE)
            .map_err(|e| anyhow!("cannot draw {}: {e}", out.display()))?;
        let panels = root.split_evenly((rows, cols));
        for (k, (&sc, panel)) in scenes.iter().zip(&panels).enumerate() {
            let s = &task.scenes;
            let rows_of = s.rows(sc);
            let track = |r: usize, js: std::ops::Range<usize>| {
                js.map(|j| s.position(sc, r, j, p.history))
                    .collect::<Vec<_>>()
            };
            let hist = track(rows_of.start, 0..p.history);
            let truth = track(rows_of.start, p.history - 1..p.window());
            let mut model_path = vec![(0.0, 0.0)];
            model_path.extend((0..p.future).map(|j| {
                (
                    pred[(k * p.future + j) * 2],
                    pred[(k * p.future + j) * 2 + 1],
                )
            }));
            let mut cv = vec![(0.0, 0.0)];
            cv.extend(baseline::predict(
                &hist,
                p.future,
                1.0 / p.rate_hz,
                CvVariant::default(),
                &CvParams::default(),
            ));
            let fde = |path: &[(f32, f32)]| {
                let (a, b) = (path[path.len() - 1], truth[truth.len() - 1]);
                (a.0 - b.0).hypot(a.1 - b.1)
            };
            drawn.push(PlottedScene {
                scene: sc,
                vehicles: rows_of.len(),
                model_fde_m: fde(&model_path),
                cv_fde_m: fde(&cv),
            });
            let nbrs: Vec<Vec<(f32, f32)>> = (rows_of.start + 1..rows_of.end)
                .map(|r| track(r, 0..p.history))
                .collect();
            let all = hist
                .iter()
                .chain(&truth)
                .chain(&model_path)
                .chain(&cv)
                .chain(nbrs.iter().flatten());
            let (mut x0, mut x1, mut y0, mut y1) = (-6f32, 6f32, -10f32, 10f32);
            for &(x, y) in all {
                (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
            }
            let pad = 0.05 * (y1 - y0);
            let caption = format!(
                "{} scene {sc} ({} vehicles)",
                task.manifest.name,
                rows_of.len()
            );
            let mut chart = ChartBuilder::on(panel)
                .caption(caption, ("sans-serif", 16))
                .margin(8)
                .x_label_area_size(36)
                .y_label_area_size(54)
                .build_cartesian_2d(x0 - 1.0..x1 + 1.0, y0 - pad..y1 + pad)
                .map_err(|e| anyhow!("cannot draw: {e}"))?;
            chart
                .configure_mesh()
                .x_desc("lateral (m)")
                .y_desc("longitudinal (m)")
                .x_label_formatter(&|v| format!("{v:.0}"))
                .y_label_formatter(&|v| format!("{v:.0}"))
                .label_style(("sans-serif", 12))
                .draw()
                .map_err(|e| anyhow!("cannot draw: {e}"))?;
            let line = |c: &RGBColor, w: u32| ShapeStyle::from(c).stroke_width(w);
            let grey = RGBColor(150, 150, 150);
            for (i, n) in nbrs.iter().enumerate() {
                let drawn = chart
                    .draw_series(LineSeries::new(n.clone(), line(&grey, 2)))
                    .map_err(|e| anyhow!("{e}"))?;
                if i == 0 {
                    drawn.label("neighbours' history").legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], line(&grey, 2))
                    });
                }
            }
            let green = RGBColor(0, 150, 0);
            let orange = RGBColor(255, 140, 0);
            for (path, colour, width, label) in [
                (hist.clone(), BLUE, 3, "target's history"),
                (truth, green, 3, "true future"),
                (cv, orange, 2, "constant velocity"),
                (model_path, RED, 2, "prediction"),
            ] {
                chart
                    .draw_series(LineSeries::new(path, line(&colour, width)))
                    .map_err(|e| anyhow!("{e}"))?
                    .label(label)
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], line(&colour, width))
                    });
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperLeft)
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font(("sans-serif", 11))
                .draw()
                .map_err(|e| anyhow!("cannot draw: {e}"))?;
        }
        root.present()
            .map_err(|e| anyhow!("cannot write {}: {e}", tmp.display()))
    })?;
    Ok(drawn)
}
