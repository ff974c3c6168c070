//! Batched diagonal Gaussian mixtures: log-density, sampling and the Monte-Carlo KL
//! divergence between two mixtures of the same conditions (no network involved).

use tch::{Kind, Tensor};

/// `B` diagonal Gaussian mixtures of `M` components over `D` dimensions.
pub struct Gmm {
    /// Log mixture weights, `[B, M]` (each row log-sums to 0).
    pub log_weight: Tensor,
    /// Component means, `[B, M, D]`.
    pub mean: Tensor,
    /// Component standard deviations, `[B, M, D]` (positive).
    pub sigma: Tensor,
}

/// ½ ln 2π.
pub(super) const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;

impl Gmm {
    /// Number of mixtures (conditions).
    pub fn batch(&self) -> i64 {
        self.mean.size()[0]
    }

    /// Dimensions of the modelled variable.
    pub fn dims(&self) -> i64 {
        self.mean.size()[2]
    }

    /// The same mixtures in `f64` (for Monte-Carlo sums of large log-densities).
    pub fn to_f64(&self) -> Gmm {
        Gmm {
            log_weight: self.log_weight.to_kind(Kind::Double),
            mean: self.mean.to_kind(Kind::Double),
            sigma: self.sigma.to_kind(Kind::Double),
        }
    }

    /// Mean negative log-density of one point `y` `[B, D]` per mixture, computed
    /// component-wise without cancellation: the reference formula the tests hold
    /// `Mdn::nll` (the fit's loss, which makes fewer passes) to.
    #[cfg(test)]
    pub fn nll(&self, y: &Tensor) -> Tensor {
        let kind = self.mean.kind();
        let z = (y.unsqueeze(1) - &self.mean) / &self.sigma;
        let per_component = &self.log_weight
            - (self.sigma.log() + HALF_LN_2PI + z.square() * 0.5).sum_dim_intlist(
                [2i64].as_slice(),
                false,
                kind,
            );
        -per_component.logsumexp([1i64].as_slice(), false).mean(kind)
    }

    /// Log-density of `S` points per mixture, `y` `[B, S, D]` → `[B, S]`.
    ///
    /// Uses the expansion Σ(y−μ)²/σ² = Σy²/σ² − 2Σyμ/σ² + Σμ²/σ² so the work is two
    /// batched matrix products instead of a `[B, S, M, D]` broadcast; call it on `f64`
    /// mixtures (see [`Gmm::to_f64`]) when σ can be small, since the terms cancel.
    pub fn log_prob(&self, y: &Tensor) -> Tensor {
        let precision = self.sigma.square().reciprocal(); // [B, M, D]
        let kind = precision.kind();
        let d = self.dims() as f64;
        // Σ_d log σ + D/2 log 2π + ½ Σ μ²/σ², per component: [B, 1, M].
        let constant = (self
            .sigma
            .log()
            .sum_dim_intlist([2i64].as_slice(), false, kind)
            + d * HALF_LN_2PI
            + (self.mean.square() * &precision).sum_dim_intlist([2i64].as_slice(), false, kind)
                * 0.5)
            .unsqueeze(1);
        let quadratic = y.square().bmm(&precision.transpose(1, 2)) * 0.5; // [B, S, M]
        let cross = y.bmm(&(&self.mean * &precision).transpose(1, 2)); // [B, S, M]
        (self.log_weight.unsqueeze(1) - constant - quadratic + cross)
            .logsumexp([2i64].as_slice(), false)
    }

    /// Draws `samples` points from every mixture, `[B, samples, D]`, from libtorch's
    /// generator (seed it with `tch::manual_seed` for reproducible draws). The standard
    /// normal noise is drawn in `f32` whatever the mixtures' kind: libtorch draws
    /// `f64` normals one at a time, `f32` ones in vectors.
    pub fn sample(&self, samples: i64) -> Tensor {
        let (b, d) = (self.batch(), self.dims());
        let component = self
            .log_weight
            .to_kind(Kind::Float)
            .exp()
            .multinomial(samples, true); // [B, S]
        let index = component.unsqueeze(2).expand([b, samples, d], false);
        let mean = self.mean.gather(1, &index, false);
        let sigma = self.sigma.gather(1, &index, false);
        let noise = Tensor::randn(mean.size(), (Kind::Float, mean.device())).to_kind(mean.kind());
        mean + sigma * noise
    }
}

