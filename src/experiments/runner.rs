//! `grtp lifelong`: runs every strategy through the chain, evaluating each stage's model
//! on every task. Each (strategy, stage) writes `result.json` last and atomically; a
//! re-run skips what is done and, because every stage is seeded, ends with the same
//! numbers as an uninterrupted run.

use super::config::ChainConfig;
use super::metrics::ChainMetrics;
use super::parallel::{self, Children, Group, SetOnDrop, Workers};
use super::summary::{MatrixOf, Summary};
use crate::baseline::{self, CvParams, CvVariant};
use crate::divergence::{self, CkldReport};
use crate::generative::options::CheckedGan;
use crate::metrics::ErrorReport;
use crate::predictor::checkpoint::load_model;
use crate::predictor::inference::errors;
use crate::predictor::model::TaskModel;
use crate::predictor::settings::TrainOptions;
use crate::predictor::Precision;
use crate::samples::Samples;
use crate::scenes::Split;
use crate::store::{self, Task};
use crate::strategies::{self, run_stage, Stage, StageOutcome, Strategy};
use anyhow::{bail, ensure, Context, Result};
use serde::{Deserialize, Serialize};
use std::cell::RefCell;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use tch::{nn::VarStore, Device};

const RESULT_FILE: &str = "result.json";

/// The first task's plainly trained model, shared by the strategies that begin with it.
const FIRST_MODEL_DIR: &str = "first-task-model";

/// The shared first model's test errors on every task.
const FIRST_MODEL_ERRORS: &str = "first-task-model.errors.json";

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
    /// Test errors of the constant-velocity baseline (Kalman) per task: the reference
    /// a task model must beat.
    pub cv: Vec<ErrorReport>,
    /// Table I: CKLD between the tasks (None when disabled or one task).
    pub ckld: Option<CkldReport>,
    /// Every strategy, in config order.
    pub strategies: Vec<StrategyResult>,
    /// {strategy: {task: RMSE at 5 s after the last task}}.
    pub final_rmse: BTreeMap<String, BTreeMap<String, f64>>,
    /// Parameter bytes of the task model.
    pub model_bytes: u64,
    /// The headline: closest strategy to JT, GRTP's worst task, FT's forgetting, JT
    /// against CV (the report's opening sentences).
    pub summary: Summary,
}

/// Which part of a chain one `grtp lifelong` command runs. A chain can be split
/// across jobs (a cluster array, say): each job runs some strategies against the same
/// run directory, and a last one merges their stage results into the report.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Scope {
    /// Every strategy of the config, then the report.
    All,
    /// These strategies' stages only (no CKLD table, no report).
    Only(Vec<Strategy>),
    /// The same as one job of a run that another process leads (and has cleaned): the
    /// jobs of [`run`] with several.
    Job(Vec<Strategy>),
    /// No training: the CKLD table (computed when missing) and the report from the
    /// stage results every strategy's jobs left; refused while any is missing.
    ReportOnly,
}

impl Scope {
    /// Checks that an `Only` list names strategies of `config`, each once.
    pub fn check(&self, config: &ChainConfig) -> Result<()> {
        if let Scope::Only(list) | Scope::Job(list) = self {
            ensure!(!list.is_empty(), "--only names no strategy");
            for (i, s) in list.iter().enumerate() {
                ensure!(
                    config.strategies.contains(s),
                    "--only {}: not one of the chain config's strategies ({})",
                    s.name(),
                    config
                        .strategies
                        .iter()
                        .map(|s| s.name())
                        .collect::<Vec<_>>()
                        .join(", ")
                );
                ensure!(!list[..i].contains(s), "--only names {} twice", s.name());
            }
        }
        Ok(())
    }
}

/// What every strategy's stages share: the run directory, the device, the tasks, the
/// settings and the test sets.
struct Chain {
    out: PathBuf,
    device: Device,
    tasks: Vec<Task>,
    names: Vec<String>,
    train: TrainOptions,
    grtp: CheckedGan,
    memory_budget: u64,
    tests: Vec<Samples>,
}

