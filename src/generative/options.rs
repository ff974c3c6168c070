//! Settings of the GAN stage: [`GanSettings`] (flags and chain-config keys, over a
//! [`Recipe`]) resolve and check once into [`GanOptions`] (recorded in each generator
//! card) and the replay of merges ([`ReplayMix`], [`ConditionSource`]).

use super::discriminator::DiscriminatorConfig;
use super::generator::{GeneratorConfig, GeneratorOutput, GeneratorStart};
use super::selection_options::SelectionOptions;
use crate::settings;
use anyhow::{ensure, Result};
use serde::{Deserialize, Serialize};

/// How the replayed share of a merge batch is sized.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum ReplayMix {
    /// Old:new = 1:1 at every merge, as the paper (older tasks halve each time).
    #[default]
    Paper,
    /// Every task seen so far gets an equal share: old = (k − 1)/k after k tasks.
    Balanced,
}

/// Where the conditions of the replayed (old-generator) scenes come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum ConditionSource {
    /// The current task's conditions (the reference).
    #[default]
    Current,
    /// The old generator's stored condition bank (old tasks' own configurations).
    Bank,
}

/// Where the generators of a merge start: the long-term one, and LTM's temporary one
/// when the merge trains it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum MergeStart {
    /// Freshly initialised weights, as the reference.
    Scratch,
    /// The old GAN: the merge continues training the old generator, which already
    /// draws the earlier tasks' scenes, against the discriminator it was trained with
    /// (kept beside it), and LTM's temporary generator fine-tunes the same pair to the
    /// new task (measured better on the demo's chain: docs/experiments.md, 2026-12-18
    /// for the generator, 2026-12-24 third session for the discriminator).
    #[default]
    Old,
}

/// A whole GAN configuration to start from; single settings override it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Recipe {
    /// The measured best (docs/r2gan.md): anchored output with the velocity and
    /// acceleration conditions and acceleration persistence, batch 128, one critic
    /// step, Adam 2e-4 decaying from half-way, 80 epochs, a 1024-scene bank, and
    /// checkpoint selection every 10 epochs by TSTR and CKLD (bar 0.15).
    #[default]
    Recommended,
    /// The paper's reference code: position output, batch 512, four critic steps,
    /// constant Adam 1e-4, no weight average, no checkpoint selection; 30 epochs.
    Reference,
}

impl Recipe {
    /// Every option of this recipe (seed 1).
    pub fn options(self) -> GanOptions {
        match self {
            Recipe::Recommended => GanOptions {
                generator: GeneratorConfig {
                    output: GeneratorOutput::Anchored,
                    ..Kinematics::VelocityAccelerationPersistence.apply(GeneratorConfig::default())
                },
                discriminator: DiscriminatorConfig::default(),
                epochs: 80,
                batch_size: 128,
                learning_rate: 2e-4,
                critic_steps: 1,
                max_scenes: 0,
                bank_scenes: 1024,
                seed: 1,
                ema_decay: 0.995,
                lr_decay_start: 0.5,
                selection: Some(SelectionOptions {
                    every: 10,
                    ckld_within: Some(0.15),
                    ..SelectionOptions::default()
                }),
            },
            Recipe::Reference => GanOptions {
                generator: GeneratorConfig {
                    output: GeneratorOutput::Positions,
                    ..GeneratorConfig::default()
                },
                discriminator: DiscriminatorConfig::default(),
                epochs: 30,
                batch_size: 512,
                learning_rate: 1e-4,
                critic_steps: 4,
                max_scenes: 0,
                bank_scenes: 2048,
                seed: 1,
                ema_decay: 0.0,
                lr_decay_start: 1.0,
                selection: None,
            },
        }
    }
}

/// Which kinematics of the real scenes an anchored generator is given or keeps to
/// (one value, so that no combination a generator cannot use can be written).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Kinematics {
    /// None: every motion is learned (the only choice for non-anchored output).
    None,
    /// The future keeps a generator-chosen share of the history's lengthways
    /// acceleration.
    Persistence,
    /// Each vehicle is conditioned on its mean velocity over the history, which its
    /// window keeps to.
    Velocity,
    /// Velocity, and persistence.
    VelocityPersistence,
    /// Velocity, and the lengthways acceleration over the history, which the history
    /// is bent to match.
    VelocityAcceleration,
    /// Velocity and acceleration conditions, and persistence.
    VelocityAccelerationPersistence,
}

