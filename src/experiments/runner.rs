//! `grtp lifelong`: runs every strategy through the chain, evaluating each stage's model
//! on every task. Each (strategy, stage) writes `result.json` last and atomically; a
//! re-run skips what is done and, because every stage is seeded, ends with the same
//! numbers as an uninterrupted run.

use super::config::ChainConfig;
use super::metrics::ChainMetrics;
use crate::divergence::{self, CkldReport};
use crate::metrics::ErrorReport;
use crate::predictor::checkpoint::load_model;
use crate::predictor::inference::errors;
use crate::predictor::model::TaskModel;
use crate::predictor::Precision;
use crate::samples::Samples;
use crate::scenes::Split;
use crate::store::{self, Task};
use crate::strategies::{self, run_stage, Stage, StageOutcome, Strategy};
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use tch::{nn::VarStore, Device};

const RESULT_FILE: &str = "result.json";

/// What one stage of one strategy produced.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StageResult {
    /// Stage (1-based): the task learned is the stage's task.
    pub stage: usize,
    /// Model and memory.
    pub outcome: StageOutcome,
    /// Test-split errors on every task of the chain, in chain order.
    pub errors: Vec<ErrorReport>,
    /// Wall time of the stage (training, memory update and evaluation; s).
    pub seconds: f64,
}

/// One strategy through the chain.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StrategyResult {
    /// Strategy name.
    pub name: String,
    /// Every stage.
    pub stages: Vec<StageResult>,
    /// `error_matrix_m[i][j]`: RMSE at the last horizon (5 s) on task j after stage i.
    pub error_matrix_m: Vec<Vec<f64>>,
    /// Continual-learning metrics of that matrix.
    pub metrics: ChainMetrics,
    /// Bytes kept besides the task model after the last stage.
    pub memory_bytes: u64,
    /// Sum of the stages' wall times (s).
    pub seconds: f64,
}

/// Everything a run reports (`results.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LifelongResults {
    /// grtp version.
    pub created_by: String,
    /// The config the run used.
    pub config: ChainConfig,
    /// Task names, in chain order.
    pub tasks: Vec<String>,
    /// Horizons (s) of the RMSE lists.
    pub horizons_s: Vec<f64>,
    /// Replay-buffer budget of ER, DER++ and MIR (bytes).
    pub memory_budget_bytes: u64,
    /// Test errors of the untrained (seeded) model per task: the forward-transfer base.
    pub untrained: Vec<ErrorReport>,
    /// Table I: CKLD between the tasks (None when disabled or one task).
    pub ckld: Option<CkldReport>,
    /// Every strategy, in config order.
    pub strategies: Vec<StrategyResult>,
    /// {strategy: {task: RMSE at 5 s after the last task}}.
    pub final_rmse: BTreeMap<String, BTreeMap<String, f64>>,
    /// Parameter bytes of the task model.
    pub model_bytes: u64,
}

/// Runs (or resumes) the chain of `config` in `out`.
pub fn run(
    config: &ChainConfig,
    out: &Path,
    device: Device,
    quiet: bool,
) -> Result<LifelongResults> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    check_same_config(config, out)?;
    let tasks = load_tasks(config, out, quiet)?;
    let names: Vec<String> = tasks.iter().map(|t| t.manifest.name.clone()).collect();
    let train = config.train_options()?;
    let grtp = config.grtp()?;

    let ckld = if config.divergence.enabled && tasks.len() >= 2 {
        Some(ckld_table(
            config,
            &tasks,
            &out.join("ckld"),
            device,
            quiet,
        )?)
    } else {
        None
    };
    let memory_budget = match config.baselines.memory_bytes {
        Some(b) => b,
        None => strategies::generator_memory_bytes(&grtp, &tasks[0])?,
    };
    let tests: Vec<Samples> = tasks
        .iter()
        .map(|t| Samples::from_tasks(&[t], Split::Test, train.model.normalisation))
        .collect::<Result<_>>()?;
    for (t, s) in tasks.iter().zip(&tests) {
        if s.is_empty() {
            bail!("task {} has no test scenes to evaluate on", t.manifest.name);
        }
    }
    let (untrained, model_bytes) = {
        tch::manual_seed(train.seed as i64);
        let vs = VarStore::new(device);
        let model = TaskModel::new(&vs.root(), train.model);
        let e = evaluate_all(&model, &tasks, &tests, device)?;
        let bytes = crate::generative::store::weight_bytes(&vs);
        (e, bytes)
    };

    let total = (config.strategies.len() * tasks.len()) as u64;
    let bar = crate::progress::bar(
        total,
        "lifelong [{bar:30}] {pos}/{len} stages {msg} ({elapsed})",
        quiet,
    );
    let mut results = Vec::new();
    for &strategy in &config.strategies {
        let root = out.join("strategies").join(strategy.dir_name());
        let mut stages = Vec::new();
        for (index, name) in names.iter().enumerate() {
            bar.set_message(format!("{} on {name}", strategy.name()));
            let stage = Stage {
                tasks: &tasks,
                index,
                root: root.clone(),
                gan_root: out.join("gan"),
                train: &train,
                settings: &config.baselines,
                grtp: &grtp,
                memory_budget,
                device,
                quiet,
            };
            let done = stage.dir().join(RESULT_FILE);
            let result = match read_result(&done)? {
                Some(r) => r,
                None => {
                    let started = std::time::Instant::now();
                    let outcome =
                        bar.suspend(|| run_stage(strategy, &stage))
                            .with_context(|| {
                                format!(
                                    "{} stage {} ({})",
                                    strategy.name(),
                                    index + 1,
                                    names[index]
                                )
                            })?;
                    let (_vs, model, _) = load_model(&outcome.model, device, Precision::F32)?;
                    let errors = evaluate_all(&model, &tasks, &tests, device)?;
                    let r = StageResult {
                        stage: index + 1,
                        outcome,
                        errors,
                        seconds: started.elapsed().as_secs_f64(),
                    };
                    std::fs::create_dir_all(stage.dir())
                        .with_context(|| format!("cannot create {}", stage.dir().display()))?;
                    crate::atomic::write_file(&done, &serde_json::to_vec_pretty(&r)?)?;
                    r
                }
            };
            stages.push(result);
            bar.inc(1);
        }
        results.push(stages);
    }
    bar.finish_and_clear();

    let last = |r: &ErrorReport| r.rmse_m.last().copied().unwrap_or(f64::NAN);
    let matrix = |stages: &[StageResult]| -> Vec<Vec<f64>> {
        stages
            .iter()
            .map(|s| s.errors.iter().map(last).collect())
            .collect()
    };
    let jt = config
        .strategies
        .iter()
        .position(|&s| s == Strategy::Jt)
        .map(|i| matrix(&results[i]));
    let base: Vec<f64> = untrained.iter().map(last).collect();
    let strategies: Vec<StrategyResult> = config
        .strategies
        .iter()
        .zip(results)
        .map(|(s, stages)| {
            let e = matrix(&stages);
            StrategyResult {
                name: s.name().to_string(),
                metrics: ChainMetrics::of(&e, &base, jt.as_deref()),
                error_matrix_m: e,
                memory_bytes: stages.last().map_or(0, |l| l.outcome.memory_bytes),
                seconds: stages.iter().map(|l| l.seconds).sum(),
                stages,
            }
        })
        .collect();
    let final_rmse = strategies
        .iter()
        .map(|s| {
            let row = s.error_matrix_m.last().cloned().unwrap_or_default();
            (s.name.clone(), names.iter().cloned().zip(row).collect())
        })
        .collect();
    Ok(LifelongResults {
        created_by: format!("grtp {}", env!("CARGO_PKG_VERSION")),
        config: config.clone(),
        horizons_s: untrained[0].horizons_s.clone(),
        tasks: names,
        memory_budget_bytes: memory_budget,
        untrained,
        ckld,
        strategies,
        final_rmse,
        model_bytes,
    })
}

