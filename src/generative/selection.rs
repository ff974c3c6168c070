//! Checkpoint selection by validation TSTR: every few epochs a fresh predictor learns
//! scenes of the generator and is scored on the real validation scenes of the task;
//! the generator files hold the epoch that scored best. GAN losses say little about
//! how useful a generator is as a memory, and that usefulness varies widely from
//! epoch to epoch, so this measures it directly, as `grtp gan eval` does (which
//! scores on the test split instead). TSTR rewards wild but unbiased futures, so
//! selection can also score CKLD(real ‖ generated) on the validation conditions and
//! keep the most realistic of the epochs that are good enough by TSTR.

use super::bank::ConditionBank;
use super::generator::Generator;
use super::sample::{generated_manifest, sample_scenes, scenes_for_training, SampleConditions};
use crate::divergence::mdn::Mdn;
use crate::divergence::{self, DivergenceOptions, FitScenes};
use crate::predictor::data::Samples;
use crate::predictor::inference::errors;
use crate::predictor::model::ModelConfig;
use crate::predictor::training::{self, Plain, TrainOptions};
use crate::predictor::{checkpoint, Precision};
use crate::scenes::Split;
use crate::settings;
use crate::store::Task;
use anyhow::{ensure, Context, Result};
use indicatif::ProgressBar;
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
    /// Also score each epoch's CKLD(real validation ‖ generated) and keep, of the
    /// epochs whose TSTR is at most (1 + this) times the real reference, the one of
    /// lowest CKLD (when none is, the one of lowest TSTR). None: TSTR alone.
    #[serde(default)]
    pub ckld_within: Option<f64>,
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
            ckld_within: None,
        }
    }
}

/// Where a scored epoch ranks (see [`SelectionOptions::rank`]): epochs good enough by
/// TSTR first, by CKLD, then the others by TSTR.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rank {
    /// Whether the epoch failed the TSTR bar (or has no CKLD), so it ranks by TSTR
    /// after every epoch that passed.
    fallback: bool,
    /// Its CKLD (passed) or TSTR RMSE (fallback).
    value: f64,
}

impl Rank {
    /// Whether `self` ranks strictly before `other` (a NaN score ranks last).
    pub fn before(&self, other: &Rank) -> bool {
        let value = |r: &Rank| {
            if r.value.is_nan() {
                f64::INFINITY
            } else {
                r.value
            }
        };
        self.fallback
            .cmp(&other.fallback)
            .then(value(self).total_cmp(&value(other)))
            .is_lt()
    }
}

impl SelectionOptions {
    /// Refuses settings no run can use.
    pub fn check(&self) -> Result<()> {
        settings::at_least("select_every", self.every, 1)?;
        ensure!(
            self.scenes == 0 || self.scenes >= 64,
            "{} must be 0 (as many as the task has real training scenes) or at least 64, not {}",
            settings::name("select_scenes"),
            self.scenes
        );
        settings::at_least("select_epochs", self.epochs, 1)?;
        settings::at_least("select_patience", self.patience, 1)?;
        if let Some(w) = self.ckld_within {
            settings::non_negative("select_ckld_within", w)?;
        }
        Ok(())
    }

    /// The rank of an epoch that scored `rmse_m` TSTR and `ckld` CKLD when the scoring
    /// predictor reaches `real_rmse_m` trained on real scenes: by TSTR alone, or with
    /// [`ckld_within`](Self::ckld_within) first the epochs within the bar, by CKLD.
    pub fn rank(&self, rmse_m: f64, ckld: Option<f64>, real_rmse_m: f64) -> Rank {
        match (self.ckld_within, ckld) {
            (Some(w), Some(c)) if rmse_m <= (1.0 + w) * real_rmse_m => Rank {
                fallback: false,
                value: c,
            },
            (Some(_), _) => Rank {
                fallback: true,
                value: rmse_m,
            },
            (None, _) => Rank {
                fallback: false,
                value: rmse_m,
            },
        }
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

/// The model of the predictors that score generators: the `small` task model.
fn scoring_model() -> ModelConfig {
    ModelConfig::preset("small").expect("the small preset exists")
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
        model: scoring_model(),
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
    let val = Samples::from_tasks(&[task], Split::Val, scoring_model().normalisation)?;
    ensure!(
        !val.is_empty(),
        "task {} has no validation scenes, which checkpoint selection scores on \
         (turn it off with --select-every 0)",
        task.manifest.name
    );
    Ok(val)
}

/// The scores of one epoch's generator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpochScore {
    /// Train-on-generated / test-on-real RMSE (m) at the last horizon.
    pub rmse_m: f64,
    /// CKLD(real validation ‖ generated), when asked for.
    pub ckld: Option<f64>,
}

/// Scores `generator` on `task`: a fresh predictor learns scenes that it draws for
/// configurations of `task`'s training scenes and is scored on `real_val` (TSTR);
/// with `real_mdn` ([`selection_mdn`] of `task`) an MDN fitted on the same scenes gives
/// CKLD(real ‖ generated) over the real validation conditions. `dir` is the
/// predictor's scratch directory (replaced), `mdn_cache` that of the MDN fits. Same
/// seed, same scores.
#[allow(clippy::too_many_arguments)]
pub fn score_epoch(
    generator: &Generator,
    bank: &ConditionBank,
    task: &Task,
    real_val: &Samples,
    real_mdn: Option<&Mdn>,
    opts: &SelectionOptions,
    seed: u64,
    dir: &Path,
    mdn_cache: &Path,
    device: Device,
) -> Result<EpochScore> {
    let p = &task.manifest.scene_params;
    let n = scenes_for_training(opts.training_scenes(task));
    let conditions = SampleConditions::Task(task);
    let scenes = sample_scenes(generator, bank, p, &conditions, n, seed, device)?;
    let name = format!("{}-selection", task.manifest.name);
    let reader = serde_json::json!({ "selection_of": task.manifest.name, "seed": seed });
    let generated = Task {
        manifest: generated_manifest(&name, p, &scenes, reader)?,
        scenes,
    };
    let rmse_m = scored_predictor(&generated, 0, real_val, opts, seed, dir, device)?;
    let ckld = match real_mdn {
        Some(real) => {
            let fitted = selection_mdn(&generated, mdn_cache, device)?;
            let d = DivergenceOptions::default();
            Some(divergence::ckld_on_split(real, &fitted, task, Split::Val, &d, device)?.0)
        }
        None => None,
    };
    Ok(EpochScore { rmse_m, ckld })
}

/// The MDN of `task`'s scenes with selection's CKLD settings, from `mdn_cache` when
/// fitted there before: of the real task once per run (the one CKLD selection compares
/// generators with), and of each scoring's generated scenes.
pub fn selection_mdn(task: &Task, mdn_cache: &Path, device: Device) -> Result<Mdn> {
    let hidden = ProgressBar::hidden();
    // `grtp divergence`'s defaults (5000 scenes per fit: a fit of 5000 generated
    // autobahn scenes took about 3 min on one thread).
    let d = DivergenceOptions::default();
    Ok(divergence::task_mdn(task, FitScenes::All, &d, mdn_cache, device, &hidden)?.0)
}

/// What the scoring predictor reaches on real scenes: trained on `opts.scenes` of
/// `task`'s training scenes (0: all), with early stopping on its validation split,
/// which it is then scored on; the yardstick of [`score_epoch`].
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
