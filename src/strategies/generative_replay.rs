//! GRTP: the generative memory (R2GAN) evolves along the chain by LDM (GRTP-D) or LTM
//! (GRTP-T), and the task model learns from what it replays.
//!
//! Generators live in the run's `gan/` directory and are shared by the strategies that
//! use them: `single/<first task>` (the first task alone, the first merged generator of
//! both), `ldm/stage-k` and `ltm/stage-k` (merged over tasks 1..k; LTM's temporary
//! generator of task k in `ltm/stage-k/temporary`).
//!
//! Solvers: GRTP-D/T's task model learns the merged generator's scenes only. The
//! paper's solver is a fresh model of the current task's configurations; by default
//! (`solver_scenes = "every-task"`) it learns as many more per earlier task from the
//! condition bank, continuing from the solver of the stage before. GRTP-D+R/T+R
//! fine-tune the previous task model on the real new scenes plus scenes the previous
//! merged generator draws from its condition bank (the old tasks' configurations). A
//! merge is kept only when its solvers (of its current-task scenes alone, and
//! GRTP-D/T's) are not far worse than CV ([`verdict`]).

use super::{FineTune, SolverScenes, Stage, StageOutcome, Strategy};
use crate::atomic;
use crate::baseline::{self, CvParams, CvVariant};
use crate::generative::bank::ConditionBank;
use crate::generative::evolve::{evolve, Evolution, Merge};
use crate::generative::generator::Generator;
use crate::generative::options::{CheckedGan, GanOptions, MergeStart, ReplayMix};
use crate::generative::sample::{sample_task, scenes_for_training, DrawnSplits, SampleConditions};
use crate::generative::scenes::GanScenes;
use crate::generative::store::{
    self as genstore, discriminator_bytes, load_generator, weight_bytes,
};
use crate::predictor::training::train_with;
use crate::predictor::{checkpoint, inference, Precision};
use crate::scenes::Split;
use crate::store::{self, Task};
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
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

/// The generator of the first task alone, trained when missing. Every GRTP strategy
/// needs it, and a chain in several jobs trains it in one job ahead of that job's
/// strategies; a job (or a hand-started run) that needs it meanwhile waits.
pub fn first_generator(stage: &Stage) -> Result<PathBuf> {
    let task = &stage.tasks[0];
    let single = stage.gan_root.join("single");
    let dir = single.join(&task.manifest.name);
    let grtp = seeded(stage.grtp, 0);
    if finished(&dir, &grtp.gan) {
        return Ok(dir);
    }
    let _training = atomic::Exclusive::wait(&single, &task.manifest.name)?;
    if !finished(&dir, &grtp.gan) {
        if !stage.quiet {
            eprintln!("GAN: single-task generator of {}", task.manifest.name);
        }
        evolve(task, None, &dir, &grtp, stage.device, stage.quiet)?;
    }
    Ok(dir)
}

