//! `grtp gan train | sample`: the R2GAN generative memory.

use super::DeviceArgs;
use anyhow::{bail, ensure, Result};
use clap::{Args, Subcommand};
use grtp::divergence::mdn::FitOptions;
use grtp::divergence::{self, DivergenceOptions};
use grtp::generative::discriminator::DiscriminatorConfig;
use grtp::generative::generator::{GeneratorConfig, GeneratorOutput};
use grtp::generative::options::{ConditionSource, GanOptions, ReplayMix};
use grtp::generative::quality;
use grtp::generative::sample::{sample_task, SampleConditions};
use grtp::generative::selection::{scoring_predictor, SelectionOptions};
use grtp::generative::store::{load_generator, LoadedGenerator};
use grtp::generative::training::{train_gan, Replay};
use grtp::metrics::{AxisErrors, ErrorReport};
use grtp::predictor::checkpoint::TaskRef;
use grtp::predictor::model::Pooling;
use grtp::predictor::training;
use grtp::predictor::{self, checkpoint, inference, Precision};
use grtp::store;
use std::path::PathBuf;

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
    /// Checkpoint selection: generated training scenes of the scoring predictor.
    #[arg(long, default_value_t = SelectionOptions::default().scenes)]
    select_scenes: usize,
    /// Checkpoint selection: epochs of the scoring predictor.
    #[arg(long, default_value_t = SelectionOptions::default().epochs)]
    select_epochs: usize,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[command(flatten)]
    device: DeviceArgs,
}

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
    /// Most MDN epochs of each CKLD fit (early stopping on validation NLL, patience
    /// 10; the other MDN settings are `grtp divergence`'s defaults). The default lets
    /// the fits converge: real demo tasks fitted on 5000 scenes stop after 200–340
    /// epochs. Short fits make CKLD measure the underfit mixtures, not the traffic.
    /// The report says how many epochs each fit ran.
    #[arg(long, default_value_t = DivergenceOptions::default().fit.epochs)]
    mdn_epochs: usize,
    /// Folder of cached MDN fits (default: OUT/mdn); the real task's fit is reused by
    /// every eval that shares the folder and its settings, as in `grtp divergence`.
    #[arg(long)]
    mdn_cache: Option<PathBuf>,
    /// Scenes per task for the MDN fits (0: all).
    #[arg(long, default_value_t = 20000)]
    max_fit_scenes: usize,
    /// Independent repeats of the RMSE comparison (repeat r draws its own scenes and
    /// trains both predictors with seed + r); the report gives their mean and
    /// standard deviation: short predictor runs differ by metres from seed to seed.
    #[arg(long, default_value_t = 1)]
    repeats: usize,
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
        selection: SelectionOptions::every(a.select_every, a.select_scenes, a.select_epochs),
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

