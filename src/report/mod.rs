//! Human-readable output: figures (PNG, with an embedded font, no system font needed).

pub mod heatmap;
pub mod horizon;
pub mod lifelong;
pub mod plot;

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::sync::Once;

/// Draws `points` as a line with a dot on each, in `Palette99` colour `k`.
pub(crate) fn dotted_line<DB: DrawingBackend>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    points: Vec<(f64, f64)>,
    k: usize,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let colour = Palette99::pick(k).to_rgba();
    chart.draw_series(LineSeries::new(points.clone(), colour.stroke_width(2)))?;
    chart.draw_series(
        points
            .into_iter()
            .map(|p| Circle::new(p, 3, colour.filled())),
    )?;
    Ok(())
}

/// Width in pixels that [`legend`] takes for `labels`.
pub(crate) fn legend_width(labels: &[&str]) -> u32 {
    10 + labels
        .iter()
        .map(|l| 26 + 8 * l.chars().count() as u32)
        .sum::<u32>()
}

/// Draws a one-line legend into `area`: a square in `Palette99` colour `k` and the
/// label, for each `k`-th label.
pub(crate) fn legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    labels: &[&str],
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let style = TextStyle::from(("sans-serif", 13).into_font());
    let mut x = 10;
    for (k, label) in labels.iter().enumerate() {
        let colour = Palette99::pick(k).to_rgba();
        area.draw(&Rectangle::new([(x, 14), (x + 14, 26)], colour.filled()))?;
        area.draw(&Text::new(label.to_string(), (x + 18, 13), style.clone()))?;
        x += 26 + 8 * label.chars().count() as i32;
    }
    Ok(())
}

/// Registers the embedded DejaVu Sans as plotters' "sans-serif" (once per process).
pub(crate) fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bytes are a valid TTF shipped by the dejavu crate; registration can only
        // fail on an invalid font.
        let _ = plotters::style::register_font(
            "sans-serif",
            plotters::style::FontStyle::Normal,
            dejavu::sans::regular(),
        );
    });
}
