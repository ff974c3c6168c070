//! Turning per-frame rows into validated, contiguous tracks.

use super::{input_error, CoordFrame, Recording, Track, VehicleClass};
use std::collections::HashSet;
use std::path::{Path, PathBuf};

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
