//! The condition bank: a small stored sample of the scene configurations (vehicle
//! count, conditions and metric extent) of the tasks a generator has learned,
//! so that it can be sampled, and replayed, without the old recordings.

use super::scenes::{GanScenes, CONDITION_WIDTH};
use anyhow::{ensure, Context, Result};
use rand::seq::index::sample;
use rand::SeedableRng;
use std::path::Path;
use tch::{Device, Kind, Tensor};

/// Scene configurations of one or more tasks.
#[derive(Debug)]
pub struct ConditionBank {
    /// Conditions of every row, `[R, CONDITION_WIDTH]`.
    conditions: Tensor,
    /// Leading condition columns that hold values: fewer than [`CONDITION_WIDTH`] for
    /// banks saved before conditions carried velocities (2) or accelerations (4);
    /// the missing columns read as zero.
    columns: i64,
    /// Rows of entry `e`: `offsets[e]..offsets[e + 1]` (the first is the target).
    offsets: Vec<i64>,
    /// Metric extent of each entry's scene, `[E, 2]` (m per normalised unit).
    scale: Tensor,
    /// Task (0-based, in learning order) of each entry.
    task: Vec<i64>,
}

impl ConditionBank {
    /// At most `max` scenes of `scenes` (seeded random choice), tagged `task`.
    pub fn of_task(scenes: &GanScenes, task: u32, max: usize, seed: u64) -> ConditionBank {
        let n = scenes.len();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x6261_6e6b);
        let mut picks: Vec<usize> = sample(&mut rng, n, max.min(n).max(1)).into_vec();
        picks.sort_unstable();
        let (mut rows, mut offsets) = (Vec::new(), vec![0i64]);
        for &s in &picks {
            let (a, e) = (scenes.offsets[s], scenes.offsets[s + 1]);
            rows.extend(a..e);
            offsets.push(offsets.last().unwrap() + e - a);
        }
        let ids: Vec<i64> = picks.iter().map(|&s| s as i64).collect();
        ConditionBank {
            conditions: scenes
                .conditions
                .index_select(0, &Tensor::from_slice(&rows)),
            offsets,
            scale: scenes.scale.index_select(0, &Tensor::from_slice(&ids)),
            task: vec![task as i64; picks.len()],
            columns: CONDITION_WIDTH,
        }
    }

    /// Leading condition columns that hold values (see [`CONDITION_WIDTH`]): banks
    /// saved before conditions carried velocities have 2, before accelerations 4.
    pub fn columns(&self) -> i64 {
        self.columns
    }

    /// An error unless the bank holds the `width` condition columns a generator reads;
    /// `what` names the bank for the message.
    pub fn check_columns(&self, width: i64, what: &str) -> Result<()> {
        ensure!(
            width <= self.columns,
            "{what} was saved before conditions carried {}; it cannot drive a generator \
             with that condition: train without it, or retrain the generator the bank \
             belongs to",
            if self.columns < 4 {
                "velocities"
            } else {
                "accelerations"
            }
        );
        Ok(())
    }

    /// Number of stored scenes.
    pub fn len(&self) -> usize {
        self.offsets.len() - 1
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Tasks represented.
    pub fn tasks(&self) -> usize {
        self.task.iter().max().map_or(0, |t| *t as usize + 1)
    }

    /// Task of entry `e`.
    pub fn task_of(&self, e: usize) -> usize {
        self.task[e] as usize
    }

    /// Bytes the bank occupies when stored.
    pub fn bytes(&self) -> u64 {
        (self.conditions.numel() * 4
            + self.offsets.len() * 8
            + self.scale.numel() * 4
            + self.task.len() * 8) as u64
    }

    /// Conditions `[rows, CONDITION_WIDTH]` and row offsets of entries `picks` (in that order).
    pub fn conditions_of(&self, picks: &[usize]) -> (Tensor, Vec<i64>) {
        let (mut rows, mut offsets) = (Vec::new(), vec![0i64]);
        for &e in picks {
            let (a, b) = (self.offsets[e], self.offsets[e + 1]);
            rows.extend(a..b);
            offsets.push(offsets.last().unwrap() + b - a);
        }
        (
            self.conditions.index_select(0, &Tensor::from_slice(&rows)),
            offsets,
        )
    }

    /// Metric extents `[picks, 2]` of entries `picks`.
    pub fn scale_of(&self, picks: &[usize]) -> Tensor {
        let ids: Vec<i64> = picks.iter().map(|&e| e as i64).collect();
        self.scale.index_select(0, &Tensor::from_slice(&ids))
    }

    /// This bank and `other` merged into at most `max` entries with an equal share for
    /// every task (seeded).
    pub fn merged_with(&self, other: &ConditionBank, max: usize, seed: u64) -> ConditionBank {
        let tasks = self.tasks().max(other.tasks());
        let per_task = (max / tasks.max(1)).max(1);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x6d65_7267);
        let (mut conditions, mut offsets, mut scale, mut task) =
            (Vec::new(), vec![0i64], Vec::new(), Vec::new());
        for t in 0..tasks {
            for bank in [self, other] {
                let entries: Vec<usize> =
                    (0..bank.len()).filter(|&e| bank.task_of(e) == t).collect();
                if entries.is_empty() {
                    continue;
                }
                let take = per_task.min(entries.len());
                let mut chosen: Vec<usize> = sample(&mut rng, entries.len(), take)
                    .into_iter()
                    .map(|i| entries[i])
                    .collect();
                chosen.sort_unstable();
                let (c, o) = bank.conditions_of(&chosen);
                let base = *offsets.last().unwrap();
                offsets.extend(o[1..].iter().map(|x| x + base));
                conditions.push(c);
                scale.push(bank.scale_of(&chosen));
                task.extend(std::iter::repeat_n(t as i64, take));
                break;
            }
        }
        ConditionBank {
            conditions: Tensor::cat(&conditions, 0),
            offsets,
            scale: Tensor::cat(&scale, 0),
            task,
            columns: self.columns.min(other.columns),
        }
    }

    /// Writes the bank to a safetensors file.
    pub fn save(&self, path: &Path) -> Result<()> {
        let offsets = Tensor::from_slice(&self.offsets);
        let task = Tensor::from_slice(&self.task);
        Tensor::write_safetensors(
            &[
                (
                    "conditions",
                    &self.conditions.narrow(1, 0, self.columns).contiguous(),
                ),
                ("offsets", &offsets),
                ("scale", &self.scale),
                ("task", &task),
            ],
            path,
        )
        .with_context(|| format!("cannot write {}", path.display()))
    }

    /// Reads a bank written by [`ConditionBank::save`].
    pub fn load(path: &Path) -> Result<ConditionBank> {
        let file = crate::tensor_file::TensorFile::read(path, "condition bank")?;
        let get = |name: &str| file.get(name);
        let offsets = Vec::<i64>::try_from(get("offsets")?)?;
        let task = Vec::<i64>::try_from(get("task")?)?;
        let (conditions, scale) = (get("conditions")?, get("scale")?);
        let rows = *offsets.last().unwrap_or(&-1);
        let columns = *conditions.size().last().unwrap_or(&0);
        ensure!(
            !offsets.is_empty()
                && task.len() + 1 == offsets.len()
                && scale.size() == [task.len() as i64, 2]
                && conditions.size() == [rows, columns]
                && [2, 4, CONDITION_WIDTH].contains(&columns),
            "{}: condition bank has inconsistent shapes",
            path.display()
        );
        let missing = Tensor::zeros(
            [rows, CONDITION_WIDTH - columns],
            (Kind::Float, Device::Cpu),
        );
        Ok(ConditionBank {
            conditions: Tensor::cat(&[conditions.to_kind(Kind::Float), missing], 1),
            offsets,
            scale,
            task,
            columns,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn banks_saved_with_fewer_condition_columns_still_load_and_say_so() {
        let dir = tempfile::tempdir().unwrap();
        let bank = ConditionBank {
            conditions: Tensor::from_slice(&[
                0f32, 0.5, 0.01, 0.2, 0.003, 1.0, -0.5, 0.0, 0.3, -0.001,
            ])
            .view([2, CONDITION_WIDTH]),
            columns: CONDITION_WIDTH,
            offsets: vec![0, 2],
            scale: Tensor::from_slice(&[3f32, 40.0]).view([1, 2]),
            task: vec![0],
        };
        let path = dir.path().join("bank.safetensors");
        bank.save(&path).unwrap();
        let again = ConditionBank::load(&path).unwrap();
        assert_eq!(again.columns(), CONDITION_WIDTH);
        assert!(again.check_columns(CONDITION_WIDTH, "bank").is_ok());
        assert_eq!(again.conditions_of(&[0]).0, bank.conditions);
        // Banks of grid cells alone (saved before velocities) and of cells and
        // velocities (before accelerations).
        for (columns, lacks) in [(2, "velocities"), (4, "accelerations")] {
            let stored = bank.conditions.narrow(1, 0, columns).contiguous();
            let offsets = Tensor::from_slice(&bank.offsets);
            let task = Tensor::from_slice(&bank.task);
            Tensor::write_safetensors(
                &[
                    ("conditions", &stored),
                    ("offsets", &offsets),
                    ("scale", &bank.scale),
                    ("task", &task),
                ],
                &path,
            )
            .unwrap();
            let old = ConditionBank::load(&path).unwrap();
            assert_eq!(old.columns(), columns);
            assert!(old.check_columns(columns, "bank").is_ok());
            let err = old
                .check_columns(CONDITION_WIDTH, "the old bank")
                .unwrap_err();
            let err = err.to_string();
            assert!(err.contains("the old bank") && err.contains(lacks), "{err}");
            let read = old.conditions_of(&[0]).0;
            assert_eq!(read.narrow(1, 0, columns), stored);
            let rest = read.narrow(1, columns, CONDITION_WIDTH - columns);
            assert_eq!(rest.abs().sum(Kind::Float).double_value(&[]), 0.0);
            assert_eq!(old.merged_with(&bank, 4, 1).columns(), columns);
            // Saved again, it keeps its columns.
            old.save(&path).unwrap();
            assert_eq!(ConditionBank::load(&path).unwrap().columns(), columns);
        }
    }
}
