//! A labelled heat map of a square matrix (the CKLD matrix of `grtp divergence`).

use anyhow::{anyhow, ensure, Result};
use plotters::prelude::*;
use plotters::style::colors::colormaps::{ColorMap, ViridisRGB};
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::Path;

/// Draws `matrix` (rows = first argument, columns = second) as a PNG at `out`, with
/// `labels` on both axes and each value written in its cell. Colours follow
/// log(1 + value) so that a few very large divergences do not wash out the rest.
pub fn heatmap(labels: &[String], matrix: &[Vec<f64>], title: &str, out: &Path) -> Result<()> {
    let n = labels.len();
    ensure!(
        n > 0 && matrix.len() == n && matrix.iter().all(|r| r.len() == n),
        "heat map needs a square matrix with one label per row"
    );
    super::register_font();
    let top = matrix
        .iter()
        .flatten()
        .filter(|v| v.is_finite())
        .fold(0f64, |a, &v| a.max(v.max(0.0)))
        .ln_1p()
        .max(1e-12);
    let cell = 90i32;
    let (left, head) = (170i32, 70i32);
    let size = (
        (left + cell * n as i32 + 20) as u32,
        (head + cell * n as i32 + 20) as u32,
    );
    let err = |e: &dyn std::fmt::Display| anyhow!("cannot draw {}: {e}", out.display());
    crate::atomic::write_via(out, |tmp| {
        let root = BitMapBackend::new(tmp, size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let style = |px: u32| TextStyle::from(("sans-serif", px).into_font());
        root.draw(&Text::new(title.to_string(), (10, 10), style(18)))
            .map_err(|e| err(&e))?;
        root.draw(&Text::new(
            "rows: p1 (conditions drawn from it), columns: p2".to_string(),
            (10, 34),
            style(13),
        ))
        .map_err(|e| err(&e))?;
        for (i, row) in matrix.iter().enumerate() {
            let y = head + cell * i as i32;
            root.draw(&Text::new(
                short(&labels[i]),
                (left - 8, y + cell / 2),
                style(13).pos(Pos::new(HPos::Right, VPos::Center)),
            ))
            .map_err(|e| err(&e))?;
            for (j, &v) in row.iter().enumerate() {
                let x = left + cell * j as i32;
                let t = if v.is_finite() {
                    (v.max(0.0).ln_1p() / top).clamp(0.0, 1.0)
                } else {
                    1.0
                };
                let colour = ViridisRGB.get_color(t);
                root.draw(&Rectangle::new(
                    [(x, y), (x + cell - 2, y + cell - 2)],
                    colour.filled(),
                ))
                .map_err(|e| err(&e))?;
                let ink = if t > 0.6 { BLACK } else { WHITE };
                root.draw(&Text::new(
                    format!("{v:.2}"),
                    (x + cell / 2, y + cell / 2),
                    style(14)
                        .color(&ink)
                        .pos(Pos::new(HPos::Center, VPos::Center)),
                ))
                .map_err(|e| err(&e))?;
            }
        }
        for (j, label) in labels.iter().enumerate() {
            root.draw(&Text::new(
                short(label),
                (left + cell * j as i32 + cell / 2, head - 6),
                style(12).pos(Pos::new(HPos::Center, VPos::Bottom)),
            ))
            .map_err(|e| err(&e))?;
        }
        root.present()
            .map_err(|e| anyhow!("cannot write {}: {e}", tmp.display()))
    })
}

fn short(label: &str) -> String {
    if label.chars().count() <= 14 {
        label.to_string()
    } else {
        label.chars().take(13).chain(['…']).collect()
    }
}
