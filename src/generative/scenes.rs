//! Scenes as the GAN sees them: every vehicle's full window relative to the target's
//! first point, divided by the scene's per-axis extent over all points (values in
//! [−1, 1]), with each vehicle's condition: its grid cell, its mean velocity over the
//! history and its lengthways acceleration over the history.

use crate::scenes::Split;
use crate::store::Task;
use anyhow::{ensure, Result};
use tch::{Device, Tensor};

/// Smallest per-axis scene extent (m), so a scene whose vehicles keep their lateral
/// position exactly (simulated data) is not blown up.
pub const MIN_EXTENT_M: f32 = 0.5;

/// Columns of a condition row: the grid cell (lane offset, (cell − mid) / mid), the
/// mean velocity over the history (lateral, longitudinal) and the lengthways
/// acceleration over the history (see [`history_acceleration`]), in grid units (lane
/// widths and half reaches, per step and per step²). Generators read the first 2
/// (cell), 4 (and velocity) or all (and acceleration).
pub const CONDITION_WIDTH: i64 = 5;

/// The lengthways acceleration of a history whose last point is `last` (the current
/// step), as weights of its points: the change between the mean velocities over its
/// first and last `last / 3` steps, divided by the steps between their centres. Both
/// the real conditions and the generator's windows are measured with it.
pub fn history_acceleration(last: usize) -> [(usize, f64); 4] {
    let k = (last / 3).max(1);
    let w = 1.0 / (k * (last - k).max(1)) as f64;
    [(last, w), (last - k, -w), (k, -w), (0, w)]
}

/// The GAN view of one or more task splits.
pub struct GanScenes {
    /// Windows `[R, window, 2]` (normalised, see the module doc).
    pub windows: Tensor,
    /// Conditions `[R, CONDITION_WIDTH]` (see [`CONDITION_WIDTH`]).
    pub conditions: Tensor,
    /// Rows of scene `s`: `offsets[s]..offsets[s + 1]`; the first is the target.
    pub offsets: Vec<i64>,
    /// Per-scene extent `[S, 2]` (m per normalised unit).
    pub scale: Tensor,
}

/// Index tensors of a batch of scenes (rows numbered from 0 within the batch).
pub struct GanBatchLayout {
    /// Scene (0..B) of each row, `[R]`.
    pub owner: Tensor,
    /// Target row of each scene, `[B]`.
    pub targets: Tensor,
    /// Neighbour rows, `[N]`.
    pub neighbours: Tensor,
    /// Scene of each neighbour row, `[N]`.
    pub neighbour_owner: Tensor,
    /// First row of every ordered pair of different rows of one scene, `[P]`.
    pub pair_first: Tensor,
    /// Second row of each pair, `[P]`.
    pub pair_second: Tensor,
    /// Other vehicles in each row's scene (at least 1), `[R, 1]`.
    pub others: Tensor,
    /// Rows of each scene, padded with `R` (one past the last row), `[B, max rows]`.
    pub scene_rows: Tensor,
    /// Neighbour-list positions of each scene's neighbours, padded with `N`,
    /// `[B, max neighbours]`.
    pub scene_neighbours: Tensor,
    /// Whether each scene has a neighbour, `[B, 1]`.
    pub has_neighbours: Tensor,
}

impl GanBatchLayout {
    /// The layout of scenes whose rows are `offsets[s]..offsets[s + 1]`.
    pub fn new(offsets: &[i64], device: Device) -> GanBatchLayout {
        let (mut owner, mut targets, mut nbrs, mut nbr_owner) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let (mut first, mut second, mut others) = (Vec::new(), Vec::new(), Vec::new());
        for (s, w) in offsets.windows(2).enumerate() {
            targets.push(w[0]);
            for i in w[0]..w[1] {
                owner.push(s as i64);
                others.push((w[1] - w[0] - 1).max(1) as f32);
                if i > w[0] {
                    nbrs.push(i);
                    nbr_owner.push(s as i64);
                }
                for j in w[0]..w[1] {
                    if i != j {
                        first.push(i);
                        second.push(j);
                    }
                }
            }
        }
        let rows = owner.len() as i64;
        let b = offsets.len().saturating_sub(1);
        let widest = offsets
            .windows(2)
            .map(|w| w[1] - w[0])
            .max()
            .unwrap_or(0)
            .max(1);
        let (mut scene_rows, mut scene_nbrs, mut has) = (Vec::new(), Vec::new(), Vec::new());
        let mut next_nbr = 0i64;
        for w in offsets.windows(2) {
            let n = w[1] - w[0];
            scene_rows.extend((0..widest).map(|k| if k < n { w[0] + k } else { rows }));
            let total_nbrs = nbrs.len() as i64;
            scene_nbrs.extend((0..widest - 1).map(|k| {
                if k < n - 1 {
                    next_nbr + k
                } else {
                    total_nbrs
                }
            }));
            next_nbr += n - 1;
            has.push(n > 1);
        }
        let t = |v: &[i64]| Tensor::from_slice(v).to_device(device);
        GanBatchLayout {
            owner: t(&owner),
            targets: t(&targets),
            neighbours: t(&nbrs),
            neighbour_owner: t(&nbr_owner),
            pair_first: t(&first),
            pair_second: t(&second),
            others: Tensor::from_slice(&others)
                .view([rows, 1])
                .to_device(device),
            scene_rows: t(&scene_rows).view([b as i64, widest]),
            scene_neighbours: t(&scene_nbrs).view([b as i64, widest - 1]),
            has_neighbours: Tensor::from_slice(&has)
                .view([b as i64, 1])
                .to_device(device),
        }
    }

