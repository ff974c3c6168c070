//! The chain config (TOML): the ordered tasks, the strategies to compare and every
//! setting of the run. Paths are relative to the config file.

use crate::divergence::DivergenceOptions;
use crate::generative::discriminator::DiscriminatorConfig;
use crate::generative::generator::{GeneratorConfig, GeneratorOutput};
use crate::generative::options::{ConditionSource, GanOptions, ReplayMix};
use crate::generative::selection::SelectionOptions;
use crate::ingest::{Format, ReaderOptions};
use crate::predictor::data::Normalisation;
use crate::predictor::model::{ModelConfig, Output};
use crate::predictor::training::TrainOptions;
use crate::scenes::SceneParams;
use crate::strategies::{GrtpSettings, Strategy, StrategySettings};
use anyhow::{bail, ensure, Context, Result};
use clap::ValueEnum;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A whole lifelong run.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChainConfig {
    /// Seed of every random choice of the run.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Strategies to compare, in report order.
    #[serde(default = "default_strategies")]
    pub strategies: Vec<Strategy>,
    /// The tasks, in the order they arrive.
    #[serde(rename = "task")]
    pub tasks: Vec<TaskSpec>,
    /// Task-model settings.
    #[serde(default)]
    pub predictor: PredictorSection,
    /// Generative-memory settings.
    #[serde(default)]
    pub gan: GanSection,
    /// Settings of the ER, EWC, DER++ and MIR baselines.
    #[serde(default)]
    pub baselines: StrategySettings,
    /// CKLD settings.
    #[serde(default)]
    pub divergence: DivergenceSection,
}

fn default_seed() -> u64 {
    1
}

fn default_strategies() -> Vec<Strategy> {
    Strategy::ALL.to_vec()
}

/// One task: an ingested task store, or raw files ingested by the run.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskSpec {
    /// Task name in reports.
    pub name: String,
    /// An ingested task store (`grtp ingest` output).
    pub store: Option<PathBuf>,
    /// Raw recordings (instead of `store`).
    #[serde(default)]
    pub files: Vec<PathBuf>,
    /// Their format: ngsim, highd or interaction.
    pub format: Option<String>,
    /// NGSIM DOT export: the location to keep (e.g. us-101).
    pub location: Option<String>,
    /// Keep scenes from this time on (s from the recording's first frame).
    pub from: Option<f64>,
    /// Keep scenes up to this time (s).
    pub to: Option<f64>,
    /// A scene every this many 0.2 s steps.
    pub scene_stride: Option<usize>,
    /// Clamp lane ids above this value.
    pub max_lane: Option<i32>,
    /// Keep scenes with this many vehicles, target included: `[min, max]`.
    pub vehicles: Option<[usize; 2]>,
}

/// Task-model settings.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PredictorSection {
    /// Model preset: small or large.
    pub preset: String,
    /// Input scaling and loss weighting: metric or scene (the reference's).
    pub normalisation: Normalisation,
    /// Decoder output: cv-residual or positions (the reference's).
    pub output: Output,
    /// Most epochs per stage.
    pub epochs: usize,
    /// Scenes per batch.
    pub batch_size: usize,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Learning-rate factor after an epoch without improvement.
    pub lr_decay: f64,
    /// Gradient-norm clip.
    pub clip_norm: f64,
    /// Early-stopping patience (epochs).
    pub patience: usize,
    /// Training scenes used per task and stage (a fixed seeded subset; 0 = all).
    pub max_train_scenes: usize,
}

impl Default for PredictorSection {
    fn default() -> Self {
        PredictorSection {
            preset: "small".into(),
            normalisation: Normalisation::Metric,
            output: Output::CvResidual,
            epochs: 8,
            batch_size: 128,
            learning_rate: 1e-3,
            lr_decay: 1.0,
            clip_norm: 10.0,
            patience: 3,
            max_train_scenes: 0,
        }
    }
}

