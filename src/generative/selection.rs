//! Checkpoint selection by validation TSTR: every few epochs a fresh predictor learns
//! scenes of the generator and is scored on the real validation scenes of the task;
//! the generator files hold the epoch that scored best. GAN losses say little about
//! how useful a generator is as a memory, and that usefulness varies widely from
//! epoch to epoch, so this measures it directly, as `grtp gan eval` does (which
//! scores on the test split instead).

use super::bank::ConditionBank;
use super::generator::Generator;
use super::sample::{generated_manifest, sample_scenes, scenes_for_training, SampleConditions};
use crate::predictor::data::Samples;
use crate::predictor::inference::errors;
use crate::predictor::model::ModelConfig;
use crate::predictor::training::{self, Plain, TrainOptions};
use crate::predictor::{checkpoint, Precision};
use crate::scenes::Split;
use crate::store::Task;
use anyhow::{ensure, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;
use tch::Device;

/// When and how generator checkpoints are scored.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SelectionOptions {
    /// Score after every this many epochs, and after the last.
    pub every: usize,
    /// Generated scenes the scoring predictor learns from (its training split; 0: as
    /// many as the task has real training scenes, as `grtp gan eval` draws).
    pub scenes: usize,
    /// Most epochs of the scoring predictor.
    pub epochs: usize,
    /// Early-stopping patience of the scoring predictor (on generated validation
    /// scenes).
    #[serde(default = "default_patience")]
    pub patience: usize,
}

/// The scoring predictor's patience of cards written before it could be set.
fn default_patience() -> usize {
    2
}

/// Scoring as `grtp gan eval` trains its predictors (all scenes, 30 epochs, patience
/// 5): an 8-epoch predictor on 4096 scenes, the earlier default, never converged and
/// missed harm that only a long-trained predictor learns (README, "Scoring checkpoints
/// as `gan eval` does").
impl Default for SelectionOptions {
    fn default() -> Self {
        SelectionOptions {
            every: 5,
            scenes: 0,
            epochs: 30,
            patience: 5,
        }
    }
}

impl SelectionOptions {
    /// Selection scoring every `every` epochs, or None (off) when `every` is 0.
    pub fn every(
        every: usize,
        scenes: usize,
        epochs: usize,
        patience: usize,
    ) -> Option<SelectionOptions> {
        (every > 0).then_some(SelectionOptions {
            every,
            scenes,
            epochs,
            patience,
        })
    }

    /// Refuses settings no run can use.
    pub fn check(&self) -> Result<()> {
        ensure!(
            self.every >= 1
                && (self.scenes == 0 || self.scenes >= 64)
                && self.epochs >= 1
                && self.patience >= 1,
            "checkpoint selection needs scoring every ≥ 1 epochs, 0 (as many as the task) \
             or ≥ 64 scenes, ≥ 1 predictor epoch and a patience ≥ 1 (got every {}, {} \
             scenes, {} epochs, patience {})",
            self.every,
            self.scenes,
            self.epochs,
            self.patience
        );
        Ok(())
    }

    /// Training scenes of the scoring predictor on `task`: `scenes`, or with 0 the
    /// task's real training scene count.
    pub fn training_scenes(&self, task: &Task) -> usize {
        match self.scenes {
            0 => task.manifest.counts.train as usize,
            n => n,
        }
    }

    /// Whether 1-based `epoch` of `epochs` is scored.
    pub fn scores(&self, epoch: usize, epochs: usize) -> bool {
        epoch.is_multiple_of(self.every) || epoch == epochs
    }
}

/// The settings of the predictors that score generators (here and in `grtp gan
/// eval`): the `small` model, Adam 1e-3 halved after every epoch without progress.
pub fn scoring_predictor(
    epochs: usize,
    patience: usize,
    max_train_scenes: usize,
    seed: u64,
) -> TrainOptions {
    TrainOptions {
        model: ModelConfig::preset("small").expect("the small preset exists"),
        epochs,
        batch_size: 128,
        learning_rate: 1e-3,
        lr_decay: 0.5,
        clip_norm: 10.0,
        patience,
        seed,
        max_train_scenes,
    }
}

/// The real validation scenes of `task`, as the predictor sees them.
pub fn validation_samples(task: &Task) -> Result<Samples> {
    let val = Samples::from_tasks(&[task], Split::Val)?;
    ensure!(
        !val.is_empty(),
        "task {} has no validation scenes, which checkpoint selection scores on \
         (turn it off with --select-every 0)",
        task.manifest.name
    );
    Ok(val)
}

/// Train-on-generated / test-on-real RMSE (m) at the last horizon: a fresh predictor
/// learns scenes that `generator` draws for configurations of `task`'s training
/// scenes and is scored on `real_val`. `dir` is the predictor's scratch directory
/// (replaced). Same seed, same score.
#[allow(clippy::too_many_arguments)]
pub fn validation_tstr(
    generator: &Generator,
    bank: &ConditionBank,
    task: &Task,
    real_val: &Samples,
    opts: &SelectionOptions,
    seed: u64,
    dir: &Path,
    device: Device,
) -> Result<f64> {
    let p = &task.manifest.scene_params;
    let n = scenes_for_training(opts.training_scenes(task));
    let conditions = SampleConditions::Task(task);
    let scenes = sample_scenes(generator, bank, p, &conditions, n, seed, device)?;
    let name = format!("{}-selection", task.manifest.name);
    let reader = serde_json::json!({ "selection_of": task.manifest.name, "seed": seed });
    let generated = Task {
        manifest: generated_manifest(&name, p, &scenes, reader),
        scenes,
    };
    scored_predictor(&generated, 0, real_val, opts, seed, dir, device)
}

/// What the scoring predictor reaches on real scenes: trained on `opts.scenes` of
/// `task`'s training scenes (0: all), with early stopping on its validation split,
/// which it is then scored on; the yardstick of [`validation_tstr`].
pub fn real_reference(
    task: &Task,
    real_val: &Samples,
    opts: &SelectionOptions,
    seed: u64,
    dir: &Path,
    device: Device,
) -> Result<f64> {
    scored_predictor(task, opts.scenes, real_val, opts, seed, dir, device)
}

/// Trains the scoring predictor on `train`'s training split (at most `max_train`
/// scenes; 0: all) into `dir` (replaced) and returns its RMSE at the last horizon
/// on `real_val`.
fn scored_predictor(
    train: &Task,
    max_train: usize,
    real_val: &Samples,
    opts: &SelectionOptions,
    seed: u64,
    dir: &Path,
    device: Device,
) -> Result<f64> {
    if dir.exists() {
        std::fs::remove_dir_all(dir).with_context(|| format!("cannot clear {}", dir.display()))?;
    }
    let train_opts = scoring_predictor(opts.epochs, opts.patience, max_train, seed);
    training::train_with(&[train], dir, &train_opts, device, true, &mut Plain)?;
    let (_vs, model, _card) = checkpoint::load_model(dir, device, Precision::F32)?;
    let rate_hz = train.manifest.scene_params.rate_hz;
    let report = errors(&model, real_val, device, 1024)?.report(rate_hz);
    Ok(report.rmse_m.last().copied().unwrap_or(f64::NAN))
}
