//! Settings of the predictor stage: [`TrainSettings`] are `grtp train`'s and `grtp
//! compare`'s flags and a chain config's `[predictor]` table, under the same names, and
//! resolve and check once into the [`TrainOptions`] every model card records.

use super::model::{Architecture, ModelConfig, Output, Pooling};
use crate::samples::Normalisation;
use crate::settings;
use anyhow::Result;
use serde::{Deserialize, Serialize};

/// How the task model is built and trained. Defaults are the measured best on real
/// traffic (docs/experiments.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, clap::Args)]
#[serde(default, deny_unknown_fields)]
pub struct TrainSettings {
    /// Predictor: the GRTP task model, or the CS-LSTM / S-LSTM baselines [grtp].
    #[arg(long, value_enum)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub architecture: Option<Architecture>,
    /// Model size: small (32/64/32/128) or large (64/256/64/256) [small].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub preset: Option<String>,
    /// Neighbour pooling of the task model.
    #[arg(long, value_enum, default_value_t = TrainSettings::default().pooling)]
    pub pooling: Pooling,
    /// Input scaling, and so the loss's weighting: metric (errors weighted as the RMSE
    /// does) or scene (per-scene max-abs, the reference's).
    #[arg(long, value_enum, default_value_t = TrainSettings::default().normalisation)]
    pub normalisation: Normalisation,
    /// What the decoder outputs: cv-residual (corrections to the Kalman CV
    /// extrapolation) or positions (the reference's).
    #[arg(long, value_enum, default_value_t = TrainSettings::default().output)]
    pub output: Output,
    /// Most epochs.
    #[arg(long, default_value_t = TrainSettings::default().epochs)]
    pub epochs: usize,
    /// Scenes per batch.
    #[arg(long, default_value_t = TrainSettings::default().batch_size)]
    pub batch_size: usize,
    /// Adam learning rate.
    #[arg(long, alias = "lr", default_value_t = TrainSettings::default().learning_rate)]
    pub learning_rate: f64,
    /// Learning-rate factor after each epoch without a better validation RMSE (1: off).
    #[arg(long, default_value_t = TrainSettings::default().lr_decay)]
    pub lr_decay: f64,
    /// Gradient-norm clip.
    #[arg(long, alias = "clip", default_value_t = TrainSettings::default().clip_norm)]
    pub clip_norm: f64,
    /// Early stopping: epochs without a better validation RMSE.
    #[arg(long, default_value_t = TrainSettings::default().patience)]
    pub patience: usize,
    /// Training scenes used per task (a fixed seeded subset, with the same share of
    /// its validation scenes; 0: all).
    #[arg(long, default_value_t = TrainSettings::default().max_train_scenes)]
    pub max_train_scenes: usize,
}

impl Default for TrainSettings {
    fn default() -> Self {
        TrainSettings {
            architecture: None,
            preset: None,
            pooling: Pooling::Mean,
            normalisation: Normalisation::Metric,
            output: Output::CvResidual,
            epochs: 20,
            batch_size: 128,
            learning_rate: 1e-3,
            lr_decay: 0.5,
            clip_norm: 10.0,
            patience: 3,
            max_train_scenes: 0,
        }
    }
}

impl TrainSettings {
    /// The model these settings build (architecture and preset as given, or grtp and
    /// small).
    pub fn model(&self) -> Result<ModelConfig> {
        Ok(ModelConfig {
            architecture: self.architecture.unwrap_or_default(),
            pooling: self.pooling,
            normalisation: self.normalisation,
            output: self.output,
            ..ModelConfig::preset(self.preset.as_deref().unwrap_or("small"))?
        })
    }

    /// The training options of these settings, seeded with `seed`, checked.
    pub fn check(&self, seed: u64) -> Result<TrainOptions> {
        self.options(self.model()?, seed)
    }

