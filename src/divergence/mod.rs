//! CKLD, the conditional KL divergence between the traffic of two tasks (paper
//! § "Divergence measurement", Algorithm 1): condition vectors per scene
//! ([`condition`]), one mixture density network per task ([`mdn`]) and Monte-Carlo KL
//! between the fitted mixtures ([`gmm`]). `grtp divergence` runs it for N tasks, and
//! with [`CkldReport::add_floors`] the CKLD between two halves of each task, its
//! resolution.

pub mod condition;
pub mod gmm;
mod halves;
pub mod mdn;
pub mod settings;

pub use halves::{FitScenes, FloorEntry, HALF_BLOCKS};

use crate::samples::{Normalisation, Samples};
use crate::scenes::Split;
use crate::store::Task;
use crate::store::TaskRef;
use anyhow::{ensure, Context, Result};
use condition::ConditionParams;
use indicatif::ProgressBar;
use mdn::{FitEpoch, FitOptions, Mdn, MdnConfig};
use rand::seq::index::sample;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;
use tch::{nn::VarStore, Device, Kind, Tensor};

/// Every setting of a divergence run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DivergenceOptions {
    /// Condition vectors.
    pub condition: ConditionParams,
    /// Width of the MDN's two tanh layers.
    pub hidden: i64,
    /// Gaussian components per mixture.
    pub components: i64,
    /// Floor added to every σ (normalised units).
    pub min_sigma: f64,
    /// MDN training.
    pub fit: FitOptions,
    /// Training and validation scenes per task used for the fit (seeded random
    /// subsets; 0 = all).
    pub max_fit_scenes: usize,
    /// Test-split conditions of the first task over which CKLD is averaged (a seeded
    /// random subset; 0 = all).
    pub conditions: usize,
    /// Monte-Carlo samples per condition.
    pub mc_samples: i64,
}

impl Default for DivergenceOptions {
    /// The paper's MDN (20 components, 64-wide tanh layers, Adam 4e-4) with epochs,
    /// subsets and sample counts sized for a CPU, and two changes that let CKLD tell
    /// two simulations of one preset from two presets (README, "CKLD's resolution"):
    /// - σ floor 0.03 normalised units. With 1e-3 the converged mixtures are so sharp
    ///   that two simulations of one preset differ by 33–59 nats, as much as two presets.
    /// - Batch 1024, not the reference's 4096. The reference fits about 100 000 scenes,
    ///   25 steps per epoch; on 5000 scenes 4096 leaves two steps per epoch, and 300
    ///   epochs did not converge.
    ///
    /// Fits use 5000 scenes per task, the size that resolution was measured with: on
    /// every scene of a large task (491k) a fit runs for many minutes.
    fn default() -> Self {
        DivergenceOptions::DEFAULT
    }
}

impl DivergenceOptions {
    /// [`DivergenceOptions::default`], as a constant.
    pub const DEFAULT: DivergenceOptions = DivergenceOptions {
        condition: ConditionParams::DEFAULT,
        hidden: 64,
        components: 20,
        min_sigma: 0.03,
        fit: FitOptions {
            epochs: 400,
            patience: 10,
            batch_size: 1024,
            learning_rate: 4e-4,
            head_l2: 0.1,
            clip_norm: 0.0,
            seed: 1,
        },
        max_fit_scenes: 5000,
        conditions: 4096,
        mc_samples: 1024,
    };
}

/// A fitted MDN's card, written beside its weights; a fit is reused when the card's
/// task and settings equal the current ones.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MdnCard {
    /// grtp version that fitted it.
    pub created_by: String,
    /// The task it models.
    pub task: TaskRef,
    /// The settings it was fitted with.
    pub options: DivergenceOptions,
    /// Which of the task's scenes it was fitted on (fits saved before halves existed
    /// used all).
    #[serde(default)]
    pub scenes: FitScenes,
    /// Its shape.
    pub config: MdnConfig,
    /// Training conditions used.
    pub train_conditions: usize,
    /// Validation conditions used (0: no early stopping, the last epoch is kept).
    pub val_conditions: usize,
    /// Every epoch.
    pub log: Vec<FitEpoch>,
    /// Validation NLL of the kept weights (training NLL without a validation split).
    pub nll: f64,
    /// Seconds the fit took.
    pub seconds: f64,
}

