//! Progress bars: one look for every long job, hidden under `--quiet`.

use indicatif::{ProgressBar, ProgressStyle};

/// The style of every grtp bar with the indicatif `template`.
pub fn style(template: &str) -> ProgressStyle {
    ProgressStyle::with_template(template)
        .expect("grtp's progress templates are valid")
        .progress_chars("=> ")
}

/// A bar of `len` steps drawn with `template`, or a hidden one when `quiet`.
pub fn bar(len: u64, template: &str, quiet: bool) -> ProgressBar {
    if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(len).with_style(style(template))
    }
}
