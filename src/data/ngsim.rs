//! NGSIM readers: the classic 18-column whitespace text and the DOT portal CSV export
//! (25 columns with a header, unsorted rows, several locations and periods mixed).
//!
//! NGSIM positions are in feet and refer to the vehicle's front centre; `Local_X` is
//! lateral (from the left-most road edge), `Local_Y` longitudinal. Both layouts give
//! a road-frame [`Recording`] in metres at 10 Hz.

use super::table::Table;
use super::{
    input_error, parse_number, CoordFrame, Recording, RowOrder, TrackRow, TrackRows, VehicleClass,
    FEET,
};
use anyhow::Result;
use std::collections::BTreeSet;
use std::path::Path;

/// NGSIM sampling rate.
pub const NGSIM_RATE_HZ: f64 = 10.0;

/// Names of the 18 columns of the classic text layout, in order.
pub const CLASSIC_COLUMNS: [&str; 18] = [
    "Vehicle_ID",
    "Frame_ID",
    "Total_Frames",
    "Global_Time",
    "Local_X",
    "Local_Y",
    "Global_X",
    "Global_Y",
    "v_Length",
    "v_Width",
    "v_Class",
    "v_Vel",
    "v_Acc",
    "Lane_ID",
    "Preceding",
    "Following",
    "Space_Headway",
    "Time_Headway",
];

/// Reads an NGSIM file in either layout; `location` selects one site of a DOT export
/// (`us-101`, `i-80`, `lankershim`, `peachtree`).
pub fn read(path: &Path, location: Option<&str>) -> Result<Recording> {
    let bytes = super::read_input(path)?;
    let first_line = bytes
        .split(|&b| b == b'\n')
        .find(|l| !l.iter().all(u8::is_ascii_whitespace))
        .ok_or_else(|| input_error(path, None, "the file is empty"))?;
    let header = String::from_utf8_lossy(first_line).to_ascii_lowercase();
    let recording = if header.contains(',') && header.contains("vehicle_id") {
        drop(bytes);
        read_dot_csv(path, location)?
    } else {
        if location.is_some() {
            return Err(input_error(
                path,
                None,
                "--location applies only to the DOT CSV export; this is the classic text layout",
            ));
        }
        read_classic(path, &bytes)?
    };
    recording.check_units("NGSIM feet")?;
    Ok(recording)
}

fn class_of(code: f64) -> VehicleClass {
    match code as i64 {
        1 => VehicleClass::Motorcycle,
        2 => VehicleClass::Car,
        3 => VehicleClass::Truck,
        _ => VehicleClass::Unknown,
    }
}

fn read_classic(path: &Path, bytes: &[u8]) -> Result<Recording> {
    // Two halves split at a line break, parsed in parallel.
    let mid = bytes.len() / 2;
    let cut = bytes[mid..]
        .iter()
        .position(|&b| b == b'\n')
        .map_or(bytes.len(), |p| mid + p + 1);
    let (first, second) = bytes.split_at(cut);
    // The second half is parsed with line numbers relative to its start, shifted
    // once the first half's line count is known (and re-parsed on error, for a
    // message with the file's own line number).
    let (a, b) = std::thread::scope(|s| {
        let h = s.spawn(|| parse_classic(path, second, 0, second.len()));
        // The first half's rows get room for all rows, so appending the second's is one copy.
        (
            parse_classic(path, first, 0, bytes.len()),
            h.join().expect("NGSIM parser thread"),
        )
    });
    let (a, first_lines) = a?;
    let offset = first_lines - 1;
    let mut b = match b {
        Ok((rows, _)) => rows,
        Err(_) => parse_classic(path, second, offset, 0)?.0,
    };
    b.iter_mut().for_each(|r| r.line += offset);
    let mut rows = TrackRows::new(path, RowOrder::GroupedByVehicle);
    rows.extend(a);
    rows.extend(b);
    rows.finish("ngsim", NGSIM_RATE_HZ, CoordFrame::Road)
}

