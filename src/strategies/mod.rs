//! Continual-learning strategies: how the task model is trained at each stage of a task
//! chain and what it keeps between stages. The paper's (JT, FM, FT, GRTP-D, GRTP-T) and
//! stronger baselines (ER, EWC, DER++, MIR, A-GEM with a memory budget equal to the GRTP
//! generator's bytes, and GRTP with real current-task data, `+R`).
//!
//! A stage writes into its own directory: the task model in `model/` and the state the
//! strategy carries to the next stage (replay buffer, Fisher information, generated
//! replay). Every stage is deterministic given the run seed, so a stage that was
//! interrupted repeats exactly.

mod ewc;
mod generative_replay;
mod rehearsal;

pub use generative_replay::{first_generator, generator_memory_bytes};

use crate::generative::evolve::Evolution;
use crate::generative::options::CheckedGan;
use crate::predictor::settings::TrainOptions;
use crate::predictor::training::{train_with, Plain, Regime};
use crate::samples::Samples;
use crate::scenes::Split;
use crate::store::Task;
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use tch::{nn::VarStore, Device};

/// A continual-learning strategy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Strategy {
    /// Joint training on every task so far (the upper reference; keeps all data).
    #[serde(rename = "JT")]
    Jt,
    /// Trained on the first task only.
    #[serde(rename = "FM")]
    Fm,
    /// Fine-tuned on each new task.
    #[serde(rename = "FT")]
    Ft,
    /// Generative replay, LDM evolution; solver trained on generated scenes (the paper).
    #[serde(rename = "GRTP-D")]
    GrtpD,
    /// Generative replay, LTM evolution; solver trained on generated scenes (the paper).
    #[serde(rename = "GRTP-T")]
    GrtpT,
    /// LDM generator; solver fine-tuned on real new scenes plus generated old ones.
    #[serde(rename = "GRTP-D+R")]
    GrtpDReal,
    /// LTM generator; solver fine-tuned on real new scenes plus generated old ones.
    #[serde(rename = "GRTP-T+R")]
    GrtpTReal,
    /// Experience replay from a reservoir buffer of the memory budget.
    #[serde(rename = "ER")]
    Er,
    /// Elastic weight consolidation (online, accumulated Fisher).
    #[serde(rename = "EWC")]
    Ewc,
    /// Dark experience replay++: buffer of scenes with the model's outputs.
    #[serde(rename = "DER++")]
    DerPp,
    /// Maximally interfered retrieval from a reservoir buffer.
    #[serde(rename = "MIR")]
    Mir,
    /// Averaged gradient episodic memory: the new batch's gradient projected so that
    /// it does not raise the loss of a reference batch from a reservoir buffer.
    #[serde(rename = "A-GEM")]
    AGem,
}

impl Strategy {
    /// Every strategy, in report order.
    pub const ALL: [Strategy; 12] = [
        Strategy::Jt,
        Strategy::Fm,
        Strategy::Ft,
        Strategy::GrtpD,
        Strategy::GrtpT,
        Strategy::GrtpDReal,
        Strategy::GrtpTReal,
        Strategy::Er,
        Strategy::Ewc,
        Strategy::DerPp,
        Strategy::Mir,
        Strategy::AGem,
    ];

    /// The name used in configs and reports.
    pub fn name(self) -> &'static str {
        match self {
            Strategy::Jt => "JT",
            Strategy::Fm => "FM",
            Strategy::Ft => "FT",
            Strategy::GrtpD => "GRTP-D",
            Strategy::GrtpT => "GRTP-T",
            Strategy::GrtpDReal => "GRTP-D+R",
            Strategy::GrtpTReal => "GRTP-T+R",
            Strategy::Er => "ER",
            Strategy::Ewc => "EWC",
            Strategy::DerPp => "DER++",
            Strategy::Mir => "MIR",
            Strategy::AGem => "A-GEM",
        }
    }

    /// The strategy called `name` (as in configs and reports).
    pub fn from_name(name: &str) -> Result<Strategy> {
        Strategy::ALL
            .into_iter()
            .find(|s| s.name() == name)
            .ok_or_else(|| {
                anyhow::anyhow!(
                    "unknown strategy '{name}' (one of {})",
                    Strategy::ALL.map(Strategy::name).join(", ")
                )
            })
    }

    /// Directory name of the strategy inside a run.
    pub fn dir_name(self) -> String {
        self.name().replace('+', "p")
    }

    /// The run's merged generators the strategy uses (`gan/ldm` or `gan/ltm`), which it
    /// shares with its `+R` sibling and trains on first use; every GRTP strategy also
    /// uses the first task's generator (`gan/single`), which one trains while any other
    /// that needs it meanwhile waits.
    pub fn merged_generators(self) -> Option<Evolution> {
        match self {
            Strategy::GrtpD | Strategy::GrtpDReal => Some(Evolution::Ldm),
            Strategy::GrtpT | Strategy::GrtpTReal => Some(Evolution::Ltm),
            Strategy::Jt
            | Strategy::Fm
            | Strategy::Ft
            | Strategy::Er
            | Strategy::Ewc
            | Strategy::DerPp
            | Strategy::Mir
            | Strategy::AGem => None,
        }
    }

    /// Whether the strategy's first stage is the run's shared first-task model
    /// ([`Stage::first_model`]); GRTP-D and GRTP-T train theirs on generated scenes.
    pub fn starts_from_first_model(self) -> bool {
        !matches!(self, Strategy::GrtpD | Strategy::GrtpT)
    }
}

