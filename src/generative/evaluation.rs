//! `grtp gan eval`'s protocol: how well a generator stands in for the real scenes of
//! a task. Predictors trained on generated and on real scenes are tested on the real
//! test split (TSTR against train-on-real), CKLD(real ‖ generated) is estimated, and
//! the generated scenes' distributions, lane changes, kinematic dependence and
//! coverage are checked against the real ones. [`evaluate`] writes the generated
//! tasks, predictors and `scenes.png` under its output folder and returns the typed
//! [`QualityReport`] (`quality.json`; [`QualityReport::markdown`] is `quality.md`).

use super::quality::{self, Comparison, Coverage, Dependence};
use super::sample::{sample_task, scenes_for_training, DrawnSplits, SampleConditions};
use super::selection::scoring_predictor;
use super::store::LoadedGenerator;
use crate::divergence::{self, DivergenceOptions, FloorEntry};
use crate::metrics::{AxisErrors, ErrorReport};
use crate::predictor::checkpoint;
use crate::predictor::{inference, training, Precision};
use crate::scenes::Split;
use crate::settings;
use crate::store::TaskRef;
use crate::store::{self, Task};
use anyhow::Result;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use tch::Device;

/// How a generator is evaluated.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalSettings {
    /// Generated scenes (None: as many as give the real training count after the
    /// 7:1:2 split).
    pub scenes: Option<usize>,
    /// Most epochs of both predictors.
    pub epochs: usize,
    /// Their early-stopping patience.
    pub patience: usize,
    /// Training scenes per predictor (0: all).
    pub max_train_scenes: usize,
    /// Independent repeats of the RMSE comparison (repeat r: its own scenes, seed + r).
    pub repeats: usize,
    /// Also fit the real task's halves: the CKLD floor.
    pub floor: bool,
    /// Seed of the first repeat.
    pub seed: u64,
    /// The CKLD settings.
    pub ckld: DivergenceOptions,
    /// Folder of cached MDN fits.
    pub mdn_cache: PathBuf,
}

/// The errors at 5 s of one repeat.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RepeatReport {
    /// Seed of its scenes and predictors.
    pub seed: u64,
    /// Trained on generated, tested on real (TSTR).
    pub rmse_5s_train_on_generated_m: f64,
    /// Trained and tested on generated: how predictable generated scenes are.
    pub rmse_5s_train_and_test_on_generated_m: f64,
    /// Trained and tested on real.
    pub rmse_5s_train_on_real_m: f64,
    /// Trained on real, tested on generated: whether generated futures follow their
    /// histories as real ones do.
    pub rmse_5s_train_on_real_test_on_generated_m: f64,
    /// Per-axis errors at the last step, trained on generated.
    pub final_per_axis_train_on_generated: AxisErrors,
    /// Per-axis errors at the last step, trained on real.
    pub final_per_axis_train_on_real: AxisErrors,
}

/// Epochs each MDN fit of the CKLD ran.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FitEpochs {
    /// The real task's fit.
    pub real: usize,
    /// The generated scenes' fit.
    pub generated: usize,
    /// The most either could run (a fit that ran them all had not converged).
    pub most: usize,
}

/// [`Dependence`] of the future on the history, in three sets of scenes.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct FutureFollowsHistory {
    /// Real test scenes.
    pub real_test: Dependence,
    /// Generated training scenes.
    pub generated: Dependence,
    /// Real training scenes.
    pub real_training: Dependence,
}

