//! The regression discriminator: sees a scene as the predictor does (re-centred on the
//! target's current point, re-scaled by the history's per-axis extent) and scores the
//! target's history, its future and the pooled target–neighbour history differences.

use super::scenes::GanBatchLayout;
use serde::{Deserialize, Serialize};
use tch::nn::{self, Module};
use tch::{Kind, Tensor};

/// Discriminator widths (neighbours are max-pooled, as the reference's `sgan-nsl`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DiscriminatorConfig {
    /// History points (16); the rest of the window is the future.
    pub history: i64,
    /// Future points (25).
    pub future: i64,
}

impl Default for DiscriminatorConfig {
    fn default() -> Self {
        DiscriminatorConfig {
            history: 16,
            future: 25,
        }
    }
}

/// Smallest per-axis history extent (normalised units) used to re-scale a scene.
const MIN_EXTENT: f64 = 1e-2;

fn lrelu(x: &Tensor) -> Tensor {
    crate::numeric::leaky_relu(x, 0.1)
}

/// Per-scene maximum of `values` `[N, C]` over the rows listed in `index` `[B, K]`,
/// where the index `N` stands for padding (filled with `pad`) → `[B, C]`.
pub(crate) fn per_scene_max(values: &Tensor, index: &Tensor, pad: f64) -> Tensor {
    let c = values.size()[1];
    let padded = Tensor::cat(
        &[
            values.shallow_clone(),
            values.new_full([1, c], pad, (values.kind(), values.device())),
        ],
        0,
    );
    let (b, k) = (index.size()[0], index.size()[1]);
    padded
        .index_select(0, &index.flatten(0, -1))
        .view([b, k, c])
        .amax([1i64].as_slice(), false)
}

/// The discriminator; parameters live in the `VarStore` it was built on.
#[derive(Debug)]
pub struct Discriminator {
    hist: (nn::Linear, nn::Linear),
    fut: (nn::Linear, nn::Linear),
    nbr: nn::Linear,
    dyn_embedding: nn::Linear,
    joint: nn::Linear,
    score: nn::Linear,
    config: DiscriminatorConfig,
}

impl Discriminator {
    /// A new discriminator with parameters under `p`.
    pub fn new(p: &nn::Path, config: DiscriminatorConfig) -> Discriminator {
        let c = Default::default();
        let (h, f) = (2 * config.history, 2 * config.future);
        Discriminator {
            hist: (
                nn::linear(p / "hist1", h, 64, c),
                nn::linear(p / "hist2", 64, 256, c),
            ),
            fut: (
                nn::linear(p / "fut1", f, 64, c),
                nn::linear(p / "fut2", 64, 256, c),
            ),
            nbr: nn::linear(p / "nbr", h, 256, c),
            dyn_embedding: nn::linear(p / "dyn", 256, 64, c),
            joint: nn::linear(p / "joint", 192, 256, c),
            score: nn::linear(p / "score", 256, 1, c),
            config,
        }
    }

    /// Real/fake logits `[B]` of the scenes `windows` `[R, window, 2]` laid out by
    /// `layout` (the sigmoid of a logit is the probability that the scene is real).
    pub fn forward(&self, windows: &Tensor, layout: &GanBatchLayout) -> Tensor {
        let (hl, fl) = (self.config.history, self.config.future);
        let b = layout.targets.size()[0];
        // Re-centre on the target's current point and re-scale by the history extent.
        let rel = windows - layout.target_point(windows, hl - 1);
        let extent = rel.narrow(1, 0, hl).abs().amax([1i64].as_slice(), false); // [R, 2]
        let scale = per_scene_max(&extent, &layout.scene_rows, 0.0).clamp_min(MIN_EXTENT);
        let norm = rel / scale.index_select(0, &layout.owner).unsqueeze(1);
        let target = norm.index_select(0, &layout.targets);
        let hist = target.narrow(1, 0, hl).flatten(1, -1);
        let fut = target.narrow(1, hl, fl).flatten(1, -1);
        let dynamics = |x: &Tensor| lrelu(&self.dyn_embedding.forward(x));
        let h = dynamics(&lrelu(
            &self.hist.1.forward(&lrelu(&self.hist.0.forward(&hist))),
        ));
        let f = dynamics(&lrelu(
            &self.fut.1.forward(&lrelu(&self.fut.0.forward(&fut))),
        ));
        let pooled = if layout.neighbours.size()[0] > 0 {
            let nbr_hist = norm
                .index_select(0, &layout.neighbours)
                .narrow(1, 0, hl)
                .flatten(1, -1);
            let diff = hist.index_select(0, &layout.neighbour_owner) - nbr_hist;
            let codes = lrelu(&self.nbr.forward(&diff)); // [Nn, 256]
            let max = per_scene_max(&codes, &layout.scene_neighbours, -1e30);
            max.where_self(&layout.has_neighbours, &max.zeros_like())
        } else {
            Tensor::zeros([b, 256], (Kind::Float, windows.device()))
        };
        let pooled = dynamics(&pooled);
        let joint = lrelu(&self.joint.forward(&Tensor::cat(&[h, pooled, f], 1)));
        self.score.forward(&joint).squeeze_dim(1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn scores_ignore_offset_scale_and_neighbour_order() {
        tch::manual_seed(2);
        let vs = nn::VarStore::new(Device::Cpu);
        let d = Discriminator::new(&vs.root(), DiscriminatorConfig::default());
        // Scene 0: target + 2 neighbours; scene 1: a lone target.
        let windows = Tensor::randn([4, 41, 2], (Kind::Float, Device::Cpu));
        let layout = GanBatchLayout::new(&[0, 3, 4], Device::Cpu);
        let score = d.forward(&windows, &layout);
        assert_eq!(score.size(), vec![2]);
        // Shifted and stretched per axis: the predictor's view is unchanged.
        let moved = &windows * Tensor::from_slice(&[3f32, 0.5]) + Tensor::from_slice(&[7f32, -2.0]);
        let diff = (d.forward(&moved, &layout) - &score)
            .abs()
            .max()
            .double_value(&[]);
        assert!(diff < 1e-4, "{diff}");
        // Neighbours swapped.
        let swapped = windows.index_select(0, &Tensor::from_slice(&[0i64, 2, 1, 3]));
        let diff = (d.forward(&swapped, &layout) - &score)
            .abs()
            .max()
            .double_value(&[]);
        assert!(diff < 1e-5, "{diff}");
    }
}
