//! Human-readable output: figures (PNG, with an embedded font, no system font needed).

pub mod heatmap;
pub mod horizon;
pub mod plot;

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::sync::Once;

/// How one line of a figure is drawn (and shown in its legend).
#[derive(Debug, Clone, Copy)]
pub(crate) struct LineStyle {
    /// Colour.
    pub colour: RGBAColor,
    /// Stroke width (px).
    pub width: u32,
    /// Dashed, without dots (a reference line).
    pub dashed: bool,
}

impl LineStyle {
    /// A solid line in `Palette99` colour `k`, 2 px.
    pub fn palette(k: usize) -> LineStyle {
        LineStyle::solid(Palette99::pick(k).to_rgba(), 2)
    }

    /// A solid line of `colour`, `width` px.
    pub fn solid(colour: RGBAColor, width: u32) -> LineStyle {
        LineStyle {
            colour,
            width,
            dashed: false,
        }
    }
}

/// Draws `points` as a line in `style`: solid with a dot on each point, or dashed.
pub(crate) fn styled_line<DB: DrawingBackend>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    points: Vec<(f64, f64)>,
    style: &LineStyle,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let stroke = style.colour.stroke_width(style.width);
    if style.dashed {
        chart.draw_series(DashedLineSeries::new(points, 8, 5, stroke))?;
        return Ok(());
    }
    chart.draw_series(LineSeries::new(points.clone(), stroke))?;
    let radius = 1 + style.width as i32;
    chart.draw_series(
        points
            .into_iter()
            .map(|p| Circle::new(p, radius, style.colour.filled())),
    )?;
    Ok(())
}

/// Width in pixels that [`legend`] takes for `labels`.
fn legend_width(labels: &[(&str, LineStyle)]) -> u32 {
    10 + labels
        .iter()
        .map(|l| 36 + 8 * l.0.chars().count() as u32)
        .sum::<u32>()
}

/// Layout of a figure of `n` panels (at most three a row, 420 × 320 px each) under a
/// 40 px legend of `labels`: rows, columns and the image size, at least as wide as the
/// legend.
pub(crate) fn panel_layout(n: usize, labels: &[(&str, LineStyle)]) -> (usize, usize, (u32, u32)) {
    let cols = n.clamp(1, 3);
    let rows = n.max(1).div_ceil(cols);
    let width = ((cols * 420) as u32).max(legend_width(labels));
    (rows, cols, (width, (rows * 320 + 40) as u32))
}

/// The drawing area of one panel of a [`panel_figure`].
pub(crate) type PanelArea<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// What drawing a panel can fail with.
pub(crate) type PanelResult =
    Result<(), DrawingAreaErrorKind<<BitMapBackend<'static> as DrawingBackend>::ErrorType>>;

/// The caption style of a panel.
pub(crate) fn caption_style() -> TextStyle<'static> {
    TextStyle::from(("sans-serif", 14).into_font())
}

/// Writes the PNG `out` (atomically): `count` panels laid out by [`panel_layout`]
/// under a legend of `labels` (each with its line's style), panel `i` drawn by
/// `panel(i, area)`.
pub(crate) fn panel_figure(
    out: &std::path::Path,
    labels: &[(&str, LineStyle)],
    count: usize,
    mut panel: impl FnMut(usize, &PanelArea) -> PanelResult,
) -> anyhow::Result<()> {
    register_font();
    let (rows, cols, size) = panel_layout(count, labels);
    let err = |e: &dyn std::fmt::Display| anyhow::anyhow!("cannot draw {}: {e}", out.display());
    crate::atomic::write_via(out, |tmp| {
        let root = BitMapBackend::new(tmp, size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let (top, body) = root.split_vertically(40);
        legend(&top, labels).map_err(|e| err(&e))?;
        for (i, area) in body
            .split_evenly((rows, cols))
            .iter()
            .take(count)
            .enumerate()
        {
            panel(i, area).map_err(|e| err(&e))?;
        }
        root.present()
            .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", tmp.display()))
    })
}

/// Draws a one-line legend into `area`: a short stretch of each label's line, and the
/// label.
pub(crate) fn legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    labels: &[(&str, LineStyle)],
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let text = TextStyle::from(("sans-serif", 13).into_font());
    let mut x = 10;
    for (label, style) in labels {
        let stroke = style.colour.stroke_width(style.width + 1);
        if style.dashed {
            for dash in [x, x + 10, x + 20] {
                area.draw(&PathElement::new(vec![(dash, 20), (dash + 6, 20)], stroke))?;
            }
        } else {
            area.draw(&PathElement::new(vec![(x, 20), (x + 26, 20)], stroke))?;
            area.draw(&Circle::new((x + 13, 20), 3, style.colour.filled()))?;
        }
        area.draw(&Text::new(label.to_string(), (x + 30, 13), text.clone()))?;
        x += 36 + 8 * label.chars().count() as i32;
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
