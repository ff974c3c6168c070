//! Building scenes from the grid tracks of one recording.

use super::{resample, split_by_vehicle, GridTrack, SceneParams, Split};
use crate::data::{CoordFrame, Recording};

/// Scenes in struct-of-arrays form. Scene `s` owns vehicle rows
/// `offsets[s]..offsets[s + 1]`; the first row is the target, then the neighbours in
/// grid order. Positions are metres in the scene frame: `x` lateral (to the target's
/// right), `y` longitudinal (in the target's direction), relative to the target's
/// position at the current step (window index `history - 1`).
#[derive(Debug, Clone, Default)]
pub struct SceneSet {
    /// Vehicle-row offsets, `len = scenes + 1`.
    pub offsets: Vec<u32>,
    /// Windows, `vehicles × window × 2` (x, y).
    pub windows: Vec<f32>,
    /// Grid index per vehicle row (`lane_row * cells + cell`; the target's is the middle).
    pub grid: Vec<u8>,
    /// Position condition per vehicle row: (lane offset −1/0/+1, (cell − mid) / mid).
    pub condition: Vec<f32>,
    /// Length and width per vehicle row (m, 0 when unknown).
    pub size: Vec<f32>,
    /// Vehicle id per row (within its source file).
    pub vehicle_id: Vec<i64>,
    /// Split per scene.
    pub split: Vec<u8>,
    /// Source-file index per scene.
    pub source: Vec<u32>,
    /// Time of the current step per scene (s from the recording's first frame).
    pub time_s: Vec<f32>,
    /// Lane changes of the target within its window, per scene.
    pub lane_changes: Vec<u8>,
}

