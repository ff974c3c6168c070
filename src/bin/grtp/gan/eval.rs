//! `grtp gan eval`: how well a generator stands in for the real scenes of a task.

use super::{load_sampling_generator, NoiseArgs};
use crate::DeviceArgs;
use anyhow::Result;
use clap::Args;
use grtp::divergence;
use grtp::divergence::settings::DivergenceSettings;
use grtp::generative::evaluation::{evaluate, EvalSettings};
use grtp::predictor;
use grtp::store;
use std::path::PathBuf;

/// Arguments of `grtp gan eval`.
#[derive(Args)]
pub struct GanEvalArgs {
    /// Generator directory.
    #[arg(long)]
    gen: PathBuf,
    /// Real task to compare with (its training conditions drive the samples, its test
    /// split scores both predictors).
    #[arg(long)]
    task: PathBuf,
    /// Output directory: quality.json, quality.md, scenes.png, the generated task and
    /// both predictors (reused when run again).
    #[arg(long)]
    out: PathBuf,
    /// Generated scenes (default: as many as give the real training count after the
    /// 7:1:2 split).
    #[arg(long)]
    n: Option<usize>,
    /// Predictor epochs (both predictors; enough for train-on-real to settle, which
    /// 10 were not on autobahn).
    #[arg(long, default_value_t = 30)]
    epochs: usize,
    /// Predictor early-stopping patience.
    #[arg(long, default_value_t = 5)]
    patience: usize,
    /// Training scenes per predictor (seeded random subset of each task; 0: all), so
    /// that both predictors can learn from equally many scenes.
    #[arg(long, default_value_t = 0)]
    max_train_scenes: usize,
    /// Folder of cached MDN fits (default: OUT/mdn); the real task's fit is reused by
    /// every eval that shares the folder and its settings, as in `grtp divergence`.
    #[arg(long)]
    mdn_cache: Option<PathBuf>,
    /// Independent repeats of the RMSE comparison (repeat r draws its own scenes and
    /// trains both predictors with seed + r); the report gives their mean and
    /// standard deviation: short predictor runs differ by metres from seed to seed.
    #[arg(long, default_value_t = 1)]
    repeats: usize,
    /// Also fit MDNs on the two halves of the real task and report the CKLD between
    /// them: about what a perfect generator would score, the floor to judge
    /// CKLD(real ‖ generated) against (see `grtp divergence --floor`).
    #[arg(long)]
    floor: bool,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// CKLD(real ‖ generated): `grtp divergence`'s settings (fits converge by early
    /// stopping; the report says how many epochs each fit ran).
    #[command(flatten)]
    ckld: DivergenceSettings,
    #[command(flatten)]
    noise: NoiseArgs,
    #[command(flatten)]
    device: DeviceArgs,
}

pub(super) fn run_eval(a: GanEvalArgs, quiet: bool) -> Result<()> {
    let settings = EvalSettings {
        scenes: a.n,
        epochs: a.epochs,
        patience: a.patience,
        max_train_scenes: a.max_train_scenes,
        repeats: a.repeats,
        floor: a.floor,
        seed: a.seed,
        ckld: a.ckld.check(a.seed)?,
        mdn_cache: a
            .mdn_cache
            .clone()
            .unwrap_or_else(|| divergence::cache_in(&a.out)),
    };
    let device = predictor::device(a.device.device, a.device.threads)?;
    let gen = load_sampling_generator(&a.gen, &a.noise, device)?;
    let real = store::read_task(&a.task)?;
    let report = evaluate(&gen, &a.gen, &real, &a.out, &settings, device, quiet)?;
    let md = report.markdown();
    grtp::atomic::write_file(
        &a.out.join("quality.json"),
        &serde_json::to_vec_pretty(&report)?,
    )?;
    grtp::atomic::write_file(&a.out.join("quality.md"), md.as_bytes())?;
    print!("{md}");
    Ok(())
}
