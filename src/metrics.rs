//! Trajectory error accumulation, shared by the learned model and the baselines.
//!
//! Errors follow the CS-LSTM convention: the RMSE at a future step is
//! `sqrt(Σ_scenes ‖pred − truth‖² / scenes)`, i.e. the root of the mean squared
//! Euclidean displacement, reported at the 1–5 s horizons. ADE is the Euclidean error
//! averaged over the future steps of a scene, then over scenes; FDE is the Euclidean
//! error at the last future step, averaged over scenes.

use anyhow::{ensure, Result};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

/// Horizons (s) reported in [`ErrorReport::rmse_m`], where they fit the future.
const HORIZONS_S: [f64; 5] = [1.0, 2.0, 3.0, 4.0, 5.0];

/// Running sums of prediction errors over scenes, per future step.
///
/// Sums are `f64`; merging accumulators in a fixed order gives reproducible results.
#[derive(Debug, Clone, PartialEq)]
pub struct HorizonErrors {
    /// Σ squared Euclidean error per future step (m²).
    sq_sum: Vec<f64>,
    /// Σ over scenes of the per-scene mean Euclidean error (m).
    ade_sum: f64,
    /// Σ over scenes of the Euclidean error at the last step (m).
    fde_sum: f64,
    /// Σ of the signed error (prediction − truth) at the last step, per axis (m).
    final_sum: [f64; 2],
    /// Σ of its square, per axis (m²).
    final_sq_sum: [f64; 2],
    /// Scenes added (every scene contributes one error to every step).
    scenes: u64,
}

impl HorizonErrors {
    /// An empty accumulator for predictions of `steps` future points.
    pub fn new(steps: usize) -> HorizonErrors {
        HorizonErrors {
            sq_sum: vec![0.0; steps],
            ade_sum: 0.0,
            fde_sum: 0.0,
            final_sum: [0.0; 2],
            final_sq_sum: [0.0; 2],
            scenes: 0,
        }
    }

    /// Future steps per prediction.
    pub fn steps(&self) -> usize {
        self.sq_sum.len()
    }

    /// Scenes accumulated so far.
    pub fn scenes(&self) -> u64 {
        self.scenes
    }

    /// Adds one scene: `predicted` and `truth` are `steps × 2` interleaved positions
    /// (x0, y0, x1, y1, …) in metres. Errors (and adds nothing) on a length mismatch.
    pub fn add(&mut self, predicted: &[f32], truth: &[f32]) -> Result<()> {
        let n = 2 * self.steps();
        ensure!(
            predicted.len() == n && truth.len() == n,
            "prediction has {} values and truth {}, expected {n} ({} steps × 2)",
            predicted.len(),
            truth.len(),
            self.steps()
        );
        if n == 0 {
            self.scenes += 1;
            return Ok(());
        }
        let mut dist_sum = 0.0;
        let mut last = 0.0;
        let mut last_axes = [0.0; 2];
        for ((sq, p), t) in self
            .sq_sum
            .iter_mut()
            .zip(predicted.chunks_exact(2))
            .zip(truth.chunks_exact(2))
        {
            let (dx, dy) = (f64::from(p[0] - t[0]), f64::from(p[1] - t[1]));
            let d2 = dx * dx + dy * dy;
            *sq += d2;
            last = d2.sqrt();
            last_axes = [dx, dy];
            dist_sum += last;
        }
        self.ade_sum += dist_sum / self.steps() as f64;
        self.fde_sum += last;
        for (a, d) in last_axes.into_iter().enumerate() {
            self.final_sum[a] += d;
            self.final_sq_sum[a] += d * d;
        }
        self.scenes += 1;
        Ok(())
    }

    /// Adds the sums of `other`, which must have the same number of steps.
    pub fn merge(&mut self, other: &HorizonErrors) -> Result<()> {
        ensure!(
            other.steps() == self.steps(),
            "cannot merge errors over {} steps into errors over {} steps",
            other.steps(),
            self.steps()
        );
        self.sq_sum
            .iter_mut()
            .zip(&other.sq_sum)
            .for_each(|(a, b)| *a += b);
        self.ade_sum += other.ade_sum;
        self.fde_sum += other.fde_sum;
        for a in 0..2 {
            self.final_sum[a] += other.final_sum[a];
            self.final_sq_sum[a] += other.final_sq_sum[a];
        }
        self.scenes += other.scenes;
        Ok(())
    }

