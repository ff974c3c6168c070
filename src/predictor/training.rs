//! `grtp train`: Adam with gradient clipping over shuffled batches, validation RMSE in
//! metres after every epoch, early stopping, the best checkpoint kept, and exact resume
//! from the last one.

use super::checkpoint::{self, Checkpoint, EpochLog, ModelCard};
use super::inference::errors;
use super::model::{ModelConfig, TaskModel};
use super::settings::TrainOptions;
use crate::metrics::ErrorReport;
use crate::optim::Adam;
use crate::samples::{Batch, Samples};
use crate::scenes::{SceneParams, Split};
use crate::store::Task;
use crate::store::TaskRef;
use anyhow::{ensure, Result};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use std::path::Path;
use tch::{nn::VarStore, Device, Tensor};

/// Continual-learning additions to plain training (implemented in `grtp::strategies`):
/// a start from earlier weights, extra loss terms and replayed batches. Every hook must
/// be deterministic given the epoch seed, so that a resumed run repeats exactly.
pub trait Regime {
    /// Called once on the fresh variables, before a resumed checkpoint is loaded.
    fn prepare(&mut self, _vs: &mut VarStore) -> Result<()> {
        Ok(())
    }
    /// The model whose weights `prepare` starts from (written in the model's card).
    fn started_from(&self) -> Option<&Path> {
        None
    }
    /// Called at the start of every epoch with that epoch's seed.
    fn start_epoch(&mut self, _epoch_seed: u64) {}
    /// The loss to minimise on `batch`, given its plain loss.
    fn loss(
        &mut self,
        _model: &TaskModel,
        _vs: &VarStore,
        _batch: &Batch,
        plain: Tensor,
    ) -> Tensor {
        plain
    }
}

/// Plain training from a fresh initialisation.
pub struct Plain;

impl Regime for Plain {}

/// Mean squared Euclidean error of `model` on `b`, per scene, in the units of the
/// model's [`crate::samples::Normalisation`].
pub fn scene_losses(model: &TaskModel, b: &Batch) -> Tensor {
    let pred = model.forward(b);
    (pred - &b.fut)
        .square()
        .sum_dim_intlist([2i64].as_slice(), false, tch::Kind::Float)
        .mean_dim([1i64].as_slice(), false, tch::Kind::Float)
}

fn loss(model: &TaskModel, b: &Batch) -> Tensor {
    scene_losses(model, b).mean(tch::Kind::Float)
}