impl Kinematics {
    /// (velocity condition, acceleration condition, acceleration persistence).
    fn flags(self) -> (bool, bool, bool) {
        match self {
            Kinematics::None => (false, false, false),
            Kinematics::Persistence => (false, false, true),
            Kinematics::Velocity => (true, false, false),
            Kinematics::VelocityPersistence => (true, false, true),
            Kinematics::VelocityAcceleration => (true, true, false),
            Kinematics::VelocityAccelerationPersistence => (true, true, true),
        }
    }

    /// `config` with these kinematics.
    pub fn apply(self, config: GeneratorConfig) -> GeneratorConfig {
        let (velocity, acceleration, persistence) = self.flags();
        GeneratorConfig {
            velocity_condition: velocity,
            acceleration_condition: acceleration,
            acceleration_persistence: persistence,
            ..config
        }
    }

    /// The kinematics of `config` (None for an acceleration condition without the
    /// velocity condition, which no generator can use).
    pub fn of(config: &GeneratorConfig) -> Option<Kinematics> {
        use clap::ValueEnum;
        let flags = (
            config.velocity_condition,
            config.acceleration_condition,
            config.acceleration_persistence,
        );
        Kinematics::value_variants()
            .iter()
            .copied()
            .find(|k| k.flags() == flags)
    }
}

/// The TSTR bar of CKLD checkpoint selection: `off` (TSTR alone), or a share F, so
/// that of the epochs whose validation TSTR is at most (1 + F) times the real
/// reference the one of lowest CKLD is kept.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CkldBar {
    /// Selection by TSTR alone.
    Off,
    /// CKLD among the epochs within (1 + F) of the real reference.
    Within(f64),
}

impl std::str::FromStr for CkldBar {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<CkldBar, String> {
        match s.trim() {
            "off" => Ok(CkldBar::Off),
            t => t
                .parse::<f64>()
                .map(CkldBar::Within)
                .map_err(|_| format!("'{s}' is neither `off` nor a share such as 0.15")),
        }
    }
}

impl std::fmt::Display for CkldBar {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CkldBar::Off => f.write_str("off"),
            CkldBar::Within(w) => write!(f, "{w}"),
        }
    }
}

impl Serialize for CkldBar {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        match self {
            CkldBar::Off => s.serialize_str("off"),
            CkldBar::Within(w) => s.serialize_f64(*w),
        }
    }
}

impl<'de> Deserialize<'de> for CkldBar {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<CkldBar, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Share(f64),
            Word(String),
        }
        match Raw::deserialize(d)? {
            Raw::Share(w) => Ok(CkldBar::Within(w)),
            Raw::Word(w) => w.parse().map_err(serde::de::Error::custom),
        }
    }
}

