//! Raw recordings: readers for NGSIM, highD, INTERACTION, CommonRoad, SUMO FCD and
//! column-mapped CSV files, all producing one internal [`Recording`] model in metres and seconds.

mod assemble;
pub mod columns;
pub mod commonroad;
pub mod highd;
pub mod interaction;
pub mod ngsim;
mod recording;
pub mod sumo;
mod table;

pub use assemble::{RowOrder, TrackRow, TrackRows};
pub use recording::{CoordFrame, Recording, Track, VehicleClass};

use std::fmt::Display;
use std::path::Path;

/// Metres per foot.
pub const FEET: f64 = 0.3048;

/// An input error that names the file, the line (when known) and the problem.
pub fn input_error(path: &Path, line: Option<u64>, msg: impl Display) -> anyhow::Error {
    match line {
        Some(l) => anyhow::anyhow!("{}:{}: {}", path.display(), l, msg),
        None => anyhow::anyhow!("{}: {}", path.display(), msg),
    }
}

/// Maps a whole file into memory (read-only). Cheaper than reading it for large files:
/// no copy, no zeroed buffer. The file must not be changed while it is mapped.
pub fn map_file(path: &Path) -> anyhow::Result<memmap2::Mmap> {
    use anyhow::Context;
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    // SAFETY: the map is read-only and lives only while one file is parsed or hashed;
    // grtp never writes its inputs.
    unsafe { memmap2::MmapOptions::new().populate().map(&file) }
        .with_context(|| format!("cannot read {}", path.display()))
}

/// Parses one numeric cell, rejecting empty cells, non-numbers, NaN and infinities.
pub fn parse_number(cell: &[u8], path: &Path, line: u64, column: &str) -> anyhow::Result<f64> {
    let text = trim_ascii(cell);
    match fast_float2::parse::<f64, _>(text) {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(v) => Err(input_error(
            path,
            Some(line),
            format!("column {column}: value {v} is not finite"),
        )),
        Err(_) if text.is_empty() => Err(input_error(
            path,
            Some(line),
            format!("column {column}: empty cell where a number is required"),
        )),
        Err(_) => Err(input_error(
            path,
            Some(line),
            format!(
                "column {column}: '{}' is not a number",
                String::from_utf8_lossy(text)
            ),
        )),
    }
}

/// Parses a numeric cell that must hold an integer (such as "510" or "510.0").
pub fn parse_integer(cell: &[u8], path: &Path, line: u64, column: &str) -> anyhow::Result<i64> {
    let v = parse_number(cell, path, line, column)?;
    if v.fract() != 0.0 || v.abs() > 9.0e15 {
        return Err(input_error(
            path,
            Some(line),
            format!("column {column}: {v} is not an integer"),
        ));
    }
    Ok(v as i64)
}

fn trim_ascii(mut s: &[u8]) -> &[u8] {
    while let [first, rest @ ..] = s {
        if first.is_ascii_whitespace() {
            s = rest;
        } else {
            break;
        }
    }
    while let [rest @ .., last] = s {
        if last.is_ascii_whitespace() {
            s = rest;
        } else {
            break;
        }
    }
    s
}
