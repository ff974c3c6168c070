//! The MDN's loss, and its gradient written out by hand. The mixture NLL has a
//! closed-form gradient (the responsibilities times each Gaussian's score), which makes
//! about half the passes over the `[B, M, D]` tensors that autograd's op-by-op backward
//! makes, and those passes are most of a fit's time.

use super::Mdn;
use crate::divergence::gmm::HALF_LN_2PI;
use tch::nn::Module;
use tch::{Kind, Tensor};

/// The forward pass's tensors that the gradient reuses.
struct Forward {
    h1: Tensor,
    h2: Tensor,
    log_w: Tensor,
    /// The σ head's output before the softplus, `[B, M·D]`.
    s: Tensor,
    /// `[B, M, D]`.
    sigma: Tensor,
    /// (y − μ)/σ, `[B, M, D]`.
    z: Tensor,
    /// Per-component log-density with its log weight, `[B, M]`.
    log_density: Tensor,
    /// Log-density of each point, `[B, 1]`.
    total: Tensor,
}

impl Mdn {
    /// The mean negative log-density of `y` `[B, output]` given `x` `[B, input]`: the
    /// loss the MDN is fitted to (as `Gmm::nll` of [`Mdn::forward`], in fewer passes
    /// over the mixture's `[B, M, D]` tensors).
    pub fn nll(&self, x: &Tensor, y: &Tensor) -> Tensor {
        -self.forward_terms(x, y).total.mean(Kind::Float)
    }

    fn forward_terms(&self, x: &Tensor, y: &Tensor) -> Forward {
        let (m, d) = (self.config.components, self.config.output);
        let h1 = self.hidden1.forward(x).tanh();
        let h2 = self.hidden2.forward(&h1).tanh();
        let log_w = self.weight_head.forward(&h2).log_softmax(-1, Kind::Float);
        let s = self.sigma_head.forward(&h2);
        let mut sigma = s.softplus();
        let _ = sigma.g_add_scalar_(self.config.min_sigma);
        let sigma = sigma.view([-1, m, d]);
        let mean = self.mean_head.forward(&h2).view([-1, m, d]);
        let mut z = y.unsqueeze(1) - &mean;
        let _ = z.g_div_(&sigma);
        // ℓ = log w − Σ log σ − ½ Σ z² − D ½ ln 2π.
        let dims = [2i64];
        let log_density = &log_w
            - sigma
                .log()
                .sum_dim_intlist(dims.as_slice(), false, Kind::Float)
            - z.linalg_norm(2.0, dims.as_slice(), false, Kind::Float)
                .square()
                * 0.5
            - d as f64 * HALF_LN_2PI;
        let total = log_density.logsumexp([1i64].as_slice(), true);
        Forward {
            h1,
            h2,
            log_w,
            s,
            sigma,
            z,
            log_density,
            total,
        }
    }

    /// [`Mdn::nll`] of `y` given `x`, after writing into every parameter's gradient
    /// that of the NLL plus `head_l2` times the heads' L2 norms (what `backward` of that
    /// loss gives, overwriting instead of adding).
    pub(super) fn loss_gradient(&self, x: &Tensor, y: &Tensor, head_l2: f64) -> Tensor {
        tch::no_grad(|| {
            let f = self.forward_terms(x, y);
            let (m, d) = (self.config.components, self.config.output);
            let batch = x.size()[0] as f64;
            // Responsibilities over the batch size, [B, M]: ∂NLL/∂ℓ = −r/B.
            // ∂/∂ logits = (w − r·B)/B; ∂/∂μ = −(r/B)·z/σ; ∂/∂σ = (r/B)(1 − z²)/σ, and
            // σ = softplus(s) + floor gives ∂σ/∂s = sigmoid(s).
            let r = (&f.log_density - &f.total).exp() / batch;
            let g_logits = f.log_w.exp() / batch - &r;
            let mut p = r.unsqueeze(2) / &f.sigma; // r/(Bσ)
            let minus_g_mean = &f.z * &p;
            let _ = p.g_sub_(&(&minus_g_mean * &f.z));
            let mut g_s = f.s.sigmoid();
            let _ = g_s.g_mul_(&p.view([-1, m * d]));
            let minus_g_mean = minus_g_mean.view([-1, m * d]);
            let g_h2 = g_logits.mm(&self.weight_head.ws) + g_s.mm(&self.sigma_head.ws)
                - minus_g_mean.mm(&self.mean_head.ws);
            for (head, g, sign) in [
                (&self.weight_head, &g_logits, 1.0),
                (&self.sigma_head, &g_s, 1.0),
                (&self.mean_head, &minus_g_mean, -1.0),
            ] {
                set_linear_gradient(head, g, sign, &f.h2, head_l2);
            }
            // tanh′ = 1 − tanh².
            let g_a2 = g_h2 * (f.h2.square().neg() + 1.0);
            let g_a1 = g_a2.mm(&self.hidden2.ws) * (f.h1.square().neg() + 1.0);
            set_linear_gradient(&self.hidden2, &g_a2, 1.0, &f.h1, 0.0);
            set_linear_gradient(&self.hidden1, &g_a1, 1.0, x, 0.0);
            -f.total.mean(Kind::Float)
        })
    }