/// The generator the chain keeps after task `k`: the merge of task `k` into the one
/// kept after task `k − 1` when that merge passes the guard ([`verdict`]), otherwise
/// the one kept after task `k − 1` itself.
fn merged(stage: &Stage, evolution: Evolution, k: usize) -> Result<PathBuf> {
    if k == 0 {
        return first_generator(stage);
    }
    let previous = merged(stage, evolution, k - 1)?;
    let dir = merge_dir(stage, evolution, k);
    let grtp = seeded(stage.grtp, 100 + k as u64);
    let mut covers = genstore::read_card(&previous)?.covers;
    covers.push(store::TaskRef::of(&stage.tasks[k]));
    if genstore::written_covers(&dir).is_some_and(|c| c != covers) {
        // Merged into another generator than the one now kept (a run of an earlier
        // version, or one whose earlier verdict differed).
        atomic::discard(&dir)?;
    }
    if !finished(&dir, &grtp.merge_options()) {
        let old = load_generator(&previous, stage.device)?;
        if !stage.quiet {
            eprintln!(
                "GAN: {} merge of tasks 1..{}",
                evolution_name(evolution).to_uppercase(),
                k + 1
            );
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
    Ok(if verdict(stage, evolution, k, &dir)?.kept {
        dir
    } else {
        previous
    })
}

fn evolution_name(evolution: Evolution) -> &'static str {
    match evolution {
        Evolution::Ldm => "ldm",
        Evolution::Ltm => "ltm",
    }
}

/// Where the merge of task `k` (1-based stage `k + 1`) is written.
fn merge_dir(stage: &Stage, evolution: Evolution, k: usize) -> PathBuf {
    stage
        .gan_root
        .join(evolution_name(evolution))
        .join(format!("stage-{}", k + 1))
}

/// The guard's verdict on a merge, written beside it (`guard.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MergeVerdict {
    /// The task merged in.
    pub task: String,
    /// RMSE (m) at the last horizon on its real validation scenes of the solver that
    /// learned the merged generator's scenes of it alone ([`solver`] with
    /// [`SolverScenes::Current`]).
    pub current_solver_rmse_m: f64,
    /// The same of GRTP-D/T's solver, which also learned the bank's shares of the
    /// earlier tasks, continuing from the solver of the stage before (with
    /// `solver_scenes = "every-task"`); absent with `"current"`, where the two solvers
    /// are one, and when the first solver already failed. (Verdicts before 2026-12-25's
    /// twelfth session named a solver trained afresh `every_task_solver_rmse_m`: they
    /// are judged again.)
    #[serde(default)]
    pub continued_solver_rmse_m: Option<f64>,
    /// The Kalman CV's on the same scenes.
    pub cv_rmse_m: f64,
    /// The largest solver / CV ratio a kept merge may have (0: every merge is kept).
    pub max_cv_ratio: f64,
    /// What GRTP-D/T's solver learns in the run.
    pub solver_scenes: SolverScenes,
    /// Whether the chain keeps the merge.
    pub kept: bool,
}

impl MergeVerdict {
    /// The larger of the solvers' RMSE over the Kalman CV's.
    pub fn worst_cv_ratio(&self) -> f64 {
        self.current_solver_rmse_m
            .max(self.continued_solver_rmse_m.unwrap_or(f64::NEG_INFINITY))
            / self.cv_rmse_m
    }

    /// Whether it was judged as a run with these settings judges.
    fn judged_as(&self, max_cv_ratio: f64, solver_scenes: SolverScenes) -> bool {
        let first_failed = self.current_solver_rmse_m > self.max_cv_ratio * self.cv_rmse_m;
        let complete = solver_scenes == SolverScenes::Current
            || self.continued_solver_rmse_m.is_some()
            || first_failed;
        self.max_cv_ratio == max_cv_ratio && self.solver_scenes == solver_scenes && complete
    }
}

