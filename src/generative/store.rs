//! Generator directories: `generator.safetensors` + `generator.json` (card) +
//! `bank.safetensors` (condition bank) for use, and `checkpoint/` (generator, its
//! weight average when kept, discriminator, both Adam states, the selected generator
//! and the run state of the last epoch, replaced as one directory) for resuming.

use super::bank::ConditionBank;
use super::generator::Generator;
use super::options::GanOptions;
use crate::optim::Adam;
use crate::scenes::SceneParams;
use crate::store::TaskRef;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;
use tch::{nn::VarStore, Device};

const GENERATOR_FILE: &str = "generator.safetensors";
const CARD_FILE: &str = "generator.json";
const BANK_FILE: &str = "bank.safetensors";
const CHECKPOINT_DIR: &str = "checkpoint";
const STATE_FILE: &str = "state.json";
const DISCRIMINATOR_FILE: &str = "discriminator.safetensors";
const AVERAGE_FILE: &str = "generator-average.safetensors";
const G_ADAM_FILE: &str = "generator-adam.safetensors";
const D_ADAM_FILE: &str = "discriminator-adam.safetensors";
const SELECTED_FILE: &str = "generator-selected.safetensors";

/// One epoch of GAN training.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct GanEpoch {
    /// Epoch number (1-based).
    pub epoch: usize,
    /// Mean discriminator loss.
    pub d_loss: f64,
    /// Mean generator loss (adversarial plus any feature matching).
    pub g_loss: f64,
    /// Mean discriminator probability of real scenes.
    pub p_real: f64,
    /// Mean discriminator probability of generated scenes.
    pub p_fake: f64,
    /// Standard deviation of generated windows over the epoch's last batch
    /// (normalised units; near 0 means collapse).
    pub fake_spread: f64,
    /// Generator steps in the epoch.
    #[serde(default)]
    pub generator_steps: usize,
    /// Seconds.
    pub seconds: f64,
    /// Scenes per second (real + generated, discriminator view).
    pub scenes_per_s: f64,
    /// Validation TSTR RMSE at the last horizon (m) when this epoch was scored.
    #[serde(default)]
    pub validation_rmse_m: Option<f64>,
    /// CKLD(real validation ‖ generated) when this epoch was scored with
    /// `ckld_within`.
    #[serde(default)]
    pub validation_ckld: Option<f64>,
    /// Seconds the scoring took (0 when not scored).
    #[serde(default)]
    pub validation_seconds: f64,
    /// Whether the generator files hold this epoch's generator (so far: a later epoch
    /// may replace it).
    #[serde(default)]
    pub selected: bool,
}

/// What a generator is: settings, the tasks it covers, how it was made, its log and
/// the memory it takes.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct GeneratorCard {
    /// grtp version.
    pub created_by: String,
    /// Training settings.
    pub options: GanOptions,
    /// Tasks it has learned, in order.
    pub covers: Vec<TaskRef>,
    /// `single`, `ldm` or `ltm`.
    pub evolution: String,
    /// Scene parameters of the task it was trained on (those of its samples).
    pub scene_params: SceneParams,
    /// Epochs trained.
    pub epochs: usize,
    /// Every epoch.
    pub log: Vec<GanEpoch>,
    /// Scenes in its condition bank.
    pub bank_scenes: usize,
    /// Bytes of weights plus condition bank: the memory this replay needs.
    pub memory_bytes: u64,
    /// The epoch whose generator the files hold (the last one without checkpoint
    /// selection).
    #[serde(default)]
    pub selected_epoch: usize,
    /// Checkpoint selection: the scoring predictor's RMSE at the last horizon when it
    /// learns real scenes, the yardstick of the epochs' validation TSTR.
    #[serde(default)]
    pub validation_real_rmse_m: Option<f64>,
}

