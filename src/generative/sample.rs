//! Sampling a generator into a task store, so that every predictor command works on
//! generated scenes.

use super::bank::ConditionBank;
use super::discriminator::per_scene_max;
use super::generator::{Generator, GeneratorOutput};
use super::scenes::{GanBatchLayout, GanScenes, MIN_EXTENT_M};
use super::store::LoadedGenerator;
use crate::scenes::{SceneParams, SceneSet, Split};
use crate::store::{self, Counts, Manifest, Summary, Task};
use anyhow::{ensure, Result};
use rand::{Rng, SeedableRng};
use tch::{Device, Tensor};

/// Where the scene configurations of the samples come from.
pub enum SampleConditions<'a> {
    /// The generator's condition bank (configurations of the tasks it learned).
    Bank,
    /// The training scenes of a task (the reference replays the current task's).
    Task(&'a Task),
}

/// Which splits of a draw are generated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DrawnSplits {
    /// All three (a task store to use as any other: `gan sample`, `gan eval`).
    All,
    /// Training and validation only: the scenes that fall into the test share are
    /// skipped before the generator runs, the others get the configurations and noise
    /// they get in a whole draw. For draws tested on real scenes: replay, solvers and
    /// checkpoint scoring.
    Learning,
}

/// Share of generated scenes drawn into the training split (then 0.1 validation, 0.2
/// test), as real tasks split 7:1:2.
const TRAIN_SHARE: f64 = 0.7;

/// Generated scenes to draw (the test share included, [`DrawnSplits`]) so that the
/// training split holds about `train` of them.
pub fn scenes_for_training(train: usize) -> usize {
    (train as f64 / TRAIN_SHARE).ceil() as usize
}

/// The split of a generated scene whose uniform draw is `draw`.
fn split_of(draw: f64) -> Split {
    if draw < TRAIN_SHARE {
        Split::Train
    } else if draw < 0.8 {
        Split::Val
    } else {
        Split::Test
    }
}

/// Generated windows `[R, window, 2]` in metres: re-centred on each scene's target's
/// first point and scaled per axis so that the scene spans its configuration's extent
/// `[B, 2]` (m), as a real scene spans its own. The discriminator sees scenes only up
/// to per-axis scale, so the generator's own scale carries no information. An axis
/// along which a scene barely moves is not blown up: its span is taken as at least
/// [`MIN_EXTENT_M`] / extent normalised units.
pub fn in_metres(windows: &Tensor, layout: &GanBatchLayout, extent: &Tensor) -> Tensor {
    let rel = windows - layout.target_point(windows, 0);
    let reach = per_scene_max(
        &rel.abs().amax([1i64].as_slice(), false),
        &layout.scene_rows,
        0.0,
    );
    let metres_per_unit = extent / reach.maximum(&(MIN_EXTENT_M as f64 / extent));
    rel * metres_per_unit.index_select(0, &layout.owner).unsqueeze(1)
}

/// Anchored windows `[R, window, 2]` (grid units) in metres, re-centred on each
/// scene's target's first point: lateral × lane width, longitudinal × half reach.
pub fn grid_in_metres(windows: &Tensor, layout: &GanBatchLayout, p: &SceneParams) -> Tensor {
    let metres_per_unit = Tensor::from_slice(&[p.lane_width_m as f32, p.reach_m() as f32])
        .to_device(windows.device());
    (windows - layout.target_point(windows, 0)) * metres_per_unit
}