/// Generative-memory settings (widths are the reference's).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GanSection {
    /// Epochs per generator.
    pub epochs: usize,
    /// Scenes per batch.
    pub batch_size: usize,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Discriminator steps per generator step.
    pub critic_steps: usize,
    /// Training scenes per epoch (0 = all).
    pub max_scenes: usize,
    /// Scenes in each generator's condition bank.
    pub bank_scenes: usize,
    /// Replay share: paper (1:1) or balanced.
    pub mix: ReplayMix,
    /// Conditions of replayed scenes in merges: current or bank.
    pub conditions: ConditionSource,
    /// Generator output: displacements, anchored or positions (the reference).
    pub output: GeneratorOutput,
    /// Anchored output only: condition the generator on each vehicle's mean velocity
    /// over the history too.
    pub velocity_condition: bool,
    /// With the velocity condition only: condition on each vehicle's lengthways
    /// acceleration over the history too.
    pub acceleration_condition: bool,
    /// Anchored output only: the future keeps a generator-chosen share of the history's
    /// lengthways acceleration.
    pub acceleration_persistence: bool,
    /// The discriminator also sees the future's departure from constant velocity.
    pub residual_discriminator: bool,
    /// Weight of feature matching in the generator loss (0 = none, the reference).
    pub feature_matching: f64,
    /// Decay of the generator's weight average (0 = none, the reference).
    pub ema_decay: f64,
    /// Fraction of the epochs after which the learning rate decays linearly (1 =
    /// constant, the reference).
    pub lr_decay_start: f64,
    /// Checkpoint selection of single-task generators by validation TSTR every this
    /// many epochs (0 = off, the reference).
    pub select_every: usize,
    /// Generated training scenes of the selection's scoring predictor (0 = as many
    /// as the task has real training scenes).
    pub select_scenes: usize,
    /// Most epochs of the selection's scoring predictor.
    pub select_epochs: usize,
    /// Early-stopping patience of the selection's scoring predictor.
    pub select_patience: usize,
    /// Selection also by CKLD: of the epochs whose TSTR is at most (1 + this) times
    /// the real reference, the one of lowest CKLD (unset = TSTR alone).
    pub select_ckld_within: Option<f64>,
}

impl Default for GanSection {
    fn default() -> Self {
        let g = GanOptions::default();
        GanSection {
            epochs: g.epochs,
            batch_size: g.batch_size,
            learning_rate: g.learning_rate,
            critic_steps: g.critic_steps,
            max_scenes: g.max_scenes,
            bank_scenes: g.bank_scenes,
            mix: ReplayMix::Paper,
            conditions: ConditionSource::Current,
            output: g.generator.output,
            velocity_condition: g.generator.velocity_condition,
            acceleration_condition: g.generator.acceleration_condition,
            acceleration_persistence: g.generator.acceleration_persistence,
            residual_discriminator: g.discriminator.residual,
            feature_matching: g.feature_matching,
            ema_decay: g.ema_decay,
            lr_decay_start: g.lr_decay_start,
            select_every: 0,
            select_scenes: SelectionOptions::default().scenes,
            select_epochs: SelectionOptions::default().epochs,
            select_patience: SelectionOptions::default().patience,
            select_ckld_within: SelectionOptions::default().ckld_within,
        }
    }
}

/// CKLD settings.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DivergenceSection {
    /// Compute Table I.
    pub enabled: bool,
    /// Training scenes per MDN fit (0 = all).
    pub max_fit_scenes: usize,
    /// Most MDN epochs.
    pub epochs: usize,
    /// Early-stopping patience of the MDN fits.
    pub patience: usize,
    /// Conditions per matrix entry.
    pub conditions: usize,
    /// Monte-Carlo samples per condition.
    pub mc_samples: i64,
}

impl Default for DivergenceSection {
    fn default() -> Self {
        let d = DivergenceOptions::default();
        DivergenceSection {
            enabled: true,
            max_fit_scenes: d.max_fit_scenes,
            epochs: d.fit.epochs,
            patience: d.fit.patience,
            conditions: d.conditions,
            mc_samples: d.mc_samples,
        }
    }
}

