//! The chain config (TOML): the ordered tasks, the strategies to compare and every
//! setting of the run. Paths are relative to the config file.

use crate::divergence::settings::DivergenceSettings;
use crate::divergence::DivergenceOptions;
use crate::generative::options::{CheckedGan, GanSettings};
use crate::ingest::{Format, ReaderOptions};
use crate::predictor::settings::TrainOptions;
use crate::predictor::settings::TrainSettings;
use crate::scenes::SceneParams;
use crate::strategies::{Strategy, StrategySettings};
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
    /// Task-model settings (`grtp train`'s, under the same names).
    #[serde(default)]
    pub predictor: TrainSettings,
    /// Generative-memory settings (`grtp gan train`'s, under the same names).
    #[serde(default)]
    pub gan: GanSettings,
    /// Settings of the ER, EWC, DER++ and MIR baselines.
    #[serde(default)]
    pub baselines: StrategySettings,
    /// CKLD settings (`grtp divergence`'s, under the same names, and `enabled`).
    #[serde(default)]
    pub divergence: DivergenceSettings,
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
    /// Their format: ngsim, highd, interaction, commonroad or sumo-fcd.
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
        for (i, t) in self.tasks.iter().enumerate() {
            crate::store::check_task_name(&t.name)
                .with_context(|| format!("[[task]] {} key name", i + 1))?;
            ensure!(
                names.insert(t.name.as_str()),
                "task name '{}' appears twice",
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
        self.train_options().context("[predictor]")?;
        self.grtp().context("[gan]")?;
        self.divergence_options().context("[divergence]")?;
        self.baselines.check().context("[baselines]")?;
        Ok(())
    }

    /// The task-model training settings, checked.
    pub fn train_options(&self) -> Result<TrainOptions> {
        self.predictor.check(self.seed)
    }

    /// The GRTP settings, checked.
    pub fn grtp(&self) -> Result<CheckedGan> {
        self.gan.check(self.seed)
    }

    /// The CKLD settings, checked.
    pub fn divergence_options(&self) -> Result<DivergenceOptions> {
        self.divergence.check(self.seed)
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
                "task '{}': unknown format '{name}' (ngsim, highd, interaction, commonroad or \
                 sumo-fcd)",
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
    use crate::predictor::model::{ModelConfig, Output};
    use crate::samples::Normalisation;

    #[test]
    fn the_shipped_paper_config_is_valid() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/paper.toml");
        let c = ChainConfig::read(&path).unwrap();
        assert_eq!(c.tasks.len(), 5);
        assert_eq!(c.strategies, Strategy::ALL.to_vec());
        assert_eq!(c.tasks[0].vehicles, Some([4, 5]));
        assert!(c.tasks.iter().all(|t| t.reader().is_ok()));
        // The paper's chain keeps the reference's per-scene normalisation and output,
        // and the reference's GAN recipe.
        assert_eq!(
            c.train_options().unwrap().model,
            ModelConfig {
                normalisation: Normalisation::Scene,
                output: Output::Positions,
                ..ModelConfig::preset("large").unwrap()
            }
        );
        assert_eq!(c.gan.recipe, crate::generative::options::Recipe::Reference);
    }

    #[test]
    fn defaults_fill_what_a_config_leaves_out() {
        let c: ChainConfig = toml::from_str("[[task]]\nname = \"a\"\nstore = \"a\"\n").unwrap();
        c.validate().unwrap();
        assert_eq!(c.seed, 1);
        assert_eq!(c.strategies.len(), Strategy::ALL.len());
        // An empty [gan] is the recommended recipe, as `grtp gan train` without flags.
        assert_eq!(c.grtp().unwrap(), GanSettings::default().check(1).unwrap());
        assert_eq!(
            c.grtp().unwrap().gan,
            crate::generative::options::GanOptions::default()
        );
        assert!(c.divergence.enabled);
        assert_eq!(
            c.divergence_options().unwrap(),
            DivergenceOptions::default()
        );
        // A chain's predictor is `grtp train`'s default, model and training alike.
        assert_eq!(
            c.train_options().unwrap(),
            TrainSettings::default().check(1).unwrap()
        );
    }

    #[test]
    fn ckld_selection_needs_selection_on_and_reaches_the_gan_options() {
        let task = "[[task]]\nname = \"a\"\nstore = \"a\"\n";
        let off: ChainConfig = toml::from_str(&format!(
            "{task}[gan]\nrecipe = \"reference\"\nselect_ckld_within = 0.15\n"
        ))
        .unwrap();
        let err = format!("{:#}", off.validate().unwrap_err());
        assert!(
            err.contains("[gan]") && err.contains("select_every"),
            "{err}"
        );
        let on: ChainConfig = toml::from_str(&format!(
            "{task}[gan]\nselect_every = 5\nselect_ckld_within = 0.2\n"
        ))
        .unwrap();
        on.validate().unwrap();
        let selection = on.grtp().unwrap().gan.selection.unwrap();
        assert_eq!((selection.every, selection.ckld_within), (5, Some(0.2)));
    }

    #[test]
    fn bad_values_name_their_section_and_key() {
        let task = "[[task]]\nname = \"a\"\nstore = \"a\"\n";
        for (section, line, key) in [
            ("predictor", "learning_rate = nan", "learning_rate"),
            ("predictor", "clip_norm = 0.0", "clip_norm"),
            ("gan", "lr_decay_start = 1.5", "lr_decay_start"),
            (
                "divergence",
                "mdn_learning_rate = -1.0",
                "mdn_learning_rate",
            ),
            ("baselines", "ewc_lambda = -1.0", "ewc_lambda"),
        ] {
            let c: ChainConfig = toml::from_str(&format!("{task}[{section}]\n{line}\n")).unwrap();
            let err = format!("{:#}", c.validate().unwrap_err());
            assert!(
                err.contains(&format!("[{section}]")) && err.contains(key),
                "{err}"
            );
        }
    }
}