/// Draws `n` generated scenes (configurations chosen at random, seeded) and returns
/// them as a task named `name`: positions in metres (for normalised outputs each
/// scene spans the extent of the configuration it was drawn for, see [`in_metres`];
/// anchored outputs are in grid units, see [`grid_in_metres`]), split 7:1:2 at
/// random, of which the splits in `splits` are generated.
pub fn sample_task(
    gen: &LoadedGenerator,
    conditions: SampleConditions,
    n: usize,
    splits: DrawnSplits,
    name: &str,
    seed: u64,
    device: Device,
) -> Result<(Manifest, SceneSet)> {
    let p = &gen.card.scene_params;
    let scenes = sample_scenes(
        &gen.generator,
        &gen.bank,
        p,
        &conditions,
        n,
        splits,
        seed,
        device,
    )?;
    let reader = serde_json::json!({
        "generated_by": gen.card.covers.iter().map(|t| t.name.clone()).collect::<Vec<_>>(),
        "evolution": gen.card.evolution,
        "conditions": match conditions {
            SampleConditions::Bank => "bank".to_string(),
            SampleConditions::Task(t) => format!("task {}", t.manifest.name),
        },
        "seed": seed,
        "noise_scale": gen.generator.noise_scale(),
    });
    Ok((generated_manifest(name, p, &scenes, reader)?, scenes))
}

/// Scenes per generator forward when sampling: 128 drew 4406 urban-merge scenes about
/// 1.3× faster than 512 on a 2-core EPYC (the noise is drawn per 512 scenes either
/// way; experiments.md, 2026-12-24).
const FORWARD_SCENES: usize = 128;

/// The scenes of [`sample_task`], drawn from a generator network and its condition
/// bank (used when `conditions` is [`SampleConditions::Bank`]); `p` are the scene
/// parameters of the task(s) it learned. Of `n` scenes, those of the splits in
/// `splits` are generated.
#[allow(clippy::too_many_arguments)]
pub fn sample_scenes(
    generator: &Generator,
    bank: &ConditionBank,
    p: &SceneParams,
    conditions: &SampleConditions,
    n: usize,
    splits: DrawnSplits,
    seed: u64,
    device: Device,
) -> Result<SceneSet> {
    ensure!(n >= 1, "--n must be at least 1");
    let window = p.window();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    tch::manual_seed(seed as i64);
    let task_scenes = match conditions {
        SampleConditions::Task(t) => Some(GanScenes::from_task(t, Split::Train)?),
        SampleConditions::Bank => None,
    };
    let available = match &task_scenes {
        Some(s) => s.len(),
        None => bank.len(),
    };
    ensure!(available > 0, "no scene configurations to sample from");
    let mut collected = Collected::default();
    for start in (0..n).step_by(512) {
        let count = 512.min(n - start);
        let picks: Vec<usize> = (0..count).map(|_| rng.random_range(0..available)).collect();
        let split: Vec<Split> = (0..count).map(|_| split_of(rng.random())).collect();
        let (cond, offsets, scale) = match &task_scenes {
            Some(s) => {
                let ids: Vec<i64> = picks.iter().map(|&i| i as i64).collect();
                let b = s.batch(&ids, Device::Cpu);
                (b.conditions, b.offsets, b.scale)
            }
            None => {
                let (c, o) = bank.conditions_of(&picks);
                (c, o, bank.scale_of(&picks))
            }
        };
        // The noise of all the chunk's vehicles in one draw, skipped scenes' too.
        let z = generator.noise(*offsets.last().unwrap(), device);
        let kept = Kept::of(&split, &offsets, splits);
        if kept.scenes.is_empty() {
            collected.skip(*offsets.last().unwrap());
            continue;
        }
        let (cond, z, scale) = kept.select(cond, z, scale);
        // The network runs on fewer scenes at a time, which keeps its activations in
        // cache.
        let rows_of = &kept.offsets;
        let mut parts = Vec::new();
        for first in (0..kept.scenes.len()).step_by(FORWARD_SCENES) {
            let end = (first + FORWARD_SCENES).min(kept.scenes.len());
            let (r0, rows) = (rows_of[first], rows_of[end] - rows_of[first]);
            let sub: Vec<i64> = rows_of[first..=end].iter().map(|o| o - r0).collect();
            let layout = GanBatchLayout::new(&sub, device);
            let c = cond.narrow(0, r0, rows).to_device(device);
            let windows =
                tch::no_grad(|| generator.forward_with_noise(&c, &layout, &z.narrow(1, r0, rows)));
            let metres = match generator.config().output {
                GeneratorOutput::Anchored => grid_in_metres(&windows, &layout, p),
                _ => in_metres(
                    &windows,
                    &layout,
                    &scale
                        .narrow(0, first as i64, (end - first) as i64)
                        .to_device(device),
                ),
            };
            parts.push(metres.to_device(Device::Cpu));
        }
        let metres = Tensor::cat(&parts, 0);
        let xy = Vec::<f32>::try_from(metres.flatten(0, -1))?;
        let width = cond.size()[1] as usize;
        let c = Vec::<f32>::try_from(cond.flatten(0, -1))?;
        let mut generated = kept.scenes.iter().enumerate().peekable();
        for (s, &split) in split.iter().enumerate() {
            let Some((j, _)) = generated.next_if(|&(_, &g)| g == s) else {
                collected.skip(offsets[s + 1] - offsets[s]);
                continue;
            };
            let rows = rows_of[j] as usize..rows_of[j + 1] as usize;
            collected.push(
                &xy[rows.start * window * 2..rows.end * window * 2],
                &c[rows.start * width..rows.end * width],
                split,
                p,
            );
        }
    }
    Ok(collected.scenes.grouped_by_split())
}

