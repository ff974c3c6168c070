//! Building scenes from the grid tracks of one recording.
//!
//! Scenes are stored compactly: every vehicle's 5 Hz track once, and per scene the
//! current step, the frame (target-heading) and the rows (track, grid cell) of its
//! vehicles. Windows are materialised on demand by [`SceneSet::window`].

use super::{resample, split_by_vehicle, GridTrack, SceneParams, Split};
use crate::data::{CoordFrame, Recording};

/// Scenes with the tracks they are cut from.
///
/// Track `t` holds points `track_offsets[t]..track_offsets[t + 1]` of `track_xy`, the
/// first at grid step `track_first_step[t]`. Scene `s` owns vehicle rows
/// `scene_offsets[s]..scene_offsets[s + 1]`; the first row is the target, then the
/// neighbours in grid order. The scene frame is centred on the target at the current
/// step, `x` lateral (to the target's right), `y` longitudinal (along `scene_forward`).
#[derive(Debug, Clone, PartialEq)]
pub struct SceneSet {
    /// Point offsets per track, `len = tracks + 1`.
    pub track_offsets: Vec<u32>,
    /// Track points (x, y) in the recording's frame, metres.
    pub track_xy: Vec<f32>,
    /// Grid step of each track's first point.
    pub track_first_step: Vec<i64>,
    /// Vehicle id of each track (within its source file).
    pub track_vehicle_id: Vec<i64>,
    /// Source-file index of each track.
    pub track_source: Vec<u32>,
    /// Length and width of each track's vehicle (m, 0 when unknown).
    pub track_size: Vec<f32>,
    /// Row offsets per scene, `len = scenes + 1`.
    pub scene_offsets: Vec<u32>,
    /// Current grid step of each scene.
    pub scene_step: Vec<i64>,
    /// Unit forward vector (in the recording's frame) of each scene: (0, 1) in a road
    /// frame, the target's heading in a map frame.
    pub scene_forward: Vec<f32>,
    /// Split per scene.
    pub split: Vec<u8>,
    /// Time of the current step per scene (s from its recording's first frame).
    pub time_s: Vec<f32>,
    /// Lane changes of the target within its window, per scene.
    pub lane_changes: Vec<u8>,
    /// Track of each vehicle row.
    pub row_track: Vec<u32>,
    /// Grid index of each vehicle row (`lane_row * cells + cell`).
    pub row_grid: Vec<u8>,
}

impl Default for SceneSet {
    fn default() -> SceneSet {
        SceneSet {
            track_offsets: vec![0],
            track_xy: Vec::new(),
            track_first_step: Vec::new(),
            track_vehicle_id: Vec::new(),
            track_source: Vec::new(),
            track_size: Vec::new(),
            scene_offsets: vec![0],
            scene_step: Vec::new(),
            scene_forward: Vec::new(),
            split: Vec::new(),
            time_s: Vec::new(),
            lane_changes: Vec::new(),
            row_track: Vec::new(),
            row_grid: Vec::new(),
        }
    }
}

impl SceneSet {
    /// Number of scenes.
    pub fn len(&self) -> usize {
        self.scene_offsets.len().saturating_sub(1)
    }

    /// True when there is no scene.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Number of tracks.
    pub fn tracks(&self) -> usize {
        self.track_offsets.len().saturating_sub(1)
    }

    /// Vehicle rows of scene `s` (the first is the target).
    pub fn rows(&self, s: usize) -> std::ops::Range<usize> {
        self.scene_offsets[s] as usize..self.scene_offsets[s + 1] as usize
    }

    /// Vehicle id of a row.
    pub fn vehicle_id(&self, row: usize) -> i64 {
        self.track_vehicle_id[self.row_track[row] as usize]
    }

    /// Source-file index of scene `s`.
    pub fn source(&self, s: usize) -> u32 {
        self.track_source[self.row_track[self.scene_offsets[s] as usize] as usize]
    }