impl ChainConfig {
    /// Reads and checks the config file `path`; relative task paths are resolved
    /// against its folder.
    pub fn read(path: &Path) -> Result<ChainConfig> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read the chain config {}", path.display()))?;
        let mut config: ChainConfig =
            toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        let base = path.parent().unwrap_or(Path::new("."));
        for t in &mut config.tasks {
            if let Some(s) = &mut t.store {
                *s = base.join(&*s);
            }
            for f in &mut t.files {
                *f = base.join(&*f);
            }
        }
        config
            .validate()
            .with_context(|| format!("{}: invalid chain config", path.display()))?;
        Ok(config)
    }

    /// Checks the settings that cannot be checked by their types.
    pub fn validate(&self) -> Result<()> {
        ensure!(!self.tasks.is_empty(), "no [[task]] given");
        ensure!(!self.strategies.is_empty(), "`strategies` is empty");
        let mut names = std::collections::HashSet::new();
        for t in &self.tasks {
            ensure!(
                names.insert(t.name.as_str()),
                "task name '{}' appears twice",
                t.name
            );
            ensure!(
                !t.name.is_empty() && !t.name.contains(['/', '\\']),
                "task name '{}' must be non-empty and contain no slash",
                t.name
            );
            match (&t.store, t.files.is_empty()) {
                (Some(_), true) => {}
                (None, false) => {
                    ensure!(
                        t.format.is_some(),
                        "task '{}': raw files need `format` (ngsim, highd or interaction)",
                        t.name
                    );
                }
                (Some(_), false) => bail!(
                    "task '{}': give either `store` or `files`, not both",
                    t.name
                ),
                (None, true) => bail!(
                    "task '{}': give `store` (a task store) or `files` + `format`",
                    t.name
                ),
            }
        }
        let mut seen = std::collections::HashSet::new();
        for s in &self.strategies {
            ensure!(seen.insert(*s), "strategy {} is listed twice", s.name());
        }
        ensure!(
            self.gan.select_ckld_within.is_none() || self.gan.select_every > 0,
            "[gan] select_ckld_within weighs CKLD in checkpoint selection; turn selection on \
             with select_every"
        );
        ModelConfig::preset(&self.predictor.preset)?;
        let p = &self.predictor;
        ensure!(
            p.epochs >= 1 && p.batch_size >= 1 && p.learning_rate > 0.0,
            "[predictor] epochs, batch_size and learning_rate must be positive"
        );
        ensure!(
            self.gan.learning_rate > 0.0,
            "[gan] learning_rate must be > 0"
        );
        self.grtp().gan.check().context("[gan]")?;
        let b = &self.baselines;
        ensure!(
            b.ewc_lambda >= 0.0
                && b.der_alpha >= 0.0
                && b.der_beta >= 0.0
                && b.mir_virtual_lr > 0.0,
            "[baselines] weights must be ≥ 0 and mir_virtual_lr > 0"
        );
        Ok(())
    }

    /// The task-model training settings.
    pub fn train_options(&self) -> Result<TrainOptions> {
        let p = &self.predictor;
        Ok(TrainOptions {
            model: ModelConfig {
                normalisation: p.normalisation,
                output: p.output,
                ..ModelConfig::preset(&p.preset)?
            },
            epochs: p.epochs,
            batch_size: p.batch_size,
            learning_rate: p.learning_rate,
            lr_decay: p.lr_decay,
            clip_norm: p.clip_norm,
            patience: p.patience,
            seed: self.seed,
            max_train_scenes: p.max_train_scenes,
        })
    }

    /// The GRTP settings.
    pub fn grtp(&self) -> GrtpSettings {
        let g = &self.gan;
        GrtpSettings {
            gan: GanOptions {
                generator: GeneratorConfig {
                    output: g.output,
                    velocity_condition: g.velocity_condition,
                    acceleration_condition: g.acceleration_condition,
                    acceleration_persistence: g.acceleration_persistence,
                    ..GeneratorConfig::default()
                },
                discriminator: DiscriminatorConfig {
                    residual: g.residual_discriminator,
                    ..DiscriminatorConfig::default()
                },
                epochs: g.epochs,
                batch_size: g.batch_size,
                learning_rate: g.learning_rate,
                critic_steps: g.critic_steps,
                max_scenes: g.max_scenes,
                bank_scenes: g.bank_scenes,
                seed: self.seed,
                feature_matching: g.feature_matching,
                ema_decay: g.ema_decay,
                lr_decay_start: g.lr_decay_start,
                selection: SelectionOptions::every(
                    g.select_every,
                    g.select_scenes,
                    g.select_epochs,
                    g.select_patience,
                    g.select_ckld_within,
                ),
            },
            mix: g.mix,
            conditions: g.conditions,
        }
    }

    /// The CKLD settings.
    pub fn divergence_options(&self) -> DivergenceOptions {
        let d = DivergenceOptions::default();
        let s = &self.divergence;
        DivergenceOptions {
            max_fit_scenes: s.max_fit_scenes,
            conditions: s.conditions,
            mc_samples: s.mc_samples,
            fit: crate::divergence::mdn::FitOptions {
                epochs: s.epochs,
                patience: s.patience,
                seed: self.seed,
                ..d.fit
            },
            ..d
        }
    }
}