impl Chain {
    fn load(config: &ChainConfig, out: &Path, device: Device, quiet: bool) -> Result<Chain> {
        let tasks = load_tasks(config, out, quiet)?;
        let names: Vec<String> = tasks.iter().map(|t| t.manifest.name.clone()).collect();
        let train = config.train_options()?;
        let grtp = config.grtp()?;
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
        Ok(Chain {
            out: out.to_path_buf(),
            device,
            tasks,
            names,
            train,
            grtp,
            memory_budget,
            tests,
        })
    }

    fn stage<'a>(
        &'a self,
        config: &'a ChainConfig,
        strategy: Strategy,
        index: usize,
        quiet: bool,
    ) -> Stage<'a> {
        let out = &self.out;
        Stage {
            tasks: &self.tasks,
            index,
            root: out.join("strategies").join(strategy.dir_name()),
            gan_root: out.join("gan"),
            first_model_dir: out.join(FIRST_MODEL_DIR),
            train: &self.train,
            settings: &config.baselines,
            grtp: &self.grtp,
            memory_budget: self.memory_budget,
            device: self.device,
            quiet,
        }
    }

    /// Runs `strategy`'s stages that have no result yet, calling `before` ahead of
    /// each (an error there stops the strategy).
    fn run_strategy(
        &self,
        config: &ChainConfig,
        strategy: Strategy,
        bar: &indicatif::ProgressBar,
        quiet: bool,
        before: &dyn Fn() -> Result<()>,
    ) -> Result<()> {
        for (index, name) in self.names.iter().enumerate() {
            bar.set_message(format!("{} on {name}", strategy.name()));
            let stage = self.stage(config, strategy, index, quiet);
            let done = stage.dir().join(RESULT_FILE);
            // A damaged result is refused here, naming the file.
            if read_result(&done)?.is_none() {
                before()?;
                let started = std::time::Instant::now();
                let outcome = bar
                    .suspend(|| run_stage(strategy, &stage))
                    .with_context(|| format!("{} stage {} ({name})", strategy.name(), index + 1))?;
                let errors = self.errors_of(&outcome.model)?;
                let r = StageResult {
                    stage: index + 1,
                    outcome,
                    errors,
                    seconds: started.elapsed().as_secs_f64(),
                };
                stage.made_dir()?;
                crate::atomic::write_file(&done, &serde_json::to_vec_pretty(&r)?)?;
            }
            bar.inc(1);
        }
        Ok(())
    }

    /// The test errors of the model in `dir` on every task; those of the shared first
    /// model are computed once and kept beside it.
    fn errors_of(&self, dir: &Path) -> Result<Vec<ErrorReport>> {
        let shared = dir == self.out.join(FIRST_MODEL_DIR);
        let cache = self.out.join(FIRST_MODEL_ERRORS);
        if shared {
            if let Some(errors) = std::fs::read(&cache)
                .ok()
                .and_then(|b| serde_json::from_slice(&b).ok())
            {
                return Ok(errors);
            }
        }
        let (_vs, model, _) = load_model(dir, self.device, Precision::F32)?;
        let errors = evaluate_all(&model, &self.tasks, &self.tests, self.device)?;
        if shared {
            crate::atomic::write_file(&cache, &serde_json::to_vec_pretty(&errors)?)?;
        }
        Ok(errors)
    }

    /// Runs `groups` (from [`parallel::spread`]) at once, sharing the threads of
    /// `workers` out evenly: the first task's shared model first, then the first group
    /// here (the first task's generator, its strategies, the CKLD table) and each other
    /// in a child job; any job's failure stops the others.
    fn run_in_jobs(
        &self,
        config: &ChainConfig,
        groups: &[Group],
        workers: &Workers,
        quiet: bool,
    ) -> Result<()> {
        let threads = (workers.jobs.threads / groups.len()).max(1);
        tch::set_num_threads(threads as i32);
        let strategies: Vec<Strategy> = groups.iter().flat_map(|g| g.strategies.clone()).collect();
        if let Some(&s) = strategies.iter().find(|s| s.starts_from_first_model()) {
            let dir = self.stage(config, s, 0, quiet).first_model()?;
            self.errors_of(&dir)?;
        }
        let results: Vec<PathBuf> = strategies
            .iter()
            .flat_map(|&s| (0..self.tasks.len()).map(move |i| self.stage(config, s, i, true).dir()))
            .map(|d| d.join(RESULT_FILE))
            .collect();
        let bar = crate::progress::bar(
            results.len() as u64,
            &format!(
                "lifelong [{{bar:30}}] {{pos}}/{{len}} stages in {} jobs ({{elapsed}})",
                groups.len()
            ),
            quiet,
        );
        let children = RefCell::new(Children::spawn(
            &groups[1..],
            threads,
            workers.command,
            &bar,
        )?);
        let stop = AtomicBool::new(false);
        let here = &groups[0];
        let outcome = std::thread::scope(|scope| {
            scope.spawn(|| {
                while !stop.load(Ordering::Relaxed) {
                    bar.set_position(results.iter().filter(|p| p.exists()).count() as u64);
                    std::thread::sleep(Duration::from_millis(300));
                }
            });
            // Ends the bar's thread however this one ends (a panic included).
            let _stop = SetOnDrop(&stop);
            let before = || children.borrow_mut().finished().map(drop);
            let hidden = indicatif::ProgressBar::hidden();
            if here.first_generator {
                if let Some(&s) = strategies.iter().find(|s| s.merged_generators().is_some()) {
                    crate::strategies::first_generator(&self.stage(config, s, 0, true))?;
                }
            }
            for &s in &here.strategies {
                self.run_strategy(config, s, &hidden, true, &before)?;
            }
            if here.ckld {
                before()?;
                ckld_table(
                    config,
                    &self.tasks,
                    &self.out.join("ckld"),
                    self.device,
                    true,
                )?;
            }
            children.borrow_mut().wait()
        });
        bar.finish_and_clear();
        if outcome.is_err() {
            // Kills the jobs still running, then removes what they were writing.
            drop(children);
            crate::atomic::clean(&self.out).ok();
        }
        outcome
    }

    /// Every strategy's stage results, read from `out`; refused, naming what is
    /// missing and the job that makes it, when a stage has none.
    fn read_all(&self, config: &ChainConfig) -> Result<Vec<Vec<StageResult>>> {
        let mut missing: Vec<(Strategy, String)> = Vec::new();
        let mut all = Vec::new();
        for &strategy in &config.strategies {
            let mut stages = Vec::new();
            for (index, name) in self.names.iter().enumerate() {
                let stage = self.stage(config, strategy, index, true);
                match read_result(&stage.dir().join(RESULT_FILE))? {
                    Some(r) => stages.push(r),
                    None => missing.push((
                        strategy,
                        format!("{} stage {} ({name})", strategy.name(), index + 1),
                    )),
                }
            }
            all.push(stages);
        }
        if !missing.is_empty() {
            let mut jobs: Vec<&str> = missing.iter().map(|m| m.0.name()).collect();
            jobs.dedup();
            bail!(
                "{}: the run is not complete, {} stage(s) have no result: {}; run `grtp lifelong \
                 --only {}` with this config and --out first",
                self.out.display(),
                missing.len(),
                missing
                    .iter()
                    .map(|m| m.1.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
                jobs.join(",")
            );
        }
        Ok(all)
    }
}

