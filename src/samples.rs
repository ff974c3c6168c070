//! Prediction samples as tensors: a task split is normalised once (in metres over a
//! fixed unit, or per scene as the CS-LSTM / GRTP reference does) and batches are
//! gathered from those tensors by index.

use crate::scenes::{SceneParams, Split};
use crate::store::Task;
use anyhow::{ensure, Result};
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

/// Smallest per-axis scale (m) of [`Normalisation::Scene`]: a target that kept its lane
/// exactly (simulated data) would otherwise get a near-zero lateral scale and an
/// exploding normalised future.
pub const MIN_SCALE_M: f32 = 1.0;

/// Metres per unit of [`Normalisation::Metric`].
pub const METRIC_UNIT_M: f32 = 10.0;

/// How sample coordinates are scaled before the model sees them. The training loss is
/// the mean squared error in these units, so this also decides how errors are weighted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Normalisation {
    /// Metres over a fixed [`METRIC_UNIT_M`] on both axes: the loss weights errors as
    /// the reported RMSE does (default; measured better on real traffic).
    Metric,
    /// Per scene and axis, the max-abs of every history point of the scene's vehicles
    /// (the reference code's convention, for reproducing the paper). On sparse scenes
    /// a 1 m lateral error then costs as much as a ~30 m longitudinal one.
    Scene,
}

impl Normalisation {
    /// Cards written before the setting existed were trained per scene.
    pub fn reference() -> Normalisation {
        Normalisation::Scene
    }
}

/// One split of one or more tasks, normalised: positions relative to the target at the
/// current step, divided per scene and axis by `scale` (metres per unit; see
/// [`Normalisation`]).
pub struct Samples {
    /// Target histories, `[S, history, 2]`.
    pub hist: Tensor,
    /// Target futures, `[S, future, 2]` (may exceed 1 in magnitude).
    pub fut: Tensor,
    /// Per-scene scale, `[S, 2]` (m).
    pub scale: Tensor,
    /// Neighbour histories, `[N, history, 2]`, in the same units.
    pub nbrs: Tensor,
    /// Social-grid cell of every neighbour row, `[N]` (`Int64`), as
    /// `cell · 3 + lane row` (cells along the road, lane rows left to right).
    pub nbr_cells: Tensor,
    /// Neighbour rows of each scene: `nbr_offsets[s]..nbr_offsets[s + 1]`.
    pub nbr_offsets: Vec<i64>,
    /// Cells per lane row of the social grid.
    pub grid_cells: usize,
}

/// A batch of samples on a device.
pub struct Batch {
    /// `[B, history, 2]`.
    pub hist: Tensor,
    /// `[B, future, 2]`.
    pub fut: Tensor,
    /// `[B, 2]`.
    pub scale: Tensor,
    /// `[N, history, 2]`.
    pub nbrs: Tensor,
    /// Scene (0..B) of each neighbour row, `[N]`.
    pub owner: Tensor,
    /// Social-grid cell of each neighbour row, `[N]` (see [`Samples::nbr_cells`]).
    pub cells: Tensor,
}

impl Samples {
    /// Normalises `split` of every task in `tasks` (concatenated in order).
    pub fn from_tasks(tasks: &[&Task], split: Split, norm: Normalisation) -> Result<Samples> {
        let (mut hist, mut fut, mut scale, mut nbrs, mut cells) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut nbr_offsets = vec![0i64];
        let mut params: Option<&SceneParams> = None;
        for task in tasks {
            let p = &task.manifest.scene_params;
            if let Some(q) = params {
                ensure!(
                    q.history == p.history && q.future == p.future && q.cells == p.cells,
                    "task {} has {}+{} points per window and {} grid cells, others {}+{} and {}",
                    task.manifest.name,
                    p.history,
                    p.future,
                    p.cells,
                    q.history,
                    q.future,
                    q.cells
                );
            }
            params = Some(p);
            let s = &task.scenes;
            for sc in task.split_range(split) {
                let rows = s.rows(sc);
                let point = |r: usize, j: usize| s.position(sc, r, j, p.history);
                let (sx, sy) = match norm {
                    Normalisation::Metric => (METRIC_UNIT_M, METRIC_UNIT_M),
                    Normalisation::Scene => {
                        // Every history point of every vehicle of the scene.
                        let (mut sx, mut sy) = (0f32, 0f32);
                        for r in rows.clone() {
                            for j in 0..p.history {
                                let (x, y) = point(r, j);
                                sx = sx.max(x.abs());
                                sy = sy.max(y.abs());
                            }
                        }
                        (sx.max(MIN_SCALE_M), sy.max(MIN_SCALE_M))
                    }
                };
                scale.extend([sx, sy]);
                for j in 0..p.window() {
                    let (x, y) = point(rows.start, j);
                    let out = if j < p.history { &mut hist } else { &mut fut };
                    out.extend([x / sx, y / sy]);
                }
                for r in rows.start + 1..rows.end {
                    for j in 0..p.history {
                        let (x, y) = point(r, j);
                        nbrs.extend([x / sx, y / sy]);
                    }
                    let g = s.row_grid[r] as usize;
                    cells.push(((g % p.cells) * 3 + g / p.cells) as i64);
                }
                nbr_offsets.push(nbr_offsets.last().unwrap() + (rows.len() - 1) as i64);
            }
        }
        let p = params.ok_or_else(|| anyhow::anyhow!("no task given"))?;
        let n = scale.len() as i64 / 2;
        let (h, f) = (p.history as i64, p.future as i64);
        let r = *nbr_offsets.last().unwrap();
        Ok(Samples {
            hist: Tensor::from_slice(&hist).view([n, h, 2]),
            fut: Tensor::from_slice(&fut).view([n, f, 2]),
            scale: Tensor::from_slice(&scale).view([n, 2]),
            nbrs: Tensor::from_slice(&nbrs).view([r, h, 2]),
            nbr_cells: Tensor::from_slice(&cells),
            nbr_offsets,
            grid_cells: p.cells,
        })
    }