impl TaskSpec {
    /// The task store of this task in the run `run`: `store`, or `run/tasks/<name>`
    /// for raw files.
    pub fn dir(&self, run: &Path) -> PathBuf {
        match &self.store {
            Some(s) => s.clone(),
            None => run.join("tasks").join(&self.name),
        }
    }

    /// Reader and scene settings of a raw-file task.
    pub fn reader(&self) -> Result<(ReaderOptions, SceneParams)> {
        let name = self.format.as_deref().unwrap_or_default();
        let format = Format::from_str(name, true).map_err(|_| {
            anyhow::anyhow!(
                "task '{}': unknown format '{name}' (ngsim, highd or interaction)",
                self.name
            )
        })?;
        ensure!(
            format != Format::Csv,
            "task '{}': column-mapped CSV needs `grtp ingest --format csv`; give the resulting `store`",
            self.name
        );
        let d = SceneParams::default();
        Ok((
            ReaderOptions {
                format,
                location: self.location.clone(),
                csv: None,
            },
            SceneParams {
                from_s: self.from,
                to_s: self.to,
                scene_stride: self.scene_stride.unwrap_or(d.scene_stride),
                max_lane: self.max_lane,
                vehicles: self.vehicles.map(|[a, b]| (a, b)),
                ..d
            },
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_paper_config_is_valid() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/paper.toml");
        let c = ChainConfig::read(&path).unwrap();
        assert_eq!(c.tasks.len(), 5);
        assert_eq!(c.strategies, Strategy::ALL.to_vec());
        assert_eq!(c.tasks[0].vehicles, Some([4, 5]));
        assert!(c.tasks.iter().all(|t| t.reader().is_ok()));
        // The paper's chain keeps the reference's per-scene normalisation and output.
        assert_eq!(
            c.train_options().unwrap().model,
            ModelConfig {
                normalisation: Normalisation::Scene,
                output: Output::Positions,
                ..ModelConfig::preset("large").unwrap()
            }
        );
    }

    #[test]
    fn defaults_fill_what_a_config_leaves_out() {
        let c: ChainConfig = toml::from_str("[[task]]\nname = \"a\"\nstore = \"a\"\n").unwrap();
        c.validate().unwrap();
        assert_eq!(c.seed, 1);
        assert_eq!(c.strategies.len(), Strategy::ALL.len());
        assert_eq!(
            c.grtp().gan.critic_steps,
            GanOptions::default().critic_steps
        );
        assert!(c.divergence.enabled);
        // A chain's predictor is `grtp train`'s default model.
        assert_eq!(
            c.train_options().unwrap().model,
            ModelConfig::preset("small").unwrap()
        );
    }

    #[test]
    fn ckld_selection_needs_selection_on_and_reaches_the_gan_options() {
        let task = "[[task]]\nname = \"a\"\nstore = \"a\"\n";
        let off: ChainConfig =
            toml::from_str(&format!("{task}[gan]\nselect_ckld_within = 0.15\n")).unwrap();
        let err = format!("{:#}", off.validate().unwrap_err());
        assert!(err.contains("select_every"), "{err}");
        let on: ChainConfig = toml::from_str(&format!(
            "{task}[gan]\nselect_every = 5\nselect_ckld_within = 0.15\n"
        ))
        .unwrap();
        on.validate().unwrap();
        let selection = on.grtp().gan.selection.unwrap();
        assert_eq!(selection.ckld_within, Some(0.15));
    }
}
