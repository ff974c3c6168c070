//! Column-mapped CSV reader for NGSIM-like variants: the user names which header
//! column holds each field (`--columns id=Vehicle_ID,frame=Frame_ID,x=local_x,y=local_y`).

use super::table::Table;
use super::{
    input_error, CoordFrame, Recording, RowOrder, TrackRow, TrackRows, VehicleClass, FEET,
};
use anyhow::{bail, Result};
use serde::Serialize;
use std::collections::HashMap;
use std::path::Path;

/// Length unit of a file's positions and sizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Units {
    /// Metres.
    M,
    /// Feet.
    Ft,
}

impl Units {
    /// Metres per unit.
    pub fn metres(self) -> f64 {
        match self {
            Units::M => 1.0,
            Units::Ft => FEET,
        }
    }
}

impl std::str::FromStr for Units {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Units> {
        match s.trim().to_ascii_lowercase().as_str() {
            "m" | "metre" | "metres" | "meter" | "meters" => Ok(Units::M),
            "ft" | "feet" | "foot" => Ok(Units::Ft),
            other => bail!("unknown unit '{other}': use m or ft"),
        }
    }
}

/// Which header column holds each field. `id`, `x`, `y` and one of `frame`/`time`
/// are required; the rest are optional.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ColumnMap {
    /// Vehicle id (numeric, or any text: text ids are numbered −1, −2, … in order of
    /// first appearance).
    pub id: String,
    /// Integer frame number at `rate_hz`.
    pub frame: Option<String>,
    /// Time in seconds (used when `frame` is absent).
    pub time: Option<String>,
    /// Lateral (road frame) or map x.
    pub x: String,
    /// Longitudinal (road frame) or map y.
    pub y: String,
    /// Lane id (1 = left-most).
    pub lane: Option<String>,
    /// Vehicle length.
    pub length: Option<String>,
    /// Vehicle width.
    pub width: Option<String>,
    /// Vehicle class (NGSIM codes 1/2/3 or words car/truck/motorcycle).
    pub class: Option<String>,
    /// Heading in radians (map frame).
    pub heading: Option<String>,
    /// Neighbourhood group (e.g. a recording period or direction).
    pub group: Option<String>,
}

impl std::str::FromStr for ColumnMap {
    type Err = anyhow::Error;
    fn from_str(spec: &str) -> Result<ColumnMap> {
        let mut m = ColumnMap::default();
        for part in spec.split(',').filter(|p| !p.trim().is_empty()) {
            let Some((key, col)) = part.split_once('=') else {
                bail!("--columns entry '{part}' is not KEY=COLUMN");
            };
            let col = col.trim().to_string();
            match key.trim() {
                "id" => m.id = col,
                "frame" => m.frame = Some(col),
                "time" => m.time = Some(col),
                "x" => m.x = col,
                "y" => m.y = col,
                "lane" => m.lane = Some(col),
                "length" => m.length = Some(col),
                "width" => m.width = Some(col),
                "class" => m.class = Some(col),
                "heading" => m.heading = Some(col),
                "group" => m.group = Some(col),
                other => bail!(
                    "unknown --columns key '{other}' (keys: id, frame, time, x, y, lane, length, \
                     width, class, heading, group)"
                ),
            }
        }
        for (key, val) in [("id", &m.id), ("x", &m.x), ("y", &m.y)] {
            if val.is_empty() {
                bail!("--columns needs {key}=COLUMN");
            }
        }
        if m.frame.is_none() && m.time.is_none() {
            bail!("--columns needs frame=COLUMN or time=COLUMN");
        }
        Ok(m)
    }
}

/// Settings of the column-mapped reader.
#[derive(Debug, Clone, Serialize)]
pub struct CsvOptions {
    /// Column names.
    pub columns: ColumnMap,
    /// Units of positions and sizes.
    pub units: Units,
    /// Frame rate in Hz.
    pub rate_hz: f64,
    /// Meaning of x and y.
    pub frame: CoordFrame,
}

