//! GRTP: the generative memory (R2GAN) evolves along the chain by LDM (GRTP-D) or LTM
//! (GRTP-T), and the task model learns from what it replays.
//!
//! Generators live in the run's `gan/` directory and are shared by the strategies that
//! use them: `single/<first task>` (the first task alone, the first merged generator of
//! both), `ldm/stage-k` and `ltm/stage-k` (merged over tasks 1..k; LTM's temporary
//! generator of task k in `ltm/stage-k/temporary`).
//!
//! Solvers: GRTP-D/T as the paper, a fresh task model trained on scenes the merged
//! generator draws for the current task's configurations; GRTP-D+R/T+R fine-tune the
//! previous task model on the real new scenes plus scenes the previous merged generator
//! draws from its condition bank (the old tasks' configurations).

use super::{FineTune, Stage, StageOutcome, Strategy};
use crate::generative::bank::ConditionBank;
use crate::generative::evolve::{evolve, Evolution, Merge};
use crate::generative::generator::Generator;
use crate::generative::options::{CheckedGan, GanOptions, MergeStart, ReplayMix};
use crate::generative::sample::{sample_task, scenes_for_training, SampleConditions};
use crate::generative::scenes::GanScenes;
use crate::generative::store::{
    self as genstore, discriminator_bytes, load_generator, weight_bytes,
};
use crate::predictor::training::Plain;
use crate::scenes::Split;
use crate::store::{self, Task};
use anyhow::Result;
use std::path::{Path, PathBuf};
use tch::nn::VarStore;

fn finished(dir: &Path, opts: &GanOptions) -> bool {
    genstore::read_card(dir).is_ok_and(|c| c.epochs >= opts.epochs && c.options == *opts)
}

/// The run's GAN settings with the seed of the generator `offset`.
fn seeded(grtp: &CheckedGan, offset: u64) -> CheckedGan {
    CheckedGan {
        gan: GanOptions {
            seed: grtp.gan.seed.wrapping_add(offset),
            ..grtp.gan
        },
        ..*grtp
    }
}

/// The generator of the first task alone.
fn first(stage: &Stage) -> Result<PathBuf> {
    let task = &stage.tasks[0];
    let dir = stage.gan_root.join("single").join(&task.manifest.name);
    let grtp = seeded(stage.grtp, 0);
    if !finished(&dir, &grtp.gan) {
        if !stage.quiet {
            eprintln!("GAN: single-task generator of {}", task.manifest.name);
        }
        evolve(task, None, &dir, &grtp, stage.device, stage.quiet)?;
    }
    Ok(dir)
}

/// The merged generator over tasks `0..=k`.
fn merged(stage: &Stage, evolution: Evolution, k: usize) -> Result<PathBuf> {
    if k == 0 {
        return first(stage);
    }
    let name = if evolution == Evolution::Ldm {
        "ldm"
    } else {
        "ltm"
    };
    let dir = stage.gan_root.join(name).join(format!("stage-{}", k + 1));
    let grtp = seeded(stage.grtp, 100 + k as u64);
    if !finished(&dir, &grtp.merge_options()) {
        let old = load_generator(&merged(stage, evolution, k - 1)?, stage.device)?;
        if !stage.quiet {
            eprintln!("GAN: {} merge of tasks 1..{}", name.to_uppercase(), k + 1);
        }
        let merge = Merge {
            old: &old,
            evolution,
            temporary: None,
        };
        evolve(
            &stage.tasks[k],
            Some(merge),
            &dir,
            &grtp,
            stage.device,
            stage.quiet,
        )?;
    }
    Ok(dir)
}

/// Samples `n` training scenes (plus the matching validation and test shares) from
/// the generator in `gen` into the task store `dir` and reads it back.
fn generated_task(
    stage: &Stage,
    gen: &Path,
    conditions: Option<&Task>,
    n: usize,
    dir: &Path,
) -> Result<Task> {
    if let Ok(task) = store::read_task(dir) {
        return Ok(task);
    }
    let gen = load_generator(gen, stage.device)?;
    let source = match conditions {
        Some(t) => SampleConditions::Task(t),
        None => SampleConditions::Bank,
    };
    let total = scenes_for_training(n);
    let name = format!("{}-replay", stage.task().manifest.name);
    let seed = stage.options().seed ^ 0x6E_7265_706C;
    let (mut manifest, scenes) =
        sample_task(&gen, source, total.max(10), &name, seed, stage.device)?;
    store::write_task(dir, &mut manifest, &scenes, true)?;
    store::read_task(dir)
}

pub(super) fn run(strategy: Strategy, stage: &Stage) -> Result<StageOutcome> {
    let evolution = match strategy {
        Strategy::GrtpD | Strategy::GrtpDReal => Evolution::Ldm,
        _ => Evolution::Ltm,
    };
    let k = stage.index;
    let task = stage.task();
    let train_scenes = match stage.train.max_train_scenes {
        0 => task.split_range(Split::Train).len(),
        cap => task.split_range(Split::Train).len().min(cap),
    };
    let memory_dir = merged(stage, evolution, k)?;
    let model = match strategy {
        Strategy::GrtpD | Strategy::GrtpT => {
            let replay = generated_task(
                stage,
                &memory_dir,
                Some(task),
                train_scenes,
                &stage.dir().join("replay"),
            )?;
            stage.fit(&[&replay], &mut Plain)?
        }
        _ if k == 0 => stage.first_model()?,
        _ => {
            let old = merged(stage, evolution, k - 1)?;
            let n = match stage.grtp.mix {
                ReplayMix::Paper => train_scenes,
                ReplayMix::Balanced => k * train_scenes,
            };
            let replay = generated_task(stage, &old, None, n, &stage.dir().join("replay"))?;
            stage.fit(&[task, &replay], &mut FineTune::of(stage))?
        }
    };
    let card = genstore::read_card(&memory_dir)?;
    let discriminator = kept_discriminator_bytes(stage.grtp);
    Ok(StageOutcome {
        model,
        memory_bytes: card.memory_bytes + discriminator,
        memory: format!(
            "{} generator{} + condition bank ({} scenes)",
            card.evolution,
            if discriminator > 0 {
                " + its discriminator"
            } else {
                ""
            },
            card.bank_scenes
        ),
    })
}

/// Bytes of the discriminator a chain keeps beside its generator: merges that
/// continue the old GAN need it (none when they start from scratch).
fn kept_discriminator_bytes(grtp: &CheckedGan) -> u64 {
    match grtp.merge_start {
        MergeStart::Old => discriminator_bytes(grtp.gan.discriminator),
        MergeStart::Scratch => 0,
    }
}

/// The memory budget matching the GRTP generator: the bytes of a generator of
/// `grtp`'s widths plus a condition bank of `first`, and of the discriminator kept
/// beside them when merges continue the old GAN.
pub fn generator_memory_bytes(grtp: &CheckedGan, first: &Task) -> Result<u64> {
    let vs = VarStore::new(tch::Device::Cpu);
    let _generator = Generator::new(&(vs.root() / "generator"), grtp.gan.generator);
    let scenes = GanScenes::from_task(first, Split::Train)?;
    let bank = ConditionBank::of_task(&scenes, 0, grtp.gan.bank_scenes, grtp.gan.seed);
    Ok(weight_bytes(&vs) + bank.bytes() + kept_discriminator_bytes(grtp))
}