impl SceneSet {
    /// Number of scenes.
    pub fn len(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    /// True when there is no scene.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Appends the scenes of `other` (whose source indices are already global).
    pub fn append(&mut self, other: &SceneSet) {
        if self.offsets.is_empty() {
            self.offsets.push(0);
        }
        let base = *self.offsets.last().unwrap();
        self.offsets
            .extend(other.offsets.iter().skip(1).map(|o| o + base));
        self.windows.extend_from_slice(&other.windows);
        self.grid.extend_from_slice(&other.grid);
        self.condition.extend_from_slice(&other.condition);
        self.size.extend_from_slice(&other.size);
        self.vehicle_id.extend_from_slice(&other.vehicle_id);
        self.split.extend_from_slice(&other.split);
        self.source.extend_from_slice(&other.source);
        self.time_s.extend_from_slice(&other.time_s);
        self.lane_changes.extend_from_slice(&other.lane_changes);
    }

    /// Reorders scenes so that each split is contiguous (train, val, test), keeping the
    /// order within a split.
    pub fn grouped_by_split(&self, window: usize) -> SceneSet {
        let mut out = SceneSet {
            offsets: vec![0],
            ..Default::default()
        };
        for s in Split::ALL {
            for i in (0..self.len()).filter(|&i| self.split[i] == s as u8) {
                let (a, b) = (self.offsets[i] as usize, self.offsets[i + 1] as usize);
                out.windows
                    .extend_from_slice(&self.windows[a * window * 2..b * window * 2]);
                out.grid.extend_from_slice(&self.grid[a..b]);
                out.condition
                    .extend_from_slice(&self.condition[a * 2..b * 2]);
                out.size.extend_from_slice(&self.size[a * 2..b * 2]);
                out.vehicle_id.extend_from_slice(&self.vehicle_id[a..b]);
                out.offsets.push(out.grid.len() as u32);
                out.split.push(self.split[i]);
                out.source.push(self.source[i]);
                out.time_s.push(self.time_s[i]);
                out.lane_changes.push(self.lane_changes[i]);
            }
        }
        out
    }
}

/// A neighbour chosen for one grid cell.
#[derive(Clone, Copy)]
struct Slot {
    track: usize,
    off_centre: f64,
}

/// Extracts the scenes of one recording; `source` is its index among the task's files.
pub fn extract(rec: &Recording, source: u32, p: &SceneParams) -> SceneSet {
    let mut grid_tracks = resample(rec, p.rate_hz);
    if let Some(max) = p.max_lane {
        for g in &mut grid_tracks {
            g.lane.iter_mut().for_each(|l| *l = (*l).min(max));
        }
    }
    let splits = split_by_vehicle(rec);
    let step_s = 1.0 / p.rate_hz;
    let t_origin =
        rec.tracks.iter().map(|t| t.first_frame).min().unwrap_or(0) as f64 / rec.frame_rate_hz;
    let (h, w) = (p.history as i64, p.window());
    let mut out = SceneSet {
        offsets: vec![0],
        ..Default::default()
    };

    // Index of the grid tracks present at each step, per group.
    let mut order: Vec<usize> = (0..grid_tracks.len()).collect();
    order.sort_by_key(|&i| (rec.tracks[grid_tracks[i].track].group, i));
    let mut start = 0;
    while start < order.len() {
        let group = rec.tracks[grid_tracks[order[start]].track].group;
        let end = order[start..]
            .iter()
            .position(|&i| rec.tracks[grid_tracks[i].track].group != group)
            .map_or(order.len(), |n| start + n);
        let members = &order[start..end];
        let k_min = members
            .iter()
            .map(|&i| grid_tracks[i].first_step)
            .min()
            .unwrap();
        let k_max = members
            .iter()
            .map(|&i| grid_tracks[i].last_step())
            .max()
            .unwrap();
        let mut present: Vec<Vec<usize>> = vec![Vec::new(); (k_max - k_min + 1) as usize];
        for &i in members {
            for k in grid_tracks[i].first_step..=grid_tracks[i].last_step() {
                present[(k - k_min) as usize].push(i);
            }
        }
        for &ti in members {
            let target = &grid_tracks[ti];
            let split = splits[target.track];
            let k_first = target.first_step + h - 1;
            let k_last = target.last_step() - p.future as i64;
            for k in k_first..=k_last {
                if k.rem_euclid(p.scene_stride as i64) != 0 {
                    continue;
                }
                let (w0, w1) = (k - h + 1, k + p.future as i64);
                let t_start = w0 as f64 * step_s - t_origin;
                let t_end = w1 as f64 * step_s - t_origin;
                if p.from_s.is_some_and(|f| t_start < f - 1e-9)
                    || p.to_s.is_some_and(|t| t_end > t + 1e-9)
                {
                    continue;
                }
                let frame = SceneFrame::at(rec.frame, target, k, p);
                let mut slots: Vec<Option<Slot>> = vec![None; 3 * p.cells];
                for &ni in &present[(k - k_min) as usize] {
                    let nb = &grid_tracks[ni];
                    if ni == ti || splits[nb.track] != split || !nb.covers(w0, w1) {
                        continue;
                    }
                    let Some((cell, off_centre)) = frame.cell_of(target, nb, k, p) else {
                        continue;
                    };
                    if slots[cell].is_none_or(|s| off_centre < s.off_centre) {
                        slots[cell] = Some(Slot {
                            track: ni,
                            off_centre,
                        });
                    }
                }
                let n_vehicles = 1 + slots.iter().flatten().count();
                if let Some((a, b)) = p.vehicles {
                    if n_vehicles < a || n_vehicles > b {
                        continue;
                    }
                }
                let mid = (p.cells / 2) as f32;
                let mut push_vehicle = |gi: usize, cell: usize| {
                    let g = &grid_tracks[gi];
                    let tr = &rec.tracks[g.track];
                    for j in 0..w as i64 {
                        let (x, y) = frame.project(g, w0 + j);
                        out.windows.push(x as f32);
                        out.windows.push(y as f32);
                    }
                    out.grid.push(cell as u8);
                    out.condition.push((cell / p.cells) as f32 - 1.0);
                    out.condition.push(((cell % p.cells) as f32 - mid) / mid);
                    out.size.push(tr.length_m);
                    out.size.push(tr.width_m);
                    out.vehicle_id.push(tr.id);
                };
                push_vehicle(ti, p.target_cell());
                for (cell, s) in slots.iter().enumerate() {
                    if let Some(s) = s {
                        push_vehicle(s.track, cell);
                    }
                }
                out.offsets.push(out.grid.len() as u32);
                out.split.push(split as u8);
                out.source.push(source);
                out.time_s.push((k as f64 * step_s - t_origin) as f32);
                out.lane_changes.push(frame.lane_changes(target, w0, w1, p));
            }
        }
        start = end;
    }
    out
}

/// The target-centred frame of one scene.
struct SceneFrame {
    origin: (f64, f64),
    /// Unit forward vector in the recording's coordinates (None: road frame, no rotation).
    forward: Option<(f64, f64)>,
    heading: Option<f64>,
}

impl SceneFrame {
    fn at(frame: CoordFrame, target: &GridTrack, k: i64, p: &SceneParams) -> SceneFrame {
        let i = (k - target.first_step) as usize;
        let origin = (target.x[i], target.y[i]);
        match frame {
            CoordFrame::Road => SceneFrame {
                origin,
                forward: None,
                heading: None,
            },
            CoordFrame::Map => {
                let h = if target.heading.is_empty() {
                    motion_heading(target, i, p)
                } else {
                    target.heading[i] as f64
                };
                SceneFrame {
                    origin,
                    forward: Some((h.cos(), h.sin())),
                    heading: Some(h),
                }
            }
        }
    }