    /// Gives every parameter a gradient tensor (zeros), so that
    /// [`Mdn::loss_gradient`] can write into it before any `backward`.
    pub(super) fn define_gradients(&self) {
        let layers = [
            &self.hidden1,
            &self.hidden2,
            &self.weight_head,
            &self.sigma_head,
            &self.mean_head,
        ];
        let zero = layers
            .iter()
            .flat_map(|l| [Some(&l.ws), l.bs.as_ref()])
            .flatten()
            .map(|p| p.sum(Kind::Float) * 0.0)
            .fold(
                Tensor::zeros([], (Kind::Float, self.hidden1.ws.device())),
                |a, b| a + b,
            );
        zero.backward();
    }
}

/// Writes the gradient of a linear layer `out = input·Wᵀ + b` given `sign · g` =
/// ∂/∂out, plus that of `l2` times the L2 norm of (W, b).
fn set_linear_gradient(layer: &tch::nn::Linear, g: &Tensor, sign: f64, input: &Tensor, l2: f64) {
    let bias = layer.bs.as_ref().expect("MDN layers have biases");
    let mut g_w = g.tr().mm(input) * sign;
    let mut g_b = g.sum_dim_intlist([0i64].as_slice(), false, Kind::Float) * sign;
    if l2 > 0.0 {
        let norm = (layer.ws.square().sum(Kind::Float) + bias.square().sum(Kind::Float)).sqrt();
        let scale = norm.reciprocal() * l2;
        g_w += &layer.ws * &scale;
        g_b += bias * &scale;
    }
    layer.ws.grad().copy_(&g_w);
    bias.grad().copy_(&g_b);
}

#[cfg(test)]
mod tests {
    use super::super::MdnConfig;
    use super::*;
    use tch::nn::VarStore;
    use tch::Device;

    /// The hand-written gradient equals autograd's of the same loss.
    #[test]
    fn matches_autograd() {
        tch::manual_seed(3);
        let config = MdnConfig {
            input: 7,
            output: 6,
            hidden: 16,
            components: 4,
            min_sigma: 0.03,
        };
        let vs = VarStore::new(Device::Cpu);
        let mdn = Mdn::new(&vs.root(), config);
        let x = Tensor::randn([33, 7], (Kind::Float, Device::Cpu));
        let y = Tensor::randn([33, 6], (Kind::Float, Device::Cpu)) * 0.5;
        let grads = || -> Vec<(String, Tensor)> {
            crate::optim::trainable(&vs)
                .into_iter()
                .map(|(n, v)| (n, v.grad().copy()))
                .collect()
        };
        let loss = mdn.forward(&x).nll(&y) + mdn.head_norm() * 0.1;
        loss.backward();
        let want = grads();
        let nll = mdn.loss_gradient(&x, &y, 0.1);
        let got = grads();
        let reference = mdn.forward(&x).nll(&y).double_value(&[]);
        assert!((nll.double_value(&[]) - reference).abs() < 1e-5 * reference.abs());
        let plain = mdn.nll(&x, &y).double_value(&[]);
        assert!((plain - reference).abs() < 1e-5 * reference.abs());
        assert_eq!(want.len(), 10);
        for ((name, a), (_, b)) in want.iter().zip(&got) {
            let scale = a.abs().max().double_value(&[]).max(1e-6);
            let diff = (a - b).abs().max().double_value(&[]);
            assert!(diff < 1e-4 * scale, "{name}: {diff} against {scale}");
        }
    }
}