/// Everything `grtp gan eval` measures (means and sample standard deviations over
/// the repeats; the first repeat's scenes for CKLD and the checks).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct QualityReport {
    /// The generator's folder.
    pub generator: PathBuf,
    /// The tasks it covers.
    pub generator_covers: Vec<TaskRef>,
    /// The real task.
    pub task: String,
    /// Generated scenes per repeat.
    pub generated_scenes: usize,
    /// Factor on the generator's prior noise (1: as trained).
    pub noise_scale: f64,
    /// TSTR at 5 s (m).
    pub rmse_5s_train_on_generated_m: f64,
    /// Train-on-real at 5 s (m).
    pub rmse_5s_train_on_real_m: f64,
    /// TSTR over train-on-real.
    pub tstr_over_real: f64,
    /// Standard deviation of TSTR over the repeats.
    pub rmse_5s_train_on_generated_sd_m: f64,
    /// Trained and tested on generated (m).
    pub rmse_5s_train_and_test_on_generated_m: f64,
    /// Trained on real, tested on generated (m).
    pub rmse_5s_train_on_real_test_on_generated_m: f64,
    /// The Kalman constant-velocity baseline on the real test split (m).
    pub rmse_5s_constant_velocity_m: f64,
    /// Standard deviation of train-on-real over the repeats.
    pub rmse_5s_train_on_real_sd_m: f64,
    /// Every repeat.
    pub repeats: Vec<RepeatReport>,
    /// The first repeat's errors, trained on generated.
    pub train_on_generated: ErrorReport,
    /// The first repeat's errors, trained on real.
    pub train_on_real: ErrorReport,
    /// CKLD(real ‖ generated).
    pub ckld_real_to_generated: f64,
    /// CKLD(generated ‖ real).
    pub ckld_generated_to_real: f64,
    /// Their Monte-Carlo standard errors.
    pub ckld_standard_error: [f64; 2],
    /// CKLD between the real task's halves (with `floor`).
    pub ckld_floor: Option<FloorEntry>,
    /// Epochs of the MDN fits.
    pub mdn_fit_epochs: FitEpochs,
    /// Distribution checks.
    pub distributions: Vec<Comparison>,
    /// Kinematic dependence of futures on histories.
    pub future_follows_history: FutureFollowsHistory,
    /// Targets moving sideways by more than half a lane, real test scenes.
    pub sideways_share_real: f64,
    /// The same, generated scenes.
    pub sideways_share_generated: f64,
    /// Real test target histories covered by generated ones.
    pub coverage_of_real_target_histories: Coverage,
    /// Real test target windows covered by generated ones.
    pub coverage_of_real_target_windows: Coverage,
    /// Real test target histories covered by the real training scenes (the yardstick).
    pub coverage_of_real_target_histories_by_real_training: Coverage,
    /// Real test target windows covered by the real training scenes.
    pub coverage_of_real_target_windows_by_real_training: Coverage,
    /// Bytes of the generator's weights and condition bank.
    pub generator_memory_bytes: u64,
}

/// Scenes of each side in the nearest-neighbour coverage (a seeded sample).
const COVERAGE_SCENES: usize = 4000;

/// Test-split errors of one repeat.
struct Repeat {
    seed: u64,
    train_on_generated: ErrorReport,
    train_and_test_on_generated: ErrorReport,
    train_on_real: ErrorReport,
    train_on_real_test_on_generated: ErrorReport,
}

/// Mean and sample standard deviation (0 for a single value).
fn mean_and_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (mean, var.sqrt())
}