/// The settings of the GAN stage: `grtp gan train`'s flags and a chain config's
/// `[gan]` table, under the same names (`--batch-size` is `batch_size`). Each value
/// left unset comes from the [`Recipe`]; [`GanSettings::check`] resolves and checks
/// them once.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, clap::Args)]
#[serde(default, deny_unknown_fields)]
pub struct GanSettings {
    /// The configuration the settings below override: recommended (the measured best)
    /// or reference (the paper's code).
    #[arg(long, value_enum, default_value_t)]
    pub recipe: Recipe,
    /// Epochs of a single-task generator, and of merges unless `merge_epochs` is set
    /// [recommended 80, reference 30].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub epochs: Option<usize>,
    /// Scenes per batch [128; 512].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub batch_size: Option<usize>,
    /// Adam learning rate of both networks [2e-4; 1e-4].
    #[arg(long, alias = "lr")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub learning_rate: Option<f64>,
    /// Discriminator steps per generator step [1; 4].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub critic_steps: Option<usize>,
    /// Training scenes per epoch, a seeded random subset (0: all) [0; 0].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_scenes: Option<usize>,
    /// Scenes kept in the generator's condition bank [1024; 2048].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bank_scenes: Option<usize>,
    /// What the generator outputs: anchored (displacements around each vehicle's grid
    /// cell), displacements (a start point and per-step displacements) or positions
    /// [anchored; positions].
    #[arg(long, value_enum)]
    #[serde(alias = "output", skip_serializing_if = "Option::is_none")]
    pub generator_output: Option<GeneratorOutput>,
    /// Kinematics of the real scenes an anchored generator is given or keeps to
    /// [velocity-acceleration-persistence; none].
    #[arg(long, value_enum)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kinematics: Option<Kinematics>,
    /// How the generator's output layer starts: random, or (anchored only) kinematics,
    /// an untrained generator drawing its conditions' speed and acceleration; the
    /// demo's short runs use kinematics [random; random].
    #[arg(long, value_enum)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub generator_start: Option<GeneratorStart>,
    /// Decay of the moving average of the generator's weights that the generator
    /// files hold (0: the trained weights) [0.995; 0].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ema_decay: Option<f64>,
    /// Fraction of the epochs after which the learning rate falls linearly toward 0
    /// at the end (1: constant) [0.5; 1].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lr_decay_start: Option<f64>,
    /// Checkpoint selection of single-task generators: every this many epochs (and
    /// after the last) a fresh predictor learns generated scenes and is scored on the
    /// task's real validation scenes; the generator files keep the best epoch (0: off,
    /// the last epoch; off too where it is not below the epochs) [10; 0].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub select_every: Option<usize>,
    /// Selection: most generated training scenes of the scoring predictor, and real
    /// ones of its reference, never more than the task has (0: as many as it has) [0].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub select_scenes: Option<usize>,
    /// Selection: most epochs of the scoring predictor [30].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub select_epochs: Option<usize>,
    /// Selection: early-stopping patience of the scoring predictor [5].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub select_patience: Option<usize>,
    /// Selection: of the epochs whose validation TSTR is at most (1 + F) times the
    /// real reference, keep the one of lowest CKLD (about 3 min more per scoring);
    /// `off`: TSTR alone [0.15; off].
    #[arg(long, value_name = "F|off")]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub select_ckld_within: Option<CkldBar>,
    /// Merges: the replayed share, paper (1:1 at every merge) or balanced (every task
    /// an equal share).
    #[arg(long, value_enum, default_value_t)]
    pub mix: ReplayMix,
    /// Merges: conditions of the replayed scenes, current (this task's, as the
    /// reference) or bank (the old generator's stored ones).
    #[arg(long, value_enum, default_value_t)]
    #[serde(alias = "conditions")]
    pub replay_conditions: ConditionSource,
    /// Merges: the long-term generator, and LTM's temporary one, start from the old
    /// GAN, generator and discriminator (old), or from scratch (the reference).
    #[arg(long, value_enum, default_value_t)]
    #[serde(default)]
    pub merge_start: MergeStart,
    /// Merges: epochs of the long-term generator and of LTM's temporary one, which
    /// continue the old GAN (merge_start = old) rather than learn traffic anew; the
    /// demo gives its merges 4 where the first task's generator gets 32 [as epochs].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub merge_epochs: Option<usize>,
}

/// A checked GAN stage: the options of every generator training and how merges replay.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CheckedGan {
    /// Options of each training (seeded from the run's seed).
    pub gan: GanOptions,
    /// Replay share of merges.
    pub mix: ReplayMix,
    /// Conditions of replayed scenes.
    pub conditions: ConditionSource,
    /// Where merged generators start.
    pub merge_start: MergeStart,
    /// Epochs of merges and of LTM's temporary generators.
    pub merge_epochs: usize,
}

impl CheckedGan {
    /// The options of LTM's temporary generator of a merge: `gan` for `merge_epochs`.
    pub fn temporary_options(&self) -> GanOptions {
        GanOptions {
            epochs: self.merge_epochs,
            selection: choosing(self.gan.selection, self.merge_epochs),
            ..self.gan
        }
    }

    /// The options of a merged (long-term) generator: those of the temporary one
    /// without checkpoint selection, which a merge cannot have (the earlier tasks'
    /// validation scenes are gone).
    pub fn merge_options(&self) -> GanOptions {
        GanOptions {
            selection: None,
            ..self.temporary_options()
        }
    }
}

/// `selection` for a run of `epochs` epochs: none where it could score only the last
/// epoch, which is kept either way (the demo's 4-epoch LTM temporaries trained a
/// reference predictor and scored once for nothing, about 35 s each).
fn choosing(selection: Option<SelectionOptions>, epochs: usize) -> Option<SelectionOptions> {
    selection.filter(|s| s.every < epochs)
}