fn class_from_text(text: &[u8]) -> VehicleClass {
    let t = String::from_utf8_lossy(text).trim().to_ascii_lowercase();
    match t.as_str() {
        "1" | "1.0" | "motorcycle" | "motorbike" => VehicleClass::Motorcycle,
        "2" | "2.0" | "car" | "auto" => VehicleClass::Car,
        "3" | "3.0" | "truck" | "bus" => VehicleClass::Truck,
        _ => VehicleClass::Unknown,
    }
}

/// Reads a column-mapped CSV file.
pub fn read(path: &Path, opts: &CsvOptions) -> Result<Recording> {
    super::assemble::check_frame_rate(opts.rate_hz, path, None, "--rate")?;
    let mut table = Table::open(path)?;
    let m = &opts.columns;
    let optional = |t: &Table, name: &Option<String>| -> Result<Option<usize>> {
        name.as_deref().map(|n| t.column(n)).transpose()
    };
    let c_id = table.column(&m.id)?;
    let c_frame = optional(&table, &m.frame)?;
    let c_time = optional(&table, &m.time)?;
    let c_x = table.column(&m.x)?;
    let c_y = table.column(&m.y)?;
    let c_lane = optional(&table, &m.lane)?;
    let c_len = optional(&table, &m.length)?;
    let c_wid = optional(&table, &m.width)?;
    let c_class = optional(&table, &m.class)?;
    let c_head = optional(&table, &m.heading)?;
    let c_group = optional(&table, &m.group)?;
    let scale = opts.units.metres();
    let mut rows = TrackRows::new(path, RowOrder::Any);
    // Non-numeric vehicle ids (e.g. Argoverse's "AV") get negative numbers in order of
    // first appearance, so they cannot collide with numeric ids.
    let mut named_ids: HashMap<Vec<u8>, i64> = HashMap::new();
    while table.next_record()? {
        let line = table.line();
        let frame = match c_frame {
            Some(c) => table.integer(c)?,
            None => {
                let t = table.number(c_time.expect("checked when parsing --columns"))?;
                let f = t * opts.rate_hz;
                if (f - f.round()).abs() > 0.05 {
                    return Err(input_error(
                        path,
                        Some(line),
                        format!(
                            "time {t} s is not on the {} Hz frame grid (--rate)",
                            opts.rate_hz
                        ),
                    ));
                }
                f.round() as i64
            }
        };
        let size = |c: Option<usize>| -> Result<f32> {
            Ok(c.map(|c| table.number(c)).transpose()?.unwrap_or(0.0) as f32 * scale as f32)
        };
        rows.push(TrackRow {
            line,
            group: c_group.map(|c| table.integer(c)).transpose()?.unwrap_or(0),
            id: match table.integer(c_id) {
                Ok(id) => id,
                Err(_) if !table.text(c_id).is_empty() => {
                    let next = -(named_ids.len() as i64) - 1;
                    *named_ids.entry(table.text(c_id).to_vec()).or_insert(next)
                }
                Err(e) => return Err(e),
            },
            frame,
            x: table.number(c_x)? * scale,
            y: table.number(c_y)? * scale,
            lane: c_lane
                .map(|c| table.integer(c))
                .transpose()?
                .map_or(i32::MIN, |l| l as i32),
            heading: c_head
                .map(|c| table.number(c))
                .transpose()?
                .map_or(f32::NAN, |h| h as f32),
            length: size(c_len)?,
            width: size(c_wid)?,
            class: c_class.map_or(VehicleClass::Unknown, |c| class_from_text(table.text(c))),
        });
    }
    let units = format!(
        "--units {}",
        if opts.units == Units::M { "m" } else { "ft" }
    );
    let rec = rows.finish("csv", opts.rate_hz, opts.frame)?;
    rec.check_units(&units)?;
    Ok(rec)
}