/// Settings of the strategies beyond task-model training and the GAN: the baselines'
/// and GRTP's merge guard (a chain config's `[baselines]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StrategySettings {
    /// Replay-buffer bytes of ER, DER++, MIR and A-GEM; None = the GRTP memory (generator
    /// weights, condition bank and, when merges continue the old GAN, its
    /// discriminator), the fair match.
    pub memory_bytes: Option<u64>,
    /// EWC penalty weight λ (the penalty is λ/2 Σ F (θ − θ*)²).
    pub ewc_lambda: f64,
    /// Training scenes used for each task's Fisher information.
    pub ewc_fisher_scenes: usize,
    /// DER++ weight of the output-matching term.
    pub der_alpha: f64,
    /// DER++ weight of the replayed-label term.
    pub der_beta: f64,
    /// MIR candidates drawn per batch, as a multiple of the batch size.
    pub mir_candidates: usize,
    /// Step size of MIR's virtual SGD update.
    pub mir_virtual_lr: f64,
    /// GRTP: a merge is kept only when the solver that learns its scenes of the merged
    /// task alone, and GRTP-D/T's solver, reach at most this many times the Kalman CV's
    /// RMSE at the last horizon on that task's real validation scenes; otherwise the
    /// chain keeps the previous generator (0: keep every merge).
    pub merge_max_cv_ratio: f64,
    /// GRTP-D/T: what the solver of stage k learns from the merged generator, and
    /// what it starts from.
    pub solver_scenes: SolverScenes,
}

/// What GRTP-D/T's solver learns at stage k, all of it drawn from the merged generator,
/// and what it starts from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SolverScenes {
    /// Scenes for task k's training configurations, and one more share of as many for
    /// each earlier task, drawn from the generator's condition bank (which holds every
    /// task's configurations in equal parts): as many scenes as JT learns; starting
    /// from the solver of stage k − 1. On the demo's seed 1 the shares took GRTP-D's
    /// worst task from +121 % to +28–47 % over JT; the start took the mean of the
    /// GRTP-D/T rows' five final RMSE from 4.39 to 4.17 m over seeds 1–3
    /// (experiments.md, 2026-12-25).
    #[default]
    EveryTask,
    /// Scenes for task k's training configurations only, learned by a fresh model, as
    /// the reference code: the earlier tasks' configurations are never replayed.
    Current,
}

impl StrategySettings {
    /// Refuses weights no run can use, naming each by its key.
    pub fn check(&self) -> anyhow::Result<()> {
        use crate::settings;
        settings::non_negative("ewc_lambda", self.ewc_lambda)?;
        settings::non_negative("der_alpha", self.der_alpha)?;
        settings::non_negative("der_beta", self.der_beta)?;
        settings::positive("mir_virtual_lr", self.mir_virtual_lr)?;
        settings::at_least("mir_candidates", self.mir_candidates, 1)?;
        settings::at_least("ewc_fisher_scenes", self.ewc_fisher_scenes, 1)?;
        settings::non_negative("merge_max_cv_ratio", self.merge_max_cv_ratio)?;
        Ok(())
    }
}

impl Default for StrategySettings {
    fn default() -> Self {
        StrategySettings {
            memory_bytes: None,
            ewc_lambda: 100.0,
            ewc_fisher_scenes: 1024,
            der_alpha: 0.3,
            der_beta: 0.5,
            mir_candidates: 2,
            mir_virtual_lr: 0.01,
            merge_max_cv_ratio: 1.2,
            solver_scenes: SolverScenes::default(),
        }
    }
}

/// Everything one stage of one strategy needs.
pub struct Stage<'a> {
    /// The whole chain (later tasks are used only for evaluation).
    pub tasks: &'a [Task],
    /// Index of the task this stage learns.
    pub index: usize,
    /// Directory of the strategy in the run (stages are `stage-1`, `stage-2`, …).
    pub root: PathBuf,
    /// Directory of the run's generators (shared by the GRTP strategies).
    pub gan_root: PathBuf,
    /// Directory of the first task's plainly trained model, shared by every strategy
    /// whose first stage is that fit (see [`Stage::first_model`]).
    pub first_model_dir: PathBuf,
    /// Task-model training settings.
    pub train: &'a TrainOptions,
    /// Baseline settings.
    pub settings: &'a StrategySettings,
    /// GRTP settings.
    pub grtp: &'a CheckedGan,
    /// Replay-buffer bytes of ER, DER++, MIR and A-GEM.
    pub memory_budget: u64,
    /// Compute device.
    pub device: Device,
    /// No progress output.
    pub quiet: bool,
}

