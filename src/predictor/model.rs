//! The predictors, on libtorch: the task model of the paper (§ task model; reference
//! solver: an LSTM encoder of the target's history, an MLP of the target–neighbour
//! history differences pooled over a variable number of neighbours, an LSTM decoder
//! over the future steps) and the baselines of its Table II that share its encoder and
//! decoder: CS-LSTM (convolutional social pooling, Deo & Trivedi 2018, with the
//! deterministic output the task model uses) and S-LSTM (the same social grid of
//! neighbour LSTM states, pooled by a fully connected layer).

use crate::samples::{Batch, Normalisation};
use serde::{Deserialize, Serialize};
use tch::nn::{self, Module, RNN};
use tch::{Kind, Tensor};

/// How neighbour codes are pooled per scene by the task model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Pooling {
    /// Mean over the scene's neighbours (default).
    Mean,
    /// Element-wise maximum over the scene's neighbours.
    Max,
}

/// Which predictor a model is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Architecture {
    /// The GRTP task model: pooled MLP codes of target–neighbour history differences.
    #[default]
    Grtp,
    /// CS-LSTM: neighbour LSTM states on the 3-lane social grid, two convolutions and
    /// a max-pool.
    CsLstm,
    /// S-LSTM: the same social grid, pooled by one fully connected layer.
    SLstm,
}

/// What the decoder's output means.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Output {
    /// Future positions (the reference; cards written before the setting existed).
    #[default]
    Positions,
    /// Corrections added to the constant-velocity Kalman extrapolation of the target's
    /// history (the `cv-kalman` baseline, as a fixed linear map): the default, measured
    /// better on real traffic at every horizon.
    CvResidual,
}

/// Channels of CS-LSTM's 3×3 social convolution (Deo & Trivedi's `soc_conv_depth`).
const SOCIAL_CONV: i64 = 64;
/// Channels of CS-LSTM's 3×1 convolution (`conv_3x1_depth`).
const SOCIAL_CONV_3X1: i64 = 16;

/// Architecture, layer widths and shapes of a predictor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// Which predictor (cards written before S-LSTM and CS-LSTM existed are `grtp`).
    #[serde(default)]
    pub architecture: Architecture,
    /// Per-step input embedding width.
    pub input_embedding: i64,
    /// Encoder LSTM width (also the neighbour MLP width).
    pub encoder: i64,
    /// Width of the dynamics and neighbour codes.
    pub dyn_embedding: i64,
    /// Decoder LSTM width.
    pub decoder: i64,
    /// Neighbour pooling of the task model.
    pub pooling: Pooling,
    /// Input scaling, and so the loss's weighting of errors.
    #[serde(default = "Normalisation::reference")]
    pub normalisation: Normalisation,
    /// What the decoder outputs.
    #[serde(default)]
    pub output: Output,
    /// History points.
    pub history: i64,
    /// Future points.
    pub future: i64,
    /// Cells per lane row of the social grid (CS-LSTM, S-LSTM).
    #[serde(default = "default_grid_cells")]
    pub grid_cells: i64,
    /// Scene rate (Hz) of the windows.
    #[serde(default = "default_rate_hz")]
    pub rate_hz: f64,
}

fn default_rate_hz() -> f64 {
    5.0
}

fn default_grid_cells() -> i64 {
    13
}

impl ModelConfig {
    /// The task model of preset `name`: `small` (32/64/32/128, the reference's FM/FT/JT
    /// baselines and CS-LSTM's own widths) or `large` (64/256/64/256, the reference's
    /// GRTP solver), mean pooling, metric normalisation and the Kalman-residual output.
    pub fn preset(name: &str) -> anyhow::Result<ModelConfig> {
        let (input_embedding, encoder, dyn_embedding, decoder) = match name {
            "small" => (32, 64, 32, 128),
            "large" => (64, 256, 64, 256),
            other => anyhow::bail!("unknown model preset '{other}' (presets: small, large)"),
        };
        Ok(ModelConfig {
            architecture: Architecture::Grtp,
            input_embedding,
            encoder,
            dyn_embedding,
            decoder,
            pooling: Pooling::Mean,
            normalisation: Normalisation::Metric,
            output: Output::CvResidual,
            history: 16,
            future: 25,
            grid_cells: default_grid_cells(),
            rate_hz: default_rate_hz(),
        })
    }
}

