//! The regression discriminator: sees a scene as the predictor does (re-centred on the
//! target's current point, re-scaled by the history's per-axis extent) and scores the
//! target's history, its future and the pooled target–neighbour history differences.

use super::scenes::GanBatchLayout;
use crate::predictor::model::Pooling;
use serde::{Deserialize, Serialize};
use tch::nn::{self, Module};
use tch::{Kind, Tensor};

/// Discriminator widths and pooling.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DiscriminatorConfig {
    /// History points (16); the rest of the window is the future.
    pub history: i64,
    /// Future points (25).
    pub future: i64,
    /// Neighbour pooling (the reference has both; max in `sgan-nsl`).
    pub pooling: Pooling,
    /// The target's future is also encoded relative to the constant-velocity
    /// continuation of its history: what a predictor must learn beyond constant
    /// velocity (braking, the end of a lane change) is then an input of its own
    /// (false: history and future alone, the reference).
    #[serde(default)]
    pub residual: bool,
}

impl Default for DiscriminatorConfig {
    fn default() -> Self {
        DiscriminatorConfig {
            history: 16,
            future: 25,
            pooling: Pooling::Max,
            residual: false,
        }
    }
}

/// Smallest per-axis history extent (normalised units) used to re-scale a scene.
const MIN_EXTENT: f64 = 1e-2;

fn lrelu(x: &Tensor) -> Tensor {
    x.maximum(&(x * 0.1))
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

/// How far each point of the futures of `windows` `[B, window, 2]` (after `history`
/// points) lies from the constant-velocity continuation of the last history step →
/// `[B, window − history, 2]`.
fn departure_from_constant_velocity(windows: &Tensor, history: i64) -> Tensor {
    let future = windows.size()[1] - history;
    let last = windows.select(1, history - 1).unsqueeze(1);
    let velocity = &last - windows.select(1, history - 2).unsqueeze(1);
    let ahead =
        Tensor::arange_start(1, future + 1, (Kind::Float, windows.device())).view([1, future, 1]);
    windows.narrow(1, history, future) - last - velocity * ahead
}

/// The discriminator; parameters live in the `VarStore` it was built on.
#[derive(Debug)]
pub struct Discriminator {
    hist: (nn::Linear, nn::Linear),
    fut: (nn::Linear, nn::Linear),
    nbr: nn::Linear,
    dyn_embedding: nn::Linear,
    /// Encoder of the future's departure from constant velocity, if enabled.
    residual: Option<(nn::Linear, nn::Linear)>,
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
            residual: config.residual.then(|| {
                (
                    nn::linear(p / "res1", f, 64, c),
                    nn::linear(p / "res2", 64, 256, c),
                )
            }),
            joint: nn::linear(p / "joint", if config.residual { 256 } else { 192 }, 256, c),
            score: nn::linear(p / "score", 256, 1, c),
            config,
        }
    }

    /// Real/fake logits `[B]` of the scenes `windows` `[R, window, 2]` laid out by
    /// `layout` (the sigmoid of a logit is the probability that the scene is real).
    pub fn forward(&self, windows: &Tensor, layout: &GanBatchLayout) -> Tensor {
        self.scores_and_features(windows, layout).0
    }

    /// The logits `[B]` and the 256-wide joint features `[B, 256]` they are scored
    /// from (for feature matching).
    pub fn scores_and_features(
        &self,
        windows: &Tensor,
        layout: &GanBatchLayout,
    ) -> (Tensor, Tensor) {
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
            let owner = &layout.neighbour_owner;
            let device = windows.device();
            match self.config.pooling {
                Pooling::Max => {
                    let max = per_scene_max(&codes, &layout.scene_neighbours, -1e30);
                    max.where_self(&layout.has_neighbours, &max.zeros_like())
                }
                Pooling::Mean => {
                    let sum =
                        Tensor::zeros([b, 256], (Kind::Float, device)).index_add(0, owner, &codes);
                    let count = Tensor::zeros([b], (Kind::Float, device))
                        .index_add(0, owner, &owner.ones_like().to_kind(Kind::Float))
                        .clamp_min(1.0);
                    sum / count.unsqueeze(1)
                }
            }
        } else {
            Tensor::zeros([b, 256], (Kind::Float, windows.device()))
        };
        let pooled = dynamics(&pooled);
        let mut parts = vec![h, pooled, f];
        if let Some((first, second)) = &self.residual {
            let departure = departure_from_constant_velocity(&target, hl).flatten(1, -1);
            parts.push(dynamics(&lrelu(
                &second.forward(&lrelu(&first.forward(&departure))),
            )));
        }
        let joint = lrelu(&self.joint.forward(&Tensor::cat(&parts, 1)));
        (self.score.forward(&joint).squeeze_dim(1), joint)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn scores_ignore_offset_scale_and_neighbour_order() {
        tch::manual_seed(2);
        for (pooling, residual) in [
            (Pooling::Max, false),
            (Pooling::Mean, false),
            (Pooling::Max, true),
        ] {
            let vs = nn::VarStore::new(Device::Cpu);
            let d = Discriminator::new(
                &vs.root(),
                DiscriminatorConfig {
                    pooling,
                    residual,
                    ..DiscriminatorConfig::default()
                },
            );
            // Scene 0: target + 2 neighbours; scene 1: a lone target.
            let windows = Tensor::randn([4, 41, 2], (Kind::Float, Device::Cpu));
            let layout = GanBatchLayout::new(&[0, 3, 4], Device::Cpu);
            let score = d.forward(&windows, &layout);
            assert_eq!(score.size(), vec![2]);
            // Shifted and stretched per axis: the predictor's view is unchanged.
            let moved =
                &windows * Tensor::from_slice(&[3f32, 0.5]) + Tensor::from_slice(&[7f32, -2.0]);
            let diff = (d.forward(&moved, &layout) - &score)
                .abs()
                .max()
                .double_value(&[]);
            assert!(diff < 1e-4, "{pooling:?}: {diff}");
            // Neighbours swapped.
            let swapped = windows.index_select(0, &Tensor::from_slice(&[0i64, 2, 1, 3]));
            let diff = (d.forward(&swapped, &layout) - &score)
                .abs()
                .max()
                .double_value(&[]);
            assert!(diff < 1e-5, "{pooling:?}: {diff}");
        }
    }

    #[test]
    fn departure_is_zero_at_constant_velocity_and_the_offset_of_a_lane_change() {
        // 16 + 25 points at 1.5 units per step lengthways; the second target moves
        // sideways by 0.1 per step from the fifth future point on.
        let t = Tensor::arange(41, (Kind::Float, Device::Cpu)) * 1.5;
        let straight = Tensor::stack(&[t.shallow_clone(), t.zeros_like()], 1);
        let side = (Tensor::arange(41, (Kind::Float, Device::Cpu)) - 19.0).clamp_min(0.0) * 0.1;
        let turning = Tensor::stack(&[t, side], 1);
        let d = departure_from_constant_velocity(&Tensor::stack(&[straight, turning], 0), 16);
        assert_eq!(d.size(), vec![2, 25, 2]);
        assert!(d.get(0).abs().max().double_value(&[]) < 1e-4);
        assert!(d.get(1).select(1, 0).abs().max().double_value(&[]) < 1e-4);
        let lateral = Vec::<f32>::try_from(d.get(1).select(1, 1)).unwrap();
        for (k, v) in lateral.iter().enumerate() {
            let want = ((16 + k) as f32 - 19.0).max(0.0) * 0.1;
            assert!((v - want).abs() < 1e-4, "step {k}: {v} against {want}");
        }
    }
}
