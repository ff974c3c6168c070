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

/// The largest input file grtp reads (bytes); larger ones are refused, not read.
pub const MAX_INPUT_BYTES: u64 = 32 << 30;

/// Reads a whole file of at most `max` bytes into memory. Anything but a regular file
/// (a FIFO, a device such as `/dev/zero`, a directory) is refused before reading, as
/// is a larger file or one whose size changes while it is read.
pub fn read_bounded(path: &Path, max: u64) -> anyhow::Result<Vec<u8>> {
    use std::io::Read;
    let file = open_input(path)?;
    let meta = file
        .metadata()
        .map_err(|e| input_error(path, None, format!("cannot read: {e}")))?;
    if meta.len() > max {
        return Err(input_error(
            path,
            None,
            format!(
                "{} bytes is more than the {max} bytes grtp reads from such a file",
                meta.len()
            ),
        ));
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    // One byte more than expected shows a file that grew.
    file.take(meta.len() + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| input_error(path, None, format!("cannot read: {e}")))?;
    if bytes.len() as u64 != meta.len() {
        return Err(input_error(
            path,
            None,
            format!(
                "changed while it was read ({} bytes, then {})",
                meta.len(),
                bytes.len()
            ),
        ));
    }
    Ok(bytes)
}

/// Opens an input file for streaming, refusing anything but a regular file.
pub fn open_input(path: &Path) -> anyhow::Result<std::fs::File> {
    let meta = std::fs::metadata(path)
        .map_err(|e| input_error(path, None, format!("cannot read: {e}")))?;
    if !meta.is_file() {
        return Err(input_error(path, None, "not a regular file"));
    }
    std::fs::File::open(path).map_err(|e| input_error(path, None, format!("cannot open: {e}")))
}

/// The BLAKE3 hash (hex) and size of an input file, streamed (constant memory).
pub fn hash_input(path: &Path) -> anyhow::Result<(String, u64)> {
    let mut hasher = blake3::Hasher::new();
    let bytes = hasher
        .update_reader(open_input(path)?)
        .map_err(|e| input_error(path, None, format!("cannot read: {e}")))?
        .count();
    Ok((hasher.finalize().to_hex().to_string(), bytes))
}

/// Reads a whole input file (see [`read_bounded`], at most [`MAX_INPUT_BYTES`]).
/// Read, not mapped: a file truncated meanwhile gives an error, not SIGBUS.
pub fn read_input(path: &Path) -> anyhow::Result<Vec<u8>> {
    read_bounded(path, MAX_INPUT_BYTES)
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
