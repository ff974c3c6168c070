//! Prediction samples as tensors: a task split is normalised once (CS-LSTM / GRTP
//! convention) and batches are gathered from those tensors by index.

use crate::scenes::{SceneParams, Split};
use crate::store::Task;
use anyhow::{ensure, Result};
use tch::{Device, Kind, Tensor};

/// Smallest per-axis scale (m): a target that kept its lane exactly (simulated data)
/// would otherwise get a near-zero lateral scale and an exploding normalised future.
pub const MIN_SCALE_M: f32 = 1.0;

/// One split of one or more tasks, normalised per scene: positions relative to the
/// target at the current step, divided by the per-axis max-abs of all history points
/// of the scene's vehicles (`scale`, metres per unit, at least [`MIN_SCALE_M`]).
pub struct Samples {
    /// Target histories, `[S, history, 2]`.
    pub hist: Tensor,
    /// Target futures, `[S, future, 2]` (may exceed 1 in magnitude).
    pub fut: Tensor,
    /// Per-scene scale, `[S, 2]` (m).
    pub scale: Tensor,
    /// Neighbour histories, `[N, history, 2]`, in the same units.
    pub nbrs: Tensor,
    /// Neighbour rows of each scene: `nbr_offsets[s]..nbr_offsets[s + 1]`.
    pub nbr_offsets: Vec<i64>,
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
}

impl Samples {
    /// Normalises `split` of every task in `tasks` (concatenated in order).
    pub fn from_tasks(tasks: &[&Task], split: Split) -> Result<Samples> {
        let (mut hist, mut fut, mut scale, mut nbrs) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut nbr_offsets = vec![0i64];
        let mut params: Option<&SceneParams> = None;
        for task in tasks {
            let p = &task.manifest.scene_params;
            if let Some(q) = params {
                ensure!(
                    q.history == p.history && q.future == p.future,
                    "task {} has {}+{} points per window, others {}+{}",
                    task.manifest.name,
                    p.history,
                    p.future,
                    q.history,
                    q.future
                );
            }
            params = Some(p);
            let s = &task.scenes;
            for sc in task.split_range(split) {
                let rows = s.rows(sc);
                let point = |r: usize, j: usize| s.position(sc, r, j, p.history);
                // Scale from every history point of every vehicle of the scene.
                let (mut sx, mut sy) = (0f32, 0f32);
                for r in rows.clone() {
                    for j in 0..p.history {
                        let (x, y) = point(r, j);
                        sx = sx.max(x.abs());
                        sy = sy.max(y.abs());
                    }
                }
                let (sx, sy) = (sx.max(MIN_SCALE_M), sy.max(MIN_SCALE_M));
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
            nbr_offsets,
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

    /// Bytes the sample tensors take (f32 values and i64 offsets): what a replay
    /// buffer holding these scenes stores.
    pub fn bytes(&self) -> u64 {
        let values = self.hist.numel() + self.fut.numel() + self.scale.numel() + self.nbrs.numel();
        4 * values as u64 + 8 * self.nbr_offsets.len() as u64
    }

    /// The sample sets `parts` one after the other (None when `parts` is empty).
    pub fn concat(parts: &[Samples]) -> Option<Samples> {
        let first = parts.first()?;
        let mut nbr_offsets = first.nbr_offsets.clone();
        for p in &parts[1..] {
            let last = *nbr_offsets.last().unwrap();
            nbr_offsets.extend(p.nbr_offsets[1..].iter().map(|o| o + last));
        }
        let cat =
            |f: fn(&Samples) -> &Tensor| Tensor::cat(&parts.iter().map(f).collect::<Vec<_>>(), 0);
        Some(Samples {
            hist: cat(|s| &s.hist),
            fut: cat(|s| &s.fut),
            scale: cat(|s| &s.scale),
            nbrs: cat(|s| &s.nbrs),
            nbr_offsets,
        })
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
        let idx = Tensor::from_slice(ids);
        Samples {
            hist: self.hist.index_select(0, &idx),
            fut: self.fut.index_select(0, &idx),
            scale: self.scale.index_select(0, &idx),
            nbrs: self.nbrs.index_select(0, &Tensor::from_slice(&rows)),
            nbr_offsets,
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
        }
    }
}