    /// The error report, for future steps spaced `1 / rate_hz` seconds apart (step
    /// `k` lies `(k + 1) / rate_hz` s ahead). Horizon `h` s maps to step
    /// `round(h · rate_hz) − 1`; horizons beyond the last step are left out. With no
    /// scene every error is 0 (check [`ErrorReport::scenes`]).
    pub fn report(&self, rate_hz: f64) -> ErrorReport {
        let n = self.scenes.max(1) as f64;
        let rmse_per_step_m: Vec<f64> = self.sq_sum.iter().map(|s| (s / n).sqrt()).collect();
        let (mut horizons_s, mut rmse_m) = (Vec::new(), Vec::new());
        for h in HORIZONS_S {
            let step = (h * rate_hz).round();
            if step >= 1.0 && step <= self.steps() as f64 {
                horizons_s.push(h);
                rmse_m.push(rmse_per_step_m[step as usize - 1]);
            }
        }
        ErrorReport {
            scenes: self.scenes,
            rmse_per_step_m,
            horizons_s,
            rmse_m,
            ade_m: self.ade_sum / n,
            fde_m: self.fde_sum / n,
            final_per_axis: AxisErrors {
                rmse_m: self.final_sq_sum.map(|s| (s / n).sqrt()),
                mean_m: self.final_sum.map(|s| s / n),
            },
        }
    }
}

/// Prediction errors of one evaluation, in metres.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ErrorReport {
    /// Scenes evaluated.
    pub scenes: u64,
    /// RMSE at every future step.
    pub rmse_per_step_m: Vec<f64>,
    /// Reported horizons (s): 1–5 s where they fit the future.
    pub horizons_s: Vec<f64>,
    /// RMSE at each of `horizons_s`.
    pub rmse_m: Vec<f64>,
    /// Average displacement error.
    pub ade_m: f64,
    /// Final displacement error.
    pub fde_m: f64,
    /// Errors at the last future step along each axis of the scene frame.
    #[serde(default)]
    pub final_per_axis: AxisErrors,
}

/// Errors along the axes of the scene frame, `[lateral, longitudinal]` (m).
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct AxisErrors {
    /// Root mean square error per axis.
    pub rmse_m: [f64; 2],
    /// Mean signed error (prediction − truth) per axis: a bias, such as predicting
    /// too short a distance travelled (longitudinal < 0).
    pub mean_m: [f64; 2],
}

impl ErrorReport {
    /// RMSE at the last reported horizon (5 s where the future reaches it; NaN when
    /// none is reported).
    pub fn last_rmse_m(&self) -> f64 {
        self.rmse_m.last().copied().unwrap_or(f64::NAN)
    }