/// Parses the rows of `bytes`, whose first line is line `offset + 1` of the file;
/// returns them with the number of newline-separated pieces of `bytes`. Room is
/// reserved for the rows of `reserve_bytes` bytes.
fn parse_classic(
    path: &Path,
    bytes: &[u8],
    offset: u64,
    reserve_bytes: usize,
) -> Result<(Vec<TrackRow>, u64)> {
    let mut pieces = 0;
    let mut rows = Vec::with_capacity(reserve_bytes / 100);
    let mut fields = [0.0f64; 18];
    for (i, raw) in bytes.split(|&b| b == b'\n').enumerate() {
        pieces = i as u64 + 1;
        let line = offset + i as u64 + 1;
        let mut n = 0;
        let mut pos = 0;
        loop {
            while pos < raw.len() && raw[pos].is_ascii_whitespace() {
                pos += 1;
            }
            if pos == raw.len() {
                break;
            }
            if n == 18 {
                return Err(input_error(
                    path,
                    Some(line),
                    "more than 18 fields: not an NGSIM trajectory row",
                ));
            }
            match plain_decimal(raw, pos) {
                Some((d, end)) if end == raw.len() || raw[end].is_ascii_whitespace() => {
                    if USED[n] {
                        fields[n] = d.value();
                    }
                    pos = end;
                }
                _ => {
                    let start = pos;
                    while pos < raw.len() && !raw[pos].is_ascii_whitespace() {
                        pos += 1;
                    }
                    fields[n] = parse_number(&raw[start..pos], path, line, CLASSIC_COLUMNS[n])?;
                }
            }
            n += 1;
        }
        if n == 0 {
            continue;
        }
        if n != 18 {
            return Err(input_error(
                path,
                Some(line),
                format!("{n} fields, expected 18 (truncated or malformed line)"),
            ));
        }
        for (k, name) in [(0, "Vehicle_ID"), (1, "Frame_ID"), (13, "Lane_ID")] {
            if fields[k].fract() != 0.0 {
                return Err(input_error(
                    path,
                    Some(line),
                    format!("column {name}: {} is not an integer", fields[k]),
                ));
            }
        }
        rows.push(TrackRow {
            line,
            group: 0,
            id: fields[0] as i64,
            frame: fields[1] as i64,
            x: fields[4] * FEET,
            y: fields[5] * FEET,
            lane: fields[13] as i32,
            heading: f32::NAN,
            length: (fields[8] * FEET) as f32,
            width: (fields[9] * FEET) as f32,
            class: class_of(fields[10]),
        });
    }
    Ok((rows, pieces))
}

/// Columns the classic reader keeps; the others are only checked to be numbers.
const USED: [bool; 18] = [
    true, true, false, false, true, true, false, false, true, true, true, false, false, true,
    false, false, false, false,
];

/// A plain decimal `[-]digits[.digits]` split into its parts.
struct Decimal {
    negative: bool,
    mantissa: u64,
    decimals: usize,
}

impl Decimal {
    /// The value, exact to the last bit: the digits fit in 2^53 and the power of ten is
    /// exact, so the one division rounds correctly.
    fn value(&self) -> f64 {
        const POW10: [f64; 16] = [
            1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15,
        ];
        let v = self.mantissa as f64 / POW10[self.decimals];
        if self.negative {
            -v
        } else {
            v
        }
    }
}

/// Fast path for the plain decimals NGSIM is written in (`-12.345`): the number and
/// the index after it, or None for anything else (exponents, more than 15 digits,
/// junk), which the full parser then handles.
fn plain_decimal(raw: &[u8], mut pos: usize) -> Option<(Decimal, usize)> {
    let negative = raw[pos] == b'-';
    if negative || raw[pos] == b'+' {
        pos += 1;
    }
    let (mut mantissa, mut digits, mut point) = (0u64, 0usize, None::<usize>);
    while pos < raw.len() {
        match raw[pos] {
            d @ b'0'..=b'9' => {
                digits += 1;
                if digits > 15 {
                    return None;
                }
                mantissa = mantissa * 10 + (d - b'0') as u64;
            }
            b'.' if point.is_none() => point = Some(digits),
            _ => break,
        }
        pos += 1;
    }
    let decimals = point.map_or(0, |p| digits - p);
    if digits == 0 {
        return None;
    }
    Some((
        Decimal {
            negative,
            mantissa,
            decimals,
        },
        pos,
    ))
}