impl GanSettings {
    /// The recipe with every given setting applied, seeded with `seed`, checked.
    pub fn check(&self, seed: u64) -> Result<CheckedGan> {
        let base = self.recipe.options();
        let kinematics = self
            .kinematics
            .or(Kinematics::of(&base.generator))
            .expect("every recipe's kinematics are valid");
        let selection = match self
            .select_every
            .unwrap_or(base.selection.map_or(0, |s| s.every))
        {
            0 => {
                ensure!(
                    !matches!(self.select_ckld_within, Some(CkldBar::Within(_))),
                    "{} weighs CKLD in checkpoint selection; turn selection on with {}",
                    settings::name("select_ckld_within"),
                    settings::name("select_every")
                );
                None
            }
            every => {
                let b = base.selection.unwrap_or_default();
                Some(SelectionOptions {
                    every,
                    scenes: self.select_scenes.unwrap_or(b.scenes),
                    epochs: self.select_epochs.unwrap_or(b.epochs),
                    patience: self.select_patience.unwrap_or(b.patience),
                    ckld_within: match self.select_ckld_within {
                        Some(CkldBar::Off) => None,
                        Some(CkldBar::Within(w)) => Some(w),
                        None => b.ckld_within,
                    },
                })
            }
        };
        let epochs = self.epochs.unwrap_or(base.epochs);
        let options = GanOptions {
            generator: kinematics.apply(GeneratorConfig {
                output: self.generator_output.unwrap_or(base.generator.output),
                start: self.generator_start.unwrap_or(base.generator.start),
                ..base.generator
            }),
            discriminator: base.discriminator,
            epochs,
            batch_size: self.batch_size.unwrap_or(base.batch_size),
            learning_rate: self.learning_rate.unwrap_or(base.learning_rate),
            critic_steps: self.critic_steps.unwrap_or(base.critic_steps),
            max_scenes: self.max_scenes.unwrap_or(base.max_scenes),
            bank_scenes: self.bank_scenes.unwrap_or(base.bank_scenes),
            seed,
            ema_decay: self.ema_decay.unwrap_or(base.ema_decay),
            lr_decay_start: self.lr_decay_start.unwrap_or(base.lr_decay_start),
            selection: choosing(selection, epochs),
        };
        options.check()?;
        let merge_epochs = self.merge_epochs.unwrap_or(options.epochs);
        settings::at_least("merge_epochs", merge_epochs, 1)?;
        Ok(CheckedGan {
            gan: options,
            mix: self.mix,
            conditions: self.replay_conditions,
            merge_start: self.merge_start,
            merge_epochs,
        })
    }
}

/// Every setting of a GAN run, resolved; recorded in the generator card.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GanOptions {
    /// Generator widths, output and kinematics.
    pub generator: GeneratorConfig,
    /// Discriminator widths and pooling.
    pub discriminator: DiscriminatorConfig,
    /// Epochs (passes over the task's training scenes).
    pub epochs: usize,
    /// Scenes per batch.
    pub batch_size: usize,
    /// Adam learning rate of both networks.
    pub learning_rate: f64,
    /// One generator step every this many discriminator steps (the reference's 4).
    pub critic_steps: usize,
    /// Training scenes used per epoch (a seeded random subset; 0 = all).
    pub max_scenes: usize,
    /// Scenes kept in the generator's condition bank.
    pub bank_scenes: usize,
    /// Seed of initialisation, noise and batch order.
    pub seed: u64,
    /// Decay of an exponential moving average of the generator's weights, updated
    /// after every generator step (warmed up as `min(decay, (1 + t) / (10 + t))` after
    /// t steps); the generator files then hold the average. 0: no average, the files
    /// hold the trained weights (the reference).
    #[serde(default)]
    pub ema_decay: f64,
    /// Fraction of the epochs after which both learning rates fall linearly, epoch by
    /// epoch, toward 0 at the end of the last (1: constant, the reference).
    #[serde(default = "GanOptions::constant_learning_rate")]
    pub lr_decay_start: f64,
    /// Checkpoint selection by validation TSTR (None: the generator files hold the
    /// last epoch, the reference). Single-task runs only.
    #[serde(default)]
    pub selection: Option<SelectionOptions>,
}

/// The recommended recipe.
impl Default for GanOptions {
    fn default() -> Self {
        Recipe::Recommended.options()
    }
}

