//! Constant-velocity baselines: plain two-point extrapolation, and the Kalman filter
//! of the CS-LSTM paper's CV row.
//!
//! The filter's state is `(x, y, vx, vy)` in the scene frame, with a constant-velocity
//! motion model driven by white (piecewise constant) acceleration noise and position
//! measurements. It starts from the first two history points, runs over the rest of
//! the history, then extrapolates the filtered state without updates.

use nalgebra::{Matrix2, Matrix2x4, Matrix4, Vector2, Vector4};
use serde::{Deserialize, Serialize};

/// Which constant-velocity extrapolation a baseline uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum CvVariant {
    /// The velocity of the last [`PLAIN_WINDOW_S`] of history, extrapolated from the
    /// last point.
    Plain,
    /// The constant-velocity Kalman filter over the whole history ([`CvParams`]).
    #[default]
    Kalman,
}

impl CvVariant {
    /// Both variants, plain first.
    pub const ALL: [CvVariant; 2] = [CvVariant::Plain, CvVariant::Kalman];
}

/// History span (s) whose end points give the plain variant's velocity.
pub const PLAIN_WINDOW_S: f64 = 0.4;

/// Noise levels of the constant-velocity filter.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub struct CvParams {
    /// Process noise: std of the white acceleration, per axis (m/s²).
    pub accel_noise: f64,
    /// Measurement noise: std of a measured position, per axis (m).
    pub position_noise: f64,
}

impl Default for CvParams {
    /// Only the ratio `accel_noise / position_noise` changes predictions (the initial
    /// covariance scales with the measurement noise). Recorded positions on the 5 Hz
    /// scene grid are smooth (NGSIM's are smoothed, CommonRoad's resampled), so the
    /// measurement noise is centimetres, `position_noise` 0.03 m, and `accel_noise`
    /// 10 m/s² lets the velocity follow the last second of history. Tuned on the
    /// validation splits of the real US-101 subset, the I-80 pairs and the CommonRoad
    /// scenes (ratios 1.5/0.4 … 10/0.01; see docs/experiments.md): ratios of 130–400 do
    /// best there, and the earlier 1.5/0.4 lagged behind plain two-point extrapolation
    /// (US-101 validation RMSE at 5 s 8.90 m against 8.07 m; now 7.84 m).
    fn default() -> CvParams {
        CvParams {
            accel_noise: 10.0,
            position_noise: 0.03,
        }
    }
}

/// The filter's fixed matrices for one time step and parameter set.
#[derive(Debug, Clone)]
pub(crate) struct CvFilter {
    /// Step length (s).
    dt: f64,
    /// Transition.
    f: Matrix4<f64>,
    /// Process noise covariance.
    q: Matrix4<f64>,
    /// Measurement matrix (position).
    h: Matrix2x4<f64>,
    /// Measurement noise covariance.
    r: Matrix2<f64>,
}

impl CvFilter {
    /// The filter for steps of `dt` seconds.
    pub(crate) fn new(dt: f64, params: &CvParams) -> CvFilter {
        let mut f = Matrix4::identity();
        f[(0, 2)] = dt;
        f[(1, 3)] = dt;
        // Discrete white-noise acceleration: G·Gᵀ·σ² with G = (dt²/2, dt) per axis.
        let qa = params.accel_noise * params.accel_noise;
        let (q_pp, q_pv, q_vv) = (qa * dt.powi(4) / 4.0, qa * dt.powi(3) / 2.0, qa * dt * dt);
        let mut q = Matrix4::zeros();
        for a in 0..2 {
            q[(a, a)] = q_pp;
            q[(a, a + 2)] = q_pv;
            q[(a + 2, a)] = q_pv;
            q[(a + 2, a + 2)] = q_vv;
        }
        let mut h = Matrix2x4::zeros();
        h[(0, 0)] = 1.0;
        h[(1, 1)] = 1.0;
        let r = Matrix2::identity() * params.position_noise * params.position_noise;
        CvFilter { dt, f, q, h, r }
    }