/// Runs (or resumes) the part `scope` of the chain of `config` in `out`; returns the
/// run's results, except for [`Scope::Only`] and [`Scope::Job`], which report nothing. With `workers`
/// of more than one job the strategies train in that many processes at once.
pub fn run(
    config: &ChainConfig,
    out: &Path,
    scope: &Scope,
    device: Device,
    quiet: bool,
    workers: Option<&Workers>,
) -> Result<Option<LifelongResults>> {
    scope.check(config)?;
    if !matches!(scope, Scope::Job(_)) {
        crate::atomic::clean(out)?;
    }
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    check_same_config(config, out)?;
    let chain = Chain::load(config, out, device, quiet)?;
    let with_ckld = config.divergence.enabled && chain.tasks.len() >= 2;
    let strategies = match scope {
        Scope::All => Some(config.strategies.as_slice()),
        Scope::Only(list) | Scope::Job(list) => Some(list.as_slice()),
        Scope::ReportOnly => None,
    };
    if let Some(strategies) = strategies {
        let ckld_in_jobs = with_ckld && *scope == Scope::All;
        let in_jobs = workers
            .map(|w| (w, parallel::spread(strategies, ckld_in_jobs, w.jobs.count)))
            .filter(|(_, groups)| groups.len() > 1);
        match in_jobs {
            Some((w, groups)) => chain.run_in_jobs(config, &groups, w, quiet)?,
            None => {
                let total = (strategies.len() * chain.tasks.len()) as u64;
                let bar = crate::progress::bar(
                    total,
                    "lifelong [{bar:30}] {pos}/{len} stages {msg} ({elapsed})",
                    quiet,
                );
                for &s in strategies {
                    chain.run_strategy(config, s, &bar, quiet, &|| Ok(()))?;
                }
                bar.finish_and_clear();
            }
        }
        if matches!(scope, Scope::Only(_) | Scope::Job(_)) {
            return Ok(None);
        }
    }
    let results = chain.read_all(config)?;
    let ckld = if with_ckld {
        Some(ckld_table(
            config,
            &chain.tasks,
            &out.join("ckld"),
            device,
            quiet,
        )?)
    } else {
        None
    };
    let (untrained, model_bytes) = {
        tch::manual_seed(chain.train.seed as i64);
        let vs = VarStore::new(device);
        let model = TaskModel::new(&vs.root(), chain.train.model);
        let e = evaluate_all(&model, &chain.tasks, &chain.tests, device)?;
        let bytes = crate::generative::store::weight_bytes(&vs);
        (e, bytes)
    };
    let cv = chain
        .tasks
        .iter()
        .map(|t| baseline::evaluate(t, Split::Test, CvVariant::default(), &CvParams::default()))
        .collect::<Result<Vec<_>>>()?;
    Ok(Some(assemble(
        config,
        chain,
        ckld,
        Baselines {
            untrained,
            cv,
            model_bytes,
        },
        results,
    )))
}