/// Judges the merge of task `k` in `dir`: a merge is kept unless a solver of its scenes
/// on task `k`'s real validation scenes is worse than `merge_max_cv_ratio` times the
/// Kalman CV's (a predictor of corrections to CV that is far worse than CV has learned
/// something broken; such merges were bad on the earlier tasks too). Those scenes are
/// what the chain legitimately holds at that stage. Two solvers are judged, and both
/// must pass: one of the merge's scenes of task `k` alone (the reference's solver), and
/// with `solver_scenes = "every-task"` GRTP-D/T's own, which also learns the bank's
/// shares of the earlier tasks, continuing from the stage before's (trained only when
/// the first passes). Those shares lift it on task `k` too and hid a merge that learned
/// task `k` poorly (seed 1's LDM merge of urban-merge: 5.95 m alone, 5.08 m with the
/// bank, CV 4.45 m). A task without validation scenes keeps its merge.
fn verdict(stage: &Stage, evolution: Evolution, k: usize, dir: &Path) -> Result<MergeVerdict> {
    let task = &stage.tasks[k];
    let max_cv_ratio = stage.settings.merge_max_cv_ratio;
    let solver_scenes = stage.settings.solver_scenes;
    if max_cv_ratio == 0.0 || task.split_range(Split::Val).is_empty() {
        // Off, or nothing to judge on.
        return Ok(MergeVerdict {
            task: task.manifest.name.clone(),
            current_solver_rmse_m: f64::NAN,
            continued_solver_rmse_m: None,
            cv_rmse_m: f64::NAN,
            max_cv_ratio,
            solver_scenes,
            kept: true,
        });
    }
    // Verdicts of earlier versions (without the current solver's RMSE) do not parse.
    if let Some(v) = read_verdict(dir).filter(|v| v.judged_as(max_cv_ratio, solver_scenes)) {
        // Judged before (a merge's directory is discarded when what it merged into
        // changes, so its verdict stands).
        return Ok(v);
    }
    let validation_rmse = |scenes: SolverScenes| -> Result<f64> {
        let model_dir = solver(stage, evolution, k, dir, scenes)?;
        let (_vs, model, _) = checkpoint::load_model(&model_dir, stage.device, Precision::F32)?;
        Ok(inference::evaluate(&model, task, Split::Val, stage.device)?.last_rmse_m())
    };
    let cv_rmse_m = baseline::evaluate(task, Split::Val, CvVariant::Kalman, &CvParams::default())?
        .last_rmse_m();
    let bar = max_cv_ratio * cv_rmse_m;
    let current_solver_rmse_m = validation_rmse(SolverScenes::Current)?;
    let continued_solver_rmse_m = match solver_scenes {
        SolverScenes::EveryTask if current_solver_rmse_m <= bar => {
            Some(validation_rmse(SolverScenes::EveryTask)?)
        }
        _ => None,
    };
    let verdict = MergeVerdict {
        task: task.manifest.name.clone(),
        current_solver_rmse_m,
        continued_solver_rmse_m,
        cv_rmse_m,
        max_cv_ratio,
        solver_scenes,
        kept: current_solver_rmse_m <= bar && continued_solver_rmse_m.is_none_or(|r| r <= bar),
    };
    atomic::write_file(&dir.join(GUARD_FILE), &serde_json::to_vec_pretty(&verdict)?)?;
    if !verdict.kept && !stage.quiet {
        eprintln!(
            "GAN: the merge of {} is not kept: a solver of it reaches {:.2}× the Kalman CV's {:.2} m on validation (merge_max_cv_ratio {})",
            verdict.task,
            verdict.worst_cv_ratio(),
            cv_rmse_m,
            max_cv_ratio
        );
    }
    Ok(verdict)
}

/// The guard's file beside a merged generator.
const GUARD_FILE: &str = "guard.json";

/// The verdict written beside the merged generator in `dir`, if any.
fn read_verdict(dir: &Path) -> Option<MergeVerdict> {
    serde_json::from_slice(&std::fs::read(dir.join(GUARD_FILE)).ok()?).ok()
}

