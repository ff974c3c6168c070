//! `grtp gan train | sample | eval`: the R2GAN generative memory.

mod eval;

use super::DeviceArgs;
use anyhow::{bail, ensure, Result};
use clap::{Args, Subcommand};
use eval::{run_eval, GanEvalArgs};
use grtp::generative::evolve::{evolve, Evolution, Merge};
use grtp::generative::options::GanSettings;
use grtp::generative::sample::{sample_task, DrawnSplits, SampleConditions};
use grtp::generative::store::{load_generator, GanEpoch, LoadedGenerator};
use grtp::predictor;
use grtp::store;
use std::path::{Path, PathBuf};
use tch::Device;

/// `grtp gan` subcommands.
#[derive(Subcommand)]
pub enum GanCommand {
    /// Train a generator on one task, or evolve an old one with a new task (LDM / LTM).
    Train(Box<GanTrainArgs>),
    /// Draw generated scenes into a task store.
    Sample(GanSampleArgs),
    /// Quality of a generator as a memory of a real task: train-on-generated /
    /// test-on-real RMSE, CKLD(real ‖ generated), distribution checks, example scenes.
    Eval(Box<GanEvalArgs>),
}

/// Arguments of `grtp gan train`.
#[derive(Args)]
pub struct GanTrainArgs {
    /// Task directory whose training scenes are learned.
    #[arg(long)]
    task: PathBuf,
    /// Generator directory to write (resumed when it holds an unfinished run).
    #[arg(long)]
    out: PathBuf,
    /// Long-term generator of the earlier tasks to evolve with this task.
    #[arg(long)]
    merge_with: Option<PathBuf>,
    /// Evolution method when merging.
    #[arg(long, value_enum, default_value = "ldm")]
    evolution: Evolution,
    /// LTM: an already trained temporary generator of this task (default: trained
    /// first into OUT/temporary).
    #[arg(long)]
    temporary: Option<PathBuf>,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[command(flatten)]
    gan: GanSettings,
    #[command(flatten)]
    device: DeviceArgs,
}

/// Arguments of `grtp gan sample`.
#[derive(Args)]
pub struct GanSampleArgs {
    /// Generator directory.
    #[arg(long)]
    gen: PathBuf,
    /// Scenes to draw (1 to 5 000 000).
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=5_000_000))]
    n: u64,
    /// Task directory to write.
    #[arg(long)]
    out: PathBuf,
    /// Draw scene configurations from this task's training split instead of the
    /// generator's condition bank.
    #[arg(long)]
    conditions_from: Option<PathBuf>,
    /// Name of the written task (default: the output folder's name).
    #[arg(long)]
    name: Option<String>,
    /// Replace an existing task.
    #[arg(long)]
    force: bool,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[command(flatten)]
    noise: NoiseArgs,
    #[command(flatten)]
    device: DeviceArgs,
}

/// How far the generator's samples stray from its typical output.
#[derive(Args)]
pub struct NoiseArgs {
    /// Factor on the generator's prior noise when sampling (the truncation trick; 1:
    /// as trained). Below 1 the scenes keep closer to the generator's typical output:
    /// less variety, and less of the excess spread an imperfect generator adds.
    #[arg(long, default_value_t = 1.0)]
    noise_scale: f64,
}

/// The generator in `dir`, sampling with the noise of `noise`.
fn load_sampling_generator(
    dir: &Path,
    noise: &NoiseArgs,
    device: Device,
) -> Result<LoadedGenerator> {
    ensure!(
        noise.noise_scale.is_finite() && noise.noise_scale >= 0.0,
        "--noise-scale must be a finite number of at least 0, not {}",
        noise.noise_scale
    );
    let mut gen = load_generator(dir, device)?;
    gen.generator.set_noise_scale(noise.noise_scale);
    Ok(gen)
}