/// Progress of a GAN run, for resuming.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunState {
    /// Settings.
    pub options: GanOptions,
    /// Tasks the generator will cover.
    pub covers: Vec<TaskRef>,
    /// `single`, `ldm` or `ltm`.
    pub evolution: String,
    /// Scene parameters of the training task.
    pub scene_params: SceneParams,
    /// Finished epochs.
    pub log: Vec<GanEpoch>,
    /// Checkpoint selection: the scoring predictor's RMSE when it learns real scenes.
    #[serde(default)]
    pub validation_real_rmse_m: Option<f64>,
}

/// Bytes of every variable of `vs`.
pub fn weight_bytes(vs: &VarStore) -> u64 {
    vs.variables()
        .values()
        .map(|t| (t.numel() * t.kind().elt_size_in_bytes()) as u64)
        .sum()
}

/// What a GAN run checkpoints.
pub struct Networks<'a> {
    /// The trained generator.
    pub generator: &'a VarStore,
    /// The moving average of its weights, when kept (then the published generator).
    pub average: Option<&'a VarStore>,
    /// The discriminator.
    pub discriminator: &'a VarStore,
    /// The generator's optimiser.
    pub generator_adam: &'a Adam,
    /// The discriminator's optimiser.
    pub discriminator_adam: &'a Adam,
    /// Whether this epoch's generator (its average when kept) replaces the published
    /// one; otherwise the previously selected generator stays.
    pub publish: bool,
}

/// Writes the checkpoint of the last epoch and the generator files.
pub fn save(out: &Path, n: &Networks, bank: &ConditionBank, state: &RunState) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let state_json = serde_json::to_vec_pretty(state)?;
    let published = n.average.unwrap_or(n.generator);
    let checkpoint = out.join(CHECKPOINT_DIR);
    let kept = checkpoint.join(SELECTED_FILE);
    // Read before the checkpoint directory is replaced.
    let kept_bytes = if n.publish {
        None
    } else {
        Some(std::fs::read(&kept).with_context(|| {
            format!(
                "{}: the selected generator of an earlier epoch is missing",
                kept.display()
            )
        })?)
    };
    crate::atomic::write_dir(&checkpoint, true, |tmp| {
        n.generator.save(tmp.join(GENERATOR_FILE))?;
        if let Some(average) = n.average {
            average.save(tmp.join(AVERAGE_FILE))?;
        }
        match &kept_bytes {
            Some(bytes) => std::fs::write(tmp.join(SELECTED_FILE), bytes)?,
            None => published.save(tmp.join(SELECTED_FILE))?,
        }
        n.discriminator.save(tmp.join(DISCRIMINATOR_FILE))?;
        n.generator_adam.save(&tmp.join(G_ADAM_FILE))?;
        n.discriminator_adam.save(&tmp.join(D_ADAM_FILE))?;
        std::fs::write(tmp.join(STATE_FILE), &state_json)?;
        Ok(())
    })?;
    crate::atomic::write_via(&out.join(GENERATOR_FILE), |tmp| {
        std::fs::copy(&kept, tmp)
            .with_context(|| format!("cannot copy {} to {}", kept.display(), tmp.display()))?;
        Ok(())
    })?;
    crate::atomic::write_via(&out.join(BANK_FILE), |tmp| bank.save(tmp))?;
    let card = GeneratorCard {
        created_by: format!("grtp {}", env!("CARGO_PKG_VERSION")),
        options: state.options,
        covers: state.covers.clone(),
        evolution: state.evolution.clone(),
        scene_params: state.scene_params.clone(),
        epochs: state.log.len(),
        log: state.log.clone(),
        bank_scenes: bank.len(),
        memory_bytes: weight_bytes(published) + bank.bytes(),
        selected_epoch: state
            .log
            .iter()
            .rposition(|e| e.selected)
            .map_or(state.log.len(), |i| i + 1),
        validation_real_rmse_m: state.validation_real_rmse_m,
    };
    crate::atomic::write_file(&out.join(CARD_FILE), &serde_json::to_vec_pretty(&card)?)
}