/// How a predictor summarises a scene's neighbours.
#[derive(Debug)]
enum Social {
    /// The task model: an MLP of target–neighbour history differences, pooled.
    Pooled { neighbour: nn::Linear },
    /// CS-LSTM's convolutions over the social grid.
    Convolved {
        conv: Box<nn::Conv2D>,
        conv_3x1: Box<nn::Conv2D>,
    },
    /// S-LSTM's fully connected layer over the social grid.
    Connected { linear: nn::Linear },
}

/// A predictor; parameters live in the `VarStore` it was built on.
#[derive(Debug)]
pub struct TaskModel {
    /// Its configuration.
    pub config: ModelConfig,
    input: nn::Linear,
    encoder: nn::LSTM,
    dynamics: nn::Linear,
    social: Social,
    decoder: nn::LSTM,
    output: nn::Linear,
    /// `[future, history]` weights of the Kalman extrapolation under
    /// [`Output::CvResidual`] (fixed, not trained).
    cv_weights: Option<Tensor>,
}

/// Leaky ReLU with slope 0.1, as in the reference.
fn leaky(x: Tensor) -> Tensor {
    crate::numeric::leaky_relu(&x, 0.1)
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

/// Lane rows of the social grid.
const LANES: i64 = 3;

/// Width of CS-LSTM's (and S-LSTM's) social code for a grid of `cells` per lane row:
/// the 3×1 convolution's channels times the rows left after the two convolutions and
/// the (2, 1) max-pool padded by one.
fn social_width(cells: i64) -> i64 {
    SOCIAL_CONV_3X1 * ((cells - 4 + 2 - 2) / 2 + 1)
}

/// The `cv-kalman` extrapolation `[B, future, 2]` of histories `hist`
/// `[B, history, 2]` with `weights` `[future, history]` ([`crate::baseline::kalman_weights`]).
fn cv_extrapolation(hist: &Tensor, weights: &Tensor) -> Tensor {
    weights.matmul(hist)
}

impl TaskModel {
    /// Builds a freshly initialised model under `p`.
    pub fn new(p: &nn::Path, config: ModelConfig) -> TaskModel {
        let c = config;
        let cells = c.grid_cells;
        // Layers are created in this order so that a seed gives the task model the
        // initial weights it always had.
        let input = nn::linear(p / "input", 2, c.input_embedding, Default::default());
        let encoder = lstm(p / "encoder", c.input_embedding, c.encoder);
        let dynamics = nn::linear(
            p / "dynamics",
            c.encoder,
            c.dyn_embedding,
            Default::default(),
        );
        let (social, code) = match c.architecture {
            Architecture::Grtp => (
                Social::Pooled {
                    neighbour: nn::linear(
                        p / "neighbour",
                        2 * c.history,
                        c.encoder,
                        Default::default(),
                    ),
                },
                2 * c.dyn_embedding,
            ),
            Architecture::CsLstm => (
                Social::Convolved {
                    conv: Box::new(nn::conv2d(
                        p / "social_conv",
                        c.encoder,
                        SOCIAL_CONV,
                        3,
                        Default::default(),
                    )),
                    conv_3x1: Box::new(nn::conv(
                        p / "social_conv_3x1",
                        SOCIAL_CONV,
                        SOCIAL_CONV_3X1,
                        [3, 1],
                        Default::default(),
                    )),
                },
                c.dyn_embedding + social_width(cells),
            ),
            Architecture::SLstm => (
                Social::Connected {
                    linear: nn::linear(
                        p / "social",
                        cells * LANES * c.encoder,
                        social_width(cells),
                        Default::default(),
                    ),
                },
                c.dyn_embedding + social_width(cells),
            ),
        };
        TaskModel {
            config,
            input,
            encoder,
            dynamics,
            social,
            decoder: lstm(p / "decoder", code, c.decoder),
            output: nn::linear(p / "output", c.decoder, 2, Default::default()),
            cv_weights: (c.output == Output::CvResidual).then(|| {
                let w = crate::baseline::kalman_weights(
                    c.history as usize,
                    c.future as usize,
                    1.0 / c.rate_hz,
                    &crate::baseline::CvParams::default(),
                );
                Tensor::from_slice(&w)
                    .view([c.future, c.history])
                    .to_device(p.device())
            }),
        }
    }

    /// Predicts normalised futures `[B, future, 2]` of batch `b`. Inputs and output are
    /// `f32`; a model converted to bfloat16 ([`TaskModel::kind`]) computes in bfloat16.
    pub fn forward(&self, b: &Batch) -> Tensor {
        let kind = self.kind();
        let out = if kind != Kind::Float {
            let (h, n) = (b.hist.to_kind(kind), b.nbrs.to_kind(kind));
            self.network(&h, &n, &b.owner, &b.cells)
                .to_kind(Kind::Float)
        } else {
            self.network(&b.hist, &b.nbrs, &b.owner, &b.cells)
        };
        // The extrapolation that a cv-residual network corrects is added in f32 whatever
        // the model's precision: bfloat16 resolves a 5 s future position (about 8 in
        // 10 m units) only to 0.6 m, a correction (about 1) to 4 cm.
        match &self.cv_weights {
            None => out,
            Some(w) => out + cv_extrapolation(&b.hist, w),
        }
    }

    /// Element type of the parameters (`Float`, or `BFloat16` after `VarStore::bfloat16`).
    pub fn kind(&self) -> Kind {
        self.output.ws.kind()
    }

    /// Final encoder state `[B, encoder]` of the histories `hist` `[B, history, 2]`.
    fn encode(&self, hist: &Tensor) -> Tensor {
        let (_, state) = self.encoder.seq(&leaky(self.input.forward(hist)));
        state.h().squeeze_dim(0)
    }

    /// What the network outputs for the histories `hist`: the normalised futures, or
    /// with `cv-residual` output their corrections to the constant-velocity
    /// extrapolation ([`TaskModel::forward`] adds it).
    fn network(&self, hist: &Tensor, nbrs: &Tensor, owner: &Tensor, cells: &Tensor) -> Tensor {
        let c = &self.config;
        let b = hist.size()[0];
        let (kind, dev) = (hist.kind(), hist.device());
        let dynamics = leaky(self.dynamics.forward(&self.encode(hist)));
        let social = match &self.social {
            Social::Pooled { neighbour } => {
                // Target minus neighbour histories, flattened as [x0, y0, x1, y1, ...].
                let rel = (hist.index_select(0, owner) - nbrs).view([-1, 2 * c.history]);
                let codes = leaky(neighbour.forward(&rel));
                let pooled = match c.pooling {
                    Pooling::Mean => {
                        let ones = Tensor::ones([codes.size()[0], 1], (kind, dev));
                        let counts = Tensor::zeros([b, 1], (kind, dev)).index_add(0, owner, &ones);
                        Tensor::zeros([b, c.encoder], (kind, dev)).index_add(0, owner, &codes)
                            / counts.clamp_min(1.0)
                    }
                    // Maximum over the neighbours only (rows of scenes without any stay zero).
                    Pooling::Max => Tensor::zeros([b, c.encoder], (kind, dev))
                        .index_reduce(0, owner, &codes, "amax", false),
                };
                leaky(self.dynamics.forward(&pooled))
            }
            Social::Convolved { conv, conv_3x1 } => {
                let grid = self.social_grid(nbrs, owner, cells, b);
                let x = leaky(conv_3x1.forward(&leaky(conv.forward(&grid))));
                x.max_pool2d([2, 1], [2, 1], [1, 0], [1, 1], false)
                    .flatten(1, -1)
            }
            Social::Connected { linear } => {
                let grid = self.social_grid(nbrs, owner, cells, b);
                leaky(linear.forward(&grid.flatten(1, -1)))
            }
        };
        let code = Tensor::cat(&[dynamics, social], 1);
        let width = code.size()[1];
        let steps = code.unsqueeze(1).expand([b, c.future, width], false);
        let (out, _) = self.decoder.seq(&steps.contiguous());
        self.output.forward(&out)
    }

    /// The social tensor `[B, encoder, cells, lanes]`: every neighbour's encoder state in
    /// its grid cell, zeros in empty cells.
    fn social_grid(&self, nbrs: &Tensor, owner: &Tensor, cells: &Tensor, b: i64) -> Tensor {
        let (enc, width) = (self.config.encoder, self.config.grid_cells);
        let slots = width * LANES;
        let grid = Tensor::zeros([b * slots, enc], (nbrs.kind(), nbrs.device()));
        let grid = if nbrs.size()[0] == 0 {
            grid
        } else {
            grid.index_add(0, &(owner * slots + cells), &self.encode(nbrs))
        };
        grid.view([b, width, LANES, enc]).permute([0, 3, 1, 2])
    }
}
