//! highD reader: `XX_tracks.csv` with its `XX_tracksMeta.csv` and `XX_recordingMeta.csv`.
//!
//! highD gives the upper-left corner of each bounding box in an image frame (x along
//! the road, y pointing down). The reader takes the box centre and maps both driving
//! directions into one road frame per direction: longitudinal grows in the driving
//! direction, lateral grows to the driver's right, lanes are renumbered 1 = left-most.
//! Each direction is its own neighbourhood group (1 = upper, 2 = lower carriageway).

use super::table::Table;
use super::{input_error, CoordFrame, Recording, RowOrder, TrackRow, TrackRows, VehicleClass};
use anyhow::Result;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The three files of one highD recording.
#[derive(Debug, Clone)]
pub struct HighdFiles {
    /// `XX_tracks.csv`.
    pub tracks: PathBuf,
    /// `XX_tracksMeta.csv`.
    pub tracks_meta: PathBuf,
    /// `XX_recordingMeta.csv`.
    pub recording_meta: PathBuf,
}

impl HighdFiles {
    /// Finds the sibling files of any one of the three.
    pub fn locate(path: &Path) -> Result<HighdFiles> {
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let prefix = ["_tracksMeta.csv", "_recordingMeta.csv", "_tracks.csv"]
            .iter()
            .find_map(|s| name.strip_suffix(s))
            .ok_or_else(|| {
                input_error(
                    path,
                    None,
                    "a highD file must be named XX_tracks.csv, XX_tracksMeta.csv or XX_recordingMeta.csv",
                )
            })?;
        let sibling = |s: &str| path.with_file_name(format!("{prefix}{s}"));
        let files = HighdFiles {
            tracks: sibling("_tracks.csv"),
            tracks_meta: sibling("_tracksMeta.csv"),
            recording_meta: sibling("_recordingMeta.csv"),
        };
        for p in [&files.tracks, &files.tracks_meta, &files.recording_meta] {
            if !p.exists() {
                return Err(input_error(
                    p,
                    None,
                    "missing: a highD recording needs all three files",
                ));
            }
        }
        Ok(files)
    }
}

struct TrackMeta {
    direction: i64,
    class: VehicleClass,
}

/// Reads one highD recording given the path of any of its three files.
pub fn read(path: &Path) -> Result<Recording> {
    let files = HighdFiles::locate(path)?;
    let rate = read_frame_rate(&files.recording_meta)?;
    let meta = read_tracks_meta(&files.tracks_meta)?;

    let mut t = Table::open(&files.tracks)?;
    let [c_frame, c_id, c_x, c_y, c_w, c_h, c_lane] =
        ["frame", "id", "x", "y", "width", "height", "laneId"].map(|n| t.column(n));
    let (c_frame, c_id, c_x, c_y, c_w, c_h, c_lane) =
        (c_frame?, c_id?, c_x?, c_y?, c_w?, c_h?, c_lane?);
    let mut rows = TrackRows::new(&files.tracks, RowOrder::GroupedByVehicle);
    while t.next_record()? {
        let id = t.integer(c_id)?;
        let m = meta.get(&id).ok_or_else(|| {
            input_error(
                &files.tracks,
                Some(t.line()),
                format!(
                    "vehicle {id} is not listed in {}",
                    files.tracks_meta.display()
                ),
            )
        })?;
        let (w, h) = (t.number(c_w)?, t.number(c_h)?);
        let cx = t.number(c_x)? + w / 2.0;
        let cy = t.number(c_y)? + h / 2.0;
        let sign = if m.direction == 1 { -1.0 } else { 1.0 };
        rows.push(TrackRow {
            line: t.line(),
            group: m.direction,
            id,
            frame: t.integer(c_frame)?,
            x: sign * cy,
            y: sign * cx,
            lane: t.integer(c_lane)? as i32,
            heading: f32::NAN,
            length: w as f32,
            width: h as f32,
            class: m.class,
        });
    }
    let mut rec = rows.finish("highd", rate, CoordFrame::Road)?;
    renumber_lanes(&mut rec);
    rec.check_units("highD metres")?;
    Ok(rec)
}

/// Renumbers lanes per direction so that 1 is the driver's left-most lane.
fn renumber_lanes(rec: &mut Recording) {
    let mut ids: BTreeMap<i64, BTreeSet<i32>> = BTreeMap::new();
    for tr in &rec.tracks {
        ids.entry(tr.group)
            .or_default()
            .extend(tr.lane.iter().copied());
    }
    let rank: BTreeMap<(i64, i32), i32> = ids
        .iter()
        .flat_map(|(&dir, set)| {
            let ordered: Vec<i32> = if dir == 1 {
                set.iter().rev().copied().collect()
            } else {
                set.iter().copied().collect()
            };
            ordered
                .into_iter()
                .enumerate()
                .map(move |(i, l)| ((dir, l), i as i32 + 1))
        })
        .collect();
    for tr in &mut rec.tracks {
        let g = tr.group;
        for l in &mut tr.lane {
            *l = rank[&(g, *l)];
        }
    }
}

fn read_frame_rate(path: &Path) -> Result<f64> {
    let mut t = Table::open(path)?;
    let c = t.column("frameRate")?;
    if !t.next_record()? {
        return Err(input_error(path, None, "no data row"));
    }
    let rate = t.number(c)?;
    super::assemble::check_frame_rate(rate, path, Some(t.line()), "frameRate")?;
    Ok(rate)
}

fn read_tracks_meta(path: &Path) -> Result<BTreeMap<i64, TrackMeta>> {
    let mut t = Table::open(path)?;
    let c_id = t.column("id")?;
    let c_dir = t.column("drivingDirection")?;
    let c_class = t.column("class")?;
    let mut meta = BTreeMap::new();
    while t.next_record()? {
        let direction = t.integer(c_dir)?;
        if direction != 1 && direction != 2 {
            return Err(input_error(
                path,
                Some(t.line()),
                format!("drivingDirection {direction} must be 1 or 2"),
            ));
        }
        let class = match String::from_utf8_lossy(t.text(c_class))
            .to_ascii_lowercase()
            .as_str()
        {
            "car" => VehicleClass::Car,
            "truck" | "bus" => VehicleClass::Truck,
            "motorcycle" => VehicleClass::Motorcycle,
            _ => VehicleClass::Unknown,
        };
        meta.insert(t.integer(c_id)?, TrackMeta { direction, class });
    }
    Ok(meta)
}