/// One task of a divergence run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TaskEntry {
    /// Task name.
    pub name: String,
    /// BLAKE3 of its tensors.
    pub tensors_blake3: String,
    /// Training conditions of its MDN.
    pub train_conditions: usize,
    /// Conditions over which its row of the matrix is averaged.
    pub ckld_conditions: usize,
    /// Epochs its MDN was fitted for.
    pub fit_epochs: usize,
    /// The MDN's validation NLL.
    pub nll: f64,
    /// Whether the MDN came from the cache.
    pub cached: bool,
}

/// Result of `grtp divergence` (`ckld.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CkldReport {
    /// grtp version.
    pub created_by: String,
    /// The tasks, in matrix order.
    pub tasks: Vec<TaskEntry>,
    /// Settings.
    pub options: DivergenceOptions,
    /// `matrix[i][j]` = CKLD(p_i ‖ p_j), conditions drawn from task i (nats, in the
    /// per-scene normalised units of the prediction samples).
    pub matrix: Vec<Vec<f64>>,
    /// Monte-Carlo standard error of each entry (spread of the per-condition KL over
    /// √conditions; covers both condition and sample noise).
    pub standard_error: Vec<Vec<f64>>,
    /// Seconds spent fitting MDNs (0 for cached ones).
    pub fit_seconds: f64,
    /// Seconds spent on the Monte-Carlo matrix.
    pub ckld_seconds: f64,
    /// Each task's floor, when asked for (see [`CkldReport::add_floors`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub floor: Vec<FloorEntry>,
}

impl CkldReport {
    /// Names of the fits that ran every allowed epoch, so early stopping never ended
    /// them: tasks, whose rows and columns of the matrix are not final, and halves
    /// (`NAME (half K)`), whose floor is not.
    pub fn unconverged(&self) -> Vec<String> {
        let most = self.options.fit.epochs;
        let tasks = self
            .tasks
            .iter()
            .filter(|t| t.fit_epochs >= most)
            .map(|t| t.name.clone());
        let halves = self.floor.iter().flat_map(|f| {
            (0..2)
                .filter(move |&h| f.fit_epochs[h] >= most)
                .map(move |h| format!("{} (half {})", f.name, h + 1))
        });
        tasks.chain(halves).collect()
    }

    /// A warning naming the [`unconverged`](Self::unconverged) fits and the setting
    /// (`knob`) that raises their epochs, or None when every fit stopped early.
    pub fn convergence_warning(&self, knob: &str) -> Option<String> {
        let names = self.unconverged();
        (!names.is_empty()).then(|| {
            format!(
                "warning: the MDN fits of {} used all {} epochs without converging; their \
                 CKLD is not final (raise {knob})",
                names.join(", "),
                self.options.fit.epochs
            )
        })
    }

    /// The matrix as a Markdown table in the layout of the paper's Table I.
    pub fn markdown_table(&self) -> String {
        let mut s = String::from("| p1 \\ p2 |");
        for t in &self.tasks {
            s += &format!(" {} |", t.name);
        }
        s += "\n|---|";
        s += &"---:|".repeat(self.tasks.len());
        s += "\n";
        for (i, t) in self.tasks.iter().enumerate() {
            s += &format!("| {} |", t.name);
            for j in 0..self.tasks.len() {
                s += &format!(
                    " {:.2} ± {:.2} |",
                    self.matrix[i][j], self.standard_error[i][j]
                );
            }
            s += "\n";
        }
        s += &halves::floor_table(&self.floor);
        s
    }
}

/// Condition and target tensors of the `scenes` of one split, of a seeded random
/// subset of at most `limit` of them (0 = all).
fn split_data(
    task: &Task,
    split: Split,
    scenes: FitScenes,
    opts: &DivergenceOptions,
    limit: usize,
    salt: u64,
) -> Result<(Tensor, Tensor)> {
    let mut samples = Samples::from_tasks(&[task], split, Normalisation::Scene)?;
    if scenes != FitScenes::All {
        samples = samples.select(&scenes.scene_ids(task, split));
    }
    let n = samples.len();
    if limit > 0 && n > limit {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(opts.fit.seed ^ salt);
        let mut ids: Vec<i64> = sample(&mut rng, n, limit)
            .into_iter()
            .map(|i| i as i64)
            .collect();
        ids.sort_unstable();
        samples = samples.select(&ids);
    }
    condition::conditions(&samples, &opts.condition)
}

