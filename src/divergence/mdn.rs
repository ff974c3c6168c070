//! The mixture density network that estimates p(Y | X) for one task, and its fit.

use super::gmm::Gmm;
use crate::optim::Adam;
use anyhow::{ensure, Result};
use indicatif::ProgressBar;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

mod gradient;

/// Shape of an MDN.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MdnConfig {
    /// Condition length.
    pub input: i64,
    /// Modelled variable length (50 for 25 future points).
    pub output: i64,
    /// Width of the two tanh layers.
    pub hidden: i64,
    /// Gaussian components.
    pub components: i64,
    /// Added to every softplus σ, so the likelihood stays bounded on data that has
    /// (nearly) no spread in some dimension, as simulated lane keeping has.
    pub min_sigma: f64,
}

/// MLP (two tanh layers) → softmax weights, free means and softplus diagonal σ.
pub struct Mdn {
    hidden1: nn::Linear,
    hidden2: nn::Linear,
    weight_head: nn::Linear,
    sigma_head: nn::Linear,
    mean_head: nn::Linear,
    config: MdnConfig,
}

fn xavier(fan_in: i64, fan_out: i64) -> nn::LinearConfig {
    let bound = (6.0 / (fan_in + fan_out) as f64).sqrt();
    nn::LinearConfig {
        ws_init: nn::Init::Uniform {
            lo: -bound,
            up: bound,
        },
        ..Default::default()
    }
}

impl Mdn {
    /// A new MDN with parameters under `p` (heads Xavier-uniform as the reference).
    pub fn new(p: &nn::Path, config: MdnConfig) -> Mdn {
        let (h, m, d) = (config.hidden, config.components, config.output);
        Mdn {
            hidden1: nn::linear(p / "hidden1", config.input, h, Default::default()),
            hidden2: nn::linear(p / "hidden2", h, h, Default::default()),
            weight_head: nn::linear(p / "weight", h, m, xavier(h, m)),
            sigma_head: nn::linear(p / "sigma", h, m * d, xavier(h, m * d)),
            mean_head: nn::linear(p / "mean", h, m * d, xavier(h, m * d)),
            config,
        }
    }

    /// The mixtures for conditions `x` `[B, input]`.
    pub fn forward(&self, x: &Tensor) -> Gmm {
        let z = self.hidden2.forward(&self.hidden1.forward(x).tanh()).tanh();
        let (m, d) = (self.config.components, self.config.output);
        Gmm {
            log_weight: self.weight_head.forward(&z).log_softmax(-1, Kind::Float),
            mean: self.mean_head.forward(&z).view([-1, m, d]),
            sigma: self.sigma_head.forward(&z).softplus().view([-1, m, d]) + self.config.min_sigma,
        }
    }

    /// Sum of the L2 norms of the three heads' parameters (the reference's penalty;
    /// the fit takes its gradient by hand).
    #[cfg(test)]
    fn head_norm(&self) -> Tensor {
        let norms: Vec<Tensor> = [&self.weight_head, &self.sigma_head, &self.mean_head]
            .iter()
            .map(|l| {
                let b = l.bs.as_ref().expect("heads have biases");
                (l.ws.square().sum(Kind::Float) + b.square().sum(Kind::Float)).sqrt()
            })
            .collect();
        Tensor::stack(&norms, 0).sum(Kind::Float)
    }

    /// Sets the mean-head biases to `targets` `[components, output]` (component g starts
    /// at target g, as the reference initialises).
    fn seed_means(&mut self, targets: &Tensor) {
        let bias = self.mean_head.bs.as_mut().expect("heads have biases");
        tch::no_grad(|| bias.copy_(&targets.flatten(0, -1)));
    }
}

/// How an MDN is fitted.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FitOptions {
    /// Most epochs.
    pub epochs: usize,
    /// Stop after this many epochs without a better validation NLL.
    pub patience: usize,
    /// Conditions per batch.
    pub batch_size: usize,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Weight of the heads' L2-norm penalty.
    pub head_l2: f64,
    /// Global gradient-norm limit (0 = none, as the reference).
    pub clip_norm: f64,
    /// Seed of the initialisation and the batch order (the same for every task, so
    /// every MDN starts from the same weights).
    pub seed: u64,
}

/// One epoch of a fit.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FitEpoch {
    /// Epoch number (1-based).
    pub epoch: usize,
    /// Mean training NLL (normalised units, without the penalty).
    pub train_nll: f64,
    /// Validation NLL (normalised units), when there is a validation split.
    pub val_nll: Option<f64>,
    /// Whether these weights are the ones kept.
    pub best: bool,
}

/// Mean NLL of `(x, y)` under `mdn`, in batches.
pub fn mean_nll(mdn: &Mdn, x: &Tensor, y: &Tensor, device: Device) -> f64 {
    let n = x.size()[0];
    let mut total = 0.0;
    tch::no_grad(|| {
        for start in (0..n).step_by(8192) {
            let len = 8192.min(n - start);
            let (xb, yb) = (
                x.narrow(0, start, len).to_device(device),
                y.narrow(0, start, len).to_device(device),
            );
            total += mdn.nll(&xb, &yb).double_value(&[]) * len as f64;
        }
    });
    total / n.max(1) as f64
}