/// Runs `grtp gan ...`.
pub fn run(command: GanCommand, quiet: bool) -> Result<()> {
    match command {
        GanCommand::Train(a) => run_train(*a, quiet),
        GanCommand::Sample(a) => run_sample(a),
        GanCommand::Eval(a) => run_eval(*a, quiet),
    }
}

fn run_train(a: GanTrainArgs, quiet: bool) -> Result<()> {
    let stage = a.gan.check(a.seed)?;
    let device = a
        .device
        .f32_device("--precision does not apply to GAN training (always f32)")?;
    let task = store::read_task(&a.task)?;
    let old: Option<LoadedGenerator> = a
        .merge_with
        .as_ref()
        .map(|d| load_generator(d, device))
        .transpose()?;
    if old.is_none() && (a.temporary.is_some() || a.evolution == Evolution::Ltm) {
        bail!("--evolution ltm and --temporary need --merge-with OLD_GENERATOR");
    }
    if a.temporary.is_some() && a.evolution == Evolution::Ldm {
        bail!("--temporary is LTM's temporary generator; add --evolution ltm");
    }
    let temporary = a
        .temporary
        .as_ref()
        .map(|d| load_generator(d, device))
        .transpose()?;
    let merge = old.as_ref().map(|old| Merge {
        old,
        evolution: a.evolution,
        temporary: temporary.as_ref(),
    });
    let merging = merge.is_some();
    let card = evolve(&task, merge, &a.out, &stage, device, quiet)?;
    let selected_run = stage.gan.selection.is_some() && !merging;
    let last = card.log.last();
    let selected = if selected_run {
        let rmse = card
            .selected_epoch
            .checked_sub(1)
            .and_then(|i| card.log.get(i))
            .and_then(|e| e.validation_rmse_m);
        let seconds = |f: fn(&GanEpoch) -> f64| card.log.iter().map(f).sum::<f64>();
        format!(
            ", selected epoch {} (validation TSTR {:.3} m; trained on real {:.3} m; \
             scoring {:.0} s for {:.0} s of training)",
            card.selected_epoch,
            rmse.unwrap_or(f64::NAN),
            card.validation_real_rmse_m.unwrap_or(f64::NAN),
            seconds(|e| e.validation_seconds),
            seconds(|e| e.seconds),
        )
    } else {
        String::new()
    };
    println!(
        "{} ({}): {} epochs{selected}, D {:.3} G {:.3}, {:.0} scenes/s, covers {}, {:.1} MB → {}",
        a.out.display(),
        card.evolution,
        card.epochs,
        last.map_or(f64::NAN, |l| l.d_loss),
        last.map_or(f64::NAN, |l| l.g_loss),
        last.map_or(f64::NAN, |l| l.scenes_per_s),
        card.covers
            .iter()
            .map(|t| t.name.as_str())
            .collect::<Vec<_>>()
            .join(" + "),
        card.memory_bytes as f64 / 1e6,
        a.out.display()
    );
    Ok(())
}

fn run_sample(a: GanSampleArgs) -> Result<()> {
    let device = predictor::device(a.device.device, a.device.threads)?;
    let gen = load_sampling_generator(&a.gen, &a.noise, device)?;
    let source = a
        .conditions_from
        .as_ref()
        .map(|t| store::read_task(t))
        .transpose()?;
    let conditions = match &source {
        Some(t) => SampleConditions::Task(t),
        None => SampleConditions::Bank,
    };
    let name = super::task_name(a.name.clone(), &a.out)?;
    let (mut manifest, scenes) = sample_task(
        &gen,
        conditions,
        a.n as usize,
        DrawnSplits::All,
        &name,
        a.seed,
        device,
    )?;
    store::write_task(&a.out, &mut manifest, &scenes, a.force)?;
    let c = manifest.counts;
    println!(
        "{name}: {} generated scenes (train {}, val {}, test {}) → {}",
        c.train + c.val + c.test,
        c.train,
        c.val,
        c.test,
        a.out.display()
    );
    Ok(())
}