fn mdn_config(task: &Task, opts: &DivergenceOptions) -> MdnConfig {
    let p = &task.manifest.scene_params;
    MdnConfig {
        input: opts.condition.dims(p.history) as i64,
        output: 2 * p.future as i64,
        hidden: opts.hidden,
        components: opts.components,
        min_sigma: opts.min_sigma,
    }
}

/// File-name stem of a task's MDN in the cache: ASCII letters, digits, `-` and `_`
/// (anything else becomes `_`, so no stem contains the `.` of a half-fit suffix).
fn stem(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// The MDN of `scenes` of `task`: from `cache` when a fit with the same data and
/// settings is there, else fitted and written there (atomically). Returns the model,
/// its card and whether it came from the cache.
pub fn task_mdn(
    task: &Task,
    scenes: FitScenes,
    opts: &DivergenceOptions,
    cache: &Path,
    device: Device,
    bar: &ProgressBar,
) -> Result<(Mdn, MdnCard, bool)> {
    let config = mdn_config(task, opts);
    let stem = format!("{}{}", stem(&task.manifest.name), scenes.suffix());
    let weights = cache.join(format!("{stem}.safetensors"));
    let card_path = cache.join(format!("{stem}.json"));
    let mut vs = VarStore::new(device);
    let mdn = Mdn::new(&vs.root(), config);
    if let Ok(text) = std::fs::read_to_string(&card_path) {
        if let Ok(card) = serde_json::from_str::<MdnCard>(&text) {
            let same = card.task == TaskRef::of(task)
                && card.scenes == scenes
                && card.config == config
                && card.options.condition == opts.condition
                && card.options.fit == opts.fit
                && card.options.max_fit_scenes == opts.max_fit_scenes;
            if same {
                vs.load(&weights)
                    .with_context(|| format!("cannot load {}", weights.display()))?;
                return Ok((mdn, card, true));
            }
        }
    }
    let started = Instant::now();
    let train = split_data(
        task,
        Split::Train,
        scenes,
        opts,
        opts.max_fit_scenes,
        0x7472,
    )?;
    ensure!(
        train.0.size()[0] > 0,
        "task {} has no training scenes to fit its MDN",
        task.manifest.name
    );
    let val = split_data(task, Split::Val, scenes, opts, opts.max_fit_scenes, 0x7661)?;
    let val_conditions = val.0.size()[0] as usize;
    let val_ref = (val_conditions > 0).then_some((&val.0, &val.1));
    let (fitted, log) = mdn::fit(
        config,
        &opts.fit,
        (&train.0, &train.1),
        val_ref,
        device,
        bar,
    )?;
    vs.copy(&fitted)?;
    // With a validation split the kept epoch's validation NLL is already in the log.
    let nll = match log.iter().rev().find(|l| l.best).and_then(|l| l.val_nll) {
        Some(v) => v,
        None => mdn::mean_nll(&mdn, &train.0, &train.1, device),
    };
    let card = MdnCard {
        created_by: format!("grtp {}", env!("CARGO_PKG_VERSION")),
        task: TaskRef::of(task),
        options: *opts,
        scenes,
        config,
        train_conditions: train.0.size()[0] as usize,
        val_conditions,
        log,
        nll,
        seconds: started.elapsed().as_secs_f64(),
    };
    std::fs::create_dir_all(cache).with_context(|| format!("cannot create {}", cache.display()))?;
    crate::atomic::write_via(&weights, |tmp| Ok(vs.save(tmp)?))?;
    crate::atomic::write_file(&card_path, &serde_json::to_vec_pretty(&card)?)?;
    Ok((mdn, card, false))
}

/// Row `i` of the matrix: CKLD(p_i ‖ p_j) for every j, with standard errors, averaged
/// over the conditions `x` of task i. Draws are seeded by `seed` and `i` only.
fn ckld_row(
    models: &[&Mdn],
    i: usize,
    x: &Tensor,
    samples: i64,
    seed: u64,
    device: Device,
) -> (Vec<f64>, Vec<f64>) {
    tch::manual_seed((seed ^ (i as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15)) as i64);
    let n = x.size()[0];
    // About 2^16 sampled points per chunk keeps the [B, S, M] products in memory.
    let chunk = (65_536 / samples.max(1)).max(1);
    let mut per_condition: Vec<Vec<Tensor>> = (0..models.len()).map(|_| Vec::new()).collect();
    tch::no_grad(|| {
        for start in (0..n).step_by(chunk as usize) {
            let xb = x.narrow(0, start, chunk.min(n - start)).to_device(device);
            let mixtures: Vec<gmm::Gmm> = models.iter().map(|m| m.forward(&xb)).collect();
            let refs: Vec<&gmm::Gmm> = mixtures.iter().collect();
            for (j, kl) in gmm::monte_carlo_kl(&mixtures[i], &refs, samples)
                .into_iter()
                .enumerate()
            {
                per_condition[j].push(kl.to_device(Device::Cpu));
            }
        }
    });
    per_condition
        .into_iter()
        .map(|parts| {
            let kl = Tensor::cat(&parts, 0);
            let mean = kl.mean(Kind::Double).double_value(&[]);
            let se = if n > 1 {
                kl.std(true).double_value(&[]) / (n as f64).sqrt()
            } else {
                f64::NAN
            };
            (mean, se)
        })
        .unzip()
}

/// The full matrix `[i][j]` = CKLD(p_i ‖ p_j) of fitted `models`, each row averaged
/// over `conditions[i]`, with Monte-Carlo standard errors; `bar` counts rows.
pub fn ckld_matrix(
    models: &[Mdn],
    conditions: &[Tensor],
    mc_samples: i64,
    seed: u64,
    device: Device,
    bar: &ProgressBar,
) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
    let models: Vec<&Mdn> = models.iter().collect();
    conditions
        .iter()
        .enumerate()
        .map(|(i, x)| {
            let row = ckld_row(&models, i, x, mc_samples, seed, device);
            bar.inc(1);
            row
        })
        .unzip()
}