    /// Point `j` of each row's scene target, `[R, 1, 2]`, from windows `[R, window, 2]`
    /// (the origin to re-centre every row of a scene on).
    pub fn target_point(&self, windows: &Tensor, j: i64) -> Tensor {
        windows
            .index_select(0, &self.targets)
            .select(1, j)
            .index_select(0, &self.owner)
            .unsqueeze(1)
    }
}

/// A batch of scenes on a device.
pub struct GanBatch {
    /// `[R, window, 2]`.
    pub windows: Tensor,
    /// `[R, CONDITION_WIDTH]`.
    pub conditions: Tensor,
    /// Row offsets within the batch, `len = B + 1`.
    pub offsets: Vec<i64>,
    /// `[B, 2]` (m per unit).
    pub scale: Tensor,
    /// Index tensors.
    pub layout: GanBatchLayout,
}

impl GanScenes {
    /// The GAN view of `split` of `task`.
    pub fn from_task(task: &Task, split: Split) -> Result<GanScenes> {
        let p = &task.manifest.scene_params;
        let s = &task.scenes;
        let cells = p.cells;
        let steps = (p.history.max(2) - 1) as f32;
        let per_step_unit = [steps * p.lane_width_m as f32, steps * p.reach_m() as f32];
        let acceleration_weights = history_acceleration(p.history - 1);
        let (mut windows, mut conditions, mut scale) = (Vec::new(), Vec::new(), Vec::new());
        let mut offsets = vec![0i64];
        let mut window = Vec::with_capacity(2 * p.window());
        for sc in task.split_range(split) {
            let rows = s.rows(sc);
            let start = windows.len();
            let (x0, y0) = s.position(sc, rows.start, 0, p.history);
            let (mut ex, mut ey) = (0f32, 0f32);
            for r in rows.clone() {
                window.clear();
                s.window(sc, r, p, &mut window);
                let (first, current) = (&window[..2], &window[2 * p.history - 2..][..2]);
                let velocity = [0, 1].map(|a| (current[a] - first[a]) / per_step_unit[a]);
                let acceleration = acceleration_weights
                    .iter()
                    .map(|&(j, w)| w * window[2 * j + 1] as f64)
                    .sum::<f64>()
                    / p.reach_m();
                for xy in window.chunks(2) {
                    let (x, y) = (xy[0] - x0, xy[1] - y0);
                    ex = ex.max(x.abs());
                    ey = ey.max(y.abs());
                    windows.extend([x, y]);
                }
                conditions.extend(s.condition(r, cells));
                conditions.extend(velocity);
                conditions.push(acceleration as f32);
            }
            let (ex, ey) = (ex.max(MIN_EXTENT_M), ey.max(MIN_EXTENT_M));
            for xy in windows[start..].chunks_mut(2) {
                xy[0] /= ex;
                xy[1] /= ey;
            }
            scale.extend([ex, ey]);
            offsets.push(offsets.last().unwrap() + rows.len() as i64);
        }
        ensure!(
            offsets.len() > 1,
            "task {} has no {} scenes",
            task.manifest.name,
            split.name()
        );
        let r = *offsets.last().unwrap();
        let n = offsets.len() as i64 - 1;
        Ok(GanScenes {
            windows: Tensor::from_slice(&windows).view([r, p.window() as i64, 2]),
            conditions: Tensor::from_slice(&conditions).view([r, CONDITION_WIDTH]),
            offsets,
            scale: Tensor::from_slice(&scale).view([n, 2]),
        })
    }

    /// Number of scenes.
    pub fn len(&self) -> usize {
        self.offsets.len() - 1
    }

    /// True when there is no scene.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Gathers scenes `ids` into a batch on `device`.
    pub fn batch(&self, ids: &[i64], device: Device) -> GanBatch {
        let (mut rows, mut offsets) = (Vec::new(), vec![0i64]);
        for &s in ids {
            let (a, e) = (self.offsets[s as usize], self.offsets[s as usize + 1]);
            rows.extend(a..e);
            offsets.push(offsets.last().unwrap() + e - a);
        }
        let rows = Tensor::from_slice(&rows);
        GanBatch {
            windows: self.windows.index_select(0, &rows).to_device(device),
            conditions: self.conditions.index_select(0, &rows).to_device(device),
            scale: self
                .scale
                .index_select(0, &Tensor::from_slice(ids))
                .to_device(device),
            layout: GanBatchLayout::new(&offsets, device),
            offsets,
        }
    }
}