    /// Position of `g` at step `k` in the scene frame: (lateral, longitudinal).
    fn project(&self, g: &GridTrack, k: i64) -> (f64, f64) {
        let i = (k - g.first_step) as usize;
        let (dx, dy) = (g.x[i] - self.origin.0, g.y[i] - self.origin.1);
        match self.forward {
            None => (dx, dy),
            Some((fx, fy)) => (dx * fy - dy * fx, dx * fx + dy * fy),
        }
    }

    /// Grid cell of neighbour `nb` at step `k` and its distance from the cell centre,
    /// or None when it is outside the grid, drives the other way, or overlaps the target.
    fn cell_of(
        &self,
        target: &GridTrack,
        nb: &GridTrack,
        k: i64,
        p: &SceneParams,
    ) -> Option<(usize, f64)> {
        let (lat, lon) = self.project(nb, k);
        let i = (k - nb.first_step) as usize;
        let lane_offset = if !target.lane.is_empty() && !nb.lane.is_empty() {
            (nb.lane[i] - target.lane[(k - target.first_step) as usize]) as i64
        } else {
            (lat / p.lane_width_m).round() as i64
        };
        if lane_offset.abs() > 1 {
            return None;
        }
        if let (Some(h), false) = (self.heading, nb.heading.is_empty()) {
            if (nb.heading[i] as f64 - h).cos() < 0.0 {
                return None;
            }
        }
        let reach = p.reach_m();
        if lon.abs() >= reach {
            return None;
        }
        let cell = ((lon + reach) / p.cell_m).round() as usize;
        let mid = p.cells / 2;
        if lane_offset == 0 && cell == mid {
            // Level with the target in its own lane: the target's own cell.
            return None;
        }
        let off_centre = (lon - (cell as f64 * p.cell_m - reach)).abs();
        Some(((lane_offset + 1) as usize * p.cells + cell, off_centre))
    }

    /// Lane changes of the target over the window: lane-id changes when lanes are
    /// known, else 1 when its lateral displacement exceeds half a lane width.
    fn lane_changes(&self, target: &GridTrack, w0: i64, w1: i64, p: &SceneParams) -> u8 {
        let (a, b) = (
            (w0 - target.first_step) as usize,
            (w1 - target.first_step) as usize,
        );
        if !target.lane.is_empty() {
            target.lane[a..=b]
                .windows(2)
                .filter(|l| l[0] != l[1])
                .count() as u8
        } else {
            let lat = |k| self.project(target, k).0;
            u8::from((lat(w1) - lat(w0)).abs() > 0.5 * p.lane_width_m)
        }
    }
}

/// Heading from motion when the source gives none: displacement over the last second,
/// else over the next second, else along +y.
fn motion_heading(t: &GridTrack, i: usize, p: &SceneParams) -> f64 {
    let d = (p.rate_hz.round() as usize).max(1);
    let n = t.x.len();
    let pairs = [(i.saturating_sub(d), i), (i, (i + d).min(n - 1))];
    for (a, b) in pairs {
        let (dx, dy) = (t.x[b] - t.x[a], t.y[b] - t.y[a]);
        if dx.hypot(dy) > 0.5 {
            return dy.atan2(dx);
        }
    }
    std::f64::consts::FRAC_PI_2
}