    /// Position condition of a row: (lane offset −1/0/+1, (cell − mid) / mid).
    pub fn condition(&self, row: usize, cells: usize) -> [f32; 2] {
        let g = self.row_grid[row] as usize;
        let mid = (cells / 2) as f32;
        [(g / cells) as f32 - 1.0, ((g % cells) as f32 - mid) / mid]
    }

    fn point(&self, track: usize, step: i64) -> (f32, f32) {
        let i = self.track_offsets[track] as usize + (step - self.track_first_step[track]) as usize;
        (self.track_xy[2 * i], self.track_xy[2 * i + 1])
    }

    /// Position of `row` of scene `s` at window index `j` (0 = oldest history point) in
    /// the scene frame, for windows of `history` points before/at the current step.
    pub fn position(&self, s: usize, row: usize, j: usize, history: usize) -> (f32, f32) {
        let k = self.scene_step[s];
        let (ox, oy) = self.point(self.row_track[self.scene_offsets[s] as usize] as usize, k);
        let (x, y) = self.point(
            self.row_track[row] as usize,
            k - history as i64 + 1 + j as i64,
        );
        let (fx, fy) = (self.scene_forward[2 * s], self.scene_forward[2 * s + 1]);
        let (dx, dy) = (x - ox, y - oy);
        (dx * fy - dy * fx, dx * fx + dy * fy)
    }

    /// The full window (`p.window()` points of x, y) of `row` of scene `s`, appended
    /// to `out`.
    pub fn window(&self, s: usize, row: usize, p: &SceneParams, out: &mut Vec<f32>) {
        for j in 0..p.window() {
            let (x, y) = self.position(s, row, j, p.history);
            out.push(x);
            out.push(y);
        }
    }

    /// Appends `other`, re-basing its track and row indices.
    pub fn append(&mut self, other: &SceneSet) {
        let (tbase, pbase) = (self.tracks() as u32, (self.track_xy.len() / 2) as u32);
        self.track_offsets
            .extend(other.track_offsets.iter().skip(1).map(|o| o + pbase));
        self.track_xy.extend_from_slice(&other.track_xy);
        self.track_first_step
            .extend_from_slice(&other.track_first_step);
        self.track_vehicle_id
            .extend_from_slice(&other.track_vehicle_id);
        self.track_source.extend_from_slice(&other.track_source);
        self.track_size.extend_from_slice(&other.track_size);
        self.append_scenes(other, tbase);
    }

    /// Appends the scenes of `other`, adding `track_base` to its track indices.
    fn append_scenes(&mut self, other: &SceneSet, track_base: u32) {
        let rbase = self.row_track.len() as u32;
        self.scene_offsets
            .extend(other.scene_offsets.iter().skip(1).map(|o| o + rbase));
        self.scene_step.extend_from_slice(&other.scene_step);
        self.scene_forward.extend_from_slice(&other.scene_forward);
        self.split.extend_from_slice(&other.split);
        self.time_s.extend_from_slice(&other.time_s);
        self.lane_changes.extend_from_slice(&other.lane_changes);
        self.row_track
            .extend(other.row_track.iter().map(|t| t + track_base));
        self.row_grid.extend_from_slice(&other.row_grid);
    }

