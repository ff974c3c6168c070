//! Model directories: `model.safetensors` + `model.json` (the best epoch's weights and
//! model card), `last.safetensors` + `last-adam.safetensors` + `state.json` (the last
//! epoch, for resuming). Each epoch publishes the directory as one unit, so the files
//! always belong to one epoch.

use super::model::{ModelConfig, TaskModel};
use super::settings::TrainOptions;
use crate::metrics::ErrorReport;
use crate::optim::Adam;
use crate::store::TaskRef;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use tch::{nn::VarStore, Device};

/// Best weights.
pub const MODEL_FILE: &str = "model.safetensors";
/// Model card of the best weights.
pub const CARD_FILE: &str = "model.json";
const LAST_FILE: &str = "last.safetensors";
const ADAM_FILE: &str = "last-adam.safetensors";
const STATE_FILE: &str = "state.json";

/// One line of the training log.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EpochLog {
    /// Epoch number (1-based).
    pub epoch: usize,
    /// Mean training loss (MSE in normalised units).
    pub train_loss: f64,
    /// Validation RMSE averaged over the future steps (m).
    pub val_rmse_m: f64,
    /// Validation RMSE at 1–5 s (m).
    pub val_rmse_at_m: Vec<f64>,
    /// Seconds the epoch took.
    pub seconds: f64,
    /// Whether this epoch is the best so far.
    pub best: bool,
}

/// What a model is: configuration, data, training settings and validation metrics.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ModelCard {
    /// grtp version that trained it.
    pub created_by: String,
    /// Model widths.
    pub config: ModelConfig,
    /// Training settings.
    pub options: TrainOptions,
    /// Training data.
    pub data: Vec<TaskRef>,
    /// The model whose weights training started from (None: a fresh initialisation).
    #[serde(default)]
    pub started_from: Option<PathBuf>,
    /// Epoch of these weights.
    pub epoch: usize,
    /// Validation errors of these weights.
    pub validation: Option<ErrorReport>,
    /// Every epoch so far.
    pub log: Vec<EpochLog>,
}

impl ModelCard {
    /// The card after the last epoch of `log`; `validation` is that epoch's report.
    pub fn new(
        opts: &TrainOptions,
        data: &[TaskRef],
        started_from: Option<&Path>,
        log: &[EpochLog],
        validation: Option<&ErrorReport>,
    ) -> ModelCard {
        ModelCard {
            created_by: format!("grtp {}", env!("CARGO_PKG_VERSION")),
            config: opts.model,
            options: opts.clone(),
            data: data.to_vec(),
            started_from: started_from.map(Path::to_path_buf),
            epoch: log.len(),
            validation: validation.cloned(),
            log: log.to_vec(),
        }
    }
}

/// Progress of a run, for resuming.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunState {
    /// Training settings.
    pub options: TrainOptions,
    /// Training data.
    pub data: Vec<TaskRef>,
    /// Every finished epoch.
    pub log: Vec<EpochLog>,
}

/// What one epoch's checkpoint writes.
pub struct Checkpoint<'a> {
    /// Weights.
    pub vs: &'a VarStore,
    /// Optimiser state.
    pub adam: &'a Adam,
    /// Card of this epoch.
    pub card: &'a ModelCard,
    /// Whether this epoch is the best so far.
    pub best: bool,
}

/// Writes the epoch's checkpoint as one publish of `out`: the last-epoch files, the
/// run state and, when it is the best, the model files (otherwise the best weights
/// stay and their card gains the new log lines).
pub fn save(out: &Path, c: &Checkpoint) -> Result<()> {
    let card = if c.best {
        c.card.clone()
    } else {
        match read_card(out) {
            Ok(card) => ModelCard {
                log: c.card.log.clone(),
                ..card
            },
            Err(_) => c.card.clone(),
        }
    };
    let state = RunState {
        options: c.card.options.clone(),
        data: c.card.data.clone(),
        log: c.card.log.clone(),
    };
    crate::atomic::publish_dir(out, |tmp| {
        let weights = |name: &str| {
            let path = tmp.join(name);
            c.vs.save(&path)
                .with_context(|| format!("cannot write {}", path.display()))
        };
        weights(LAST_FILE)?;
        c.adam.save(&tmp.join(ADAM_FILE))?;
        if c.best {
            weights(MODEL_FILE)?;
        }
        std::fs::write(tmp.join(CARD_FILE), serde_json::to_vec_pretty(&card)?)?;
        std::fs::write(tmp.join(STATE_FILE), serde_json::to_vec_pretty(&state)?)?;
        Ok(())
    })
}