fn run_eval(a: GanEvalArgs, quiet: bool) -> Result<()> {
    let device = predictor::device(a.device.device, a.device.threads)?;
    let gen = load_generator(&a.gen, device)?;
    let real = store::read_task(&a.task)?;
    let n =
        a.n.unwrap_or(((real.manifest.counts.train as f64) / 0.7).ceil() as usize);
    ensure!(a.repeats >= 1, "--repeats must be at least 1");
    // Repeat r draws its own scenes and trains both predictors with seed + r; CKLD,
    // the distribution checks and the pictures use the first repeat's scenes.
    let mut repeats = Vec::new();
    let mut first_generated = None;
    for r in 0..a.repeats {
        let seed = a.seed + r as u64;
        let dir = if r == 0 {
            a.out.clone()
        } else {
            a.out.join(format!("repeat-{}", r + 1))
        };
        let (mut manifest, scenes) = sample_task(
            &gen,
            SampleConditions::Task(&real),
            n,
            &format!("{}-generated", real.manifest.name),
            seed,
            device,
        )?;
        let generated_dir = dir.join("generated");
        store::write_task(&generated_dir, &mut manifest, &scenes, true)?;
        let generated = store::read_task(&generated_dir)?;
        let train_opts = scoring_predictor(a.epochs, a.patience, a.max_train_scenes, seed);
        let trained_on = |label: &str, task: &store::Task| -> Result<_> {
            let model_dir = dir.join(format!("model-trained-on-{label}"));
            if !quiet {
                eprintln!(
                    "repeat {}/{}: training the predictor on {label} scenes",
                    r + 1,
                    a.repeats
                );
            }
            training::train(
                std::slice::from_ref(task),
                &model_dir,
                &train_opts,
                device,
                quiet,
            )?;
            Ok(checkpoint::load_model(&model_dir, device, Precision::F32)?.1)
        };
        let on_generated = trained_on("generated", &generated)?;
        let on_real = trained_on("real", &real)?;
        repeats.push(Repeat {
            seed,
            train_on_generated: inference::evaluate(&on_generated, &real, device)?,
            // How predictable the generated scenes are to a model that learned them.
            train_and_test_on_generated: inference::evaluate(&on_generated, &generated, device)?,
            train_on_real: inference::evaluate(&on_real, &real, device)?,
            // Whether generated futures follow from their histories as real ones do.
            train_on_real_test_on_generated: inference::evaluate(&on_real, &generated, device)?,
        });
        first_generated.get_or_insert(generated);
    }
    let generated = first_generated.expect("at least one repeat");
    let ckld_opts = DivergenceOptions {
        fit: FitOptions {
            epochs: a.mdn_epochs,
            seed: a.seed,
            ..DivergenceOptions::default().fit
        },
        max_fit_scenes: a.max_fit_scenes,
        ..DivergenceOptions::default()
    };
    let ckld = divergence::divergence(
        &[&real, &generated],
        &a.mdn_cache
            .clone()
            .unwrap_or_else(|| divergence::cache_in(&a.out)),
        &ckld_opts,
        device,
        quiet,
    )?;
    // Epochs each MDN fit ran.
    let fit_epochs = [ckld.tasks[0].fit_epochs, ckld.tasks[1].fit_epochs];
    if let Some(warning) = ckld.convergence_warning("--mdn-epochs") {
        eprintln!("{warning}");
    }
    let checks = quality::scene_checks(&real, &generated);
    let sideways = checks.sideways_shares;
    // By the generated scenes, and the yardstick: by the real training scenes.
    let coverage = quality::target_coverage(&real, &[&generated, &real], COVERAGE_SCENES, a.seed)?;
    let ([hist_cover, window_cover], [hist_cover_real, window_cover_real]) =
        (coverage[0], coverage[1]);
    quality::draw_examples(&real, &generated, 4, &a.out.join("scenes.png"))?;
    let at5 = |r: &ErrorReport| r.rmse_m.last().copied().unwrap_or(f64::NAN);
    let per_repeat = |report: fn(&Repeat) -> &ErrorReport| -> Vec<f64> {
        repeats.iter().map(|r| at5(report(r))).collect()
    };
    let (tstr, tstr_sd) = mean_and_sd(&per_repeat(|r| &r.train_on_generated));
    let (gen_on_gen, _) = mean_and_sd(&per_repeat(|r| &r.train_and_test_on_generated));
    let (real_on_gen, _) = mean_and_sd(&per_repeat(|r| &r.train_on_real_test_on_generated));
    let (trtr, trtr_sd) = mean_and_sd(&per_repeat(|r| &r.train_on_real));
    // Where the gap lies: per-axis errors at the last step, averaged over the repeats.
    let axes = |report: fn(&Repeat) -> &ErrorReport| -> String {
        let mean = |f: &dyn Fn(&AxisErrors) -> f64| {
            repeats
                .iter()
                .map(|r| f(&report(r).final_per_axis))
                .sum::<f64>()
                / repeats.len() as f64
        };
        format!(
            "{:.3} / {:.3} / {:+.3}",
            mean(&|e| e.rmse_m[0]),
            mean(&|e| e.rmse_m[1]),
            mean(&|e| e.mean_m[1])
        )
    };
    let cv = at5(&grtp::baseline::evaluate(
        &real,
        grtp::scenes::Split::Test,
        &Default::default(),
    )?);
    let report = serde_json::json!({
        "generator": a.gen,
        "generator_covers": gen.card.covers,
        "task": real.manifest.name,
        "generated_scenes": n,
        "rmse_5s_train_on_generated_m": tstr,
        "rmse_5s_train_on_real_m": trtr,
        "tstr_over_real": tstr / trtr,
        "rmse_5s_train_on_generated_sd_m": tstr_sd,
        "rmse_5s_train_and_test_on_generated_m": gen_on_gen,
        "rmse_5s_train_on_real_test_on_generated_m": real_on_gen,
        "rmse_5s_constant_velocity_m": cv,
        "rmse_5s_train_on_real_sd_m": trtr_sd,
        "repeats": repeats.iter().map(|r| serde_json::json!({
            "seed": r.seed,
            "rmse_5s_train_on_generated_m": at5(&r.train_on_generated),
            "rmse_5s_train_and_test_on_generated_m": at5(&r.train_and_test_on_generated),
            "rmse_5s_train_on_real_m": at5(&r.train_on_real),
            "rmse_5s_train_on_real_test_on_generated_m": at5(&r.train_on_real_test_on_generated),
            "final_per_axis_train_on_generated": r.train_on_generated.final_per_axis,
            "final_per_axis_train_on_real": r.train_on_real.final_per_axis,
        })).collect::<Vec<_>>(),
        "train_on_generated": repeats[0].train_on_generated,
        "train_on_real": repeats[0].train_on_real,
        "ckld_real_to_generated": ckld.matrix[0][1],
        "ckld_generated_to_real": ckld.matrix[1][0],
        "ckld_standard_error": [ckld.standard_error[0][1], ckld.standard_error[1][0]],
        "mdn_fit_epochs": { "real": fit_epochs[0], "generated": fit_epochs[1], "most": a.mdn_epochs },
        "distributions": checks.distributions,
        "future_follows_history": {
            "real_test": checks.dependence[0],
            "generated": checks.dependence[1],
            "real_training": checks.dependence[2],
        },
        "sideways_share_real": sideways[0],
        "sideways_share_generated": sideways[1],
        "coverage_of_real_target_histories": hist_cover,
        "coverage_of_real_target_windows": window_cover,
        "coverage_of_real_target_histories_by_real_training": hist_cover_real,
        "coverage_of_real_target_windows_by_real_training": window_cover_real,
        "generator_memory_bytes": gen.card.memory_bytes,
    });
    std::fs::create_dir_all(&a.out)?;
    grtp::atomic::write_file(
        &a.out.join("quality.json"),
        &serde_json::to_vec_pretty(&report)?,
    )?;
    let spread = |sd: f64| {
        if a.repeats > 1 {
            format!(" ± {sd:.3} (sd of {} repeats)", a.repeats)
        } else {
            String::new()
        }
    };
    let mut md = format!(
        "# Generator quality: {} on {}\n\n| measure | value |\n|---|---:|\n\
         | RMSE at 5 s, predictor trained on generated (m) | {tstr:.3}{} |\n\
         | RMSE at 5 s, predictor trained on real (m) | {trtr:.3}{} |\n\
         | at 5 s, trained on generated: lateral RMSE / longitudinal RMSE / mean longitudinal error (m) | {} |\n\
         | at 5 s, trained on real: lateral RMSE / longitudinal RMSE / mean longitudinal error (m) | {} |\n\
         | ratio | {:.3} |\n\
         | RMSE at 5 s, constant-velocity baseline (m) | {cv:.3} |\n\
         | RMSE at 5 s, trained and tested on generated (m: how predictable generated scenes are) | {gen_on_gen:.3} |\n\
         | RMSE at 5 s, trained on real, tested on generated (m: whether generated futures follow from their histories as real ones do) | {real_on_gen:.3} |\n\
         | CKLD(real ‖ generated) | {:.2} ± {:.2} |\n\
         | CKLD(generated ‖ real) | {:.2} ± {:.2} |\n\
         | MDN fit epochs, real / generated (of at most {}; a fit that used them all had not converged, and its CKLD is not final) | {} / {} |\n\
         | targets moving sideways by more than half a lane, real / generated | {:.1} % / {:.1} % |\n\
         | real test target histories covered (k-NN coverage; density), by generated / by real training scenes | {:.1} % ; {:.2} / {:.1} % ; {:.2} |\n\
         | real test target windows covered (k-NN coverage; density), by generated / by real training scenes | {:.1} % ; {:.2} / {:.1} % ; {:.2} |\n\n\
         Longitudinal departure at 5 s from the constant-velocity continuation of the history's last second, against the history's change of speed (last second minus first):\n\n\
         | scenes | departure sd (m) | change of speed sd (m/s) | slope (m per m/s) | R² |\n|---|---:|---:|---:|---:|\n{}\n\
         | quantity | real p5 / p50 / p95 | generated p5 / p50 / p95 | W1 | real IQR | real training p5 / p50 / p95 | its W1 |\n|---|---|---|---:|---:|---|---:|\n",
        a.gen.display(),
        real.manifest.name,
        spread(tstr_sd),
        spread(trtr_sd),
        axes(|r| &r.train_on_generated),
        axes(|r| &r.train_on_real),
        tstr / trtr,
        ckld.matrix[0][1],
        ckld.standard_error[0][1],
        ckld.matrix[1][0],
        ckld.standard_error[1][0],
        a.mdn_epochs,
        fit_epochs[0],
        fit_epochs[1],
        100.0 * sideways[0],
        100.0 * sideways[1],
        100.0 * hist_cover.coverage,
        hist_cover.density,
        100.0 * hist_cover_real.coverage,
        hist_cover_real.density,
        100.0 * window_cover.coverage,
        window_cover.density,
        100.0 * window_cover_real.coverage,
        window_cover_real.density,
        ["real test", "generated", "real training"]
            .iter()
            .zip(&checks.dependence)
            .map(|(name, d)| format!(
                "| {name} | {:.2} | {:.2} | {:.2} | {:.3} |\n",
                d.departure_sd_m, d.speed_change_sd_m_per_s, d.slope_s, d.r2
            ))
            .collect::<String>(),
    );
    for c in &checks.distributions {
        md += &format!(
            "| {} | {:.2} / {:.2} / {:.2} | {:.2} / {:.2} / {:.2} | {:.3} | {:.3} | {:.2} / {:.2} / {:.2} | {:.3} |\n",
            c.quantity,
            c.real[0],
            c.real[2],
            c.real[4],
            c.generated[0],
            c.generated[2],
            c.generated[4],
            c.wasserstein,
            c.real_iqr,
            c.real_training[0],
            c.real_training[2],
            c.real_training[4],
            c.real_training_wasserstein
        );
    }
    grtp::atomic::write_file(&a.out.join("quality.md"), md.as_bytes())?;
    print!("{md}");
    Ok(())
}

/// Scenes of each side in `gan eval`'s nearest-neighbour coverage (a seeded sample).
const COVERAGE_SCENES: usize = 4000;

/// Test-split errors of one `gan eval` repeat.
struct Repeat {
    seed: u64,
    /// The predictor trained on generated scenes.
    train_on_generated: ErrorReport,
    /// The same predictor on generated test scenes.
    train_and_test_on_generated: ErrorReport,
    /// The predictor trained on real scenes.
    train_on_real: ErrorReport,
    /// The same predictor on generated test scenes.
    train_on_real_test_on_generated: ErrorReport,
}

/// Mean and sample standard deviation (0 for a single value).
fn mean_and_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (mean, var.sqrt())
}