    /// Filters `history` (≥ 1 point; one point gives zero velocity) and appends
    /// `future` extrapolated positions to `out` as interleaved x, y.
    pub(crate) fn predict_into(&self, history: &[(f32, f32)], future: usize, out: &mut Vec<f32>) {
        let p = |i: usize| {
            let (x, y) = history[i];
            Vector2::new(f64::from(x), f64::from(y))
        };
        let state = match history.len() {
            0 => Vector4::zeros(),
            1 => {
                let p0 = p(0);
                Vector4::new(p0.x, p0.y, 0.0, 0.0)
            }
            n => {
                let (mut x, mut cov) = self.initial(p(0), p(1));
                for i in 2..n {
                    (x, cov) = self.step(x, cov, p(i));
                }
                x
            }
        };
        out.reserve(2 * future);
        for k in 1..=future {
            let t = k as f64 * self.dt;
            out.push((state[0] + state[2] * t) as f32);
            out.push((state[1] + state[3] * t) as f32);
        }
    }

    /// State and covariance after the first two points: position `p1`, velocity
    /// `(p1 − p0) / dt`, with the covariance these two noisy measurements imply.
    fn initial(&self, p0: Vector2<f64>, p1: Vector2<f64>) -> (Vector4<f64>, Matrix4<f64>) {
        let v = (p1 - p0) / self.dt;
        let r = self.r[(0, 0)];
        let mut cov = Matrix4::zeros();
        for a in 0..2 {
            cov[(a, a)] = r;
            cov[(a, a + 2)] = r / self.dt;
            cov[(a + 2, a)] = r / self.dt;
            cov[(a + 2, a + 2)] = 2.0 * r / (self.dt * self.dt);
        }
        (Vector4::new(p1.x, p1.y, v.x, v.y), cov)
    }

    /// One predict + update with measured position `z`.
    fn step(
        &self,
        x: Vector4<f64>,
        cov: Matrix4<f64>,
        z: Vector2<f64>,
    ) -> (Vector4<f64>, Matrix4<f64>) {
        let x = self.f * x;
        let cov = self.f * cov * self.f.transpose() + self.q;
        let s = self.h * cov * self.h.transpose() + self.r;
        // S is symmetric positive definite (R > 0); fall back to no update otherwise.
        let Some(s_inv) = s.try_inverse() else {
            return (x, cov);
        };
        let gain = cov * self.h.transpose() * s_inv;
        let x = x + gain * (z - self.h * x);
        let cov = (Matrix4::identity() - gain * self.h) * cov;
        // Keep the covariance symmetric against rounding.
        (x, (cov + cov.transpose()) * 0.5)
    }
}

/// Appends `future` positions, `dt` seconds apart, after the last of `history` to `out`
/// (interleaved x, y) at the velocity between the last point and the one
/// [`PLAIN_WINDOW_S`] before it (the oldest point when the history is shorter; zero
/// velocity for a single point).
pub(crate) fn plain_into(history: &[(f32, f32)], future: usize, dt: f64, out: &mut Vec<f32>) {
    let Some(&(x1, y1)) = history.last() else {
        out.extend(std::iter::repeat_n(0.0, 2 * future));
        return;
    };
    let steps = ((PLAIN_WINDOW_S / dt).round() as usize).clamp(1, history.len().max(2) - 1);
    let (vx, vy) = match history.len().checked_sub(1 + steps) {
        Some(i) => {
            let (x0, y0) = history[i];
            let span = steps as f64 * dt;
            (f64::from(x1 - x0) / span, f64::from(y1 - y0) / span)
        }
        None => (0.0, 0.0),
    };
    for k in 1..=future {
        let t = k as f64 * dt;
        out.push((f64::from(x1) + vx * t) as f32);
        out.push((f64::from(y1) + vy * t) as f32);
    }
}

/// A constant-velocity extrapolator for one step length.
#[derive(Debug, Clone)]
pub(crate) enum Extrapolator {
    /// [`CvVariant::Plain`] with steps of this length (s).
    Plain(f64),
    /// [`CvVariant::Kalman`].
    Kalman(Box<CvFilter>),
}

impl Extrapolator {
    /// `variant` for steps of `dt` seconds (`params` serve the Kalman filter).
    pub(crate) fn new(variant: CvVariant, dt: f64, params: &CvParams) -> Extrapolator {
        match variant {
            CvVariant::Plain => Extrapolator::Plain(dt),
            CvVariant::Kalman => Extrapolator::Kalman(Box::new(CvFilter::new(dt, params))),
        }
    }

    /// Appends `future` extrapolated positions after `history` to `out` (x, y).
    pub(crate) fn predict_into(&self, history: &[(f32, f32)], future: usize, out: &mut Vec<f32>) {
        match self {
            Extrapolator::Plain(dt) => plain_into(history, future, *dt, out),
            Extrapolator::Kalman(f) => f.predict_into(history, future, out),
        }
    }
}