    /// Keeps of each track only the steps some scene's window uses, and drops tracks no
    /// scene uses: a task holds no data outside its scenes (a `--to` task holds nothing
    /// recorded after its end).
    fn trim_tracks(&mut self, p: &SceneParams) {
        let (h, f) = (p.history as i64, p.future as i64);
        let n = self.tracks();
        let (mut lo, mut hi) = (vec![i64::MAX; n], vec![i64::MIN; n]);
        for s in 0..self.len() {
            let k = self.scene_step[s];
            for r in self.rows(s) {
                let t = self.row_track[r] as usize;
                lo[t] = lo[t].min(k - h + 1);
                hi[t] = hi[t].max(k + f);
            }
        }
        let mut new_index = vec![u32::MAX; n];
        let mut kept = SceneSet::default();
        for t in (0..n).filter(|&t| lo[t] <= hi[t]) {
            new_index[t] = kept.tracks() as u32;
            let base = self.track_offsets[t] as usize;
            let (a, b) = (
                base + (lo[t] - self.track_first_step[t]) as usize,
                base + (hi[t] - self.track_first_step[t]) as usize,
            );
            kept.track_xy
                .extend_from_slice(&self.track_xy[2 * a..2 * b + 2]);
            kept.track_offsets.push((kept.track_xy.len() / 2) as u32);
            kept.track_first_step.push(lo[t]);
            kept.track_vehicle_id.push(self.track_vehicle_id[t]);
            kept.track_source.push(self.track_source[t]);
            kept.track_size
                .extend_from_slice(&self.track_size[2 * t..2 * t + 2]);
        }
        self.row_track
            .iter_mut()
            .for_each(|t| *t = new_index[*t as usize]);
        self.track_offsets = kept.track_offsets;
        self.track_xy = kept.track_xy;
        self.track_first_step = kept.track_first_step;
        self.track_vehicle_id = kept.track_vehicle_id;
        self.track_source = kept.track_source;
        self.track_size = kept.track_size;
    }

    /// Reorders scenes so that each split is contiguous (train, val, test), keeping
    /// the order within a split. Tracks are unchanged.
    pub fn grouped_by_split(mut self) -> SceneSet {
        let n = self.len();
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by_key(|&i| self.split[i]);
        let mut offsets = Vec::with_capacity(n + 1);
        offsets.push(0u32);
        let (mut rt, mut rg) = (
            Vec::with_capacity(self.row_track.len()),
            Vec::with_capacity(self.row_grid.len()),
        );
        for &i in &order {
            let r = self.rows(i);
            rt.extend_from_slice(&self.row_track[r.clone()]);
            rg.extend_from_slice(&self.row_grid[r]);
            offsets.push(rt.len() as u32);
        }
        let pick = |v: &[u8]| order.iter().map(|&i| v[i]).collect::<Vec<_>>();
        self.split = pick(&self.split);
        self.lane_changes = pick(&self.lane_changes);
        self.time_s = order.iter().map(|&i| self.time_s[i]).collect();
        self.scene_step = order.iter().map(|&i| self.scene_step[i]).collect();
        self.scene_forward = order
            .iter()
            .flat_map(|&i| [self.scene_forward[2 * i], self.scene_forward[2 * i + 1]])
            .collect();
        self.scene_offsets = offsets;
        self.row_track = rt;
        self.row_grid = rg;
        self
    }
}

/// A neighbour chosen for one grid cell.
#[derive(Clone, Copy)]
struct Slot {
    track: usize,
    off_centre: f64,
}

/// Most grid steps one group of vehicles may span (about 4 months at 5 Hz); more means
/// a wrong frame column or rate.
const MAX_STEPS: i64 = 50_000_000;

