//! `grtp gan eval`: how well a generator stands in for the real scenes of a task.

use super::{load_sampling_generator, NoiseArgs};
use crate::DeviceArgs;
use anyhow::{ensure, Result};
use clap::Args;
use grtp::divergence::mdn::FitOptions;
use grtp::divergence::{self, DivergenceOptions};
use grtp::generative::quality;
use grtp::generative::sample::{sample_task, scenes_for_training, SampleConditions};
use grtp::generative::selection::scoring_predictor;
use grtp::metrics::{AxisErrors, ErrorReport};
use grtp::predictor::training;
use grtp::predictor::{self, checkpoint, inference, Precision};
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
    /// Also fit MDNs on the two halves of the real task and report the CKLD between
    /// them: about what a perfect generator would score, the floor to judge
    /// CKLD(real ‖ generated) against (see `grtp divergence --floor`).
    #[arg(long)]
    floor: bool,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[command(flatten)]
    noise: NoiseArgs,
    #[command(flatten)]
    device: DeviceArgs,
}

pub(super) fn run_eval(a: GanEvalArgs, quiet: bool) -> Result<()> {
    let device = predictor::device(a.device.device, a.device.threads)?;
    let gen = load_sampling_generator(&a.gen, &a.noise, device)?;
    let real = store::read_task(&a.task)?;
    let n =
        a.n.unwrap_or(scenes_for_training(real.manifest.counts.train as usize));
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
    let cache = a
        .mdn_cache
        .clone()
        .unwrap_or_else(|| divergence::cache_in(&a.out));
    let mut ckld = divergence::divergence(&[&real, &generated], &cache, &ckld_opts, device, quiet)?;
    if a.floor {
        ckld.add_floors(&[&real], &cache, device, quiet)?;
    }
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
        Default::default(),
        &Default::default(),
    )?);
    let report = serde_json::json!({
        "generator": a.gen,
        "generator_covers": gen.card.covers,
        "task": real.manifest.name,
        "generated_scenes": n,
        "noise_scale": a.noise.noise_scale,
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
        "ckld_floor": ckld.floor.first(),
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
         | noise scale (1: as trained) | {} |\n\
         | RMSE at 5 s, predictor trained on generated (m) | {tstr:.3}{} |\n\
         | RMSE at 5 s, predictor trained on real (m) | {trtr:.3}{} |\n\
         | at 5 s, trained on generated: lateral RMSE / longitudinal RMSE / mean longitudinal error (m) | {} |\n\
         | at 5 s, trained on real: lateral RMSE / longitudinal RMSE / mean longitudinal error (m) | {} |\n\
         | ratio | {:.3} |\n\
         | RMSE at 5 s, constant-velocity baseline (m) | {cv:.3} |\n\
         | RMSE at 5 s, trained and tested on generated (m: how predictable generated scenes are) | {gen_on_gen:.3} |\n\
         | RMSE at 5 s, trained on real, tested on generated (m: whether generated futures follow from their histories as real ones do) | {real_on_gen:.3} |\n\
         | CKLD(real ‖ generated) | {:.2} ± {:.2} |\n\
         | CKLD(generated ‖ real) | {:.2} ± {:.2} |\n{}\
         | MDN fit epochs, real / generated (of at most {}; a fit that used them all had not converged, and its CKLD is not final) | {} / {} |\n\
         | targets moving sideways by more than half a lane, real / generated | {:.1} % / {:.1} % |\n\
         | real test target histories covered (k-NN coverage; density), by generated / by real training scenes | {:.1} % ; {:.2} / {:.1} % ; {:.2} |\n\
         | real test target windows covered (k-NN coverage; density), by generated / by real training scenes | {:.1} % ; {:.2} / {:.1} % ; {:.2} |\n\n\
         Longitudinal departure at 5 s from the constant-velocity continuation of the history's last second, against the history's change of speed (last second minus first):\n\n\
         | scenes | departure sd (m) | change of speed sd (m/s) | slope (m per m/s) | R² |\n|---|---:|---:|---:|---:|\n{}\n\
         | quantity | real p5 / p50 / p95 | generated p5 / p50 / p95 | W1 | real IQR | real training p5 / p50 / p95 | its W1 |\n|---|---|---|---:|---:|---|---:|\n",
        a.gen.display(),
        real.manifest.name,
        a.noise.noise_scale,
        spread(tstr_sd),
        spread(trtr_sd),
        axes(|r| &r.train_on_generated),
        axes(|r| &r.train_on_real),
        tstr / trtr,
        ckld.matrix[0][1],
        ckld.standard_error[0][1],
        ckld.matrix[1][0],
        ckld.standard_error[1][0],
        ckld.floor.first().map_or(String::new(), |f| format!(
            "| floor: CKLD between halves of the real task, half 1 ‖ half 2 / half 2 ‖ half 1 \
             (what a perfect generator would score; {} / {} training scenes, {} / {} fit epochs) \
             | {:.2} / {:.2} |\n",
            f.train_conditions[0],
            f.train_conditions[1],
            f.fit_epochs[0],
            f.fit_epochs[1],
            f.ckld[0],
            f.ckld[1]
        )),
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
