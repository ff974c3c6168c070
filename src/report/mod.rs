//! Human-readable output: figures (PNG, with an embedded font, no system font needed).

pub mod heatmap;
pub mod lifelong;
pub mod plot;

use std::sync::Once;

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