/// Refuses a model whose window or grid does not fit the task's scenes.
pub fn check_shapes(model: &ModelConfig, p: &SceneParams) -> Result<()> {
    ensure!(
        model.history == p.history as i64
            && model.future == p.future as i64
            && model.grid_cells == p.cells as i64
            && model.rate_hz == p.rate_hz,
        "the model takes {}+{} points per window at {} Hz and a {}-cell grid, the task has \
         {}+{} at {} Hz and {}",
        model.history,
        model.future,
        model.rate_hz,
        model.grid_cells,
        p.history,
        p.future,
        p.rate_hz,
        p.cells
    );
    Ok(())
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// Trains on the training splits of `tasks` (validating on their validation splits)
/// into the model directory `out`, resuming when `out` holds an unfinished run of the
/// same settings and data.
pub fn train(
    tasks: &[Task],
    out: &Path,
    opts: &TrainOptions,
    device: Device,
    quiet: bool,
) -> Result<ModelCard> {
    let refs: Vec<&Task> = tasks.iter().collect();
    train_with(&refs, out, opts, device, quiet, &mut Plain)
}

/// Salt of the seed of a task's validation subset (its training subset's is unsalted).
const VAL_SUBSET_SALT: u64 = 0x76_616C;

/// Validation scenes early stopping uses of a task with `val` of them and `train`
/// training scenes, of which at most `cap` are learned: the same share as of its
/// training scenes, at least one (the demo's us-congested learns 6000 of 74 307
/// training scenes and validates on 963 of 11 919).
fn val_scenes(val: usize, train: usize, cap: usize) -> usize {
    if train <= cap {
        val
    } else {
        (val * cap).div_ceil(train).max(1)
    }
}

/// [`train`] with the continual-learning hooks of `regime`.
pub fn train_with(
    tasks: &[&Task],
    out: &Path,
    opts: &TrainOptions,
    device: Device,
    quiet: bool,
    regime: &mut dyn Regime,
) -> Result<ModelCard> {
    ensure!(!tasks.is_empty(), "no task given (use --task TASK)");
    opts.check()?;
    let norm = opts.model.normalisation;
    let (train, val) = if opts.max_train_scenes > 0 {
        let (mut train, mut val) = (Vec::new(), Vec::new());
        for (i, t) in tasks.iter().enumerate() {
            let all = Samples::from_tasks(&[t], Split::Train, norm)?;
            let all_val = Samples::from_tasks(&[t], Split::Val, norm)?;
            let keep = val_scenes(all_val.len(), all.len(), opts.max_train_scenes);
            val.push(all_val.subset(keep, opts.seed ^ i as u64 ^ VAL_SUBSET_SALT));
            train.push(all.subset(opts.max_train_scenes, opts.seed ^ i as u64));
        }
        let none = || anyhow::anyhow!("no task given");
        (
            Samples::concat(&train)?.ok_or_else(none)?,
            Samples::concat(&val)?.ok_or_else(none)?,
        )
    } else {
        (
            Samples::from_tasks(tasks, Split::Train, norm)?,
            Samples::from_tasks(tasks, Split::Val, norm)?,
        )
    };
    let names = tasks
        .iter()
        .map(|t| t.manifest.name.as_str())
        .collect::<Vec<_>>()
        .join(", ");
    ensure!(!train.is_empty(), "task(s) {names} have no training scenes");
    ensure!(
        !val.is_empty(),
        "task(s) {names} have no validation scenes (needed for early stopping)"
    );
    check_shapes(&opts.model, &tasks[0].manifest.scene_params)?;
    let data: Vec<TaskRef> = tasks.iter().map(|t| TaskRef::of(t)).collect();

    tch::manual_seed(opts.seed as i64);
    let mut vs = VarStore::new(device);
    let model = TaskModel::new(&vs.root(), opts.model);
    regime.prepare(&mut vs)?;
    let mut adam = Adam::new(&vs, opts.learning_rate);
    let mut log: Vec<EpochLog> = Vec::new();
    crate::atomic::clean(out)?;
    checkpoint::check_out(out)?;
    if let Some(state) = checkpoint::resume_state(out, opts, &data)? {
        checkpoint::load_last(out, &mut vs, &mut adam)?;
        log = state.log;
        if !quiet {
            eprintln!("resuming {} after epoch {}", out.display(), log.len());
        }
    }
    let mut best = log
        .iter()
        .filter(|l| l.best)
        .map(|l| l.val_rmse_m)
        .fold(f64::INFINITY, f64::min);
    let since_best = |log: &[EpochLog]| log.iter().rev().take_while(|l| !l.best).count();

    let batches = train.len().div_ceil(opts.batch_size);
    while log.len() < opts.epochs && since_best(&log) < opts.patience.max(1) {
        let epoch = log.len() + 1;
        let started = std::time::Instant::now();
        // Derived from the log, so a resumed run continues with the same rate.
        let stalls = log.iter().filter(|l| !l.best).count() as i32;
        adam.set_learning_rate(opts.learning_rate * opts.lr_decay.powi(stalls));
        let bar = crate::progress::bar(
            batches as u64,
            "epoch {prefix} [{bar:30}] {pos}/{len} {msg} ({eta})",
            quiet,
        );
        bar.set_prefix(format!("{epoch}/{}", opts.epochs));
        // The batch order depends only on (seed, epoch): a resumed run sees the same.
        let epoch_seed = opts.seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        let mut order: Vec<i64> = (0..train.len() as i64).collect();
        order.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(epoch_seed));
        regime.start_epoch(epoch_seed);
        let mut losses = Vec::with_capacity(batches);
        for ids in order.chunks(opts.batch_size) {
            let b = train.batch(ids, device);
            let l = regime.loss(&model, &vs, &b, loss(&model, &b));
            let value = l.double_value(&[]);
            if !value.is_finite() {
                bar.finish_and_clear();
                return Err(crate::error::failure(format!(
                    "training diverged: loss is {value} in epoch {epoch}; the last good checkpoint is kept in {} \
                     (try a lower --learning-rate)",
                    out.display()
                )));
            }
            adam.zero_grad();
            l.backward();
            adam.clip_grad_norm(opts.clip_norm);
            adam.step();
            losses.push(value);
            if losses.len() % 20 == 0 {
                bar.set_message(format!("loss {:.4}", mean(&losses[losses.len() - 20..])));
            }
            bar.inc(1);
        }
        bar.finish_and_clear();
        let report: ErrorReport = errors(&model, &val, device, 1024)?.report(5.0);
        let val_rmse = mean(&report.rmse_per_step_m);
        let is_best = val_rmse < best;
        if is_best {
            best = val_rmse;
        }
        log.push(EpochLog {
            epoch,
            train_loss: mean(&losses),
            val_rmse_m: val_rmse,
            val_rmse_at_m: report.rmse_m.clone(),
            seconds: started.elapsed().as_secs_f64(),
            best: is_best,
        });
        let card = ModelCard::new(
            opts,
            &data,
            regime.started_from(),
            &log,
            is_best.then_some(&report),
        );
        checkpoint::save(
            out,
            &Checkpoint {
                vs: &vs,
                adam: &adam,
                card: &card,
                best: is_best,
            },
        )?;
        if !quiet {
            let l = log.last().unwrap();
            eprintln!(
                "epoch {epoch}: train loss {:.4}, val RMSE {:.3} m (5 s: {:.3} m){}",
                l.train_loss,
                l.val_rmse_m,
                l.val_rmse_at_m.last().copied().unwrap_or(f64::NAN),
                if is_best { ", best" } else { "" }
            );
        }
    }
    checkpoint::read_card(out)
}

#[cfg(test)]
mod tests {
    use super::val_scenes;

    #[test]
    fn validation_is_subsampled_as_training_is() {
        assert_eq!(val_scenes(11_919, 74_307, 6000), 963);
        assert_eq!(val_scenes(419, 3084, 6000), 419);
        assert_eq!(val_scenes(1, 10_000, 10), 1);
        assert_eq!(val_scenes(700, 7000, 7000), 700);
    }
}
