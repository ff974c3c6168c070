//! Turning per-frame rows into validated, contiguous tracks.

use super::{input_error, CoordFrame, Recording, Track, VehicleClass};
use std::collections::HashSet;
use std::path::{Path, PathBuf};

/// Native frame rates grtp reads (Hz): a step from 1 ms to 10 s.
pub const FRAME_RATE_RANGE_HZ: (f64, f64) = (0.1, 1000.0);
/// The largest frame number (about 35 years at 1000 Hz).
const MAX_FRAME: i64 = 1 << 40;
/// The largest coordinate (m) from a recording's origin.
const MAX_COORDINATE_M: f64 = 1.0e7;
/// The largest vehicle length and width (m).
const MAX_SIZE_M: (f32, f32) = (100.0, 30.0);
/// The largest lane id (in absolute value).
const MAX_LANE: i32 = 1000;
/// The highest speed between two consecutive frames of a vehicle (m/s, 540 km/h):
/// faster is a broken row, not traffic.
const MAX_SPEED_MPS: f64 = 150.0;

/// Checks a native frame rate read from `path` (at `line`, when known), or named by
/// `what` (a flag or attribute).
pub fn check_frame_rate(
    rate: f64,
    path: &Path,
    line: Option<u64>,
    what: &str,
) -> anyhow::Result<()> {
    let (lo, hi) = FRAME_RATE_RANGE_HZ;
    if !(rate.is_finite() && (lo..=hi).contains(&rate)) {
        return Err(input_error(
            path,
            line,
            format!("{what} gives a frame rate of {rate} Hz; grtp reads {lo} to {hi} Hz (a step from 1 ms to 10 s)"),
        ));
    }
    Ok(())
}

/// Checks that one row's numbers are within what a recording of road traffic holds.
fn check_row(path: &Path, r: &TrackRow) -> anyhow::Result<()> {
    let bad = |what: String| Err(input_error(path, Some(r.line), what));
    if r.frame.abs() > MAX_FRAME {
        return bad(format!("frame {} is beyond ±{MAX_FRAME}", r.frame));
    }
    if !(r.x.abs() <= MAX_COORDINATE_M && r.y.abs() <= MAX_COORDINATE_M) {
        return bad(format!(
            "position ({}, {}) m is more than {MAX_COORDINATE_M} m from the origin",
            r.x, r.y
        ));
    }
    let (max_l, max_w) = MAX_SIZE_M;
    if !((0.0..=max_l).contains(&r.length) && (0.0..=max_w).contains(&r.width)) {
        return bad(format!(
            "vehicle {} is {} m long and {} m wide; grtp reads sizes up to {max_l} × {max_w} m",
            r.id, r.length, r.width
        ));
    }
    if r.lane != i32::MIN && r.lane.abs() > MAX_LANE {
        return bad(format!("lane {} is beyond ±{MAX_LANE}", r.lane));
    }
    if !(r.heading.is_nan() || r.heading.is_finite()) {
        return bad(format!("heading {} is not finite", r.heading));
    }
    Ok(())
}

/// One row of a raw file, already converted to metres.
#[derive(Debug, Clone, Copy)]
pub struct TrackRow {
    /// Line of the row in its file (1-based), for error messages.
    pub line: u64,
    /// Neighbourhood group (see [`Track::group`]).
    pub group: i64,
    /// Vehicle id.
    pub id: i64,
    /// Frame number at the native rate.
    pub frame: i64,
    /// Lateral or map x (m).
    pub x: f64,
    /// Longitudinal or map y (m).
    pub y: f64,
    /// Lane id, or `i32::MIN` when unknown.
    pub lane: i32,
    /// Heading (rad), or NaN when unknown.
    pub heading: f32,
    /// Length (m).
    pub length: f32,
    /// Width (m).
    pub width: f32,
    /// Class.
    pub class: VehicleClass,
}

/// How rows are laid out in a source file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RowOrder {
    /// Rows grouped by vehicle with ascending frames (NGSIM text, highD, INTERACTION);
    /// anything else is reported as an error.
    GroupedByVehicle,
    /// Rows in any order (NGSIM DOT export, column-mapped CSV); they are sorted.
    Any,
}

/// Rows collected from one file, turned into a [`Recording`] by [`TrackRows::finish`].
pub struct TrackRows {
    path: PathBuf,
    order: RowOrder,
    rows: Vec<TrackRow>,
}

impl TrackRows {
    /// Starts collecting rows of `path`.
    pub fn new(path: &Path, order: RowOrder) -> Self {
        TrackRows {
            path: path.to_path_buf(),
            order,
            rows: Vec::new(),
        }
    }

    /// Adds one row.
    pub fn push(&mut self, row: TrackRow) {
        self.rows.push(row);
    }

    /// Adds many rows.
    pub fn extend(&mut self, rows: Vec<TrackRow>) {
        if self.rows.is_empty() {
            self.rows = rows;
        } else {
            self.rows.extend(rows);
        }
    }

