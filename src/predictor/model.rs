//! The task model of the paper (§ task model; reference solver): an LSTM encoder of the
//! target's history, an MLP of the target–neighbour history differences pooled over a
//! variable number of neighbours, and an LSTM decoder over the future steps.

use serde::{Deserialize, Serialize};
use tch::nn::{self, Module, RNN};
use tch::{Kind, Tensor};

/// How neighbour codes are pooled per scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Pooling {
    /// Mean over the scene's neighbours (default).
    Mean,
    /// Element-wise maximum over the scene's neighbours.
    Max,
}

/// Layer widths and shapes of a task model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// Per-step input embedding width.
    pub input_embedding: i64,
    /// Encoder LSTM width (also the neighbour MLP width).
    pub encoder: i64,
    /// Width of the dynamics and neighbour codes.
    pub dyn_embedding: i64,
    /// Decoder LSTM width.
    pub decoder: i64,
    /// Neighbour pooling.
    pub pooling: Pooling,
    /// History points.
    pub history: i64,
    /// Future points.
    pub future: i64,
}

impl ModelConfig {
    /// The preset named `name`: `small` (32/64/32/128, the reference's FM/FT/JT
    /// baselines) or `large` (64/256/64/256, the reference's GRTP solver).
    pub fn preset(name: &str) -> anyhow::Result<ModelConfig> {
        let (input_embedding, encoder, dyn_embedding, decoder) = match name {
            "small" => (32, 64, 32, 128),
            "large" => (64, 256, 64, 256),
            other => anyhow::bail!("unknown model preset '{other}' (presets: small, large)"),
        };
        Ok(ModelConfig {
            input_embedding,
            encoder,
            dyn_embedding,
            decoder,
            pooling: Pooling::Mean,
            history: 16,
            future: 25,
        })
    }
}

/// The task model; parameters live in the `VarStore` it was built on.
#[derive(Debug)]
pub struct TaskModel {
    /// Its configuration.
    pub config: ModelConfig,
    input: nn::Linear,
    encoder: nn::LSTM,
    dynamics: nn::Linear,
    neighbour: nn::Linear,
    decoder: nn::LSTM,
    output: nn::Linear,
}

/// Leaky ReLU with slope 0.1, as in the reference.
fn leaky(x: Tensor) -> Tensor {
    x.maximum(&(&x * 0.1))
}

/// LSTM with PyTorch's default initialisation, U(−1/√H, 1/√H) for all weights.
fn lstm(p: nn::Path, input: i64, hidden: i64) -> nn::LSTM {
    let k = 1.0 / (hidden as f64).sqrt();
    let u = nn::Init::Uniform { lo: -k, up: k };
    let config = nn::RNNConfig {
        batch_first: true,
        w_ih_init: u,
        w_hh_init: u,
        b_ih_init: Some(u),
        b_hh_init: Some(u),
        ..Default::default()
    };
    nn::lstm(p, input, hidden, config)
}

impl TaskModel {
    /// Builds a freshly initialised model under `p`.
    pub fn new(p: &nn::Path, config: ModelConfig) -> TaskModel {
        let c = config;
        TaskModel {
            config,
            input: nn::linear(p / "input", 2, c.input_embedding, Default::default()),
            encoder: lstm(p / "encoder", c.input_embedding, c.encoder),
            dynamics: nn::linear(
                p / "dynamics",
                c.encoder,
                c.dyn_embedding,
                Default::default(),
            ),
            neighbour: nn::linear(
                p / "neighbour",
                2 * c.history,
                c.encoder,
                Default::default(),
            ),
            decoder: lstm(p / "decoder", 2 * c.dyn_embedding, c.decoder),
            output: nn::linear(p / "output", c.decoder, 2, Default::default()),
        }
    }

    /// Predicts normalised futures `[B, future, 2]` from normalised target histories
    /// `hist` `[B, history, 2]` and neighbour histories `nbrs` `[N, history, 2]`, where
    /// `owner` `[N]` gives each neighbour's scene in the batch. Inputs and output are
    /// `f32`; a model converted to bfloat16 ([`TaskModel::kind`]) computes in bfloat16.
    pub fn forward(&self, hist: &Tensor, nbrs: &Tensor, owner: &Tensor) -> Tensor {
        let kind = self.kind();
        if kind != Kind::Float {
            let (h, n) = (hist.to_kind(kind), nbrs.to_kind(kind));
            return self.forward_in(&h, &n, owner).to_kind(Kind::Float);
        }
        self.forward_in(hist, nbrs, owner)
    }

    /// Element type of the parameters (`Float`, or `BFloat16` after `VarStore::bfloat16`).
    pub fn kind(&self) -> Kind {
        self.output.ws.kind()
    }

    fn forward_in(&self, hist: &Tensor, nbrs: &Tensor, owner: &Tensor) -> Tensor {
        let c = &self.config;
        let b = hist.size()[0];
        let (_, state) = self.encoder.seq(&leaky(self.input.forward(hist)));
        let dynamics = leaky(self.dynamics.forward(&state.h().squeeze_dim(0)));
        // Target minus neighbour histories, flattened as [x0, y0, x1, y1, ...].
        let rel = (hist.index_select(0, owner) - nbrs).view([-1, 2 * c.history]);
        let codes = leaky(self.neighbour.forward(&rel));
        let dev = hist.device();
        let pooled = match c.pooling {
            Pooling::Mean => {
                let ones = Tensor::ones([codes.size()[0], 1], (hist.kind(), dev));
                let counts = Tensor::zeros([b, 1], (hist.kind(), dev)).index_add(0, owner, &ones);
                Tensor::zeros([b, c.encoder], (hist.kind(), dev)).index_add(0, owner, &codes)
                    / counts.clamp_min(1.0)
            }
            // Maximum over the neighbours only (rows of scenes without any stay zero).
            Pooling::Max => Tensor::zeros([b, c.encoder], (hist.kind(), dev))
                .index_reduce(0, owner, &codes, "amax", false),
        };
        let neighbours = leaky(self.dynamics.forward(&pooled));
        let code = Tensor::cat(&[dynamics, neighbours], 1);
        let steps = code
            .unsqueeze(1)
            .expand([b, c.future, 2 * c.dyn_embedding], false);
        let (out, _) = self.decoder.seq(&steps.contiguous());
        self.output.forward(&out)
    }
}