/// Generated scenes as a draw collects them.
#[derive(Default)]
struct Collected {
    scenes: SceneSet,
    /// The next vehicle's number.
    vehicle: i64,
}

impl Collected {
    /// Passes over a scene of `rows` vehicles that is not generated: the others keep
    /// their numbers.
    fn skip(&mut self, rows: i64) {
        self.vehicle += rows;
    }

    /// Adds a generated scene of the `split`: its rows' windows `xy` (m, `[rows,
    /// window, 2]`) and conditions `c` (`[rows, width]`, the grid cell first).
    fn push(&mut self, xy: &[f32], c: &[f32], split: Split, p: &SceneParams) {
        let window = p.window();
        let rows = xy.len() / (window * 2);
        let width = c.len() / rows;
        let mid = (p.cells / 2) as f32;
        let out = &mut self.scenes;
        let target_x = |j: usize| xy[j * 2];
        let lateral = (0..window).map(target_x).fold(f32::MIN, f32::max)
            - (0..window).map(target_x).fold(f32::MAX, f32::min);
        for r in 0..rows {
            out.track_xy
                .extend_from_slice(&xy[r * window * 2..(r + 1) * window * 2]);
            let last = *out.track_offsets.last().unwrap();
            out.track_offsets.push(last + window as u32);
            out.track_first_step.push(0);
            out.track_vehicle_id.push(self.vehicle);
            self.vehicle += 1;
            out.track_source.push(0);
            out.track_size.extend([0.0, 0.0]);
            out.row_track.push((out.track_offsets.len() - 2) as u32);
            let (lateral, longitudinal) = (c[width * r], c[width * r + 1]);
            let lane = (lateral.round() + 1.0).clamp(0.0, 2.0) as usize;
            let cell = (longitudinal * mid + mid).round().clamp(0.0, 2.0 * mid) as usize;
            out.row_grid.push((lane * p.cells + cell) as u8);
        }
        let last = *out.scene_offsets.last().unwrap();
        out.scene_offsets.push(last + rows as u32);
        out.scene_step.push(p.history as i64 - 1);
        out.scene_forward.extend([0.0, 1.0]);
        out.split.push(split as u8);
        out.time_s.push(0.0);
        // Proxy: the target moved sideways by more than half a lane in its window.
        out.lane_changes
            .push(u8::from(lateral as f64 > 0.5 * p.lane_width_m));
    }
}

/// The scenes of one chunk of a draw that are generated ([`DrawnSplits`]).
struct Kept {
    /// Their indices in the chunk, ascending.
    scenes: Vec<usize>,
    /// Their first rows among the kept rows, and the end.
    offsets: Vec<i64>,
    /// Their rows in the chunk; None when every scene is kept.
    rows: Option<Vec<i64>>,
}

