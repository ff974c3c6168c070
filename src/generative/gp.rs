//! The generator's prior: independent Gaussian-process sample paths (RBF kernel) on
//! the scene window's time grid.

use nalgebra::{DMatrix, SymmetricEigen};
use tch::{Device, Kind, Tensor};

/// A zero-mean GP with RBF kernel σ_f² exp(−(t−t')²/(2l²)) on `points` times evenly
/// spaced over `[0, span_s]`, sampled through a square root of its covariance.
#[derive(Debug)]
pub struct GaussianProcess {
    /// `[points, points]` with `root · rootᵀ = K`.
    root: Tensor,
}

impl GaussianProcess {
    /// The reference's prior: l = 1, σ_f = 1 on 41 points over 3 time units.
    pub fn new(points: usize, span_s: f64, length: f64, sigma_f: f64) -> GaussianProcess {
        let t = |i: usize| span_s * i as f64 / (points.max(2) - 1) as f64;
        let k = DMatrix::from_fn(points, points, |i, j| {
            sigma_f * sigma_f * (-(t(i) - t(j)).powi(2) / (2.0 * length * length)).exp()
        });
        // K is numerically rank deficient: an eigen-decomposition with the (tiny)
        // negative eigenvalues clamped to zero gives a stable square root.
        let eig = SymmetricEigen::new(k);
        let mut root = eig.eigenvectors.clone();
        for (c, &l) in eig.eigenvalues.iter().enumerate() {
            let s = l.max(0.0).sqrt();
            root.column_mut(c).scale_mut(s);
        }
        let flat: Vec<f32> = (0..points)
            .flat_map(|i| (0..points).map(move |j| (i, j)))
            .map(|(i, j)| root[(i, j)] as f32)
            .collect();
        GaussianProcess {
            root: Tensor::from_slice(&flat).view([points as i64, points as i64]),
        }
    }

    /// `paths` independent sample paths for each of `rows` vehicles, `[points, rows,
    /// paths]`, from libtorch's generator.
    pub fn sample(&self, rows: i64, paths: i64, device: Device) -> Tensor {
        let n = self.root.size()[0];
        let white = Tensor::randn([n, rows * paths], (Kind::Float, device));
        self.root
            .to_device(device)
            .matmul(&white)
            .view([n, rows, paths])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sample_covariance_matches_the_kernel() {
        tch::manual_seed(7);
        let gp = GaussianProcess::new(41, 3.0, 1.0, 1.0);
        let z = gp.sample(20_000, 1, Device::Cpu).squeeze_dim(2); // [41, 20000]
        let cov = z.matmul(&z.tr()) / 20_000.0;
        let get = |i: i64, j: i64| cov.double_value(&[i, j]);
        // Var 1, and corr(t, t + 0.75) = exp(−0.75²/2) ≈ 0.755.
        assert!((get(0, 0) - 1.0).abs() < 0.05, "{}", get(0, 0));
        assert!(
            (get(5, 15) - (-0.28125f64).exp()).abs() < 0.05,
            "{}",
            get(5, 15)
        );
        assert!(z.isfinite().all().int64_value(&[]) == 1);
    }
}