/// The progress bar of a fit (its prefix names the fit): the epoch, the NLL, and the
/// time so far and at most still to come (should no epoch end the fit early).
pub const FIT_BAR: &str =
    "MDN {prefix} [{bar:30}] epoch {pos}/{len} {msg} ({elapsed}; at most {eta} more)";

/// Fits a fresh MDN on `train` (conditions, targets), keeping the weights of the best
/// validation epoch (or the last epoch when `val` is None). Returns the weights and
/// the log; `bar` shows the epochs.
pub fn fit(
    config: MdnConfig,
    opts: &FitOptions,
    train: (&Tensor, &Tensor),
    val: Option<(&Tensor, &Tensor)>,
    device: Device,
    bar: &ProgressBar,
) -> Result<(nn::VarStore, Vec<FitEpoch>)> {
    let n = train.0.size()[0] as usize;
    ensure!(n > 0, "no training conditions");
    ensure!(
        opts.epochs >= 1 && opts.batch_size >= 1,
        "MDN epochs and batch size must be at least 1"
    );
    tch::manual_seed(opts.seed as i64);
    let vs = nn::VarStore::new(device);
    let mut mdn = Mdn::new(&vs.root(), config);
    let mut best_vs = nn::VarStore::new(device);
    let _ = Mdn::new(&best_vs.root(), config);
    mdn.define_gradients();
    let mut adam = Adam::new(&vs, opts.learning_rate);
    let mut log: Vec<FitEpoch> = Vec::new();
    let mut best = f64::INFINITY;
    bar.set_length(opts.epochs as u64);
    bar.reset();
    for epoch in 1..=opts.epochs {
        let mut order: Vec<i64> = (0..n as i64).collect();
        order.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(
            opts.seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        ));
        if epoch == 1 {
            let first: Vec<i64> = (0..config.components as usize)
                .map(|g| order[g % n])
                .collect();
            let targets = train.1.index_select(0, &Tensor::from_slice(&first));
            mdn.seed_means(&targets.to_device(device));
        }
        let (mut sum, mut count) = (0.0, 0usize);
        for ids in order.chunks(opts.batch_size) {
            let idx = Tensor::from_slice(ids);
            let x = train.0.index_select(0, &idx).to_device(device);
            let y = train.1.index_select(0, &idx).to_device(device);
            let nll = mdn.loss_gradient(&x, &y, opts.head_l2);
            let value = nll.double_value(&[]);
            if !value.is_finite() {
                return Err(crate::error::failure(format!("the MDN fit diverged (NLL {value} in epoch {epoch}); try a lower --mdn-learning-rate")));
            }
            if opts.clip_norm > 0.0 {
                adam.clip_grad_norm(opts.clip_norm);
            }
            adam.step();
            sum += value * ids.len() as f64;
            count += ids.len();
        }
        let train_nll = sum / count as f64;
        let val_nll = val.map(|(x, y)| mean_nll(&mdn, x, y, device));
        let score = val_nll.unwrap_or(train_nll);
        let is_best = score < best || val.is_none();
        if is_best {
            best = score;
            best_vs.copy(&vs)?;
        }
        log.push(FitEpoch {
            epoch,
            train_nll,
            val_nll,
            best: is_best,
        });
        bar.set_message(format!(
            "NLL train {train_nll:.2}{}",
            val_nll.map(|v| format!(", val {v:.2}")).unwrap_or_default()
        ));
        bar.inc(1);
        let since_best = log.iter().rev().take_while(|l| !l.best).count();
        if since_best >= opts.patience.max(1) {
            break;
        }
    }
    Ok((best_vs, log))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_fit_recovers_a_conditional_gaussian() {
        // y = 2x + 0.3·ε: the fitted NLL must approach the true conditional entropy.
        tch::manual_seed(1);
        let x = Tensor::rand([4000, 1], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
        let y = &x * 2.0 + Tensor::randn([4000, 1], (Kind::Float, Device::Cpu)) * 0.3;
        let config = MdnConfig {
            input: 1,
            output: 1,
            hidden: 32,
            components: 3,
            min_sigma: 1e-3,
        };
        let opts = FitOptions {
            epochs: 300,
            patience: 300,
            batch_size: 256,
            learning_rate: 3e-3,
            head_l2: 0.0,
            clip_norm: 0.0,
            seed: 2,
        };
        let (vs, log) = fit(
            config,
            &opts,
            (&x, &y),
            None,
            Device::Cpu,
            &ProgressBar::hidden(),
        )
        .expect("fit");
        let mut loaded = nn::VarStore::new(Device::Cpu);
        let mdn = Mdn::new(&loaded.root(), config);
        loaded.copy(&vs).unwrap();
        let entropy = 0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E * 0.09).ln();
        let nll = mean_nll(&mdn, &x, &y, Device::Cpu);
        assert!(
            (nll - entropy).abs() < 0.05,
            "NLL {nll} vs entropy {entropy}; log tail {:?}",
            log.last()
        );
    }
}