/// The conditions of `task`'s `split` (at most `opts.conditions`) a CKLD from `task`
/// is averaged over: the test split for the matrix.
fn ckld_conditions(task: &Task, split: Split, opts: &DivergenceOptions) -> Result<Tensor> {
    let (x, _) = split_data(task, split, FitScenes::All, opts, opts.conditions, 0x636b)?;
    ensure!(
        x.size()[0] > 0,
        "task {} has no {} scenes to draw CKLD conditions from",
        task.manifest.name,
        split.name()
    );
    Ok(x)
}

/// CKLD(p ‖ q) of two MDNs fitted with `opts`, averaged over the conditions of
/// `task`'s `split` (the task `p` models), and its Monte-Carlo standard error.
pub fn ckld_on_split(
    p: &Mdn,
    q: &Mdn,
    task: &Task,
    split: Split,
    opts: &DivergenceOptions,
    device: Device,
) -> Result<(f64, f64)> {
    let x = ckld_conditions(task, split, opts)?;
    let (row, se) = ckld_row(&[p, q], 0, &x, opts.mc_samples, opts.fit.seed, device);
    Ok((row[1], se[1]))
}

/// The MDN cache folder of a run that writes into `out` and names none: `out/mdn`.
pub fn cache_in(out: &Path) -> PathBuf {
    out.join("mdn")
}

/// Refuses settings no fit can use, tasks of different window shapes and two tasks
/// of one name (their cached fits would collide).
fn check(tasks: &[&Task], opts: &DivergenceOptions) -> Result<()> {
    ensure!(!tasks.is_empty(), "no task given");
    opts.check()?;
    let mut seen = std::collections::BTreeSet::new();
    for t in tasks {
        ensure!(
            seen.insert(stem(&t.manifest.name)),
            "two tasks are named '{}' (rename one when ingesting with --name)",
            t.manifest.name
        );
        let p = &t.manifest.scene_params;
        let q = &tasks[0].manifest.scene_params;
        ensure!(
            p.history == q.history && p.future == q.future,
            "task {} has {}+{} points per window, task {} {}+{}",
            t.manifest.name,
            p.history,
            p.future,
            tasks[0].manifest.name,
            q.history,
            q.future
        );
    }
    Ok(())
}