/// The Kalman extrapolation as a linear map. The filter's gains do not depend on the
/// measurements, so its `k`-th predicted position along either axis is
/// `Σ_j w[k · history + j] · h_j` over the `history` points `h_j` along that axis;
/// returns `w` (`future × history`, row-major), found by filtering unit impulses.
pub fn kalman_weights(history: usize, future: usize, dt: f64, params: &CvParams) -> Vec<f32> {
    let filter = CvFilter::new(dt, params);
    let mut w = vec![0f32; future * history];
    let mut out = Vec::with_capacity(2 * future);
    for j in 0..history {
        let impulse: Vec<(f32, f32)> = (0..history)
            .map(|i| (if i == j { 1.0 } else { 0.0 }, 0.0))
            .collect();
        out.clear();
        filter.predict_into(&impulse, future, &mut out);
        for k in 0..future {
            w[k * history + j] = out[2 * k];
        }
    }
    w
}

/// Predicts `future` positions, `dt` seconds apart, after the last of `history`
/// (oldest first, in metres), with `variant` (`params` serve the Kalman filter).
pub fn predict(
    history: &[(f32, f32)],
    future: usize,
    dt: f64,
    variant: CvVariant,
    params: &CvParams,
) -> Vec<(f32, f32)> {
    let mut out = Vec::with_capacity(2 * future);
    Extrapolator::new(variant, dt, params).predict_into(history, future, &mut out);
    out.chunks_exact(2).map(|c| (c[0], c[1])).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    const DT: f64 = 0.2;

    /// Position at time `t` of a vehicle starting at (1, −20) with velocity
    /// (0.5, 25) m/s and acceleration (0, `acc`) m/s².
    fn motion(t: f64, acc: f64) -> (f64, f64) {
        (1.0 + 0.5 * t, -20.0 + 25.0 * t + 0.5 * acc * t * t)
    }

    /// History (as the filter takes it) and exact future positions.
    type Windows = (Vec<(f32, f32)>, Vec<(f64, f64)>);

    /// History j = 0..16 at t = j·dt, future k = 1..=25 after t = 15·dt.
    fn windows(acc: f64) -> Windows {
        let hist = (0..16)
            .map(|j| {
                let (x, y) = motion(j as f64 * DT, acc);
                (x as f32, y as f32)
            })
            .collect();
        let fut = (1..=25)
            .map(|k| motion((15 + k) as f64 * DT, acc))
            .collect();
        (hist, fut)
    }

    fn dist(p: (f32, f32), t: (f64, f64)) -> f64 {
        (f64::from(p.0) - t.0).hypot(f64::from(p.1) - t.1)
    }

    #[test]
    fn exact_constant_velocity_is_extrapolated_exactly() {
        let (hist, fut) = windows(0.0);
        let pred = predict(&hist, 25, DT, CvVariant::Kalman, &CvParams::default());
        assert_eq!(pred.len(), 25);
        for (p, t) in pred.iter().zip(&fut) {
            assert!(dist(*p, *t) < 1e-3, "{p:?} vs {t:?}");
        }
    }

    #[test]
    fn constant_acceleration_error_grows_with_horizon() {
        let (hist, fut) = windows(1.0);
        let pred = predict(&hist, 25, DT, CvVariant::Kalman, &CvParams::default());
        let err: Vec<f64> = pred.iter().zip(&fut).map(|(p, t)| dist(*p, *t)).collect();
        assert!(err.windows(2).all(|w| w[1] > w[0]), "{err:?}");
        // CV ignores the 1 m/s² acceleration: at least the ½·a·t² = 12.5 m drift of
        // the 5 s extrapolation is missed, minus what the lagging filter recovers.
        assert!(err[24] > 10.0 && err[24] < 20.0, "{}", err[24]);
    }

    #[test]
    fn filter_beats_two_point_extrapolation_on_noisy_history() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let noise = Normal::new(0.0, 0.3).unwrap();
        // A filter that knows its measurements are this noisy.
        let params = CvParams {
            accel_noise: 1.5,
            position_noise: 0.3,
        };
        let (mut kf, mut naive) = (0.0, 0.0);
        for _ in 0..200 {
            let (vx, vy) = (rng.random::<f64>() - 0.5, 10.0 + 20.0 * rng.random::<f64>());
            let at = |t: f64| (0.5 * vx * t, vy * t);
            let hist: Vec<(f32, f32)> = (0..16)
                .map(|j| {
                    let (x, y) = at(j as f64 * DT);
                    (
                        (x + noise.sample(&mut rng)) as f32,
                        (y + noise.sample(&mut rng)) as f32,
                    )
                })
                .collect();
            let truth = at(40.0 * DT);
            kf += dist(
                predict(&hist, 25, DT, CvVariant::Kalman, &params)[24],
                truth,
            );
            let (a, b) = (hist[14], hist[15]);
            let extrapolated = (b.0 + 25.0 * (b.0 - a.0), b.1 + 25.0 * (b.1 - a.1));
            naive += dist(extrapolated, truth);
        }
        // Two-point velocity has σ ≈ 0.3·√2 / 0.2 ≈ 2.1 m/s per axis: ≈ 13 m at 5 s.
        assert!(
            kf < 0.5 * naive,
            "filter {kf} vs naive {naive} (sums of 200)"
        );
    }

    #[test]
    fn plain_extrapolates_the_last_two_fifths_of_a_second() {
        // At 5 Hz the velocity spans the last 2 steps: (16 − 13) m / 0.4 s = 7.5 m/s
        // along y and (1.0 − 0.2) m / 0.4 s = 2 m/s along x, from the last point.
        let hist = [
            (9.0, -50.0),
            (0.0, 10.0),
            (0.2, 13.0),
            (0.5, 14.5),
            (1.0, 16.0),
        ];
        let pred = predict(&hist, 3, DT, CvVariant::Plain, &CvParams::default());
        let want = [(1.4, 17.5), (1.8, 19.0), (2.2, 20.5)];
        for (p, w) in pred.iter().zip(want) {
            assert!(
                (p.0 - w.0).abs() < 1e-5 && (p.1 - w.1).abs() < 1e-5,
                "{p:?} vs {w:?}"
            );
        }
        // At 10 Hz, four steps; with two points only, their difference.
        let pred = predict(&hist, 1, 0.1, CvVariant::Plain, &CvParams::default());
        assert!(
            (pred[0].1 - (16.0 + 66.0 / 0.4 * 0.1)).abs() < 1e-4,
            "{pred:?}"
        );
        let pred = predict(&hist[3..], 1, 0.1, CvVariant::Plain, &CvParams::default());
        assert!((pred[0].1 - 17.5).abs() < 1e-5, "{pred:?}");
    }

    #[test]
    fn kalman_weights_reproduce_the_filter() {
        let (hist, _) = windows(0.7);
        let p = CvParams::default();
        let pred = predict(&hist, 25, DT, CvVariant::Kalman, &p);
        let w = kalman_weights(16, 25, DT, &p);
        for (k, q) in pred.iter().enumerate() {
            let lin = |axis: fn(&(f32, f32)) -> f32| -> f32 {
                (0..16).map(|j| w[k * 16 + j] * axis(&hist[j])).sum()
            };
            let (x, y) = (lin(|p| p.0), lin(|p| p.1));
            assert!(
                (x - q.0).abs() < 1e-3 && (y - q.1).abs() < 2e-3,
                "{k}: {x} {y} vs {q:?}"
            );
        }
    }

    #[test]
    fn short_histories_do_not_panic() {
        let p = CvParams::default();
        for v in CvVariant::ALL {
            assert_eq!(predict(&[], 3, DT, v, &p), vec![(0.0, 0.0); 3]);
            assert_eq!(predict(&[(1.0, 2.0)], 2, DT, v, &p), vec![(1.0, 2.0); 2]);
            let two = predict(&[(0.0, 0.0), (0.0, 1.0)], 2, DT, v, &p);
            assert!((two[1].1 - 3.0).abs() < 1e-5, "{v:?}: {two:?}");
        }
    }

    #[test]
    fn only_the_noise_ratio_matters() {
        let (hist, _) = windows(0.7);
        let a = predict(&hist, 25, DT, CvVariant::Kalman, &CvParams::default());
        let d = CvParams::default();
        let twice = CvParams {
            accel_noise: 2.0 * d.accel_noise,
            position_noise: 2.0 * d.position_noise,
        };
        let b = predict(&hist, 25, DT, CvVariant::Kalman, &twice);
        assert!(a
            .iter()
            .zip(&b)
            .all(|(p, q)| dist(*p, (f64::from(q.0), f64::from(q.1))) < 1e-3));
        let smoother = CvParams {
            accel_noise: 0.3,
            ..CvParams::default()
        };
        assert!(
            dist(
                predict(&hist, 25, DT, CvVariant::Kalman, &smoother)[24],
                (f64::from(a[24].0), f64::from(a[24].1))
            ) > 0.1
        );
    }
}
