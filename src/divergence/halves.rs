//! The two halves of a task, and the CKLD between MDNs fitted on them: the floor a
//! perfect copy of the task would score, so the resolution of the CKLD matrix.

use super::{check, ckld_conditions, ckld_matrix, mdn, task_mdn, CkldReport};
use crate::scenes::Split;
use crate::store::Task;
use anyhow::Result;
use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};
use std::path::Path;
use tch::Device;

/// Which of a task's training and validation scenes an MDN is fitted on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FitScenes {
    /// All of them (up to `max_fit_scenes`).
    #[default]
    All,
    /// Every other block of each split in time order, from the first (see
    /// [`HALF_BLOCKS`]).
    FirstHalf,
    /// The blocks in between, from the second.
    SecondHalf,
}

/// Blocks in each half of [`FitScenes`]: each split is cut, in time order, into
/// twice as many blocks of equal count, and the halves take alternate ones.
/// Contiguous blocks keep the overlapping windows of one vehicle mostly within one
/// half, and alternating them shares slow drift between both.
pub const HALF_BLOCKS: usize = 10;

impl FitScenes {
    /// Indices, within `split`, of the scenes of `task` this selection keeps
    /// (ascending).
    pub fn scene_ids(self, task: &Task, split: Split) -> Vec<i64> {
        let range = task.split_range(split);
        let parity = match self {
            FitScenes::All => return (0..range.len() as i64).collect(),
            FitScenes::FirstHalf => 0,
            FitScenes::SecondHalf => 1,
        };
        let s = &task.scenes;
        let mut order: Vec<usize> = range.clone().collect();
        order.sort_by(|&a, &b| {
            s.source(a)
                .cmp(&s.source(b))
                .then(s.time_s[a].total_cmp(&s.time_s[b]))
        });
        let n = order.len();
        let mut ids: Vec<i64> = order
            .iter()
            .enumerate()
            .filter(|&(k, _)| (k * 2 * HALF_BLOCKS / n.max(1)) % 2 == parity)
            .map(|(_, &i)| (i - range.start) as i64)
            .collect();
        ids.sort_unstable();
        ids
    }

    /// Suffix of the cached fit's file names, and of its label in reports.
    pub(super) fn suffix(self) -> &'static str {
        match self {
            FitScenes::All => "",
            FitScenes::FirstHalf => ".half-1",
            FitScenes::SecondHalf => ".half-2",
        }
    }
}

/// CKLD between MDNs fitted on the two halves of one task ([`FitScenes`]): about what
/// a perfect copy of the task would score against it, so the resolution of the
/// matrix for that task (from fits on half its scenes, when it has fewer than twice
/// `max_fit_scenes`; fewer scenes make sharper-edged fits and a higher floor).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FloorEntry {
    /// Task name.
    pub name: String,
    /// Training conditions of each half's MDN.
    pub train_conditions: [usize; 2],
    /// Epochs each half's MDN was fitted for.
    pub fit_epochs: [usize; 2],
    /// CKLD(half 1 ‖ half 2) and CKLD(half 2 ‖ half 1), over the task's test
    /// conditions.
    pub ckld: [f64; 2],
    /// Their Monte-Carlo standard errors.
    pub standard_error: [f64; 2],
    /// Seconds spent fitting the halves (0 for cached fits).
    pub fit_seconds: f64,
}

impl CkldReport {
    /// Adds the floor of each of `tasks`: MDNs fitted (or reused from `cache`) on its
    /// two halves ([`FitScenes::FirstHalf`], [`FitScenes::SecondHalf`]) with the
    /// report's own settings, and the CKLD between them over the test conditions its
    /// matrix row uses. Their fit time is added to the report's.
    pub fn add_floors(
        &mut self,
        tasks: &[&Task],
        cache: &Path,
        device: Device,
        quiet: bool,
    ) -> Result<()> {
        let opts = &self.options;
        check(tasks, opts)?;
        let bar = crate::progress::bar(1, mdn::FIT_BAR, quiet);
        let mut entries = Vec::new();
        for (i, task) in tasks.iter().enumerate() {
            let (mut models, mut cards, mut fit_seconds) = (Vec::new(), Vec::new(), 0.0);
            for (h, half) in [FitScenes::FirstHalf, FitScenes::SecondHalf]
                .into_iter()
                .enumerate()
            {
                bar.set_prefix(format!(
                    "{}/{} {} half {}",
                    i + 1,
                    tasks.len(),
                    task.manifest.name,
                    h + 1
                ));
                let (mdn, card, cached) = task_mdn(task, half, opts, cache, device, &bar)?;
                if !cached {
                    fit_seconds += card.seconds;
                }
                models.push(mdn);
                cards.push(card);
            }
            let x = ckld_conditions(task, Split::Test, opts)?;
            let rows = ProgressBar::hidden();
            let conditions = [x.shallow_clone(), x];
            let (m, se) = ckld_matrix(
                &models,
                &conditions,
                opts.mc_samples,
                opts.fit.seed,
                device,
                &rows,
            );
            entries.push(FloorEntry {
                name: task.manifest.name.clone(),
                train_conditions: [cards[0].train_conditions, cards[1].train_conditions],
                fit_epochs: [cards[0].log.len(), cards[1].log.len()],
                ckld: [m[0][1], m[1][0]],
                standard_error: [se[0][1], se[1][0]],
                fit_seconds,
            });
        }
        bar.finish_and_clear();
        self.fit_seconds += entries.iter().map(|f| f.fit_seconds).sum::<f64>();
        self.floor = entries;
        Ok(())
    }
}

/// The floors as a Markdown table with a line on what they are (empty without
/// floors).
pub(super) fn floor_table(floor: &[FloorEntry]) -> String {
    if floor.is_empty() {
        return String::new();
    }
    let mut s = String::from(
        "\nFloor: CKLD between MDNs fitted on the two halves of each task (alternate \
         twentieths in time order), what a perfect copy of the task would score.\n\n\
         | task | half 1 ‖ half 2 | half 2 ‖ half 1 | training scenes per half | fit epochs |\n\
         |---|---:|---:|---:|---:|\n",
    );
    for f in floor {
        s += &format!(
            "| {} | {:.2} ± {:.2} | {:.2} ± {:.2} | {} / {} | {} / {} |\n",
            f.name,
            f.ckld[0],
            f.standard_error[0],
            f.ckld[1],
            f.standard_error[1],
            f.train_conditions[0],
            f.train_conditions[1],
            f.fit_epochs[0],
            f.fit_epochs[1]
        );
    }
    s
}
