//! Replay during an evolution step: the "real" side of each batch mixes the old
//! generator's scenes (the tasks it remembers) with the new task's, real (LDM) or from
//! the temporary generator (LTM), in the share the replay mix sets.

use super::bank::ConditionBank;
use super::generator::Generator;
use super::options::{ConditionSource, ReplayMix};
use super::scenes::{GanBatchLayout, GanScenes};
use crate::store::TaskRef;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use tch::{Device, Tensor};

/// The memory a merge replays from.
pub struct Replay<'a> {
    /// The long-term generator of the tasks before this one.
    pub old: &'a Generator,
    /// Its condition bank.
    pub old_bank: &'a ConditionBank,
    /// The tasks it has learned, in order.
    pub old_covers: &'a [TaskRef],
    /// The temporary generator of the new task (LTM); None for LDM (real scenes).
    pub temporary: Option<&'a Generator>,
    /// Replay share rule.
    pub mix: ReplayMix,
    /// Conditions of the replayed scenes.
    pub conditions: ConditionSource,
}

impl Replay<'_> {
    /// Share of each batch taken by the old generator.
    pub fn old_share(&self) -> f64 {
        match self.mix {
            ReplayMix::Paper => 0.5,
            ReplayMix::Balanced => {
                let old = self.old_covers.len() as f64;
                old / (old + 1.0)
            }
        }
    }
}

/// The "real" side of one batch: windows, conditions and layout.
pub(super) struct RealSide {
    pub(super) windows: Tensor,
    pub(super) conditions: Tensor,
    pub(super) offsets: Vec<i64>,
}

fn concat_offsets(a: &[i64], b: &[i64]) -> Vec<i64> {
    let last = *a.last().unwrap_or(&0);
    let mut out = a.to_vec();
    out.extend(b[1..].iter().map(|o| o + last));
    out
}

/// The real side of a batch of current-task scenes `ids`: as they are (one task), or
/// with a share replaced by old-generator scenes and, for LTM, the rest by the
/// temporary generator's.
pub(super) fn real_side(
    scenes: &GanScenes,
    ids: &[i64],
    replay: Option<&Replay>,
    rng: &mut ChaCha8Rng,
    device: Device,
) -> RealSide {
    let batch = scenes.batch(ids, device);
    let Some(r) = replay else {
        return RealSide {
            windows: batch.windows,
            conditions: batch.conditions,
            offsets: batch.offsets,
        };
    };
    let n_old = (ids.len() as f64 * r.old_share()).round() as usize;
    let n_old = n_old.clamp(1, ids.len() - 1);
    // Old-generator scenes: conditions of the first n_old current scenes, or of
    // scenes drawn from the old generator's bank.
    let (old_cond, old_offsets) = match r.conditions {
        ConditionSource::Current => {
            let rows = batch.offsets[n_old];
            (
                batch.conditions.narrow(0, 0, rows),
                batch.offsets[..=n_old].to_vec(),
            )
        }
        ConditionSource::Bank => {
            let picks: Vec<usize> = (0..n_old)
                .map(|_| rng.random_range(0..r.old_bank.len()))
                .collect();
            let (c, o) = r.old_bank.conditions_of(&picks);
            (c.to_device(device), o)
        }
    };
    let old_layout = GanBatchLayout::new(&old_offsets, device);
    let old_windows = tch::no_grad(|| r.old.forward(&old_cond, &old_layout));
    // New-task side: the remaining current scenes, real or from the temporary generator.
    let first_new = batch.offsets[n_old];
    let rows_new = batch.offsets[ids.len()] - first_new;
    let new_cond = batch.conditions.narrow(0, first_new, rows_new);
    let new_offsets: Vec<i64> = batch.offsets[n_old..]
        .iter()
        .map(|o| o - first_new)
        .collect();
    let new_windows = match r.temporary {
        Some(t) => {
            let layout = GanBatchLayout::new(&new_offsets, device);
            tch::no_grad(|| t.forward(&new_cond, &layout))
        }
        None => batch.windows.narrow(0, first_new, rows_new),
    };
    RealSide {
        windows: Tensor::cat(&[old_windows, new_windows], 0),
        conditions: Tensor::cat(&[old_cond, new_cond], 0),
        offsets: concat_offsets(&old_offsets, &new_offsets),
    }
}
