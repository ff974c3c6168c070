//! `grtp gan train | sample`: the R2GAN generative memory.

use super::DeviceArgs;
use anyhow::{bail, Result};
use clap::{Args, Subcommand};
use grtp::generative::discriminator::DiscriminatorConfig;
use grtp::generative::sample::{sample_task, SampleConditions};
use grtp::generative::store::{load_generator, LoadedGenerator};
use grtp::generative::training::{train_gan, ConditionSource, GanOptions, Replay, ReplayMix};
use grtp::predictor::checkpoint::TaskRef;
use grtp::predictor::model::Pooling;
use grtp::predictor::{self, Precision};
use grtp::store;
use std::path::PathBuf;

/// `grtp gan` subcommands.
#[derive(Subcommand)]
pub enum GanCommand {
    /// Train a generator on one task, or evolve an old one with a new task (LDM / LTM).
    Train(Box<GanTrainArgs>),
    /// Draw generated scenes into a task store.
    Sample(GanSampleArgs),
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
    device: DeviceArgs,
}

fn options(a: &GanTrainArgs) -> GanOptions {
    GanOptions {
        discriminator: DiscriminatorConfig {
            pooling: a.pooling,
            ..DiscriminatorConfig::default()
        },
        epochs: a.epochs,
        batch_size: a.batch_size,
        learning_rate: a.lr,
        critic_steps: a.critic_steps,
        max_scenes: a.max_scenes,
        bank_scenes: a.bank_scenes,
        seed: a.seed,
        ..GanOptions::default()
    }
}

/// Runs `grtp gan ...`.
pub fn run(command: GanCommand, quiet: bool) -> Result<()> {
    match command {
        GanCommand::Train(a) => run_train(*a, quiet),
        GanCommand::Sample(a) => run_sample(a),
    }
}

fn run_train(a: GanTrainArgs, quiet: bool) -> Result<()> {
    if a.device.precision != Precision::F32 {
        bail!("--precision does not apply to GAN training (always f32)");
    }
    let device = predictor::device(a.device.device, a.device.threads)?;
    let task = store::read_task(&a.task)?;
    let opts = options(&a);
    let old: Option<LoadedGenerator> = a
        .merge_with
        .as_ref()
        .map(|d| load_generator(d, device))
        .transpose()?;
    if old.is_none() && (a.temporary.is_some() || a.evolution == Evolution::Ltm) {
        bail!("--evolution ltm and --temporary need --merge-with OLD_GENERATOR");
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
    let card = train_gan(
        &task,
        replay.as_ref(),
        &covers,
        &a.out,
        &opts,
        device,
        quiet,
    )?;
    let last = card.log.last();
    println!(
        "{} ({}): {} epochs, D {:.3} G {:.3}, {:.0} scenes/s, covers {}, {:.1} MB → {}",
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
    let gen = load_generator(&a.gen, device)?;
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