impl Kept {
    /// The scenes of `split` (the chunk's, with row `offsets`) that `splits` generates.
    fn of(split: &[Split], offsets: &[i64], splits: DrawnSplits) -> Kept {
        let scenes: Vec<usize> = (0..split.len())
            .filter(|&s| splits == DrawnSplits::All || split[s] != Split::Test)
            .collect();
        if scenes.len() == split.len() {
            return Kept {
                scenes,
                offsets: offsets.to_vec(),
                rows: None,
            };
        }
        let mut kept_offsets = vec![0i64];
        let mut rows = Vec::new();
        for &s in &scenes {
            rows.extend(offsets[s]..offsets[s + 1]);
            kept_offsets.push(rows.len() as i64);
        }
        Kept {
            scenes,
            offsets: kept_offsets,
            rows: Some(rows),
        }
    }

    /// The kept scenes' conditions `[rows, ·]`, noise `[T, rows, ·]` and scale
    /// `[scenes, ·]`, of the chunk's.
    fn select(&self, cond: Tensor, z: Tensor, scale: Tensor) -> (Tensor, Tensor, Tensor) {
        let Some(rows) = &self.rows else {
            return (cond, z, scale);
        };
        let rows = Tensor::from_slice(rows);
        let scenes: Vec<i64> = self.scenes.iter().map(|&s| s as i64).collect();
        (
            cond.index_select(0, &rows.to_device(cond.device())),
            z.index_select(1, &rows.to_device(z.device())),
            scale.index_select(0, &Tensor::from_slice(&scenes).to_device(scale.device())),
        )
    }
}

/// The manifest of generated `scenes` (grouped by split) named `name`; `reader`
/// records how they were made. It carries the BLAKE3 of the scenes' tensors, as a
/// stored task's does, so caches keyed by the task (MDN fits) tell two draws apart
/// before they are written.
pub fn generated_manifest(
    name: &str,
    p: &SceneParams,
    scenes: &SceneSet,
    reader: serde_json::Value,
) -> Result<Manifest> {
    let counts = Counts::of(scenes);
    Ok(Manifest {
        store_version: store::STORE_VERSION,
        name: name.to_string(),
        created_by: format!("grtp {}", env!("CARGO_PKG_VERSION")),
        sources: Vec::new(),
        reader,
        scene_params: p.clone(),
        units: store::standard_units(),
        counts,
        summary: Summary::of(scenes, p),
        tensor_layout: store::tensor_layout(),
        tensors_blake3: store::blake3_hex(&store::encode_scenes(scenes, &counts, p)?),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generated_scenes_span_their_configuration_extent() {
        // Two scenes: rows 0–1 and row 2, two points each, at arbitrary scale.
        let windows = Tensor::from_slice(&[
            0.2f32, 0.1, 0.4, 0.1, // scene 0, target: moves 0.2 along x
            -0.2, 0.1, 0.6, 0.1, // scene 0, neighbour: reaches 0.4 from the origin
            0.5, 0.3, 0.5, 0.3001, // scene 1: barely moves along y, not at all along x
        ])
        .view([3, 2, 2]);
        let layout = GanBatchLayout::new(&[0, 2, 3], Device::Cpu);
        let extent = Tensor::from_slice(&[40f32, 4.0, 10.0, 2.0]).view([2, 2]);
        let m = in_metres(&windows, &layout, &extent);
        let v = Vec::<f32>::try_from(m.flatten(0, -1)).unwrap();
        let close = |a: f32, b: f32| (a - b).abs() < 1e-3;
        // Scene 0: re-centred on the target's first point; x spans 40 m (0.4 → 40).
        assert!(close(v[0], 0.0) && close(v[1], 0.0));
        assert!(close(v[2], 20.0), "{}", v[2]);
        assert!(close(v[4], -40.0) && close(v[6], 40.0));
        // y does not move in scene 0 at all: it stays 0 instead of being blown up.
        assert!(v[..8].iter().skip(1).step_by(2).all(|&y| close(y, 0.0)));
        // Scene 1: a 1e-4 drift along y stays well under the floor (0.5 m of 2 m).
        assert!(v[11].abs() < 0.01 && v[11] > 0.0, "{}", v[11]);
    }
}