    /// A Markdown table of RMSE per horizon, followed by a line with ADE and FDE and
    /// one with the last step's errors per axis.
    pub fn markdown_table(&self) -> String {
        let mut s = String::from("| horizon (s) | RMSE (m) |\n|---:|---:|\n");
        for (h, r) in self.horizons_s.iter().zip(&self.rmse_m) {
            // Writing to a String cannot fail.
            let _ = writeln!(s, "| {h} | {r:.3} |");
        }
        let _ = writeln!(
            s,
            "\nADE {:.3} m, FDE {:.3} m over {} scenes",
            self.ade_m, self.fde_m, self.scenes
        );
        let f = &self.final_per_axis;
        let _ = writeln!(
            s,
            "last step: RMSE {:.3} m lateral, {:.3} m longitudinal; mean error {:+.3} m lateral, {:+.3} m longitudinal",
            f.rmse_m[0], f.rmse_m[1], f.mean_m[0], f.mean_m[1]
        );
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `steps` points of the line (k, 2k), shifted by (dx, dy).
    fn line(steps: usize, dx: f32, dy: f32) -> Vec<f32> {
        (0..steps)
            .flat_map(|k| [k as f32 + dx, 2.0 * k as f32 + dy])
            .collect()
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn constant_offset_gives_that_error_everywhere() {
        let mut e = HorizonErrors::new(25);
        e.add(&line(25, 3.0, 4.0), &line(25, 0.0, 0.0)).unwrap();
        e.add(&line(25, -4.0, 3.0), &line(25, 0.0, 0.0)).unwrap();
        let r = e.report(5.0);
        assert_eq!(r.scenes, 2);
        assert_eq!(r.rmse_per_step_m.len(), 25);
        assert!(r.rmse_per_step_m.iter().all(|&v| close(v, 5.0)));
        assert_eq!(r.horizons_s, vec![1.0, 2.0, 3.0, 4.0, 5.0]);
        assert!(r.rmse_m.iter().all(|&v| close(v, 5.0)));
        assert!(close(r.ade_m, 5.0) && close(r.fde_m, 5.0));
    }

    #[test]
    fn final_errors_per_axis_give_rmse_and_bias() {
        // Last-step errors (lateral, longitudinal): (1, −3), (−1, −5), and one scene
        // whose error at the last step is 0 (but not before).
        let truth = [0.0; 4];
        let mut e = HorizonErrors::new(2);
        e.add(&[9.0, 9.0, 1.0, -3.0], &truth).unwrap();
        let mut other = HorizonErrors::new(2);
        other.add(&[0.0, 0.0, -1.0, -5.0], &truth).unwrap();
        other.add(&[4.0, 4.0, 0.0, 0.0], &truth).unwrap();
        e.merge(&other).unwrap();
        let f = e.report(5.0).final_per_axis;
        assert!(
            close(f.mean_m[0], 0.0) && close(f.mean_m[1], -8.0 / 3.0),
            "{f:?}"
        );
        assert!(close(f.rmse_m[0], (2.0f64 / 3.0).sqrt()), "{f:?}");
        assert!(close(f.rmse_m[1], (34.0f64 / 3.0).sqrt()), "{f:?}");
    }

    #[test]
    fn hand_computed_rmse_ade_fde() {
        // Two steps. Scene A: errors 0 then 2 (x). Scene B: errors 1 (y) then 0.
        let truth = [0.0, 0.0, 0.0, 0.0];
        let mut e = HorizonErrors::new(2);
        e.add(&[0.0, 0.0, 2.0, 0.0], &truth).unwrap();
        e.add(&[0.0, 1.0, 0.0, 0.0], &truth).unwrap();
        let r = e.report(1.0);
        assert!(close(r.rmse_per_step_m[0], (1.0f64 / 2.0).sqrt()));
        assert!(close(r.rmse_per_step_m[1], (4.0f64 / 2.0).sqrt()));
        // ADE: scene A mean 1, scene B mean 0.5 → 0.75. FDE: (2 + 0) / 2 = 1.
        assert!(close(r.ade_m, 0.75));
        assert!(close(r.fde_m, 1.0));
        // 1 Hz: 1 s is step 0, 2 s step 1, 3–5 s do not fit.
        assert_eq!(r.horizons_s, vec![1.0, 2.0]);
        assert_eq!(r.rmse_m, r.rmse_per_step_m);
    }

    #[test]
    fn horizons_pick_the_right_steps() {
        // Error at step k (0-based) is k + 1 metres.
        let steps = 25;
        let pred: Vec<f32> = (0..steps).flat_map(|k| [k as f32 + 1.0, 0.0]).collect();
        let mut e = HorizonErrors::new(steps);
        e.add(&pred, &vec![0.0; 2 * steps]).unwrap();
        let r = e.report(5.0);
        assert_eq!(r.rmse_m, vec![5.0, 10.0, 15.0, 20.0, 25.0]);
        // At 10 Hz only 1 and 2 s fit in 25 steps: steps 10 and 20.
        let r = e.report(10.0);
        assert_eq!(r.horizons_s, vec![1.0, 2.0]);
        assert_eq!(r.rmse_m, vec![10.0, 20.0]);
        assert!(close(r.fde_m, 25.0) && close(r.ade_m, 13.0));
    }

    #[test]
    fn merge_equals_single_accumulation() {
        let truth = line(5, 0.0, 0.0);
        let preds: Vec<Vec<f32>> = (0..6)
            .map(|i| line(5, 0.3 * i as f32, -0.7 * i as f32 + 1.0))
            .collect();
        let mut all = HorizonErrors::new(5);
        let (mut a, mut b) = (HorizonErrors::new(5), HorizonErrors::new(5));
        for (i, p) in preds.iter().enumerate() {
            all.add(p, &truth).unwrap();
            if i < 2 { &mut a } else { &mut b }.add(p, &truth).unwrap();
        }
        a.merge(&b).unwrap();
        assert_eq!(a.scenes(), 6);
        let (ra, rall) = (a.report(5.0), all.report(5.0));
        assert_eq!(ra.scenes, rall.scenes);
        for (x, y) in ra.rmse_per_step_m.iter().zip(&rall.rmse_per_step_m) {
            assert!(close(*x, *y));
        }
        assert!(close(ra.ade_m, rall.ade_m) && close(ra.fde_m, rall.fde_m));
        assert!(a.merge(&HorizonErrors::new(4)).is_err());
    }

    #[test]
    fn length_mismatch_is_an_error_and_adds_nothing() {
        let mut e = HorizonErrors::new(3);
        assert!(e.add(&[0.0; 6], &[0.0; 4]).is_err());
        assert!(e.add(&[0.0; 5], &[0.0; 5]).is_err());
        assert_eq!(e.scenes(), 0);
        assert_eq!(e.report(5.0).rmse_per_step_m, vec![0.0; 3]);
    }

    #[test]
    fn report_round_trips_through_json_and_prints_a_table() {
        let mut e = HorizonErrors::new(25);
        e.add(&line(25, 3.0, 4.0), &line(25, 0.0, 0.0)).unwrap();
        let r = e.report(5.0);
        let json = serde_json::to_value(&r).unwrap();
        assert_eq!(json["horizons_s"][4], 5.0);
        assert_eq!(json["rmse_m"].as_array().unwrap().len(), 5);
        let back: ErrorReport = serde_json::from_value(json).unwrap();
        assert_eq!(back, r);
        let t = r.markdown_table();
        assert!(t.contains("| 3 | 5.000 |"), "{t}");
        assert!(t.contains("ADE 5.000 m, FDE 5.000 m over 1 scenes"), "{t}");
        assert!(
            t.contains("RMSE 3.000 m lateral, 4.000 m longitudinal; mean error +3.000 m lateral, +4.000 m longitudinal"),
            "{t}"
        );
    }
}
