//! `grtp gan train | sample | eval`: the R2GAN generative memory.

mod eval;

use super::DeviceArgs;
use anyhow::{bail, ensure, Result};
use clap::{Args, Subcommand};
use eval::{run_eval, GanEvalArgs};
use grtp::generative::discriminator::DiscriminatorConfig;
use grtp::generative::generator::{GeneratorConfig, GeneratorOutput};
use grtp::generative::options::{ConditionSource, GanOptions, ReplayMix};
use grtp::generative::replay::Replay;
use grtp::generative::sample::{sample_task, SampleConditions};
use grtp::generative::selection::SelectionOptions;
use grtp::generative::store::{load_generator, LoadedGenerator};
use grtp::generative::training::train_gan;
use grtp::predictor;
use grtp::predictor::checkpoint::TaskRef;
use grtp::predictor::model::Pooling;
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

/// How a new task enters an existing generator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Evolution {
    /// Old-generator samples + real scenes of the new task (GRTP-D).
    Ldm,
    /// Old-generator samples + samples of a temporary generator of the new task (GRTP-T).
    Ltm,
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
    /// Replay share: paper (1:1 at every merge) or balanced (every task an equal share).
    #[arg(long, value_enum, default_value = "paper")]
    mix: ReplayMix,
    /// Conditions of replayed scenes: current (this task's, as the reference) or bank
    /// (the old generator's stored ones).
    #[arg(long, value_enum, default_value = "current")]
    replay_conditions: ConditionSource,
    /// Epochs.
    #[arg(long, default_value_t = 30)]
    epochs: usize,
    /// Scenes per batch.
    #[arg(long, default_value_t = 512)]
    batch_size: usize,
    /// Adam learning rate (generator and discriminator).
    #[arg(long, default_value_t = 1e-4)]
    lr: f64,
    /// Discriminator steps per generator step.
    #[arg(long, default_value_t = 4)]
    critic_steps: usize,
    /// Training scenes per epoch (seeded random subset; 0: all).
    #[arg(long, default_value_t = 0)]
    max_scenes: usize,
    /// Scenes kept in the condition bank.
    #[arg(long, default_value_t = 2048)]
    bank_scenes: usize,
    /// Discriminator neighbour pooling.
    #[arg(long, value_enum, default_value = "max")]
    pooling: Pooling,
    /// The discriminator also encodes the target's future relative to the
    /// constant-velocity continuation of its history (default: history and future
    /// alone, the reference).
    #[arg(long)]
    residual_discriminator: bool,
    /// What the generator outputs: displacements (a start point and per-step
    /// displacements, continuous windows), anchored (displacements around each
    /// vehicle's grid cell, in grid units) or positions (every point, the reference).
    #[arg(long, value_enum, default_value = "displacements")]
    generator_output: GeneratorOutput,
    /// Anchored output only: also condition every vehicle on its mean velocity over
    /// the history (stored in the condition bank), which its window keeps to.
    #[arg(long)]
    velocity_condition: bool,
    /// With --velocity-condition only: also condition every vehicle on its
    /// lengthways acceleration over the history, which its history is bent to match.
    #[arg(long)]
    acceleration_condition: bool,
    /// Anchored output only: the future keeps a share, chosen by the generator per
    /// vehicle, of the acceleration of the window's own history lengthways.
    #[arg(long)]
    acceleration_persistence: bool,
    /// Weight of feature matching in the generator loss (0: adversarial loss alone,
    /// the reference).
    #[arg(long, default_value_t = 0.0)]
    feature_matching: f64,
    /// Decay of the moving average of the generator's weights that the generator
    /// files hold (0: no average, the trained weights, as the reference).
    #[arg(long, default_value_t = 0.995)]
    ema_decay: f64,
    /// Fraction of the epochs after which the learning rate falls linearly toward 0
    /// at the end (1: constant, the reference).
    #[arg(long, default_value_t = 1.0)]
    lr_decay_start: f64,
    /// Checkpoint selection: every this many epochs (and after the last) a fresh
    /// predictor learns generated scenes and is scored on the task's real validation
    /// scenes; the generator files keep the best-scoring epoch (0: off, the last
    /// epoch, as the reference). Single-task runs and the LTM temporary generator only.
    #[arg(long, default_value_t = 0)]
    select_every: usize,
    /// Checkpoint selection: generated training scenes of the scoring predictor (0: as
    /// many as the task has real training scenes, as `gan eval` draws).
    #[arg(long, default_value_t = SelectionOptions::default().scenes)]
    select_scenes: usize,
    /// Checkpoint selection: most epochs of the scoring predictor.
    #[arg(long, default_value_t = SelectionOptions::default().epochs)]
    select_epochs: usize,
    /// Checkpoint selection: early-stopping patience of the scoring predictor.
    #[arg(long, default_value_t = SelectionOptions::default().patience)]
    select_patience: usize,
    /// Checkpoint selection: also score each epoch's CKLD(real validation ‖ generated)
    /// and keep, of the epochs whose TSTR is at most (1 + F) times the real reference,
    /// the most realistic (lowest CKLD; the lowest TSTR when none is). About 3 min
    /// more per scoring (README, "Selecting for realism").
    #[arg(long, value_name = "F")]
    select_ckld_within: Option<f64>,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[command(flatten)]
    device: DeviceArgs,
}

