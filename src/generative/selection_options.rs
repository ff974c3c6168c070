//! When generator checkpoints are scored and how a scored epoch ranks
//! ([`SelectionOptions`], recorded in the generator card); the scoring itself is
//! [`super::selection`].

use crate::settings;
use anyhow::{ensure, Result};
use serde::{Deserialize, Serialize};

/// When and how generator checkpoints are scored.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SelectionOptions {
    /// Score after every this many epochs, and after the last.
    pub every: usize,
    /// Most generated scenes the scoring predictor learns from (its training split),
    /// and real ones its reference learns from; never more than the task has real
    /// training scenes (0: as many as it has, as `grtp gan eval` draws).
    pub scenes: usize,
    /// Most epochs of the scoring predictor.
    pub epochs: usize,
    /// Early-stopping patience of the scoring predictor (on generated validation
    /// scenes).
    #[serde(default = "default_patience")]
    pub patience: usize,
    /// Also score each epoch's CKLD(real validation ‖ generated) and keep, of the
    /// epochs whose TSTR is at most (1 + this) times the real reference, the one of
    /// lowest CKLD (when none is, the one of lowest TSTR). None: TSTR alone.
    #[serde(default)]
    pub ckld_within: Option<f64>,
}

/// The scoring predictor's patience of cards written before it could be set.
fn default_patience() -> usize {
    2
}

/// Scoring as `grtp gan eval` trains its predictors (all scenes, 30 epochs, patience
/// 5): an 8-epoch predictor on 4096 scenes, the earlier default, never converged and
/// missed harm that only a long-trained predictor learns (README, "Scoring checkpoints
/// as `gan eval` does").
impl Default for SelectionOptions {
    fn default() -> Self {
        SelectionOptions {
            every: 5,
            scenes: 0,
            epochs: 30,
            patience: 5,
            ckld_within: None,
        }
    }
}

/// Where a scored epoch ranks (see [`SelectionOptions::rank`]): epochs good enough by
/// TSTR first, by CKLD, then the others by TSTR.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rank {
    /// Whether the epoch failed the TSTR bar (or has no CKLD), so it ranks by TSTR
    /// after every epoch that passed.
    fallback: bool,
    /// Its CKLD (passed) or TSTR RMSE (fallback).
    value: f64,
}

impl Rank {
    /// Whether `self` ranks strictly before `other` (a NaN score ranks last).
    pub fn before(&self, other: &Rank) -> bool {
        self.fallback
            .cmp(&other.fallback)
            .then(self.key().total_cmp(&other.key()))
            .is_lt()
    }

    /// The value it ranks by, a NaN one as infinite.
    fn key(&self) -> f64 {
        if self.value.is_nan() {
            f64::INFINITY
        } else {
            self.value
        }
    }
}

impl SelectionOptions {
    /// Refuses settings no run can use.
    pub fn check(&self) -> Result<()> {
        settings::at_least("select_every", self.every, 1)?;
        ensure!(
            self.scenes == 0 || self.scenes >= 64,
            "{} must be 0 (as many as the task has real training scenes) or at least 64, not {}",
            settings::name("select_scenes"),
            self.scenes
        );
        settings::at_least("select_epochs", self.epochs, 1)?;
        settings::at_least("select_patience", self.patience, 1)?;
        if let Some(w) = self.ckld_within {
            settings::non_negative("select_ckld_within", w)?;
        }
        Ok(())
    }

    /// The rank of an epoch that scored `rmse_m` TSTR and `ckld` CKLD when the scoring
    /// predictor reaches `real_rmse_m` trained on real scenes: by TSTR alone, or with
    /// [`ckld_within`](Self::ckld_within) first the epochs within the bar, by CKLD.
    pub fn rank(&self, rmse_m: f64, ckld: Option<f64>, real_rmse_m: f64) -> Rank {
        match (self.ckld_within, ckld) {
            (Some(_), Some(c)) if self.ranks_by_ckld(rmse_m, real_rmse_m) => Rank {
                fallback: false,
                value: c,
            },
            (Some(_), _) => Rank {
                fallback: true,
                value: rmse_m,
            },
            (None, _) => Rank {
                fallback: false,
                value: rmse_m,
            },
        }
    }

    /// Whether an epoch that scored `rmse_m` TSTR ranks by its CKLD: with a
    /// [`ckld_within`](Self::ckld_within) bar that the TSTR meets against the real
    /// reference `real_rmse_m`. Only such epochs need a CKLD at all.
    pub fn ranks_by_ckld(&self, rmse_m: f64, real_rmse_m: f64) -> bool {
        self.ckld_within
            .is_some_and(|w| rmse_m <= (1.0 + w) * real_rmse_m)
    }

    /// The CKLD an epoch must get below to be selected, given the earlier epochs'
    /// `(TSTR, CKLD)` scores against the real reference `real_rmse_m`: the lowest CKLD
    /// of those within the bar (a NaN one counts as infinite). None without CKLD
    /// selection or while no epoch is within the bar: then any epoch may still win on
    /// its TSTR alone.
    pub fn ckld_to_beat(
        &self,
        earlier: impl IntoIterator<Item = (Option<f64>, Option<f64>)>,
        real_rmse_m: f64,
    ) -> Option<f64> {
        self.ckld_within?;
        earlier
            .into_iter()
            .filter_map(|(rmse, ckld)| Some(self.rank(rmse?, ckld, real_rmse_m)))
            .filter(|rank| !rank.fallback)
            .map(|rank| rank.key())
            .reduce(f64::min)
    }

    /// An epoch's `(TSTR, CKLD)`, computing only what can change the selection, so
    /// that the same epoch is selected as when every score is computed. With an epoch
    /// within the bar already (`to_beat`, [`Self::ckld_to_beat`]), the CKLD comes
    /// first: one not below `to_beat` loses whatever its TSTR, so that is skipped.
    /// Otherwise the TSTR comes first, and the CKLD only when it ranks the epoch
    /// ([`Self::ranks_by_ckld`]).
    pub fn score_lazily(
        &self,
        to_beat: Option<f64>,
        real_rmse_m: f64,
        tstr: impl FnOnce() -> Result<f64>,
        ckld: impl FnOnce() -> Result<f64>,
    ) -> Result<(Option<f64>, Option<f64>)> {
        match to_beat {
            Some(best) => {
                let c = ckld()?;
                let r = if c < best { Some(tstr()?) } else { None };
                Ok((r, Some(c)))
            }
            None => {
                let r = tstr()?;
                let c = if self.ranks_by_ckld(r, real_rmse_m) {
                    Some(ckld()?)
                } else {
                    None
                };
                Ok((Some(r), c))
            }
        }
    }

    /// Training scenes of the scoring predictor on a task of `real_train` real training
    /// scenes: `scenes`, at most (and with 0 exactly) `real_train`, so that generated
    /// and real scenes are scored at the same size.
    pub fn training_scenes(&self, real_train: usize) -> usize {
        match self.scenes {
            0 => real_train,
            n => n.min(real_train),
        }
    }

    /// Whether 1-based `epoch` of `epochs` is scored.
    pub fn scores(&self, epoch: usize, epochs: usize) -> bool {
        epoch.is_multiple_of(self.every) || epoch == epochs
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scoring_never_draws_more_scenes_than_the_task_has() {
        let with = |scenes| SelectionOptions {
            scenes,
            ..SelectionOptions::default()
        };
        assert_eq!(with(0).training_scenes(3084), 3084);
        assert_eq!(with(4096).training_scenes(3084), 3084);
        assert_eq!(with(1000).training_scenes(3084), 1000);
    }
}