/// The state of an earlier run in `out` with the same settings and tasks (None when
/// there is none); an error when `out` holds another run.
pub fn resume_state(
    out: &Path,
    opts: &GanOptions,
    covers: &[TaskRef],
    evolution: &str,
) -> Result<Option<RunState>> {
    let path = out.join(CHECKPOINT_DIR).join(STATE_FILE);
    if !path.exists() {
        if out.join(CARD_FILE).exists() {
            bail!(
                "{} holds a generator without resume state; choose another --out",
                out.display()
            );
        }
        return Ok(None);
    }
    let state: RunState = serde_json::from_slice(&std::fs::read(&path)?)
        .with_context(|| format!("{}: damaged resume state", path.display()))?;
    let same_settings = GanOptions {
        epochs: opts.epochs,
        ..state.options
    } == *opts;
    if state.covers != covers || state.evolution != evolution || !same_settings {
        bail!(
            "{} holds a GAN run of other tasks or settings (see checkpoint/state.json); choose another --out",
            out.display()
        );
    }
    Ok(Some(state))
}

/// Loads the last checkpoint of `out` into the networks, optimisers and, when kept,
/// the generator's weight average.
pub fn load_last(
    out: &Path,
    g_vs: &mut VarStore,
    d_vs: &mut VarStore,
    g_adam: &mut Adam,
    d_adam: &mut Adam,
    average: Option<&mut VarStore>,
) -> Result<()> {
    let dir = out.join(CHECKPOINT_DIR);
    g_vs.load(dir.join(GENERATOR_FILE))
        .with_context(|| format!("{}: cannot load the generator checkpoint", dir.display()))?;
    if let Some(average) = average {
        average.load(dir.join(AVERAGE_FILE)).with_context(|| {
            format!(
                "{}: cannot load the generator's weight average",
                dir.display()
            )
        })?;
    }
    d_vs.load(dir.join(DISCRIMINATOR_FILE)).with_context(|| {
        format!(
            "{}: cannot load the discriminator checkpoint",
            dir.display()
        )
    })?;
    g_adam.load(&dir.join(G_ADAM_FILE))?;
    d_adam.load(&dir.join(D_ADAM_FILE))
}

/// Reads the card of generator directory `dir`.
pub fn read_card(dir: &Path) -> Result<GeneratorCard> {
    let path = dir.join(CARD_FILE);
    let bytes = std::fs::read(&path).with_context(|| {
        format!(
            "{}: no generator card; is this a directory made by `grtp gan train`?",
            path.display()
        )
    })?;
    serde_json::from_slice(&bytes)
        .with_context(|| format!("{}: not a valid generator card", path.display()))
}

/// A trained generator with its card and condition bank.
pub struct LoadedGenerator {
    /// Owns the weights.
    pub vs: VarStore,
    /// The network.
    pub generator: Generator,
    /// Its card.
    pub card: GeneratorCard,
    /// Its condition bank.
    pub bank: ConditionBank,
}

/// Loads the generator of `dir` onto `device`.
pub fn load_generator(dir: &Path, device: Device) -> Result<LoadedGenerator> {
    let card = read_card(dir)?;
    let mut vs = VarStore::new(device);
    let generator = Generator::new(&(vs.root() / "generator"), card.options.generator);
    let weights = dir.join(GENERATOR_FILE);
    vs.load(&weights).map_err(|e| {
        anyhow::anyhow!(
            "{}: cannot load the generator ({e}); missing, truncated or of another configuration",
            weights.display()
        )
    })?;
    let bank = ConditionBank::load(&dir.join(BANK_FILE))?;
    bank.check_columns(
        card.options.generator.condition_width(),
        &dir.join(BANK_FILE).display().to_string(),
    )?;
    Ok(LoadedGenerator {
        vs,
        generator,
        card,
        bank,
    })
}