/// Evaluates the generator `gen` (loaded from `gen_dir`) as a memory of `real`,
/// writing its scenes, predictors and `scenes.png` under `out`.
pub fn evaluate(
    gen: &LoadedGenerator,
    gen_dir: &Path,
    real: &Task,
    out: &Path,
    s: &EvalSettings,
    device: Device,
    quiet: bool,
) -> Result<QualityReport> {
    settings::at_least("repeats", s.repeats, 1)?;
    s.ckld.check()?;
    let n = s
        .scenes
        .unwrap_or(scenes_for_training(real.manifest.counts.train as usize));
    let mut repeats = Vec::new();
    let mut first_generated = None;
    for r in 0..s.repeats {
        let seed = s.seed + r as u64;
        let dir = if r == 0 {
            out.to_path_buf()
        } else {
            out.join(format!("repeat-{}", r + 1))
        };
        let (mut manifest, scenes) = sample_task(
            gen,
            SampleConditions::Task(real),
            n,
            DrawnSplits::All,
            &format!("{}-generated", real.manifest.name),
            seed,
            device,
        )?;
        let generated_dir = dir.join("generated");
        store::write_task(&generated_dir, &mut manifest, &scenes, true)?;
        let generated = store::read_task(&generated_dir)?;
        let train_opts = scoring_predictor(s.epochs, s.patience, s.max_train_scenes, seed);
        let trained_on = |label: &str, task: &Task| -> Result<_> {
            let model_dir = dir.join(format!("model-trained-on-{label}"));
            if !quiet {
                eprintln!(
                    "repeat {}/{}: training the predictor on {label} scenes",
                    r + 1,
                    s.repeats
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
        let on_real = trained_on("real", real)?;
        repeats.push(Repeat {
            seed,
            train_on_generated: inference::evaluate(&on_generated, real, Split::Test, device)?,
            train_and_test_on_generated: inference::evaluate(
                &on_generated,
                &generated,
                Split::Test,
                device,
            )?,
            train_on_real: inference::evaluate(&on_real, real, Split::Test, device)?,
            train_on_real_test_on_generated: inference::evaluate(
                &on_real,
                &generated,
                Split::Test,
                device,
            )?,
        });
        first_generated.get_or_insert(generated);
    }
    let generated = first_generated.expect("at least one repeat");
    let mut ckld =
        divergence::divergence(&[real, &generated], &s.mdn_cache, &s.ckld, device, quiet)?;
    if s.floor {
        ckld.add_floors(&[real], &s.mdn_cache, device, quiet)?;
    }
    if let Some(warning) = ckld.convergence_warning("--mdn-epochs") {
        eprintln!("{warning}");
    }
    let checks = quality::scene_checks(real, &generated);
    // By the generated scenes, and the yardstick: by the real training scenes.
    let coverage = quality::target_coverage(real, &[&generated, real], COVERAGE_SCENES, s.seed)?;
    quality::draw_examples(real, &generated, 4, &out.join("scenes.png"))?;
    let per_repeat = |report: fn(&Repeat) -> &ErrorReport| -> Vec<f64> {
        repeats.iter().map(|r| report(r).last_rmse_m()).collect()
    };
    let (tstr, tstr_sd) = mean_and_sd(&per_repeat(|r| &r.train_on_generated));
    let (gen_on_gen, _) = mean_and_sd(&per_repeat(|r| &r.train_and_test_on_generated));
    let (real_on_gen, _) = mean_and_sd(&per_repeat(|r| &r.train_on_real_test_on_generated));
    let (trtr, trtr_sd) = mean_and_sd(&per_repeat(|r| &r.train_on_real));
    let cv = crate::baseline::evaluate(real, Split::Test, Default::default(), &Default::default())?
        .last_rmse_m();
    Ok(QualityReport {
        generator: gen_dir.to_path_buf(),
        generator_covers: gen.card.covers.clone(),
        task: real.manifest.name.clone(),
        generated_scenes: n,
        noise_scale: gen.generator.noise_scale(),
        rmse_5s_train_on_generated_m: tstr,
        rmse_5s_train_on_real_m: trtr,
        tstr_over_real: tstr / trtr,
        rmse_5s_train_on_generated_sd_m: tstr_sd,
        rmse_5s_train_and_test_on_generated_m: gen_on_gen,
        rmse_5s_train_on_real_test_on_generated_m: real_on_gen,
        rmse_5s_constant_velocity_m: cv,
        rmse_5s_train_on_real_sd_m: trtr_sd,
        repeats: repeats
            .iter()
            .map(|r| RepeatReport {
                seed: r.seed,
                rmse_5s_train_on_generated_m: r.train_on_generated.last_rmse_m(),
                rmse_5s_train_and_test_on_generated_m: r.train_and_test_on_generated.last_rmse_m(),
                rmse_5s_train_on_real_m: r.train_on_real.last_rmse_m(),
                rmse_5s_train_on_real_test_on_generated_m: r
                    .train_on_real_test_on_generated
                    .last_rmse_m(),
                final_per_axis_train_on_generated: r.train_on_generated.final_per_axis,
                final_per_axis_train_on_real: r.train_on_real.final_per_axis,
            })
            .collect(),
        train_on_generated: repeats[0].train_on_generated.clone(),
        train_on_real: repeats[0].train_on_real.clone(),
        ckld_real_to_generated: ckld.matrix[0][1],
        ckld_generated_to_real: ckld.matrix[1][0],
        ckld_standard_error: [ckld.standard_error[0][1], ckld.standard_error[1][0]],
        ckld_floor: ckld.floor.first().cloned(),
        mdn_fit_epochs: FitEpochs {
            real: ckld.tasks[0].fit_epochs,
            generated: ckld.tasks[1].fit_epochs,
            most: s.ckld.fit.epochs,
        },
        distributions: checks.distributions,
        future_follows_history: FutureFollowsHistory {
            real_test: checks.dependence[0],
            generated: checks.dependence[1],
            real_training: checks.dependence[2],
        },
        sideways_share_real: checks.sideways_shares[0],
        sideways_share_generated: checks.sideways_shares[1],
        coverage_of_real_target_histories: coverage[0][0],
        coverage_of_real_target_windows: coverage[0][1],
        coverage_of_real_target_histories_by_real_training: coverage[1][0],
        coverage_of_real_target_windows_by_real_training: coverage[1][1],
        generator_memory_bytes: gen.card.memory_bytes,
    })
}

impl QualityReport {
    /// `quality.md`: the measures as a table, the dependence lines and the
    /// distribution checks.
    pub fn markdown(&self) -> String {
        // Where the gap lies: per-axis errors at the last step, averaged over the repeats.
        let axes = |of: fn(&RepeatReport) -> &AxisErrors| -> String {
            let mean = |f: &dyn Fn(&AxisErrors) -> f64| {
                self.repeats.iter().map(|r| f(of(r))).sum::<f64>() / self.repeats.len() as f64
            };
            format!(
                "{:.3} / {:.3} / {:+.3}",
                mean(&|e| e.rmse_m[0]),
                mean(&|e| e.rmse_m[1]),
                mean(&|e| e.mean_m[1])
            )
        };
        let spread = |sd: f64| {
            if self.repeats.len() > 1 {
                format!(" ± {sd:.3} (sd of {} repeats)", self.repeats.len())
            } else {
                String::new()
            }
        };
        let mut md = format!(
            "# Generator quality: {} on {}\n\n| measure | value |\n|---|---:|\n\
             | noise scale (1: as trained) | {} |\n\
             | RMSE at 5 s, predictor trained on generated (m) | {:.3}{} |\n\
             | RMSE at 5 s, predictor trained on real (m) | {:.3}{} |\n\
             | at 5 s, trained on generated: lateral RMSE / longitudinal RMSE / mean longitudinal error (m) | {} |\n\
             | at 5 s, trained on real: lateral RMSE / longitudinal RMSE / mean longitudinal error (m) | {} |\n\
             | ratio | {:.3} |\n\
             | RMSE at 5 s, constant-velocity baseline (m) | {:.3} |\n\
             | RMSE at 5 s, trained and tested on generated (m: how predictable generated scenes are) | {:.3} |\n\
             | RMSE at 5 s, trained on real, tested on generated (m: whether generated futures follow from their histories as real ones do) | {:.3} |\n\
             | CKLD(real ‖ generated) | {:.2} ± {:.2} |\n\
             | CKLD(generated ‖ real) | {:.2} ± {:.2} |\n{}\
             | MDN fit epochs, real / generated (of at most {}; a fit that used them all had not converged, and its CKLD is not final) | {} / {} |\n\
             | targets moving sideways by more than half a lane, real / generated | {:.1} % / {:.1} % |\n\
             | real test target histories covered (k-NN coverage; density), by generated / by real training scenes | {:.1} % ; {:.2} / {:.1} % ; {:.2} |\n\
             | real test target windows covered (k-NN coverage; density), by generated / by real training scenes | {:.1} % ; {:.2} / {:.1} % ; {:.2} |\n\n\
             Longitudinal departure at 5 s from the constant-velocity continuation of the history's last second, against the history's change of speed (last second minus first):\n\n\
             | scenes | departure sd (m) | change of speed sd (m/s) | slope (m per m/s) | R² |\n|---|---:|---:|---:|---:|\n{}\n\
             | quantity | real p5 / p50 / p95 | generated p5 / p50 / p95 | W1 | real IQR | real training p5 / p50 / p95 | its W1 |\n|---|---|---|---:|---:|---|---:|\n",
            self.generator.display(),
            self.task,
            self.noise_scale,
            self.rmse_5s_train_on_generated_m,
            spread(self.rmse_5s_train_on_generated_sd_m),
            self.rmse_5s_train_on_real_m,
            spread(self.rmse_5s_train_on_real_sd_m),
            axes(|r| &r.final_per_axis_train_on_generated),
            axes(|r| &r.final_per_axis_train_on_real),
            self.tstr_over_real,
            self.rmse_5s_constant_velocity_m,
            self.rmse_5s_train_and_test_on_generated_m,
            self.rmse_5s_train_on_real_test_on_generated_m,
            self.ckld_real_to_generated,
            self.ckld_standard_error[0],
            self.ckld_generated_to_real,
            self.ckld_standard_error[1],
            self.ckld_floor.as_ref().map_or(String::new(), |f| format!(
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
            self.mdn_fit_epochs.most,
            self.mdn_fit_epochs.real,
            self.mdn_fit_epochs.generated,
            100.0 * self.sideways_share_real,
            100.0 * self.sideways_share_generated,
            100.0 * self.coverage_of_real_target_histories.coverage,
            self.coverage_of_real_target_histories.density,
            100.0 * self.coverage_of_real_target_histories_by_real_training.coverage,
            self.coverage_of_real_target_histories_by_real_training.density,
            100.0 * self.coverage_of_real_target_windows.coverage,
            self.coverage_of_real_target_windows.density,
            100.0 * self.coverage_of_real_target_windows_by_real_training.coverage,
            self.coverage_of_real_target_windows_by_real_training.density,
            ["real test", "generated", "real training"]
                .iter()
                .zip([
                    &self.future_follows_history.real_test,
                    &self.future_follows_history.generated,
                    &self.future_follows_history.real_training,
                ])
                .map(|(name, d)| format!(
                    "| {name} | {:.2} | {:.2} | {:.2} | {:.3} |\n",
                    d.departure_sd_m, d.speed_change_sd_m_per_s, d.slope_s, d.r2
                ))
                .collect::<String>(),
        );
        for c in &self.distributions {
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
        md
    }
}