fn read_dot_csv(path: &Path, location: Option<&str>) -> Result<Recording> {
    let mut table = Table::open(path)?;
    let c_id = table.column("Vehicle_ID")?;
    let c_frame = table.column("Frame_ID")?;
    let c_time = table.column("Global_Time")?;
    let c_x = table.column("Local_X")?;
    let c_y = table.column("Local_Y")?;
    let c_len = table.column("v_Length")?;
    let c_wid = table.column("v_Width")?;
    let c_class = table.column("v_Class")?;
    let c_lane = table.column("Lane_ID")?;
    let c_loc = table.column("Location")?;
    let wanted = location.map(|l| l.trim().to_ascii_lowercase());
    let mut seen = BTreeSet::new();
    let mut rows = TrackRows::new(path, RowOrder::Any);
    while table.next_record()? {
        let loc = String::from_utf8_lossy(table.text(c_loc))
            .trim()
            .to_ascii_lowercase();
        if !seen.contains(&loc) {
            seen.insert(loc.clone());
        }
        if let Some(w) = &wanted {
            if &loc != w {
                continue;
            }
        }
        let frame = table.integer(c_frame)?;
        let global_time = table.integer(c_time)?;
        rows.push(TrackRow {
            line: table.line(),
            // Global_Time = 100·Frame_ID + C with one C per 15-minute period: the period
            // keeps vehicle ids (unique only within a period) apart.
            group: global_time - 100 * frame,
            id: table.integer(c_id)?,
            frame,
            x: table.number(c_x)? * FEET,
            y: table.number(c_y)? * FEET,
            lane: table.integer(c_lane)? as i32,
            heading: f32::NAN,
            length: (table.number(c_len)? * FEET) as f32,
            width: (table.number(c_wid)? * FEET) as f32,
            class: class_of(table.number(c_class)?),
        });
    }
    let found = seen.iter().cloned().collect::<Vec<_>>().join(", ");
    match &wanted {
        None if seen.len() > 1 => {
            return Err(input_error(
                path,
                None,
                format!("the file mixes several locations ({found}); select one with --location"),
            ))
        }
        Some(w) if rows.is_empty() => {
            return Err(input_error(
                path,
                None,
                format!("no rows for --location {w} (locations in the file: {found})"),
            ))
        }
        _ => {}
    }
    rows.finish("ngsim", NGSIM_RATE_HZ, CoordFrame::Road)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_decimal_matches_the_full_parser_bit_for_bit() {
        let cases = [
            "0",
            "7",
            "-3",
            "+5",
            "0.1",
            "12.345",
            "-0.001",
            "6451149.701",
            "1873296.953",
            "1118846980700",
            "9999.99",
            "123456789012345",
            "0.00000000000001",
            "40.",
        ];
        for c in cases {
            let (d, end) = plain_decimal(c.as_bytes(), 0).expect(c);
            assert_eq!(end, c.len(), "{c}");
            let full: f64 = fast_float2::parse(c).unwrap();
            assert_eq!(d.value().to_bits(), full.to_bits(), "{c}");
        }
        // Everything else falls back to the full parser.
        for c in [
            "1e5",
            "1234567890123456",
            "0.000000000000001",
            "nan",
            "-",
            ".",
            "abc",
        ] {
            let fast = plain_decimal(c.as_bytes(), 0);
            assert!(
                fast.is_none() || fast.is_some_and(|(_, end)| end < c.len()),
                "{c}"
            );
        }
    }
}
