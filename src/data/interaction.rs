//! INTERACTION reader: `vehicle_tracks_NNN.csv` (v1.0 layout, or v1.2 with a leading
//! `case_id`). Positions are box centres in the scenario's map frame (metres, 10 Hz);
//! there are no lanes, so scenes are later rotated into the target's heading and lanes
//! assigned by lateral offset. Only vehicles (`agent_type` car/truck/bus) are kept;
//! with `case_id`, each case is its own neighbourhood group.

use super::table::Table;
use super::{CoordFrame, Recording, RowOrder, TrackRow, TrackRows, VehicleClass};
use anyhow::Result;
use std::path::Path;

/// INTERACTION sampling rate.
pub const INTERACTION_RATE_HZ: f64 = 10.0;

/// Reads one INTERACTION track file.
pub fn read(path: &Path) -> Result<Recording> {
    let mut t = Table::open(path)?;
    let c_case = t.find("case_id");
    let c_track = t.column("track_id")?;
    let c_frame = t.column("frame_id")?;
    let c_type = t.column("agent_type")?;
    let c_x = t.column("x")?;
    let c_y = t.column("y")?;
    let c_psi = t.column("psi_rad")?;
    let c_len = t.column("length")?;
    let c_wid = t.column("width")?;
    let mut rows = TrackRows::new(path, RowOrder::GroupedByVehicle);
    while t.next_record()? {
        let class = match String::from_utf8_lossy(t.text(c_type))
            .to_ascii_lowercase()
            .as_str()
        {
            "car" => VehicleClass::Car,
            "truck" | "bus" | "truck_bus" => VehicleClass::Truck,
            _ => continue,
        };
        rows.push(TrackRow {
            line: t.line(),
            group: c_case.map(|c| t.integer(c)).transpose()?.unwrap_or(0),
            id: t.integer(c_track)?,
            frame: t.integer(c_frame)?,
            x: t.number(c_x)?,
            y: t.number(c_y)?,
            lane: i32::MIN,
            heading: t.number(c_psi)? as f32,
            length: t.number(c_len)? as f32,
            width: t.number(c_wid)? as f32,
            class,
        });
    }
    let rec = rows.finish("interaction", INTERACTION_RATE_HZ, CoordFrame::Map)?;
    rec.check_units("INTERACTION metres")?;
    Ok(rec)
}
