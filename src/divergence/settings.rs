//! Settings of the CKLD stage: [`DivergenceSettings`] are `grtp divergence`'s (and
//! `grtp gan eval`'s) flags and a chain config's `[divergence]` table, under the same
//! names, and resolve and check once into the [`DivergenceOptions`] every MDN card
//! records.

use super::condition::ConditionParams;
use super::mdn::FitOptions;
use super::DivergenceOptions;
use crate::settings;
use anyhow::{ensure, Result};
use serde::{Deserialize, Serialize};

/// How conditions are built, MDNs fitted and CKLD estimated. Defaults are
/// [`DivergenceOptions::default`]: the paper's MDN with the changes that let CKLD
/// resolve two simulations of one preset (docs/experiments.md).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, clap::Args)]
#[serde(default, deny_unknown_fields)]
pub struct DivergenceSettings {
    /// Chain configs only: compute Table I (the CKLD matrix of the chain's tasks).
    #[arg(skip = true)]
    pub enabled: bool,
    /// Vehicles in the Laplacian, target included (n_v).
    #[arg(long, alias = "nv", default_value_t = D.condition.vehicles)]
    pub vehicles: usize,
    /// Eigenvectors of the largest eigenvalues kept (k).
    #[arg(long, default_value_t = D.condition.eigenvectors)]
    pub eigenvectors: usize,
    /// Time decay λ of the Laplacian's distance weights.
    #[arg(long, default_value_t = D.condition.decay)]
    pub decay: f64,
    /// Gaussian components of each MDN.
    #[arg(long, alias = "components", default_value_t = D.components)]
    pub mdn_components: i64,
    /// Width of the MDN's two tanh layers.
    #[arg(long, alias = "hidden", default_value_t = D.hidden)]
    pub mdn_hidden: i64,
    /// Floor added to every σ (normalised units).
    #[arg(long, default_value_t = D.min_sigma)]
    pub min_sigma: f64,
    /// Most MDN epochs (early stopping on validation NLL ends converged fits first).
    #[arg(long, default_value_t = D.fit.epochs)]
    #[serde(alias = "epochs")]
    pub mdn_epochs: usize,
    /// Early stopping: MDN epochs without a better validation NLL.
    #[arg(long, default_value_t = D.fit.patience)]
    #[serde(alias = "patience")]
    pub mdn_patience: usize,
    /// MDN batch size.
    #[arg(long, default_value_t = D.fit.batch_size)]
    pub mdn_batch_size: usize,
    /// MDN Adam learning rate.
    #[arg(long, alias = "mdn-lr", default_value_t = D.fit.learning_rate)]
    pub mdn_learning_rate: f64,
    /// Weight of the L2-norm penalty on the MDN heads (the reference's 0.1).
    #[arg(long, alias = "head-l2", default_value_t = D.fit.head_l2)]
    pub mdn_head_l2: f64,
    /// Global gradient-norm clip of the MDN fit (0: none, as the reference).
    #[arg(long, default_value_t = D.fit.clip_norm)]
    pub mdn_clip_norm: f64,
    /// Training and validation scenes per task for each fit (seeded random subsets; 0:
    /// all): the size CKLD's resolution was measured with.
    #[arg(long, default_value_t = D.max_fit_scenes)]
    pub max_fit_scenes: usize,
    /// Test conditions per task the CKLD is averaged over (seeded subset; 0: all).
    #[arg(long, default_value_t = D.conditions)]
    pub conditions: usize,
    /// Monte-Carlo samples per condition.
    #[arg(long, default_value_t = D.mc_samples)]
    pub mc_samples: i64,
}

/// The defaults every field starts from.
const D: DivergenceOptions = DivergenceOptions::DEFAULT;

