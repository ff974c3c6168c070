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
use super::sample::{
    generated_manifest, sample_scenes, scenes_for_training, DrawnSplits, SampleConditions,
};
use super::selection_options::SelectionOptions;
use crate::divergence::mdn::Mdn;
use crate::divergence::{self, DivergenceOptions, FitScenes};
use crate::predictor::inference::errors;
use crate::predictor::model::ModelConfig;
use crate::predictor::settings::TrainOptions;
use crate::predictor::training::{self, Plain};
use crate::predictor::{checkpoint, Precision};
use crate::samples::Samples;
use crate::scenes::Split;
use crate::store::Task;
use anyhow::{ensure, Context, Result};
use indicatif::ProgressBar;
use std::path::Path;
use tch::Device;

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

/// The scores of one epoch's generator: those that could change the selection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpochScore {
    /// Train-on-generated / test-on-real RMSE (m) at the last horizon; None when the
    /// epoch's CKLD already ruled it out.
    pub rmse_m: Option<f64>,
    /// CKLD(real validation ‖ generated), with `ckld_within`; None for an epoch whose
    /// TSTR misses the bar (no such epoch ranks by it).
    pub ckld: Option<f64>,
}

/// What every scoring of a run compares its generator with.
pub struct RealReference {
    /// The task's real validation scenes ([`validation_samples`]).
    pub val: Samples,
    /// What the scoring predictor reaches trained on real scenes ([`real_reference`]).
    pub rmse_m: f64,
    /// The real task's MDN ([`selection_mdn`]), for CKLD selection.
    pub mdn: Option<Mdn>,
}

/// Scores `generator` on `task`, computing only what can change the selection
/// ([`SelectionOptions::score_lazily`] with `to_beat`, the
/// [`SelectionOptions::ckld_to_beat`] of the earlier epochs): a fresh predictor learns
/// scenes that it draws for configurations of `task`'s training scenes and is scored
/// on the real validation scenes (TSTR); with CKLD selection, an MDN fitted on the
/// same scenes gives CKLD(real ‖ generated) over the real validation conditions. `dir`
/// is the predictor's scratch directory (replaced), `mdn_cache` that of the MDN fits.
/// Same seed, same scores.
#[allow(clippy::too_many_arguments)]
pub fn score_epoch(
    generator: &Generator,
    bank: &ConditionBank,
    task: &Task,
    real: &RealReference,
    opts: &SelectionOptions,
    to_beat: Option<f64>,
    seed: u64,
    dir: &Path,
    mdn_cache: &Path,
    device: Device,
) -> Result<EpochScore> {
    let p = &task.manifest.scene_params;
    let n = scenes_for_training(opts.training_scenes(task.manifest.counts.train as usize));
    let conditions = SampleConditions::Task(task);
    let scenes = sample_scenes(
        generator,
        bank,
        p,
        &conditions,
        n,
        DrawnSplits::Learning,
        seed,
        device,
    )?;
    let name = format!("{}-selection", task.manifest.name);
    let reader = serde_json::json!({ "selection_of": task.manifest.name, "seed": seed });
    let generated = Task {
        manifest: generated_manifest(&name, p, &scenes, reader)?,
        scenes,
    };
    let tstr = || scored_predictor(&generated, 0, &real.val, opts, seed, dir, device);
    let ckld = || -> Result<f64> {
        let real_mdn = real
            .mdn
            .as_ref()
            .context("CKLD selection without the real MDN")?;
        let fitted = selection_mdn(&generated, opts, mdn_cache, device)?;
        let d = DivergenceOptions::default();
        Ok(divergence::ckld_on_split(real_mdn, &fitted, task, Split::Val, &d, device)?.0)
    };
    let (rmse_m, ckld) = opts.score_lazily(to_beat, real.rmse_m, tstr, ckld)?;
    Ok(EpochScore { rmse_m, ckld })
}

/// The MDN of `task`'s scenes with selection's CKLD settings, from `mdn_cache` when
/// fitted there before: of the real task once per run (the one CKLD selection compares
/// generators with), and of each scoring's generated scenes. Both fit on at most the
/// scenes a scoring draws (`opts.scenes`), so real and generated MDNs have the same
/// resolution.
pub fn selection_mdn(
    task: &Task,
    opts: &SelectionOptions,
    mdn_cache: &Path,
    device: Device,
) -> Result<Mdn> {
    let hidden = ProgressBar::hidden();
    // `grtp divergence`'s defaults (5000 scenes per fit: a fit of 5000 generated
    // autobahn scenes took about 3 min on one thread).
    let mut d = DivergenceOptions::default();
    if opts.scenes > 0 {
        d.max_fit_scenes = d.max_fit_scenes.min(opts.scenes);
    }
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
    Ok(report.last_rmse_m())
}