    /// True when no row was added.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// Validates the order, rejects duplicate (vehicle, frame) rows and splits the rows
    /// into contiguous tracks (a gap in a vehicle's frames starts a new track).
    pub fn finish(
        mut self,
        format: &str,
        frame_rate_hz: f64,
        frame: CoordFrame,
    ) -> anyhow::Result<Recording> {
        let path = self.path.clone();
        if self.rows.is_empty() {
            return Err(input_error(&path, None, "no data rows"));
        }
        check_frame_rate(frame_rate_hz, &path, None, "the file")?;
        for r in &self.rows {
            check_row(&path, r)?;
        }
        match self.order {
            RowOrder::GroupedByVehicle => check_grouped(&path, &self.rows)?,
            RowOrder::Any => {
                self.rows.sort_by_key(|r| (r.group, r.id, r.frame));
                for w in self.rows.windows(2) {
                    if (w[0].group, w[0].id, w[0].frame) == (w[1].group, w[1].id, w[1].frame) {
                        let (a, b) = (w[0].line.min(w[1].line), w[0].line.max(w[1].line));
                        return Err(input_error(
                            &path,
                            Some(b),
                            format!(
                                "duplicate row for vehicle {} at frame {} (also on line {a})",
                                w[1].id, w[1].frame
                            ),
                        ));
                    }
                }
            }
        }
        let has_lane = self.rows.iter().all(|r| r.lane != i32::MIN);
        let has_heading = self.rows.iter().all(|r| !r.heading.is_nan());
        let mut tracks = Vec::new();
        let mut start = 0;
        for i in 1..=self.rows.len() {
            let split = i == self.rows.len() || {
                let (p, r) = (&self.rows[i - 1], &self.rows[i]);
                (p.group, p.id) != (r.group, r.id) || r.frame != p.frame + 1
            };
            if split {
                check_speeds(&path, &self.rows[start..i], frame_rate_hz)?;
                tracks.push(make_track(&self.rows[start..i], has_lane, has_heading));
                start = i;
            }
        }
        tracks.sort_by_key(|t| (t.group, t.id, t.first_frame));
        Ok(Recording {
            source: path,
            format: format.to_string(),
            frame_rate_hz,
            frame,
            tracks,
            rows: self.rows.len() as u64,
        })
    }
}

/// Refuses a jump between consecutive frames of one track faster than road traffic.
fn check_speeds(path: &Path, rows: &[TrackRow], frame_rate_hz: f64) -> anyhow::Result<()> {
    for w in rows.windows(2) {
        let speed = (w[1].x - w[0].x).hypot(w[1].y - w[0].y) * frame_rate_hz;
        if speed > MAX_SPEED_MPS {
            return Err(input_error(
                path,
                Some(w[1].line),
                format!(
                    "vehicle {} moves {:.1} m in one frame ({speed:.0} m/s, above {MAX_SPEED_MPS} m/s) \
                     after line {}: a broken row",
                    w[1].id,
                    speed / frame_rate_hz,
                    w[0].line
                ),
            ));
        }
    }
    Ok(())
}

fn check_grouped(path: &Path, rows: &[TrackRow]) -> anyhow::Result<()> {
    let mut finished: HashSet<(i64, i64)> = HashSet::new();
    for w in rows.windows(2) {
        let (p, r) = (&w[0], &w[1]);
        if (p.group, p.id) == (r.group, r.id) {
            if r.frame == p.frame {
                return Err(input_error(
                    path,
                    Some(r.line),
                    format!(
                        "duplicate row for vehicle {} at frame {} (also on line {})",
                        r.id, r.frame, p.line
                    ),
                ));
            }
            if r.frame < p.frame {
                return Err(input_error(
                    path,
                    Some(r.line),
                    format!(
                        "frames out of order for vehicle {}: frame {} follows frame {}",
                        r.id, r.frame, p.frame
                    ),
                ));
            }
        } else {
            finished.insert((p.group, p.id));
            if finished.contains(&(r.group, r.id)) {
                return Err(input_error(
                    path,
                    Some(r.line),
                    format!(
                        "rows of vehicle {} are not contiguous: it reappears after other vehicles \
                         (this format requires rows grouped by vehicle)",
                        r.id
                    ),
                ));
            }
        }
    }
    Ok(())
}

fn make_track(rows: &[TrackRow], has_lane: bool, has_heading: bool) -> Track {
    let first = &rows[0];
    Track {
        id: first.id,
        group: first.group,
        class: first.class,
        length_m: first.length,
        width_m: first.width,
        first_frame: first.frame,
        x: rows.iter().map(|r| r.x).collect(),
        y: rows.iter().map(|r| r.y).collect(),
        lane: if has_lane {
            rows.iter().map(|r| r.lane).collect()
        } else {
            Vec::new()
        },
        heading: if has_heading {
            rows.iter().map(|r| r.heading).collect()
        } else {
            Vec::new()
        },
    }
}