/// Extracts the scenes of one recording; `source` is its index among the task's files.
pub fn extract(rec: &Recording, source: u32, p: &SceneParams) -> anyhow::Result<SceneSet> {
    let mut grid_tracks = resample(rec, p.rate_hz);
    if let Some(max) = p.max_lane {
        for g in &mut grid_tracks {
            g.lane.iter_mut().for_each(|l| *l = (*l).min(max));
        }
    }
    let splits = split_by_vehicle(rec, (p.from_s, p.to_s));
    let t_origin =
        rec.tracks.iter().map(|t| t.first_frame).min().unwrap_or(0) as f64 / rec.frame_rate_hz;
    let mut out = SceneSet::default();

    // Only tracks long enough for a window can be targets or neighbours; they are kept.
    let long: Vec<usize> = (0..grid_tracks.len())
        .filter(|&i| grid_tracks[i].x.len() >= p.window())
        .collect();
    let mut index_of = vec![u32::MAX; grid_tracks.len()];
    for (n, &i) in long.iter().enumerate() {
        let g = &grid_tracks[i];
        let tr = &rec.tracks[g.track];
        index_of[i] = n as u32;
        out.track_xy.extend(
            g.x.iter()
                .zip(&g.y)
                .flat_map(|(&x, &y)| [x as f32, y as f32]),
        );
        out.track_offsets.push((out.track_xy.len() / 2) as u32);
        out.track_first_step.push(g.first_step);
        out.track_vehicle_id.push(tr.id);
        out.track_source.push(source);
        out.track_size.extend([tr.length_m, tr.width_m]);
    }

    let ctx = Context {
        rec,
        grid_tracks: &grid_tracks,
        splits: &splits,
        index_of: &index_of,
        p,
        t_origin,
    };
    let mut order = long;
    order.sort_by_key(|&i| (rec.tracks[grid_tracks[i].track].group, i));
    let group_of = |i: usize| rec.tracks[grid_tracks[i].track].group;
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .clamp(1, 8);
    let mut start = 0;
    while start < order.len() {
        let group = group_of(order[start]);
        let end = order[start..]
            .iter()
            .position(|&i| group_of(i) != group)
            .map_or(order.len(), |n| start + n);
        let members = &order[start..end];
        let k_min = members
            .iter()
            .map(|&i| grid_tracks[i].first_step)
            .min()
            .unwrap_or(0);
        let k_max = members
            .iter()
            .map(|&i| grid_tracks[i].last_step())
            .max()
            .unwrap_or(0);
        if k_max - k_min > MAX_STEPS {
            return Err(crate::data::input_error(
                &rec.source,
                None,
                format!(
                    "the tracks span {:.0} days of recording: check the frame/time column and --rate",
                    (k_max - k_min) as f64 / p.rate_hz / 86400.0
                ),
            ));
        }
        let index = StepIndex::new(&ctx, members, k_min, k_max);
        // Steps are split into contiguous chunks, one per thread; the scenes come out
        // in step order, then by the target's y, whatever the thread count.
        let steps = index.present.len();
        let chunk = steps.div_ceil(threads).max(1);
        let parts: Vec<SceneSet> = std::thread::scope(|sc| {
            let handles: Vec<_> = (0..steps)
                .step_by(chunk)
                .map(|a| {
                    let (ctx, index) = (&ctx, &index);
                    sc.spawn(move || ctx.scenes_at(index, a..(a + chunk).min(steps)))
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("scene thread"))
                .collect()
        });
        for part in &parts {
            out.append_scenes(part, 0);
        }
        start = end;
    }
    out.trim_tracks(p);
    Ok(out)
}

/// What scene building reads, shared by the worker threads.
struct Context<'a> {
    rec: &'a Recording,
    grid_tracks: &'a [GridTrack],
    splits: &'a [Split],
    index_of: &'a [u32],
    p: &'a SceneParams,
    t_origin: f64,
}

/// For each step of one group, the tracks that can be neighbours at that step (their
/// track covers the whole window around it), sorted by their `y` coordinate.
struct StepIndex {
    k_min: i64,
    present: Vec<Vec<(f64, usize)>>,
}

impl StepIndex {
    fn new(ctx: &Context, members: &[usize], k_min: i64, k_max: i64) -> StepIndex {
        let (h, f) = (ctx.p.history as i64, ctx.p.future as i64);
        let g = ctx.grid_tracks;
        let mut present: Vec<Vec<(f64, usize)>> = vec![Vec::new(); (k_max - k_min + 1) as usize];
        for &i in members {
            for k in g[i].first_step + h - 1..=g[i].last_step() - f {
                present[(k - k_min) as usize].push((g[i].y[(k - g[i].first_step) as usize], i));
            }
        }
        for v in &mut present {
            v.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        }
        StepIndex { k_min, present }
    }
}

