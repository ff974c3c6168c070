//! Kinematic moment matching: a generator loss that pulls the joint distribution of a
//! few kinematic quantities of the generated targets toward that of the real targets
//! of the same batch.
//!
//! Real futures depart from constant velocity in ways their histories foretell: on
//! the us-dense preset a linear fit of the 5 s longitudinal departure on the history's
//! change of speed and the leader's relative speed explains 63 % of its variance,
//! while in the scenes of a velocity-conditioned generator it explained 1.5 %. The
//! discriminator can in principle see this (the predictor learns it from the same
//! view), but in practice the adversarial loss did not teach it; matching the mean
//! and covariance of these quantities states it outright.

use super::scenes::GanBatchLayout;
use tch::{Kind, Tensor};

/// Steps over which the history's start and end velocities are taken (1 s at 5 Hz).
const VELOCITY_STEPS: i64 = 5;

/// Number of quantities per target (four per axis).
pub const QUANTITIES: i64 = 8;

/// Per target, for each axis (lateral, longitudinal): the mean velocity over the
/// history, its change from the history's first to its last second, and the future's
/// departure from the constant-velocity continuation of that last second, midway and
/// at the end → `[B, 8]`, in the units of `windows` `[R, window, 2]` (per step).
///
/// Training passes windows in metres, real and generated alike. Not the predictor's
/// per-scene view: it divides by the scene's history extent, which for a lone target
/// driving straight is nearly 0 sideways, and a few such scenes then dominated the
/// batch moments by orders of magnitude.
pub fn target_kinematics(windows: &Tensor, layout: &GanBatchLayout, history: i64) -> Tensor {
    let target = windows.index_select(0, &layout.targets);
    let (window, last, k) = (target.size()[1], history - 1, VELOCITY_STEPS);
    let at = |j: i64| target.select(1, j);
    let mean_velocity = (at(last) - at(0)) / last as f64;
    let end_velocity = (at(last) - at(last - k)) / k as f64;
    let start_velocity = (at(k) - at(0)) / k as f64;
    let future = window - history;
    let departure = |n: i64| at(last + n) - at(last) - &end_velocity * n as f64;
    Tensor::cat(
        &[
            mean_velocity,
            &end_velocity - start_velocity,
            departure(future / 2),
            departure(future),
        ],
        1,
    )
}

/// How far generated `[B, Q]` quantities are from real `[B, Q]` ones in their first
/// and second moments: the squared gaps of the means (in real standard deviations),
/// of the log standard deviations and of every correlation. Each term stays of order
/// one however far off the generator starts, and keeps its gradient (the real side is
/// not differentiated). 0 when the moments agree.
pub fn moment_gap(generated: &Tensor, real: &Tensor) -> Tensor {
    let real = real.detach();
    let moments = |x: &Tensor| {
        let mean = x.mean_dim(0, true, Kind::Float);
        let centred = x - &mean;
        let sd = centred
            .square()
            .mean_dim(0, true, Kind::Float)
            .clamp_min(1e-12)
            .sqrt();
        let z = centred / &sd;
        let correlation = z.transpose(0, 1).matmul(&z) / x.size()[0] as f64;
        (mean, sd, correlation)
    };
    let (g_mean, g_sd, g_correlation) = moments(generated);
    let (r_mean, r_sd, r_correlation) = moments(&real);
    // Each correlation appears twice in the matrix and the diagonal is 1 on both sides.
    let off_diagonal = (g_correlation - r_correlation).square().sum(Kind::Float) / 2.0;
    ((g_mean - r_mean) / &r_sd).square().sum(Kind::Float)
        + (g_sd.log() - r_sd.log()).square().sum(Kind::Float)
        + off_diagonal
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    /// Two one-vehicle scenes: straight at 1 unit per step lengthways, and the same
    /// vehicle braking by `brake` per step² from its current point on.
    fn windows(brake: f64) -> Tensor {
        let t = Tensor::arange(41, (Kind::Float, Device::Cpu));
        let after = (&t - 15.0).clamp_min(0.0);
        let braking = &t - after.square() * (brake / 2.0);
        let lateral = t.zeros_like();
        Tensor::stack(
            &[
                Tensor::stack(&[lateral.shallow_clone(), t], 1),
                Tensor::stack(&[lateral, braking], 1),
            ],
            0,
        )
    }

    #[test]
    fn kinematics_see_braking_in_the_future_only() {
        let layout = GanBatchLayout::new(&[0, 1, 2], Device::Cpu);
        let q = target_kinematics(&windows(0.02), &layout, 16);
        assert_eq!(q.size(), vec![2, QUANTITIES]);
        let q = Vec::<Vec<f32>>::try_from(q).unwrap();
        // Both histories are straight at 1 unit per step.
        for row in &q {
            assert!((row[1] - 1.0).abs() < 1e-5, "{row:?}");
            for j in [0, 2, 3, 4, 6] {
                assert!(row[j].abs() < 1e-5, "quantity {j}: {row:?}");
            }
        }
        assert!(q[0][5].abs() < 1e-5 && q[0][7].abs() < 1e-5);
        // Braking: −brake/2 · 25² steps².
        let want = -0.01 * 625.0;
        assert!(
            (q[1][7] as f64 - want).abs() < 1e-3,
            "{} against {want}",
            q[1][7]
        );
        assert!((q[1][5] as f64 - want * 144.0 / 625.0).abs() < 1e-3);
    }

    #[test]
    fn the_gap_is_zero_for_equal_moments_and_grows_with_a_missing_correlation() {
        tch::manual_seed(4);
        let x = Tensor::randn([512, 1], (Kind::Float, Device::Cpu));
        let noise = Tensor::randn([512, 1], (Kind::Float, Device::Cpu));
        let correlated = Tensor::cat(&[x.shallow_clone(), &x * 0.9 + &noise * 0.1], 1);
        assert!(moment_gap(&correlated, &correlated).double_value(&[]) < 1e-10);
        // Same means and variances, no correlation.
        let independent = Tensor::cat(&[x, noise * (0.81f64 + 0.01).sqrt()], 1);
        let gap = moment_gap(&independent, &correlated).double_value(&[]);
        assert!(gap > 0.5, "{gap}");
        // The gap is differentiable in the generated side.
        let g = independent.set_requires_grad(true);
        moment_gap(&g, &correlated).backward();
        assert!(g.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0);
    }
}
