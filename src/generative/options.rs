//! Settings of a GAN training run ([`GanOptions`]) and of the replay it merges from
//! ([`ReplayMix`], [`ConditionSource`]), with the learning-rate schedule and the checks
//! that refuse settings no run can use.

use super::discriminator::DiscriminatorConfig;
use super::generator::{GeneratorConfig, GeneratorOutput};
use super::selection::SelectionOptions;
use anyhow::{ensure, Result};
use serde::{Deserialize, Serialize};

/// How the replayed share of a merge batch is sized.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum ReplayMix {
    /// Old:new = 1:1 at every merge, as the paper (older tasks halve each time).
    Paper,
    /// Every task seen so far gets an equal share: old = (k − 1)/k after k tasks.
    Balanced,
}

/// Where the conditions of the replayed (old-generator) scenes come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum ConditionSource {
    /// The current task's conditions (the reference).
    Current,
    /// The old generator's stored condition bank (old tasks' own configurations).
    Bank,
}

/// Every setting of a GAN run; recorded in the generator card.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GanOptions {
    /// Generator widths.
    pub generator: GeneratorConfig,
    /// Discriminator widths and pooling.
    pub discriminator: DiscriminatorConfig,
    /// Epochs (passes over the task's training scenes).
    pub epochs: usize,
    /// Scenes per batch.
    pub batch_size: usize,
    /// Adam learning rate of both networks.
    pub learning_rate: f64,
    /// One generator step every this many discriminator steps (the reference's 4).
    pub critic_steps: usize,
    /// Training scenes used per epoch (a seeded random subset; 0 = all).
    pub max_scenes: usize,
    /// Scenes kept in the generator's condition bank.
    pub bank_scenes: usize,
    /// Seed of initialisation, noise and batch order.
    pub seed: u64,
    /// Weight of feature matching in the generator loss: the squared distance between
    /// the batch means of the discriminator's joint features on real and generated
    /// scenes (0: the reference's adversarial loss alone).
    #[serde(default)]
    pub feature_matching: f64,
    /// Decay of an exponential moving average of the generator's weights, updated
    /// after every generator step (warmed up as `min(decay, (1 + t) / (10 + t))` after
    /// t steps); the generator files then hold the average (default 0.995). 0: no
    /// average, the files hold the trained weights (the reference).
    #[serde(default)]
    pub ema_decay: f64,
    /// Fraction of the epochs after which both learning rates fall linearly, epoch by
    /// epoch, toward 0 at the end of the last (1: constant, the reference).
    #[serde(default = "GanOptions::constant_learning_rate")]
    pub lr_decay_start: f64,
    /// Checkpoint selection by validation TSTR (None: the generator files hold the
    /// last epoch, the reference). Single-task runs only.
    #[serde(default)]
    pub selection: Option<SelectionOptions>,
}

impl Default for GanOptions {
    fn default() -> Self {
        GanOptions {
            generator: GeneratorConfig::default(),
            discriminator: DiscriminatorConfig::default(),
            epochs: 30,
            batch_size: 512,
            learning_rate: 1e-4,
            critic_steps: 4,
            max_scenes: 0,
            bank_scenes: 2048,
            seed: 1,
            feature_matching: 0.0,
            ema_decay: 0.995,
            lr_decay_start: 1.0,
            selection: None,
        }
    }
}

impl GanOptions {
    fn constant_learning_rate() -> f64 {
        1.0
    }

    /// The learning rate of 1-based `epoch`: `learning_rate` until the fraction
    /// `lr_decay_start` of the epochs has passed, then falling linearly so that it
    /// would reach 0 at the end of the last epoch.
    pub fn learning_rate_at(&self, epoch: usize) -> f64 {
        let done = (epoch - 1) as f64 / self.epochs as f64;
        if done < self.lr_decay_start {
            self.learning_rate
        } else {
            self.learning_rate * (1.0 - done) / (1.0 - self.lr_decay_start)
        }
    }

    /// Refuses settings no run can use (the learning rate is left to the divergence
    /// guard).
    pub fn check(&self) -> Result<()> {
        ensure!(
            self.epochs >= 1 && self.batch_size >= 2 && self.critic_steps >= 1,
            "GAN epochs, critic steps must be ≥ 1 and the batch ≥ 2 scenes"
        );
        ensure!(
            (0.0..1.0).contains(&self.ema_decay),
            "the generator weight-average decay must be in [0, 1), not {}",
            self.ema_decay
        );
        ensure!(
            self.feature_matching.is_finite() && self.feature_matching >= 0.0,
            "the feature-matching weight must be a finite number ≥ 0, not {}",
            self.feature_matching
        );
        ensure!(
            (0.0..=1.0).contains(&self.lr_decay_start),
            "the learning-rate decay start must be a fraction of the epochs in [0, 1], not {}",
            self.lr_decay_start
        );
        ensure!(
            !self.generator.velocity_condition
                || self.generator.output == GeneratorOutput::Anchored,
            "a velocity condition needs the anchored generator output (--generator-output \
             anchored): only there are windows in the grid units the velocity is given in"
        );
        ensure!(
            !self.generator.acceleration_condition || self.generator.velocity_condition,
            "an acceleration condition needs the velocity condition too (--velocity-condition): \
             the bent history is then tilted back to its mean velocity"
        );
        ensure!(
            !self.generator.acceleration_persistence
                || self.generator.output == GeneratorOutput::Anchored,
            "acceleration persistence needs the anchored generator output (--generator-output \
             anchored): only there is the second axis lengthways"
        );
        if let Some(s) = &self.selection {
            s.check()?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn learning_rate_is_constant_then_falls_linearly() {
        let opts = GanOptions {
            epochs: 10,
            learning_rate: 1e-3,
            lr_decay_start: 0.6,
            ..GanOptions::default()
        };
        let lr: Vec<f64> = (1..=10).map(|e| opts.learning_rate_at(e)).collect();
        assert!(lr[..6].iter().all(|&r| r == 1e-3), "{lr:?}");
        // Epochs 7–10 start 60 %, 70 %, 80 %, 90 % into the run: 4/4, 3/4, 2/4, 1/4.
        for (k, want) in [1.0, 0.75, 0.5, 0.25].into_iter().enumerate() {
            assert!((lr[6 + k] - 1e-3 * want).abs() < 1e-12, "{lr:?}");
        }
        let constant = GanOptions::default();
        assert!((1..=30).all(|e| constant.learning_rate_at(e) == constant.learning_rate));
        for bad in [-0.1, 1.5, f64::NAN] {
            let o = GanOptions {
                lr_decay_start: bad,
                ..GanOptions::default()
            };
            assert!(o.check().is_err(), "{bad} accepted");
        }
    }
}