    /// Number of scenes.
    pub fn len(&self) -> usize {
        self.nbr_offsets.len() - 1
    }

    /// True when there is no scene.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Bytes the sample tensors take (f32 values, a one-byte grid cell per neighbour
    /// and i64 offsets): what a replay buffer holding these scenes stores.
    pub fn bytes(&self) -> u64 {
        let values = self.hist.numel() + self.fut.numel() + self.scale.numel() + self.nbrs.numel();
        4 * values as u64 + self.nbr_cells.numel() as u64 + 8 * self.nbr_offsets.len() as u64
    }

    /// The sample sets `parts` one after the other (None when `parts` is empty; an
    /// error when their social grids differ).
    pub fn concat(parts: &[Samples]) -> Result<Option<Samples>> {
        let Some(first) = parts.first() else {
            return Ok(None);
        };
        ensure!(
            parts.iter().all(|p| p.grid_cells == first.grid_cells),
            "samples with social grids of different widths cannot be joined"
        );
        let mut nbr_offsets = first.nbr_offsets.clone();
        for p in &parts[1..] {
            let last = *nbr_offsets.last().unwrap();
            nbr_offsets.extend(p.nbr_offsets[1..].iter().map(|o| o + last));
        }
        let cat =
            |f: fn(&Samples) -> &Tensor| Tensor::cat(&parts.iter().map(f).collect::<Vec<_>>(), 0);
        Ok(Some(Samples {
            hist: cat(|s| &s.hist),
            fut: cat(|s| &s.fut),
            scale: cat(|s| &s.scale),
            nbrs: cat(|s| &s.nbrs),
            nbr_cells: cat(|s| &s.nbr_cells),
            nbr_offsets,
            grid_cells: first.grid_cells,
        }))
    }

    /// At most `max` scenes, a seeded random choice kept in scene order (all of them
    /// when there are not more).
    pub fn subset(self, max: usize, seed: u64) -> Samples {
        if self.len() <= max {
            return self;
        }
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(seed);
        let mut ids: Vec<i64> = rand::seq::index::sample(&mut rng, self.len(), max)
            .into_iter()
            .map(|i| i as i64)
            .collect();
        ids.sort_unstable();
        self.select(&ids)
    }

    /// The scenes `ids` (in that order) as their own sample set.
    pub fn select(&self, ids: &[i64]) -> Samples {
        let (mut rows, mut nbr_offsets) = (Vec::new(), vec![0i64]);
        for &s in ids {
            let (a, e) = (
                self.nbr_offsets[s as usize],
                self.nbr_offsets[s as usize + 1],
            );
            rows.extend(a..e);
            nbr_offsets.push(nbr_offsets.last().unwrap() + e - a);
        }
        let (idx, rows) = (Tensor::from_slice(ids), Tensor::from_slice(&rows));
        Samples {
            hist: self.hist.index_select(0, &idx),
            fut: self.fut.index_select(0, &idx),
            scale: self.scale.index_select(0, &idx),
            nbrs: self.nbrs.index_select(0, &rows),
            nbr_cells: self.nbr_cells.index_select(0, &rows),
            nbr_offsets,
            grid_cells: self.grid_cells,
        }
    }

    /// Gathers the scenes `ids` into a batch on `device`.
    pub fn batch(&self, ids: &[i64], device: Device) -> Batch {
        let (mut rows, mut owner) = (Vec::new(), Vec::new());
        for (b, &s) in ids.iter().enumerate() {
            let (a, e) = (
                self.nbr_offsets[s as usize],
                self.nbr_offsets[s as usize + 1],
            );
            rows.extend(a..e);
            owner.extend(std::iter::repeat_n(b as i64, (e - a) as usize));
        }
        let idx = Tensor::from_slice(ids);
        let rows = Tensor::from_slice(&rows);
        Batch {
            hist: self.hist.index_select(0, &idx).to_device(device),
            fut: self.fut.index_select(0, &idx).to_device(device),
            scale: self.scale.index_select(0, &idx).to_device(device),
            nbrs: self.nbrs.index_select(0, &rows).to_device(device),
            owner: Tensor::from_slice(&owner)
                .to_kind(Kind::Int64)
                .to_device(device),
            cells: self.nbr_cells.index_select(0, &rows).to_device(device),
        }
    }
}