impl Context<'_> {
    /// Scenes whose current step is in `steps` (indices into `index.present`); row
    /// track indices are global.
    fn scenes_at(&self, index: &StepIndex, steps: std::ops::Range<usize>) -> SceneSet {
        let (p, rec) = (self.p, self.rec);
        let (h, f) = (p.history as i64, p.future as i64);
        let step_s = 1.0 / p.rate_hz;
        // Neighbours lie within this distance along y of the target.
        let search = match rec.frame {
            CoordFrame::Road => p.reach_m(),
            CoordFrame::Map => p.reach_m().hypot(1.5 * p.lane_width_m),
        };
        let mut out = SceneSet::default();
        for step in steps {
            let k = index.k_min + step as i64;
            if k.rem_euclid(p.scene_stride as i64) != 0 {
                continue;
            }
            let (w0, w1) = (k - h + 1, k + f);
            let (t_start, t_end) = (
                w0 as f64 * step_s - self.t_origin,
                w1 as f64 * step_s - self.t_origin,
            );
            if p.from_s.is_some_and(|v| t_start < v - 1e-9)
                || p.to_s.is_some_and(|v| t_end > v + 1e-9)
            {
                continue;
            }
            // Every track present here covers the window, so each is a target; the list
            // is sorted by y, so the neighbour range is a sliding window.
            let here = &index.present[step];
            let mut lo = 0;
            for &(y0, ti) in here {
                while here[lo].0 < y0 - search {
                    lo += 1;
                }
                let target = &self.grid_tracks[ti];
                let split = self.splits[target.track];
                let frame = SceneFrame::at(rec.frame, target, k, p);
                let mut slots: [Option<Slot>; 64] = [None; 64];
                for &(y, ni) in &here[lo..] {
                    if y > y0 + search {
                        break;
                    }
                    let nb = &self.grid_tracks[ni];
                    if ni == ti || self.splits[nb.track] != split {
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
                let slots = &slots[..3 * p.cells];
                let n_vehicles = 1 + slots.iter().flatten().count();
                if p.vehicles
                    .is_some_and(|(a, b)| n_vehicles < a || n_vehicles > b)
                {
                    continue;
                }
                out.row_track.push(self.index_of[ti]);
                out.row_grid.push(p.target_cell() as u8);
                for (cell, s) in slots.iter().enumerate() {
                    if let Some(s) = s {
                        out.row_track.push(self.index_of[s.track]);
                        out.row_grid.push(cell as u8);
                    }
                }
                out.scene_offsets.push(out.row_track.len() as u32);
                out.scene_step.push(k);
                out.scene_forward
                    .extend([frame.forward.0 as f32, frame.forward.1 as f32]);
                out.split.push(split as u8);
                out.time_s.push((k as f64 * step_s - self.t_origin) as f32);
                out.lane_changes.push(frame.lane_changes(target, w0, w1, p));
            }
        }
        out
    }
}

/// The target-centred frame of one scene.
struct SceneFrame {
    origin: (f64, f64),
    /// Unit forward vector in the recording's coordinates.
    forward: (f64, f64),
    /// The target's heading (map frames only), to drop oncoming neighbours.
    heading: Option<f64>,
}

impl SceneFrame {
    fn at(frame: CoordFrame, target: &GridTrack, k: i64, p: &SceneParams) -> SceneFrame {
        let i = (k - target.first_step) as usize;
        let origin = (target.x[i], target.y[i]);
        match frame {
            CoordFrame::Road => SceneFrame {
                origin,
                forward: (0.0, 1.0),
                heading: None,
            },
            CoordFrame::Map => {
                let h = heading(target, i, p);
                SceneFrame {
                    origin,
                    forward: (h.cos(), h.sin()),
                    heading: Some(h),
                }
            }
        }
    }

    /// Position of `g` at step `k` in the scene frame: (lateral, longitudinal).
    fn project(&self, g: &GridTrack, k: i64) -> (f64, f64) {
        let i = (k - g.first_step) as usize;
        let (dx, dy) = (g.x[i] - self.origin.0, g.y[i] - self.origin.1);
        let (fx, fy) = self.forward;
        (dx * fy - dy * fx, dx * fx + dy * fy)
    }

    /// Grid cell of neighbour `nb` at step `k` and its distance from the cell centre,
    /// or None when it is outside the grid, drives the other way, or is level with the
    /// target in its own lane (the target's own cell).
    fn cell_of(
        &self,
        target: &GridTrack,
        nb: &GridTrack,
        k: i64,
        p: &SceneParams,
    ) -> Option<(usize, f64)> {
        let i = (k - nb.first_step) as usize;
        let lane_offset = if !target.lane.is_empty() && !nb.lane.is_empty() {
            let d = (nb.lane[i] - target.lane[(k - target.first_step) as usize]) as i64;
            if d.abs() > 1 {
                return None;
            }
            Some(d)
        } else {
            None
        };
        let (lat, lon) = self.project(nb, k);
        let reach = p.reach_m();
        if lon.abs() >= reach {
            return None;
        }
        let lane_offset = lane_offset.unwrap_or_else(|| (lat / p.lane_width_m).round() as i64);
        if lane_offset.abs() > 1 {
            return None;
        }
        if let (Some(h), false) = (self.heading, nb.heading.is_empty()) {
            if (nb.heading[i] as f64 - h).cos() < 0.0 {
                return None;
            }
        }
        let cell = ((lon + reach) / p.cell_m).round() as usize;
        if lane_offset == 0 && cell == p.cells / 2 {
            return None;
        }
        let off_centre = (lon - (cell as f64 * p.cell_m - reach)).abs();
        Some(((lane_offset + 1) as usize * p.cells + cell, off_centre))
    }

    /// Lane changes of the target over the window: lane-id changes when lanes are
    /// known. Otherwise 1 when its sideways displacement over the window exceeds half a
    /// lane width: in a road frame along `x`; in a map frame across its mean heading,
    /// and only when the heading turns by less than 15° (curves and turns are not lane
    /// changes).
    fn lane_changes(&self, target: &GridTrack, w0: i64, w1: i64, p: &SceneParams) -> u8 {
        let (a, b) = (
            (w0 - target.first_step) as usize,
            (w1 - target.first_step) as usize,
        );
        if !target.lane.is_empty() {
            return target.lane[a..=b]
                .windows(2)
                .filter(|l| l[0] != l[1])
                .count() as u8;
        }
        let half_lane = 0.5 * p.lane_width_m;
        if self.heading.is_none() {
            return u8::from((target.x[b] - target.x[a]).abs() > half_lane);
        }
        let (ha, hb) = (heading(target, a, p), heading(target, b, p));
        let turn = (hb - ha).sin().atan2((hb - ha).cos());
        if turn.abs() > 15f64.to_radians() {
            return 0;
        }
        let h = ha + 0.5 * turn;
        let (dx, dy) = (target.x[b] - target.x[a], target.y[b] - target.y[a]);
        u8::from((dx * h.sin() - dy * h.cos()).abs() > half_lane)
    }
}

/// Heading of `t` at sample `i`: the recorded one, or from motion when the source gives
/// none (displacement over the last second, else over the next second, else along +y).
fn heading(t: &GridTrack, i: usize, p: &SceneParams) -> f64 {
    if !t.heading.is_empty() {
        return t.heading[i] as f64;
    }
    let d = (p.rate_hz.round() as usize).max(1);
    let n = t.x.len();
    for (a, b) in [(i.saturating_sub(d), i), (i, (i + d).min(n - 1))] {
        let (dx, dy) = (t.x[b] - t.x[a], t.y[b] - t.y[a]);
        if dx.hypot(dy) > 0.5 {
            return dy.atan2(dx);
        }
    }
    std::f64::consts::FRAC_PI_2
}