/// What a run measures besides the strategies: the untrained model (and its size)
/// and the constant-velocity baseline.
struct Baselines {
    untrained: Vec<ErrorReport>,
    cv: Vec<ErrorReport>,
    model_bytes: u64,
}

/// The run's results from every strategy's stage results.
fn assemble(
    config: &ChainConfig,
    chain: Chain,
    ckld: Option<CkldReport>,
    baselines: Baselines,
    results: Vec<Vec<StageResult>>,
) -> LifelongResults {
    let Baselines {
        untrained,
        cv,
        model_bytes,
    } = baselines;
    let matrix = |stages: &[StageResult]| -> Vec<Vec<f64>> {
        stages
            .iter()
            .map(|s| s.errors.iter().map(ErrorReport::last_rmse_m).collect())
            .collect()
    };
    let jt = config
        .strategies
        .iter()
        .position(|&s| s == Strategy::Jt)
        .map(|i| matrix(&results[i]));
    let base: Vec<f64> = untrained.iter().map(ErrorReport::last_rmse_m).collect();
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
    let names = chain.names;
    let final_rmse = strategies
        .iter()
        .map(|s| {
            let row = s.error_matrix_m.last().cloned().unwrap_or_default();
            (s.name.clone(), names.iter().cloned().zip(row).collect())
        })
        .collect();
    let summary = Summary::of(
        &names,
        &strategies
            .iter()
            .map(|s| MatrixOf {
                name: &s.name,
                matrix: &s.error_matrix_m,
            })
            .collect::<Vec<_>>(),
        &cv.iter().map(ErrorReport::last_rmse_m).collect::<Vec<_>>(),
    );
    LifelongResults {
        created_by: format!("grtp {}", env!("CARGO_PKG_VERSION")),
        config: config.clone(),
        horizons_s: untrained[0].horizons_s.clone(),
        tasks: names,
        memory_budget_bytes: chain.memory_budget,
        untrained,
        cv,
        ckld,
        strategies,
        final_rmse,
        model_bytes,
        summary,
    }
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
