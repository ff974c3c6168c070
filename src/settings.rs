//! The checks every stage's settings go through. A setting has one name: its key in a
//! chain config (`batch_size`) and, with dashes, its command-line flag
//! (`--batch-size`); a refusal names both and the value it got.

use anyhow::{ensure, Result};

/// How a refusal names the setting `key`: `batch_size (--batch-size)`.
pub fn name(key: &str) -> String {
    format!("{key} (--{})", key.replace('_', "-"))
}

/// Refuses a count below `min`.
pub fn at_least(key: &str, value: usize, min: usize) -> Result<()> {
    ensure!(
        value >= min,
        "{} must be at least {min}, not {value}",
        name(key)
    );
    Ok(())
}

/// Refuses a count above `max` (what a run can hold, not what it should use).
pub fn at_most(key: &str, value: usize, max: usize) -> Result<()> {
    ensure!(
        value <= max,
        "{} must be at most {max}, not {value}",
        name(key)
    );
    Ok(())
}

/// Refuses NaN, infinities and values ≤ 0 (learning rates, clips, widths in metres).
pub fn positive(key: &str, value: f64) -> Result<()> {
    ensure!(
        value.is_finite() && value > 0.0,
        "{} must be a finite number > 0, not {value}",
        name(key)
    );
    Ok(())
}

/// Refuses NaN, infinities and values < 0 (weights that may be switched off with 0).
pub fn non_negative(key: &str, value: f64) -> Result<()> {
    ensure!(
        value.is_finite() && value >= 0.0,
        "{} must be a finite number ≥ 0, not {value}",
        name(key)
    );
    Ok(())
}

/// Refuses anything outside [0, 1] (shares, fractions of a run).
pub fn fraction(key: &str, value: f64) -> Result<()> {
    ensure!(
        (0.0..=1.0).contains(&value),
        "{} must be a fraction in [0, 1], not {value}",
        name(key)
    );
    Ok(())
}

/// Refuses anything outside [0, 1) (moving-average decays, where 1 would never move).
pub fn decay(key: &str, value: f64) -> Result<()> {
    ensure!(
        (0.0..1.0).contains(&value),
        "{} must be in [0, 1), not {value}",
        name(key)
    );
    Ok(())
}

/// Parses `line` as the command-line flags of the settings type `T` (for the tests of
/// each stage's flags).
#[cfg(test)]
pub(crate) fn parse_flags<T: clap::Args + clap::FromArgMatches>(
    line: &str,
) -> Result<T, clap::Error> {
    let matches = T::augment_args(clap::Command::new("grtp"))
        .try_get_matches_from(std::iter::once("grtp").chain(line.split_whitespace()))?;
    T::from_arg_matches(&matches)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refusals_name_key_flag_and_value() {
        let e = positive("learning_rate", f64::NAN).unwrap_err().to_string();
        assert!(
            e.contains("learning_rate (--learning-rate)") && e.contains("NaN"),
            "{e}"
        );
        for bad in [0.0, -1.0, f64::INFINITY] {
            assert!(positive("clip_norm", bad).is_err(), "{bad}");
        }
        assert!(non_negative("w", 0.0).is_ok() && non_negative("w", -1e-9).is_err());
        assert!(fraction("f", 1.0).is_ok() && fraction("f", 1.5).is_err());
        assert!(fraction("f", f64::NAN).is_err());
        assert!(decay("d", 0.0).is_ok() && decay("d", 1.0).is_err());
        assert!(at_least("epochs", 0, 1).is_err() && at_least("epochs", 1, 1).is_ok());
        assert!(at_most("threads", 5000, 1024).is_err());
    }
}