impl GanOptions {
    fn constant_learning_rate() -> f64 {
        1.0
    }

    /// The learning rate of 1-based `epoch`: `learning_rate` until the fraction
    /// `lr_decay_start` of the epochs has passed, then falling linearly so that it
    /// would reach 0 at the end of the last epoch.
    pub fn learning_rate_at(&self, epoch: usize) -> f64 {
        let done = (epoch - 1) as f64 / self.epochs as f64;
        if done < self.lr_decay_start {
            self.learning_rate
        } else {
            self.learning_rate * (1.0 - done) / (1.0 - self.lr_decay_start)
        }
    }

    /// Refuses settings no run can use, naming each by its key and flag.
    pub fn check(&self) -> Result<()> {
        settings::at_least("epochs", self.epochs, 1)?;
        settings::at_least("batch_size", self.batch_size, 2)?;
        settings::at_least("critic_steps", self.critic_steps, 1)?;
        settings::at_least("bank_scenes", self.bank_scenes, 1)?;
        settings::positive("learning_rate", self.learning_rate)?;
        settings::decay("ema_decay", self.ema_decay)?;
        settings::fraction("lr_decay_start", self.lr_decay_start)?;
        let g = &self.generator;
        let kinematics = Kinematics::of(g).ok_or_else(|| {
            anyhow::anyhow!(
                "an acceleration condition needs the velocity condition too ({} \
                 velocity-acceleration or velocity-acceleration-persistence)",
                settings::name("kinematics")
            )
        })?;
        ensure!(
            kinematics == Kinematics::None || g.output == GeneratorOutput::Anchored,
            "{} {kinematics:?} needs {} anchored: only there are windows in the grid units \
             the kinematics are given in",
            settings::name("kinematics"),
            settings::name("generator_output"),
        );
        ensure!(
            g.start == GeneratorStart::Random || g.output == GeneratorOutput::Anchored,
            "{} kinematics needs {} anchored: only there does a zero output draw the \
             conditions' kinematics",
            settings::name("generator_start"),
            settings::name("generator_output"),
        );
        if let Some(s) = &self.selection {
            s.check()?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn learning_rate_is_constant_then_falls_linearly() {
        let opts = GanOptions {
            epochs: 10,
            learning_rate: 1e-3,
            lr_decay_start: 0.6,
            ..GanOptions::default()
        };
        let lr: Vec<f64> = (1..=10).map(|e| opts.learning_rate_at(e)).collect();
        assert!(lr[..6].iter().all(|&r| r == 1e-3), "{lr:?}");
        // Epochs 7–10 start 60 %, 70 %, 80 %, 90 % into the run: 4/4, 3/4, 2/4, 1/4.
        for (k, want) in [1.0, 0.75, 0.5, 0.25].into_iter().enumerate() {
            assert!((lr[6 + k] - 1e-3 * want).abs() < 1e-12, "{lr:?}");
        }
        let constant = Recipe::Reference.options();
        assert!((1..=30).all(|e| constant.learning_rate_at(e) == constant.learning_rate));
        for bad in [-0.1, 1.5, f64::NAN] {
            let o = GanOptions {
                lr_decay_start: bad,
                ..GanOptions::default()
            };
            let e = o.check().unwrap_err().to_string();
            assert!(
                e.contains("lr_decay_start (--lr-decay-start)"),
                "{bad}: {e}"
            );
        }
    }

    fn flags(line: &str) -> GanSettings {
        crate::settings::parse_flags(line).unwrap()
    }

    #[test]
    fn no_flags_give_the_recommended_recipe_which_is_the_measured_command_line() {
        // The command line that met the quality targets on urban-merge (docs/r2gan.md),
        // its three kinematic switches now one value.
        let measured = flags(
            "--epochs 80 --max-scenes 0 --batch-size 128 --critic-steps 1 --lr 2e-4 \
             --bank-scenes 1024 --select-every 10 --select-ckld-within 0.15 \
             --generator-output anchored --lr-decay-start 0.5 \
             --kinematics velocity-acceleration-persistence",
        )
        .check(1)
        .unwrap();
        let default = flags("").check(1).unwrap();
        assert_eq!(default, measured);
        assert_eq!(default, GanSettings::default().check(1).unwrap());
        assert_eq!(default.gan, GanOptions::default());
        let g = &default.gan.generator;
        assert!(g.velocity_condition && g.acceleration_condition && g.acceleration_persistence);
        let sel = default.gan.selection.unwrap();
        assert_eq!(
            (sel.every, sel.scenes, sel.epochs, sel.patience),
            (10, 0, 30, 5)
        );
        assert_eq!(sel.ckld_within, Some(0.15));
        // A chain config's empty [gan] is the same.
        let empty: GanSettings = toml::from_str("").unwrap();
        assert_eq!(empty.check(1).unwrap(), default);
    }

    #[test]
    fn merges_take_their_own_epochs_or_else_the_first_generators() {
        let same = flags("--epochs 12").check(1).unwrap();
        assert_eq!((same.gan.epochs, same.merge_epochs), (12, 12));
        let demo: GanSettings = toml::from_str("epochs = 32\nmerge_epochs = 4").unwrap();
        let demo = demo.check(1).unwrap();
        assert_eq!(demo.gan.epochs, 32);
        // Selection every 10 epochs could score only a 4-epoch temporary's last.
        assert_eq!(
            demo.temporary_options(),
            GanOptions {
                epochs: 4,
                selection: None,
                ..demo.gan
            }
        );
        assert_eq!(
            demo.merge_options(),
            GanOptions {
                selection: None,
                ..demo.temporary_options()
            }
        );
    }

    #[test]
    fn single_settings_override_a_recipe() {
        let reference = flags("--recipe reference --batch-size 256")
            .check(7)
            .unwrap();
        assert_eq!(
            reference.gan,
            GanOptions {
                batch_size: 256,
                seed: 7,
                ..Recipe::Reference.options()
            }
        );
        let toml: GanSettings =
            toml::from_str("recipe = \"reference\"\nbatch_size = 256\n").unwrap();
        assert_eq!(toml.check(7).unwrap(), reference);
        // Selection off turns its CKLD bar off with it; a bar without selection is refused.
        let off = flags("--select-every 0").check(1).unwrap();
        assert_eq!(off.gan.selection, None);
        let e = flags("--recipe reference --select-ckld-within 0.2")
            .check(1)
            .unwrap_err()
            .to_string();
        assert!(e.contains("select_every (--select-every)"), "{e}");
        let tstr = flags("--select-ckld-within off").check(1).unwrap();
        assert_eq!(tstr.gan.selection.unwrap().ckld_within, None);
        // Selection that could score only the last epoch is off, for the run and for
        // LTM's temporaries alike.
        let short = flags("--epochs 8 --select-every 8").check(1).unwrap();
        assert_eq!(short.gan.selection, None);
        let long = flags("--epochs 32 --merge-epochs 9 --select-every 8")
            .check(1)
            .unwrap();
        assert_eq!(long.gan.selection.unwrap().every, 8);
        assert_eq!(long.temporary_options().selection, long.gan.selection);
        // Kinematics need anchored output; the reference's positions refuse them.
        let e = flags("--recipe reference --kinematics velocity")
            .check(1)
            .unwrap_err()
            .to_string();
        assert!(e.contains("generator_output (--generator-output)"), "{e}");
        for bad in [
            "--lr nan",
            "--lr 0",
            "--lr=-1",
            "--ema-decay 1",
            "--batch-size 1",
        ] {
            assert!(flags(bad).check(1).is_err(), "{bad} accepted");
        }
    }

    #[test]
    fn settings_round_trip_through_toml_under_their_flag_names() {
        let s = flags("--recipe reference --learning-rate 3e-4 --select-every 5 --select-ckld-within off --mix balanced");
        let text = toml::to_string(&s).unwrap();
        assert!(text.contains("learning_rate = 0.0003"), "{text}");
        assert!(text.contains("select_ckld_within = \"off\""), "{text}");
        let back: GanSettings = toml::from_str(&text).unwrap();
        assert_eq!(back, s);
        // The keys of older configs still read.
        let old: GanSettings =
            toml::from_str("output = \"positions\"\nconditions = \"bank\"\n").unwrap();
        assert_eq!(old.generator_output, Some(GeneratorOutput::Positions));
        assert_eq!(old.replay_conditions, ConditionSource::Bank);
        assert!(toml::from_str::<GanSettings>("feature_matching = 0.5\n").is_err());
    }
}