/// What a finished stage produced.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StageOutcome {
    /// The task-model directory to evaluate.
    pub model: PathBuf,
    /// Bytes the strategy keeps for later stages besides the task model.
    pub memory_bytes: u64,
    /// What those bytes are.
    pub memory: String,
}

impl Stage<'_> {
    /// Directory of stage `index` (0-based) of this strategy.
    pub fn dir_of(&self, index: usize) -> PathBuf {
        self.root.join(format!("stage-{}", index + 1))
    }

    /// Directory of this stage.
    pub fn dir(&self) -> PathBuf {
        self.dir_of(self.index)
    }

    /// Directory of this stage, created when missing (for its result and the state a
    /// strategy keeps, also when its model lives elsewhere).
    pub fn made_dir(&self) -> Result<PathBuf> {
        let dir = self.dir();
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        Ok(dir)
    }

    /// The previous stage's directory (None at the first stage).
    pub fn previous(&self) -> Option<PathBuf> {
        self.index.checked_sub(1).map(|i| self.dir_of(i))
    }

    /// The model the previous stage ended with, which fine-tuning strategies start
    /// from: the shared first model after the first stage (None at the first stage).
    pub fn previous_model(&self) -> Option<PathBuf> {
        match self.index {
            0 => None,
            1 => Some(self.first_model_dir.clone()),
            _ => self.previous().map(|p| p.join("model")),
        }
    }

    /// The task this stage learns.
    pub fn task(&self) -> &Task {
        &self.tasks[self.index]
    }

    /// Training options with a seed of their own for this stage.
    fn options(&self) -> TrainOptions {
        self.options_at(self.index)
    }

    /// Training options with the seed of stage `index` (0-based).
    pub(crate) fn options_at(&self, index: usize) -> TrainOptions {
        TrainOptions {
            seed: self.train.seed.wrapping_add(1000 * index as u64),
            ..self.train.clone()
        }
    }

    /// The first task's model, trained plainly (once per run: JT, FM, FT, ER, EWC,
    /// DER++, MIR, A-GEM and GRTP+R all begin with this same fit, same seed, same
    /// scenes, and their first stages share it).
    pub fn first_model(&self) -> Result<PathBuf> {
        train_with(
            &[&self.tasks[0]],
            &self.first_model_dir,
            &self.options_at(0),
            self.device,
            self.quiet,
            &mut Plain,
        )?;
        Ok(self.first_model_dir.clone())
    }

    fn fit(&self, tasks: &[&Task], regime: &mut dyn Regime) -> Result<PathBuf> {
        let out = self.dir().join("model");
        train_with(
            tasks,
            &out,
            &self.options(),
            self.device,
            self.quiet,
            regime,
        )?;
        Ok(out)
    }
}

/// Starts from the previous stage's best weights (fresh at the first stage).
pub(crate) struct FineTune {
    from: Option<PathBuf>,
}

impl FineTune {
    fn of(stage: &Stage) -> FineTune {
        FineTune {
            from: stage.previous_model(),
        }
    }
}

impl Regime for FineTune {
    fn prepare(&mut self, vs: &mut VarStore) -> Result<()> {
        load_weights(vs, self.from.as_deref())
    }
    fn started_from(&self) -> Option<&Path> {
        self.from.as_deref()
    }
}

fn load_weights(vs: &mut VarStore, from: Option<&Path>) -> Result<()> {
    if let Some(dir) = from {
        let path = dir.join(crate::predictor::checkpoint::MODEL_FILE);
        vs.load(&path).with_context(|| {
            format!("cannot load the previous stage's model {}", path.display())
        })?;
    }
    Ok(())
}

/// Runs one stage of `strategy`.
pub fn run_stage(strategy: Strategy, stage: &Stage) -> Result<StageOutcome> {
    let task = stage.task();
    match strategy {
        Strategy::Jt => {
            let seen: Vec<&Task> = stage.tasks[..=stage.index].iter().collect();
            let model = match stage.index {
                0 => stage.first_model()?,
                _ => stage.fit(&seen, &mut Plain)?,
            };
            let norm = stage.train.model.normalisation;
            let bytes = Samples::from_tasks(&seen, Split::Train, norm)?.bytes();
            Ok(StageOutcome {
                model,
                memory_bytes: bytes,
                memory: format!("training scenes of {} task(s)", seen.len()),
            })
        }
        Strategy::Fm => Ok(StageOutcome {
            model: if stage.index == 0 {
                stage.first_model()?
            } else {
                stage.first_model_dir.clone()
            },
            memory_bytes: 0,
            memory: "none".into(),
        }),
        Strategy::Ft => Ok(StageOutcome {
            model: match stage.index {
                0 => stage.first_model()?,
                _ => stage.fit(&[task], &mut FineTune::of(stage))?,
            },
            memory_bytes: 0,
            memory: "none".into(),
        }),
        Strategy::Ewc => ewc::run(stage),
        Strategy::Er | Strategy::DerPp | Strategy::Mir | Strategy::AGem => {
            rehearsal::run(strategy, stage)
        }
        Strategy::GrtpD | Strategy::GrtpT | Strategy::GrtpDReal | Strategy::GrtpTReal => {
            generative_replay::run(strategy, stage)
        }
    }
}