fn evaluate_all(
    model: &TaskModel,
    tasks: &[Task],
    tests: &[Samples],
    device: Device,
) -> Result<Vec<ErrorReport>> {
    tasks
        .iter()
        .zip(tests)
        .map(|(t, s)| Ok(errors(model, s, device, 1024)?.report(t.manifest.scene_params.rate_hz)))
        .collect()
}

fn read_result(path: &Path) -> Result<Option<StageResult>> {
    if !path.exists() {
        return Ok(None);
    }
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_slice(&bytes).map(Some).with_context(|| {
        format!(
            "{}: damaged stage result (delete it to redo the stage)",
            path.display()
        )
    })
}

/// Refuses to mix runs: `out` either is new or holds a run of the same config.
fn check_same_config(config: &ChainConfig, out: &Path) -> Result<()> {
    let path = out.join("config.json");
    let current = serde_json::to_value(config)?;
    if path.exists() {
        let bytes =
            std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?;
        let earlier: serde_json::Value = serde_json::from_slice(&bytes)
            .with_context(|| format!("{}: damaged run config", path.display()))?;
        if earlier != current {
            bail!(
                "{} holds a run of another config (see its config.json); choose another --out or delete it",
                out.display()
            );
        }
        return Ok(());
    }
    crate::atomic::write_file(&path, &serde_json::to_vec_pretty(&current)?)
}

/// The chain's tasks: stores as given, raw files ingested into `out/tasks/<name>`.
fn load_tasks(config: &ChainConfig, out: &Path, quiet: bool) -> Result<Vec<Task>> {
    config
        .tasks
        .iter()
        .map(|spec| {
            let dir = spec.dir(out);
            if spec.store.is_none() && !dir.join(store::MANIFEST_FILE).exists() {
                let (reader, params) = spec.reader()?;
                let (mut manifest, scenes) =
                    crate::ingest::ingest(&spec.files, &reader, &params, &spec.name, quiet)
                        .with_context(|| format!("task '{}'", spec.name))?;
                store::write_task(&dir, &mut manifest, &scenes, true)?;
            }
            let mut task =
                store::read_task(&dir).with_context(|| format!("task '{}'", spec.name))?;
            // Reports use the chain's names.
            task.manifest.name = spec.name.clone();
            Ok(task)
        })
        .collect()
}

fn ckld_table(
    config: &ChainConfig,
    tasks: &[Task],
    dir: &Path,
    device: Device,
    quiet: bool,
) -> Result<CkldReport> {
    let json = dir.join("ckld.json");
    if let Ok(bytes) = std::fs::read(&json) {
        if let Ok(report) = serde_json::from_slice::<CkldReport>(&bytes) {
            return Ok(report);
        }
    }
    let refs: Vec<&Task> = tasks.iter().collect();
    let report = divergence::divergence(
        &refs,
        &divergence::cache_in(dir),
        &config.divergence_options()?,
        device,
        quiet,
    )?;
    if let Some(warning) = report.convergence_warning("[divergence] mdn_epochs") {
        eprintln!("{warning}");
    }
    divergence::write_report(&report, dir)?;
    Ok(report)
}