/// Refuses an `out` that exists, is not empty and holds no run of `grtp train` (each
/// epoch replaces the directory as a whole).
pub fn check_out(out: &Path) -> Result<()> {
    let foreign = out.is_dir()
        && !out.join(STATE_FILE).exists()
        && !out.join(CARD_FILE).exists()
        && std::fs::read_dir(out).is_ok_and(|mut d| d.next().is_some());
    if foreign {
        bail!(
            "{} exists and is not a model directory of `grtp train`; choose a new or empty --out",
            out.display()
        );
    }
    if out.exists() && !out.is_dir() {
        bail!(
            "{} is a file, not a model directory; choose another --out",
            out.display()
        );
    }
    Ok(())
}

/// The state of an earlier run in `out` with the same settings and data, or None when
/// `out` holds no run; an error when it holds a run of other settings or data.
pub fn resume_state(out: &Path, opts: &TrainOptions, data: &[TaskRef]) -> Result<Option<RunState>> {
    let path = out.join(STATE_FILE);
    if !path.exists() {
        if out.join(CARD_FILE).exists() {
            bail!(
                "{}: holds a model without resume state; choose another --out",
                out.display()
            );
        }
        return Ok(None);
    }
    let state: RunState = serde_json::from_slice(&std::fs::read(&path)?)
        .with_context(|| format!("{}: damaged resume state", path.display()))?;
    if state.data != data {
        bail!(
            "{} was trained on other data ({}); choose another --out",
            out.display(),
            state
                .data
                .iter()
                .map(|d| d.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let same = TrainOptions {
        epochs: opts.epochs,
        ..state.options.clone()
    } == *opts;
    if !same {
        bail!(
            "{} was trained with other settings (see its state.json); choose another --out",
            out.display()
        );
    }
    Ok(Some(state))
}

/// Loads the last-epoch weights and optimiser state of `out`.
pub fn load_last(out: &Path, vs: &mut VarStore, adam: &mut Adam) -> Result<()> {
    let last = out.join(LAST_FILE);
    vs.load(&last)
        .with_context(|| format!("{}: cannot load the last checkpoint", last.display()))?;
    adam.load(&out.join(ADAM_FILE))
}

/// Reads the model card of `dir`.
pub fn read_card(dir: &Path) -> Result<ModelCard> {
    let path = dir.join(CARD_FILE);
    let bytes = std::fs::read(&path).with_context(|| {
        format!(
            "{}: no model card; is this a model made by `grtp train`?",
            path.display()
        )
    })?;
    serde_json::from_slice(&bytes)
        .with_context(|| format!("{}: not a valid model card", path.display()))
}

/// Loads the best model of `dir` onto `device`, converted to `precision`.
pub fn load_model(
    dir: &Path,
    device: Device,
    precision: super::Precision,
) -> Result<(VarStore, TaskModel, ModelCard)> {
    let card = read_card(dir)?;
    let mut vs = VarStore::new(device);
    let model = TaskModel::new(&vs.root(), card.config);
    let weights = dir.join(MODEL_FILE);
    vs.load(&weights).map_err(|e| {
        anyhow::anyhow!(
            "{}: cannot load the weights ({e}); the file is missing, truncated or from another model config",
            weights.display()
        )
    })?;
    if precision == super::Precision::Bf16 {
        vs.bfloat16();
    }
    Ok((vs, model, card))
}
