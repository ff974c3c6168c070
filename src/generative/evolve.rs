//! One generator step of a lifelong chain, the same for `grtp gan train` and the GRTP
//! strategies: a task learned alone, or learned into the long-term generator of the
//! earlier tasks by LDM (real new scenes) or LTM (a temporary generator's scenes).

use super::options::{CheckedGan, MergeStart};
use super::replay::Replay;
use super::store::{load_generator, GeneratorCard, LoadedGenerator};
use super::training::train_gan;
use crate::store::Task;
use anyhow::{ensure, Result};
use std::path::Path;
use tch::Device;

/// How a new task enters an existing generator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Evolution {
    /// Old-generator samples + real scenes of the new task (GRTP-D).
    Ldm,
    /// Old-generator samples + samples of a temporary generator of the new task (GRTP-T).
    Ltm,
}

/// The long-term generator a task is merged into, and how.
pub struct Merge<'a> {
    /// The generator of the earlier tasks.
    pub old: &'a LoadedGenerator,
    /// LDM or LTM.
    pub evolution: Evolution,
    /// LTM: the temporary generator of the new task (None: trained first into
    /// `out/temporary` with [`CheckedGan::temporary_options`], from the old GAN when
    /// merges start from it).
    pub temporary: Option<&'a LoadedGenerator>,
}

/// Trains the generator of `task` into `out` (resuming an unfinished run there): alone
/// when `merge` is None, else evolved from `merge.old`. Checkpoint selection applies
/// to single-task generators and LTM's temporary one: a merge cannot be selected,
/// because the earlier tasks' validation scenes are gone.
pub fn evolve(
    task: &Task,
    merge: Option<Merge>,
    out: &Path,
    stage: &CheckedGan,
    device: Device,
    quiet: bool,
) -> Result<GeneratorCard> {
    let Some(merge) = merge else {
        return train_gan(task, None, None, out, &stage.gan, device, quiet);
    };
    ensure!(
        merge.evolution == Evolution::Ltm || merge.temporary.is_none(),
        "a temporary generator is LTM's; LDM merges the real scenes of the new task"
    );
    let start = (stage.merge_start == MergeStart::Old).then_some(merge.old);
    let trained;
    let temporary = match (merge.evolution, merge.temporary) {
        (Evolution::Ldm, _) => None,
        (Evolution::Ltm, Some(t)) => Some(t),
        (Evolution::Ltm, None) => {
            let dir = out.join(super::store::TEMPORARY_DIR);
            if !quiet {
                eprintln!(
                    "LTM: training the temporary generator of {} first",
                    task.manifest.name
                );
            }
            let options = stage.temporary_options();
            train_gan(task, None, start, &dir, &options, device, quiet)?;
            trained = load_generator(&dir, device)?;
            Some(&trained)
        }
    };
    let replay = Replay {
        old: &merge.old.generator,
        old_bank: &merge.old.bank,
        old_covers: &merge.old.card.covers,
        temporary: temporary.map(|t| &t.generator),
        mix: stage.mix,
        conditions: stage.conditions,
    };
    train_gan(
        task,
        Some(&replay),
        start,
        out,
        &stage.merge_options(),
        device,
        quiet,
    )
}