/// Monte-Carlo KL(p‖q) per condition for every `q` of `qs`, each `[B]`: draws
/// `samples` points from `p` once and averages log p − log q over them (all mixtures
/// describe the same `B` conditions; sharing the draws makes the values of one row
/// comparable). The sums are taken in `f64`.
pub fn monte_carlo_kl(p: &Gmm, qs: &[&Gmm], samples: i64) -> Vec<Tensor> {
    let p = p.to_f64();
    let y = p.sample(samples);
    let log_p = p.log_prob(&y);
    qs.iter()
        .map(|q| {
            (&log_p - q.to_f64().log_prob(&y)).mean_dim([1i64].as_slice(), false, Kind::Double)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gmm(weights: &[f64], means: &[f64], sigmas: &[f64], d: i64) -> Gmm {
        let m = weights.len() as i64;
        Gmm {
            log_weight: Tensor::from_slice(weights).log().view([1, m]),
            mean: Tensor::from_slice(means).view([1, m, d]),
            sigma: Tensor::from_slice(sigmas).view([1, m, d]),
        }
    }

    /// Closed-form KL between two diagonal Gaussians.
    fn gaussian_kl(m1: &[f64], s1: &[f64], m2: &[f64], s2: &[f64]) -> f64 {
        (0..m1.len())
            .map(|i| {
                (s2[i] / s1[i]).ln()
                    + (s1[i].powi(2) + (m1[i] - m2[i]).powi(2)) / (2.0 * s2[i].powi(2))
                    - 0.5
            })
            .sum()
    }

    #[test]
    fn log_prob_matches_the_direct_formula() {
        tch::manual_seed(3);
        let p = Gmm {
            log_weight: Tensor::from_slice(&[0.2f64, 0.5, 0.3]).log().view([1, 3]),
            mean: Tensor::randn([1, 3, 4], (Kind::Double, tch::Device::Cpu)),
            sigma: Tensor::rand([1, 3, 4], (Kind::Double, tch::Device::Cpu)) + 0.1,
        };
        let y = Tensor::randn([1, 7, 4], (Kind::Double, tch::Device::Cpu));
        let fast = Vec::<f64>::try_from(p.log_prob(&y).flatten(0, -1)).unwrap();
        for (s, fast) in fast.iter().enumerate() {
            let point = y.get(0).get(s as i64);
            let nll = p.nll(&point.unsqueeze(0)).double_value(&[]);
            assert!((fast + nll).abs() < 1e-9, "{fast} vs {}", -nll);
        }
    }

    #[test]
    fn kl_of_single_gaussians_matches_closed_form_within_its_standard_error() {
        // Over 60 seeds in a process of its own (as nextest runs it) the deviation was
        // 0.03 ± 1.02 standard errors; seed 11 gave 3.5 since the noise is drawn in
        // f32. Beside other tests the draws depend on their use of libtorch's global
        // generator, so the bound is 4 standard errors (one failure in 16 000).
        tch::manual_seed(4);
        let (m1, s1) = ([0.0, 1.0, -0.5], [1.0, 0.5, 2.0]);
        let (m2, s2) = ([0.5, 0.0, 0.0], [1.5, 0.4, 1.0]);
        let truth = gaussian_kl(&m1, &s1, &m2, &s2);
        let (p, q) = (gmm(&[1.0], &m1, &s1, 3), gmm(&[1.0], &m2, &s2, 3));
        // Many independent estimates of one condition: their spread is the error.
        let p = Gmm {
            log_weight: p.log_weight.repeat([200, 1]),
            mean: p.mean.repeat([200, 1, 1]),
            sigma: p.sigma.repeat([200, 1, 1]),
        };
        let q = Gmm {
            log_weight: q.log_weight.repeat([200, 1]),
            mean: q.mean.repeat([200, 1, 1]),
            sigma: q.sigma.repeat([200, 1, 1]),
        };
        let kl = monte_carlo_kl(&p, &[&q], 256).remove(0);
        let mean = kl.mean(Kind::Double).double_value(&[]);
        let se = kl.std(true).double_value(&[]) / 200f64.sqrt();
        assert!(
            (mean - truth).abs() < 4.0 * se,
            "MC {mean} ± {se}, closed form {truth}"
        );
        assert!(
            se < 0.05 * truth,
            "standard error {se} too large for {truth}"
        );
    }

    #[test]
    fn kl_of_mixtures_matches_numerical_integration() {
        tch::manual_seed(5);
        let p = gmm(&[0.3, 0.7], &[-1.0, 1.5], &[0.5, 0.8], 1);
        let q = gmm(&[0.6, 0.4], &[0.0, 2.0], &[1.0, 0.6], 1);
        let density = |w: &[f64], m: &[f64], s: &[f64], x: f64| -> f64 {
            (0..w.len())
                .map(|i| {
                    w[i] * (-0.5 * ((x - m[i]) / s[i]).powi(2)).exp()
                        / (s[i] * (2.0 * std::f64::consts::PI).sqrt())
                })
                .sum()
        };
        // Trapezoid rule on [−10, 10] with 1e-3 steps.
        let mut truth = 0.0;
        for i in 0..20_000 {
            let x = -10.0 + (i as f64 + 0.5) * 1e-3;
            let a = density(&[0.3, 0.7], &[-1.0, 1.5], &[0.5, 0.8], x);
            let b = density(&[0.6, 0.4], &[0.0, 2.0], &[1.0, 0.6], x);
            truth += a * (a / b).ln() * 1e-3;
        }
        let kl = monte_carlo_kl(&p, &[&q], 200_000)[0].double_value(&[0]);
        // The per-sample log-ratio has a spread below 2 here: SE < 2/√200000 ≈ 0.0045.
        assert!((kl - truth).abs() < 0.015, "MC {kl}, integral {truth}");
        let same = monte_carlo_kl(&p, &[&p], 1000)[0].double_value(&[0]);
        assert_eq!(same, 0.0);
    }
}