/// A task model for stage `k` learned from generator `gen` alone, on scenes `gen` draws
/// for task `k`'s training configurations: with [`SolverScenes::Current`] a fresh model
/// (the paper's solver); with [`SolverScenes::EveryTask`] one more share per earlier
/// task drawn from its condition bank, starting from the stage-`k − 1` solver of the
/// generator `evolution` kept then. GRTP-D/T's at stage `k` when the chain keeps `gen`
/// after task `k` (with the run's `solver_scenes`), and the guard's (with `current`).
/// Kept beside the generator (`solver-stage-<k + 1>[-continued]/`), where both rows and
/// the guard find it; the current task's share, which both learn, in
/// `solver-stage-<k + 1>/replay`.
fn solver(
    stage: &Stage,
    evolution: Evolution,
    k: usize,
    gen: &Path,
    scenes: SolverScenes,
) -> Result<PathBuf> {
    let root = solver_dir(gen, k, scenes);
    // GRTP-D/T's solver continues from the one of the stage before, which learned the
    // generator kept then (trained here if another row's job has not yet).
    let start = match scenes {
        SolverScenes::EveryTask if k > 0 => {
            let previous = merged(stage, evolution, k - 1)?;
            Some(solver(stage, evolution, k - 1, &previous, scenes)?)
        }
        _ => None,
    };
    // The jobs of a chain that share this solver (GRTP-D and GRTP-T while neither has
    // kept a merge) train it one at a time; a later one finds it finished.
    let _training = atomic::Exclusive::wait(gen, &solver_name(k, scenes))?;
    let task = &stage.tasks[k];
    // The current task's share is the same draw for both solvers, drawn once into the
    // guard's solver directory.
    let replay = generated_task(
        stage,
        k,
        gen,
        Some(task),
        train_scenes(stage, k),
        &solver_dir(gen, k, SolverScenes::Current).join("replay"),
        0,
    )?;
    // One more share per earlier task, each drawn from the whole bank (every task's
    // configurations in equal parts) and a task of its own: the chain's cap on
    // training scenes applies per task, as it does to JT.
    let earlier = match scenes {
        SolverScenes::EveryTask => k,
        SolverScenes::Current => 0,
    };
    let bank = (0..earlier)
        .map(|j| {
            generated_task(
                stage,
                k,
                gen,
                None,
                train_scenes(stage, k),
                &root.join(format!("replay-bank-{}", j + 1)),
                j as u64 + 1,
            )
        })
        .collect::<Result<Vec<Task>>>()?;
    let all: Vec<&Task> = std::iter::once(&replay).chain(&bank).collect();
    let out = root.join("model");
    train_with(
        &all,
        &out,
        &stage.options_at(k),
        stage.device,
        stage.quiet,
        &mut FineTune { from: start },
    )?;
    Ok(out)
}

/// Where the stage-`k` solver of generator `gen` that learns `scenes` lives.
fn solver_dir(gen: &Path, k: usize, scenes: SolverScenes) -> PathBuf {
    gen.join(solver_name(k, scenes))
}

/// The name of that directory (and of the lock its training holds in `gen`).
fn solver_name(k: usize, scenes: SolverScenes) -> String {
    match scenes {
        SolverScenes::Current => format!("solver-stage-{}", k + 1),
        SolverScenes::EveryTask => format!("solver-stage-{}-continued", k + 1),
    }
}

/// Real training scenes a stage-`k` model learns from (the chain's cap, if any).
fn train_scenes(stage: &Stage, k: usize) -> usize {
    let n = stage.tasks[k].split_range(Split::Train).len();
    match stage.train.max_train_scenes {
        0 => n,
        cap => n.min(cap),
    }
}

/// Samples `n` training scenes (plus the matching validation share) from
/// the generator in `gen` into the task store `dir` and reads it back; seeded by stage
/// `k` and `salt` (which tells apart several draws of one stage).
fn generated_task(
    stage: &Stage,
    k: usize,
    gen: &Path,
    conditions: Option<&Task>,
    n: usize,
    dir: &Path,
    salt: u64,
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
    let name = format!("{}-replay", stage.tasks[k].manifest.name);
    let seed = (stage.options_at(k).seed ^ 0x6E_7265_706C).wrapping_add(salt * 7919);
    let (mut manifest, scenes) = sample_task(
        &gen,
        source,
        total.max(10),
        DrawnSplits::Learning,
        &name,
        seed,
        stage.device,
    )?;
    store::write_task(dir, &mut manifest, &scenes, true)?;
    store::read_task(dir)
}

