//! Generator directories: `generator.safetensors` + `generator.json` (card) +
//! `bank.safetensors` (condition bank) for use, and `checkpoint/` (generator, its
//! weight average when kept, discriminator, both Adam states and the run state of the
//! last epoch) for resuming. Each epoch publishes the whole directory as one unit.

use super::bank::ConditionBank;
use super::discriminator::{Discriminator, DiscriminatorConfig};
use super::generator::Generator;
use super::options::GanOptions;
use crate::optim::Adam;
use crate::scenes::SceneParams;
use crate::store::TaskRef;
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use tch::{nn::VarStore, Device};

/// Where in a merge's directory LTM trains its temporary generator when none is given.
pub const TEMPORARY_DIR: &str = "temporary";
const GENERATOR_FILE: &str = "generator.safetensors";
const CARD_FILE: &str = "generator.json";
const BANK_FILE: &str = "bank.safetensors";
const CHECKPOINT_DIR: &str = "checkpoint";
const STATE_FILE: &str = "state.json";
const DISCRIMINATOR_FILE: &str = "discriminator.safetensors";
const AVERAGE_FILE: &str = "generator-average.safetensors";
const G_ADAM_FILE: &str = "generator-adam.safetensors";
const D_ADAM_FILE: &str = "discriminator-adam.safetensors";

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
    /// Validation TSTR RMSE at the last horizon (m) when this epoch was scored and
    /// its CKLD did not already rule it out (see `SelectionOptions::score_lazily`).
    #[serde(default)]
    pub validation_rmse_m: Option<f64>,
    /// CKLD(real validation ‖ generated) when this epoch was scored with
    /// `ckld_within` and its TSTR did not already rule it out.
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

/// Writes the epoch as one publish of `out`: the checkpoint of the last epoch and the
/// generator files (this epoch's generator when `n.publish`, else the earlier selected
/// one, carried over), so the published generator and the state that says how far
/// the run got always belong together.
pub fn save(out: &Path, n: &Networks, bank: &ConditionBank, state: &RunState) -> Result<()> {
    let published = n.average.unwrap_or(n.generator);
    if !n.publish && !out.join(GENERATOR_FILE).exists() {
        bail!(
            "{}: the selected generator of an earlier epoch is missing",
            out.join(GENERATOR_FILE).display()
        );
    }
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
    crate::atomic::publish_dir(out, |tmp| {
        let checkpoint = tmp.join(CHECKPOINT_DIR);
        std::fs::create_dir(&checkpoint)?;
        n.generator.save(checkpoint.join(GENERATOR_FILE))?;
        if let Some(average) = n.average {
            average.save(checkpoint.join(AVERAGE_FILE))?;
        }
        n.discriminator.save(checkpoint.join(DISCRIMINATOR_FILE))?;
        n.generator_adam.save(&checkpoint.join(G_ADAM_FILE))?;
        n.discriminator_adam.save(&checkpoint.join(D_ADAM_FILE))?;
        std::fs::write(
            checkpoint.join(STATE_FILE),
            serde_json::to_vec_pretty(state)?,
        )?;
        if n.publish {
            published.save(tmp.join(GENERATOR_FILE))?;
            // The discriminator of the published epoch, which merges continue from.
            n.discriminator.save(tmp.join(DISCRIMINATOR_FILE))?;
        }
        bank.save(&tmp.join(BANK_FILE))?;
        std::fs::write(tmp.join(CARD_FILE), serde_json::to_vec_pretty(&card)?)?;
        Ok(())
    })
}

/// Refuses an `out` that holds anything but a GAN run's own entries (each epoch
/// replaces the directory as a whole); `own` are the names of the run's caches.
pub fn check_out(out: &Path, own: &[&str]) -> Result<()> {
    if out.exists() && !out.is_dir() {
        bail!(
            "{} is a file, not a generator directory; choose another --out",
            out.display()
        );
    }
    let Ok(entries) = std::fs::read_dir(out) else {
        return Ok(());
    };
    let mine = [
        CHECKPOINT_DIR,
        CARD_FILE,
        GENERATOR_FILE,
        DISCRIMINATOR_FILE,
        BANK_FILE,
    ];
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if !(mine.contains(&name.as_str())
            || own.contains(&name.as_str())
            || name.contains(".grtp-tmp"))
        {
            bail!(
                "{} holds {name}, which is not part of a `grtp gan train` run; choose a new or empty --out",
                out.display()
            );
        }
    }
    Ok(())
}

/// The tasks the generator in `out` covers, or will once its training finishes (from
/// its card, else its resume state); None when neither is there or readable.
pub fn written_covers(out: &Path) -> Option<Vec<TaskRef>> {
    if let Ok(card) = read_card(out) {
        return Some(card.covers);
    }
    let state = std::fs::read(out.join(CHECKPOINT_DIR).join(STATE_FILE)).ok()?;
    serde_json::from_slice::<RunState>(&state)
        .ok()
        .map(|s| s.covers)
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
    /// The directory it was loaded from.
    pub dir: PathBuf,
}

impl LoadedGenerator {
    /// The discriminator of the epoch this generator was published from (the selected
    /// one under checkpoint selection), onto `device`: what a merge that continues the
    /// old GAN starts from.
    pub fn discriminator(&self, device: Device) -> Result<VarStore> {
        let mut vs = discriminator_store(self.card.options.discriminator, device);
        let path = self.dir.join(DISCRIMINATOR_FILE);
        vs.load(&path).map_err(|e| {
            anyhow::anyhow!(
                "{}: cannot load the discriminator that a merge continues from ({e}); \
                 missing (a generator written before grtp kept it), truncated or of another \
                 configuration. Retrain that generator (in a chain: delete its directory and \
                 run again), or merge from scratch (--merge-start scratch; in a chain \
                 merge_start = \"scratch\", which needs a new --out)",
                path.display()
            )
        })?;
        Ok(vs)
    }
}

/// Bytes of the weights of a discriminator of `config`: what a chain whose merges
/// continue the old GAN keeps beside each generator.
pub fn discriminator_bytes(config: DiscriminatorConfig) -> u64 {
    weight_bytes(&discriminator_store(config, Device::Cpu))
}

/// A freshly initialised discriminator of `config`, laid out as a GAN run saves it.
fn discriminator_store(config: DiscriminatorConfig, device: Device) -> VarStore {
    let vs = VarStore::new(device);
    let _discriminator = Discriminator::new(&(vs.root() / "discriminator"), config);
    vs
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
        dir: dir.to_path_buf(),
    })
}