/// Arguments of `grtp gan sample`.
#[derive(Args)]
pub struct GanSampleArgs {
    /// Generator directory.
    #[arg(long)]
    gen: PathBuf,
    /// Scenes to draw.
    #[arg(long)]
    n: usize,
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

fn options(a: &GanTrainArgs) -> GanOptions {
    GanOptions {
        generator: GeneratorConfig {
            output: a.generator_output,
            velocity_condition: a.velocity_condition,
            acceleration_condition: a.acceleration_condition,
            acceleration_persistence: a.acceleration_persistence,
            ..GeneratorConfig::default()
        },
        discriminator: DiscriminatorConfig {
            pooling: a.pooling,
            residual: a.residual_discriminator,
            ..DiscriminatorConfig::default()
        },
        epochs: a.epochs,
        batch_size: a.batch_size,
        learning_rate: a.lr,
        critic_steps: a.critic_steps,
        max_scenes: a.max_scenes,
        bank_scenes: a.bank_scenes,
        seed: a.seed,
        feature_matching: a.feature_matching,
        ema_decay: a.ema_decay,
        lr_decay_start: a.lr_decay_start,
        selection: SelectionOptions::every(
            a.select_every,
            a.select_scenes,
            a.select_epochs,
            a.select_patience,
            a.select_ckld_within,
        ),
    }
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
    let device = a
        .device
        .f32_device("--precision does not apply to GAN training (always f32)")?;
    let task = store::read_task(&a.task)?;
    if a.select_ckld_within.is_some() && a.select_every == 0 {
        bail!("--select-ckld-within weighs CKLD in checkpoint selection; turn selection on with --select-every N");
    }
    let opts = options(&a);
    let old: Option<LoadedGenerator> = a
        .merge_with
        .as_ref()
        .map(|d| load_generator(d, device))
        .transpose()?;
    if old.is_none() && (a.temporary.is_some() || a.evolution == Evolution::Ltm) {
        bail!("--evolution ltm and --temporary need --merge-with OLD_GENERATOR");
    }
    if old.is_some() && opts.selection.is_some() && a.evolution == Evolution::Ldm {
        bail!(
            "--select-every needs the real validation scenes of every task a generator \
             covers, which an LDM merge no longer has; drop it (LTM selects its temporary \
             generator only)"
        );
    }
    let temporary: Option<LoadedGenerator> = match (&old, a.evolution) {
        (Some(_), Evolution::Ltm) => Some(match &a.temporary {
            Some(dir) => load_generator(dir, device)?,
            None => {
                let dir = a.out.join("temporary");
                if !quiet {
                    eprintln!(
                        "LTM: training the temporary generator of {} first",
                        task.manifest.name
                    );
                }
                train_gan(
                    &task,
                    None,
                    &[TaskRef::of(&task)],
                    &dir,
                    &opts,
                    device,
                    quiet,
                )?;
                load_generator(&dir, device)?
            }
        }),
        _ => None,
    };
    let mut covers: Vec<TaskRef> = old
        .as_ref()
        .map(|g| g.card.covers.clone())
        .unwrap_or_default();
    covers.push(TaskRef::of(&task));
    let replay = old.as_ref().map(|g| Replay {
        old: &g.generator,
        old_bank: &g.bank,
        old_tasks: g.card.covers.len(),
        temporary: temporary.as_ref().map(|t| &t.generator),
        mix: a.mix,
        conditions: a.replay_conditions,
    });
    let long_term = GanOptions {
        selection: if old.is_some() { None } else { opts.selection },
        ..opts
    };
    let card = train_gan(
        &task,
        replay.as_ref(),
        &covers,
        &a.out,
        &long_term,
        device,
        quiet,
    )?;
    let last = card.log.last();
    let selected = if long_term.selection.is_some() {
        let rmse = card
            .selected_epoch
            .checked_sub(1)
            .and_then(|i| card.log.get(i))
            .and_then(|e| e.validation_rmse_m);
        format!(
            ", selected epoch {} (validation TSTR {:.3} m; trained on real {:.3} m)",
            card.selected_epoch,
            rmse.unwrap_or(f64::NAN),
            card.validation_real_rmse_m.unwrap_or(f64::NAN)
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
    let name = a.name.clone().unwrap_or_else(|| {
        a.out
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_else(|| "generated".to_string())
    });
    let (mut manifest, scenes) = sample_task(&gen, conditions, a.n, &name, a.seed, device)?;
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