impl Default for DivergenceSettings {
    fn default() -> Self {
        DivergenceSettings {
            enabled: true,
            vehicles: D.condition.vehicles,
            eigenvectors: D.condition.eigenvectors,
            decay: D.condition.decay,
            mdn_components: D.components,
            mdn_hidden: D.hidden,
            min_sigma: D.min_sigma,
            mdn_epochs: D.fit.epochs,
            mdn_patience: D.fit.patience,
            mdn_batch_size: D.fit.batch_size,
            mdn_learning_rate: D.fit.learning_rate,
            mdn_head_l2: D.fit.head_l2,
            mdn_clip_norm: D.fit.clip_norm,
            max_fit_scenes: D.max_fit_scenes,
            conditions: D.conditions,
            mc_samples: D.mc_samples,
        }
    }
}

impl DivergenceSettings {
    /// The options of these settings, seeded with `seed`, checked.
    pub fn check(&self, seed: u64) -> Result<DivergenceOptions> {
        let opts = DivergenceOptions {
            condition: ConditionParams {
                vehicles: self.vehicles,
                eigenvectors: self.eigenvectors,
                decay: self.decay,
                ..D.condition
            },
            hidden: self.mdn_hidden,
            components: self.mdn_components,
            min_sigma: self.min_sigma,
            fit: FitOptions {
                epochs: self.mdn_epochs,
                patience: self.mdn_patience,
                batch_size: self.mdn_batch_size,
                learning_rate: self.mdn_learning_rate,
                head_l2: self.mdn_head_l2,
                clip_norm: self.mdn_clip_norm,
                seed,
            },
            max_fit_scenes: self.max_fit_scenes,
            conditions: self.conditions,
            mc_samples: self.mc_samples,
        };
        opts.check()?;
        Ok(opts)
    }
}

impl DivergenceOptions {
    /// Refuses settings no fit can use, naming each by its key and flag.
    pub fn check(&self) -> Result<()> {
        self.condition.validate()?;
        let positive_count = |key: &str, v: i64| {
            ensure!(
                v >= 1,
                "{} must be at least 1, not {v}",
                settings::name(key)
            );
            Ok(())
        };
        positive_count("mdn_components", self.components)?;
        positive_count("mdn_hidden", self.hidden)?;
        positive_count("mc_samples", self.mc_samples)?;
        settings::positive("min_sigma", self.min_sigma)?;
        let f = &self.fit;
        settings::at_least("mdn_epochs", f.epochs, 1)?;
        settings::at_least("mdn_patience", f.patience, 1)?;
        settings::at_least("mdn_batch_size", f.batch_size, 1)?;
        settings::positive("mdn_learning_rate", f.learning_rate)?;
        settings::non_negative("mdn_head_l2", f.head_l2)?;
        settings::non_negative("mdn_clip_norm", f.clip_norm)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flags(line: &str) -> DivergenceSettings {
        crate::settings::parse_flags(line).unwrap()
    }

    #[test]
    fn one_default_for_flags_config_and_library() {
        let d = flags("");
        assert_eq!(d, DivergenceSettings::default());
        assert_eq!(d, toml::from_str::<DivergenceSettings>("").unwrap());
        assert_eq!(d.check(1).unwrap(), DivergenceOptions::default());
        let old: DivergenceSettings = toml::from_str("epochs = 60\npatience = 4\n").unwrap();
        assert_eq!((old.mdn_epochs, old.mdn_patience), (60, 4));
        assert_eq!(
            flags("--nv 4 --mdn-lr 1e-3"),
            flags("--vehicles 4 --mdn-learning-rate 1e-3")
        );
    }

    #[test]
    fn meaningless_values_are_refused_with_their_names() {
        for (line, name) in [
            ("--mdn-learning-rate nan", "mdn_learning_rate"),
            ("--mdn-learning-rate 0", "mdn_learning_rate"),
            ("--min-sigma 0", "min_sigma"),
            ("--mdn-epochs 0", "mdn_epochs"),
            ("--mc-samples 0", "mc_samples"),
            ("--eigenvectors 9", "eigenvectors"),
            ("--decay 0", "decay"),
        ] {
            let e = flags(line).check(1).unwrap_err().to_string();
            assert!(e.contains(name), "{line}: {e}");
        }
    }
}