pub(super) fn run(strategy: Strategy, stage: &Stage) -> Result<StageOutcome> {
    let evolution = strategy
        .merged_generators()
        .context("only the GRTP strategies replay generators")?;
    let k = stage.index;
    let task = stage.task();
    let memory_dir = merged(stage, evolution, k)?;
    let model = match strategy {
        Strategy::GrtpD | Strategy::GrtpT => solver(
            stage,
            evolution,
            k,
            &memory_dir,
            stage.settings.solver_scenes,
        )?,
        _ if k == 0 => stage.first_model()?,
        _ => {
            let old = merged(stage, evolution, k - 1)?;
            let n = match stage.grtp.mix {
                ReplayMix::Paper => train_scenes(stage, k),
                ReplayMix::Balanced => k * train_scenes(stage, k),
            };
            let replay = generated_task(stage, k, &old, None, n, &stage.dir().join("replay"), 0)?;
            stage.fit(&[task, &replay], &mut FineTune::of(stage))?
        }
    };
    let card = genstore::read_card(&memory_dir)?;
    let discriminator = kept_discriminator_bytes(stage.grtp);
    let mut memory = format!(
        "{} generator{} + condition bank ({} scenes)",
        card.evolution,
        if discriminator > 0 {
            " + its discriminator"
        } else {
            ""
        },
        card.bank_scenes
    );
    if k > 0 {
        if let Some(v) = read_verdict(&merge_dir(stage, evolution, k)).filter(|v| !v.kept) {
            memory += &format!(
                "; the merge of {} was not kept (a solver of it {:.2}× the Kalman CV on validation)",
                v.task,
                v.worst_cv_ratio()
            );
        }
    }
    Ok(StageOutcome {
        model,
        memory_bytes: card.memory_bytes + discriminator,
        memory,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn verdicts_of_other_settings_or_versions_are_judged_again() {
        let written = |json: &str| serde_json::from_str::<MergeVerdict>(json).ok();
        // Eighth and ninth sessions' verdicts, of one solver, do not parse.
        assert!(written(
            r#"{"task": "u", "solver_rmse_m": 5.08, "cv_rmse_m": 4.45,
                "max_cv_ratio": 1.2, "solver_scenes": "every-task", "kept": true}"#
        )
        .is_none());
        let failed = written(
            r#"{"task": "u", "current_solver_rmse_m": 5.95, "cv_rmse_m": 4.45,
                "max_cv_ratio": 1.2, "solver_scenes": "every-task", "kept": false}"#,
        )
        .unwrap();
        // The first solver failed: the second was not needed.
        assert!(failed.judged_as(1.2, SolverScenes::EveryTask));
        assert!(!failed.judged_as(1.5, SolverScenes::EveryTask));
        assert!(!failed.judged_as(1.2, SolverScenes::Current));
        assert!((failed.worst_cv_ratio() - 5.95 / 4.45).abs() < 1e-12);
        let kept = MergeVerdict {
            current_solver_rmse_m: 4.0,
            kept: true,
            ..failed.clone()
        };
        assert!(!kept.judged_as(1.2, SolverScenes::EveryTask));
        let both = MergeVerdict {
            continued_solver_rmse_m: Some(5.08),
            ..kept
        };
        assert!(both.judged_as(1.2, SolverScenes::EveryTask));
        assert!((both.worst_cv_ratio() - 5.08 / 4.45).abs() < 1e-12);
        // Eleventh session's verdicts judged a solver trained afresh: whether they kept
        // the merge or not, the continued solver must judge again.
        for kept in ["true", "false"] {
            let fresh = written(&format!(
                r#"{{"task": "u", "current_solver_rmse_m": 4.0, "every_task_solver_rmse_m": 5.08,
                    "cv_rmse_m": 4.45, "max_cv_ratio": 1.2, "solver_scenes": "every-task",
                    "kept": {kept}}}"#
            ))
            .unwrap();
            assert!(!fresh.judged_as(1.2, SolverScenes::EveryTask));
        }
    }
}