/// Fits (or reuses from `cache`) one MDN per task and computes the full CKLD matrix.
pub fn divergence(
    tasks: &[&Task],
    cache: &Path,
    opts: &DivergenceOptions,
    device: Device,
    quiet: bool,
) -> Result<CkldReport> {
    check(tasks, opts)?;
    let bar = crate::progress::bar(1, mdn::FIT_BAR, quiet);
    let (mut models, mut entries) = (Vec::new(), Vec::new());
    let mut fit_seconds = 0.0;
    let mut conditions = Vec::new();
    for (i, task) in tasks.iter().enumerate() {
        bar.set_prefix(format!("{}/{} {}", i + 1, tasks.len(), task.manifest.name));
        let (mdn, card, cached) = task_mdn(task, FitScenes::All, opts, cache, device, &bar)?;
        if !cached {
            fit_seconds += card.seconds;
        }
        let x = ckld_conditions(task, Split::Test, opts)?;
        entries.push(TaskEntry {
            name: task.manifest.name.clone(),
            tensors_blake3: task.manifest.tensors_blake3.clone(),
            train_conditions: card.train_conditions,
            ckld_conditions: x.size()[0] as usize,
            fit_epochs: card.log.len(),
            nll: card.nll,
            cached,
        });
        conditions.push(x);
        models.push(mdn);
    }
    bar.finish_and_clear();
    let started = Instant::now();
    let bar = crate::progress::bar(
        tasks.len() as u64,
        "CKLD rows [{bar:30}] {pos}/{len} ({eta})",
        quiet,
    );
    let (matrix, standard_error) = ckld_matrix(
        &models,
        &conditions,
        opts.mc_samples,
        opts.fit.seed,
        device,
        &bar,
    );
    bar.finish_and_clear();
    Ok(CkldReport {
        created_by: format!("grtp {}", env!("CARGO_PKG_VERSION")),
        tasks: entries,
        options: *opts,
        matrix,
        standard_error,
        fit_seconds,
        ckld_seconds: started.elapsed().as_secs_f64(),
        floor: Vec::new(),
    })
}

/// Writes `ckld.md` (the table), `ckld.png` (the heat map) and, last, `ckld.json` into
/// `out`: a run that finds `ckld.json` finds the other two as well.
pub fn write_report(report: &CkldReport, out: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let md = out.join("ckld.md");
    let text = format!(
        "# CKLD between tasks\n\nCKLD(p1 ‖ p2) in nats, conditions drawn from the test split of p1 \
         ({} Monte-Carlo samples each), ± its standard error.\n\n{}",
        report.options.mc_samples,
        report.markdown_table()
    );
    crate::atomic::write_file(&md, text.as_bytes())?;
    let png = out.join("ckld.png");
    let labels: Vec<String> = report.tasks.iter().map(|t| t.name.clone()).collect();
    crate::report::heatmap::heatmap(&labels, &report.matrix, "CKLD(p1 ‖ p2), nats", &png)?;
    let json = out.join("ckld.json");
    crate::atomic::write_file(&json, &serde_json::to_vec_pretty(report)?)?;
    Ok(vec![json, md, png])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_task_named_like_a_half_fit_gets_its_own_cache_files() {
        let of = |name: &str, scenes: FitScenes| format!("{}{}", stem(name), scenes.suffix());
        assert_ne!(
            of("a.half-1", FitScenes::All),
            of("a", FitScenes::FirstHalf)
        );
        assert_eq!(of("us 101/i-80", FitScenes::All), "us_101_i-80");
    }

    #[test]
    fn report_seconds_read_back_from_json_to_the_last_bit() {
        // 247.45054777299998 is a sum of fit times that serde_json's default float
        // parse read back one bit off; reports, cards and resume states compare
        // what they read with what they computed.
        for x in [247.450_547_772_999_98_f64, 0.1 + 0.2, 1.0 / 3.0, 6.02e23] {
            let back: f64 = serde_json::from_str(&serde_json::to_string(&x).unwrap()).unwrap();
            assert_eq!(back.to_bits(), x.to_bits(), "{x}");
        }
    }
}
