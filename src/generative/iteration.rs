//! One R2GAN training iteration: the networks, their optimisers and the generator's
//! weight average, and the step that updates them on one batch (a discriminator step,
//! then, on generator iterations, a generator step on the same draw). Training and the
//! `gan` benchmark run this same step.

use super::discriminator::Discriminator;
use super::generator::Generator;
use super::options::GanOptions;
use super::scenes::GanBatchLayout;
use crate::optim::Adam;
use tch::{nn::VarStore, Device, Kind, Tensor};

/// Mean binary cross-entropy of `logits` against all-real or all-fake labels.
pub fn bce(logits: &Tensor, real: bool) -> Tensor {
    let target = if real {
        logits.ones_like()
    } else {
        logits.zeros_like()
    };
    logits.binary_cross_entropy_with_logits::<Tensor>(&target, None, None, tch::Reduction::Mean)
}

/// An exponential moving average of the generator's weights, in a `VarStore` of the
/// same layout (so it saves and loads as a generator).
pub struct WeightAverage {
    /// The averaged weights.
    pub vs: VarStore,
    /// A generator reading them.
    pub generator: Generator,
    decay: f64,
}

impl WeightAverage {
    /// Starts at the current weights of `g_vs`.
    fn new(g_vs: &VarStore, opts: &GanOptions) -> WeightAverage {
        let mut vs = VarStore::new(g_vs.device());
        let generator = Generator::new(&(vs.root() / "generator"), opts.generator);
        vs.copy(g_vs).expect("same generator layout");
        WeightAverage {
            vs,
            generator,
            decay: opts.ema_decay,
        }
    }

    /// Moves the average toward `g_vs` after generator step `t` (0-based).
    fn update(&mut self, g_vs: &VarStore, t: usize) {
        let decay = self.decay.min((1.0 + t as f64) / (10.0 + t as f64));
        let raw = g_vs.variables();
        tch::no_grad(|| {
            for (name, mut avg) in self.vs.variables() {
                let w = &raw[&name];
                let _ = avg.g_mul_scalar_(decay);
                let _ = avg.g_add_(&(w * (1.0 - decay)));
            }
        });
    }
}

/// The generator and discriminator being trained, with their Adam states and the
/// generator's weight average (when the options keep one).
pub struct GanTrainer {
    /// The generator's weights.
    pub g_vs: VarStore,
    /// The generator.
    pub generator: Generator,
    /// The discriminator's weights.
    pub d_vs: VarStore,
    /// The discriminator.
    pub discriminator: Discriminator,
    /// The generator's optimiser.
    pub g_adam: Adam,
    /// The discriminator's optimiser.
    pub d_adam: Adam,
    /// The generator's weight average.
    pub average: Option<WeightAverage>,
}

/// What one iteration measured.
#[derive(Debug, Clone, Copy)]
pub struct IterationLosses {
    /// Discriminator loss (before its step).
    pub d_loss: f64,
    /// Mean probability the discriminator gave the real scenes.
    pub p_real: f64,
    /// Mean probability it gave the generated scenes.
    pub p_fake: f64,
    /// Generator loss and the spread of the generated windows, on generator iterations.
    pub generator: Option<(f64, f64)>,
}

/// A loss that was not finite; the step it belonged to was not taken.
#[derive(Debug, Clone, Copy)]
pub enum Diverged {
    /// The discriminator's loss.
    Discriminator(f64),
    /// The generator's loss.
    Generator(f64),
}

impl GanTrainer {
    /// Fresh networks for `opts` on `device` (initialised from `opts.seed`).
    pub fn new(opts: &GanOptions, device: Device) -> GanTrainer {
        tch::manual_seed(opts.seed as i64);
        let g_vs = VarStore::new(device);
        let generator = Generator::new(&(g_vs.root() / "generator"), opts.generator);
        let d_vs = VarStore::new(device);
        let discriminator =
            Discriminator::new(&(d_vs.root() / "discriminator"), opts.discriminator);
        let g_adam = Adam::new(&g_vs, opts.learning_rate);
        let d_adam = Adam::new(&d_vs, opts.learning_rate);
        let average = (opts.ema_decay > 0.0).then(|| WeightAverage::new(&g_vs, opts));
        GanTrainer {
            g_vs,
            generator,
            d_vs,
            discriminator,
            g_adam,
            d_adam,
            average,
        }
    }

    /// Starts the generator (and its weight average) at the weights of `g_vs` and the
    /// discriminator at those of `d_vs`, an old GAN of the same layout; the optimisers
    /// keep their fresh state.
    pub fn start_from(&mut self, g_vs: &VarStore, d_vs: &VarStore) -> Result<(), tch::TchError> {
        self.g_vs.copy(g_vs)?;
        if let Some(a) = &mut self.average {
            a.vs.copy(g_vs)?;
        }
        self.d_vs.copy(d_vs)
    }

    /// The generator that gets published: the weight average when there is one.
    pub fn published(&self) -> &Generator {
        self.average
            .as_ref()
            .map_or(&self.generator, |a| &a.generator)
    }

    /// Sets both optimisers' learning rate.
    pub fn set_learning_rate(&mut self, lr: f64) {
        self.g_adam.set_learning_rate(lr);
        self.d_adam.set_learning_rate(lr);
    }

    /// One iteration on the real scenes `windows` / `conditions` laid out by `layout`:
    /// a discriminator step on them against one generator draw for their conditions,
    /// then, when `generator_step`, a generator step on the same draw scored by the
    /// updated discriminator, and the weight average's update (`steps_before` generator
    /// steps were taken before this one).
    pub fn iterate(
        &mut self,
        windows: &Tensor,
        conditions: &Tensor,
        layout: &GanBatchLayout,
        generator_step: bool,
        steps_before: usize,
    ) -> Result<IterationLosses, Diverged> {
        let fake = if generator_step {
            self.generator.forward(conditions, layout)
        } else {
            tch::no_grad(|| self.generator.forward(conditions, layout))
        };
        let real_logits = self.discriminator.forward(windows, layout);
        let fake_logits = self.discriminator.forward(&fake.detach(), layout);
        let d_loss = (bce(&real_logits, true) + bce(&fake_logits, false)) * 0.5;
        let d_value = d_loss.double_value(&[]);
        if !d_value.is_finite() {
            return Err(Diverged::Discriminator(d_value));
        }
        self.d_adam.zero_grad();
        d_loss.backward();
        self.d_adam.step();
        let mut losses = IterationLosses {
            d_loss: d_value,
            p_real: real_logits.sigmoid().mean(Kind::Float).double_value(&[]),
            p_fake: fake_logits.sigmoid().mean(Kind::Float).double_value(&[]),
            generator: None,
        };
        if generator_step {
            let g_loss = bce(&self.discriminator.forward(&fake, layout), true);
            let g_value = g_loss.double_value(&[]);
            if !g_value.is_finite() {
                return Err(Diverged::Generator(g_value));
            }
            self.g_adam.zero_grad();
            self.d_adam.zero_grad();
            g_loss.backward();
            self.g_adam.step();
            if let Some(a) = self.average.as_mut() {
                a.update(&self.g_vs, steps_before);
            }
            let spread = fake.detach().std(true).double_value(&[]);
            losses.generator = Some((g_value, spread));
        }
        Ok(losses)
    }
}