    /// The training options of `model` (whose pooling, normalisation and output these
    /// settings replace) with these settings, seeded with `seed`, checked: for callers
    /// that choose the architecture and size themselves, as `grtp compare` does.
    pub fn options(&self, model: ModelConfig, seed: u64) -> Result<TrainOptions> {
        let opts = TrainOptions {
            model: ModelConfig {
                pooling: self.pooling,
                normalisation: self.normalisation,
                output: self.output,
                ..model
            },
            epochs: self.epochs,
            batch_size: self.batch_size,
            learning_rate: self.learning_rate,
            lr_decay: self.lr_decay,
            clip_norm: self.clip_norm,
            patience: self.patience,
            seed,
            max_train_scenes: self.max_train_scenes,
        };
        opts.check()?;
        Ok(opts)
    }
}

/// Training settings; all of them are recorded in the model card.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TrainOptions {
    /// Model widths.
    pub model: ModelConfig,
    /// Most epochs.
    pub epochs: usize,
    /// Scenes per batch.
    pub batch_size: usize,
    /// Adam learning rate at the start.
    pub learning_rate: f64,
    /// Factor applied to the learning rate after every epoch that does not improve the
    /// validation RMSE (1 = constant rate).
    pub lr_decay: f64,
    /// Global gradient-norm limit.
    pub clip_norm: f64,
    /// Stop after this many epochs without a better validation RMSE.
    pub patience: usize,
    /// Seed of the initialisation and of the batch order.
    pub seed: u64,
    /// Training scenes used per task: a fixed seeded subset, with the same share of its
    /// validation scenes (0 = all).
    #[serde(default)]
    pub max_train_scenes: usize,
}

impl TrainOptions {
    /// Refuses settings no training can use, naming each by its key and flag.
    pub fn check(&self) -> Result<()> {
        settings::at_least("epochs", self.epochs, 1)?;
        settings::at_least("batch_size", self.batch_size, 1)?;
        settings::at_least("patience", self.patience, 1)?;
        settings::positive("learning_rate", self.learning_rate)?;
        settings::positive("clip_norm", self.clip_norm)?;
        anyhow::ensure!(
            self.lr_decay > 0.0 && self.lr_decay <= 1.0,
            "{} must be in (0, 1], not {}",
            settings::name("lr_decay"),
            self.lr_decay
        );
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flags(line: &str) -> Result<TrainSettings, clap::Error> {
        crate::settings::parse_flags(line)
    }

    #[test]
    fn flags_and_config_keys_share_names_and_defaults() {
        let cli = flags("").unwrap();
        let toml: TrainSettings = toml::from_str("").unwrap();
        assert_eq!(cli, toml);
        assert_eq!(cli, TrainSettings::default());
        assert_eq!(cli.model().unwrap(), ModelConfig::preset("small").unwrap());
        let set = flags("--learning-rate 2e-3 --clip-norm 5 --preset large").unwrap();
        let keys: TrainSettings =
            toml::from_str("learning_rate = 2e-3\nclip_norm = 5.0\npreset = \"large\"\n").unwrap();
        assert_eq!(set, keys);
        // The older short flags still read.
        assert_eq!(flags("--lr 2e-3 --clip 5 --preset large").unwrap(), set);
        let back: TrainSettings = toml::from_str(&toml::to_string(&set).unwrap()).unwrap();
        assert_eq!(back, set);
        assert!(toml::from_str::<TrainSettings>("lr = 1e-3\n").is_err());
    }

    #[test]
    fn meaningless_values_are_refused_with_their_names() {
        for (line, name) in [
            ("--learning-rate nan", "learning_rate"),
            ("--learning-rate 0", "learning_rate"),
            ("--learning-rate=-1", "learning_rate"),
            ("--clip-norm 0", "clip_norm"),
            ("--clip-norm inf", "clip_norm"),
            ("--lr-decay nan", "lr_decay"),
            ("--lr-decay 1.5", "lr_decay"),
            ("--epochs 0", "epochs"),
            ("--batch-size 0", "batch_size"),
            ("--patience 0", "patience"),
        ] {
            let e = flags(line).unwrap().check(1).unwrap_err().to_string();
            assert!(e.contains(name), "{line}: {e}");
        }
        let e = flags("--preset huge")
            .unwrap()
            .check(1)
            .unwrap_err()
            .to_string();
        assert!(e.contains("huge"), "{e}");
    }
}
