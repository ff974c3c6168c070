//! Summary statistics of a scene set: what `grtp inspect` prints.

use crate::scenes::{SceneParams, SceneSet};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Distribution of one quantity.
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct SceneStats {
    /// Mean.
    pub mean: f64,
    /// 5th percentile.
    pub p5: f64,
    /// Median.
    pub p50: f64,
    /// 95th percentile.
    pub p95: f64,
}

impl SceneStats {
    fn of(mut v: Vec<f64>) -> SceneStats {
        if v.is_empty() {
            return SceneStats::default();
        }
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        let mut q = |f: f64| crate::numeric::quantile(&mut v, f).unwrap_or(0.0);
        SceneStats {
            mean,
            p5: q(0.05),
            p50: q(0.5),
            p95: q(0.95),
        }
    }
}

/// Scene-level summary stored in the manifest and printed by `grtp inspect`.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct Summary {
    /// Scenes.
    pub scenes: u64,
    /// Vehicle rows (targets + neighbours).
    pub vehicle_rows: u64,
    /// Mean neighbours per scene.
    pub mean_neighbours: f64,
    /// Number of scenes per vehicle count (target included).
    pub vehicles_histogram: BTreeMap<usize, u64>,
    /// Target speed at the current step (m/s).
    pub speed_mps: SceneStats,
    /// Target longitudinal-speed change rate at the current step (m/s²).
    pub acceleration_mps2: SceneStats,
    /// Share of scenes whose target changes lane within its 8 s window: lane-id changes
    /// where lanes are recorded; otherwise a sideways displacement of more than half a
    /// lane width (in a map frame across the target's mean heading, turns excluded).
    pub lane_change_share: f64,
}

impl Summary {
    /// Computes the summary of `s`.
    pub fn of(s: &SceneSet, p: &SceneParams) -> Summary {
        let dt = 1.0 / p.rate_hz;
        let now = p.history - 1;
        let mut counts: Vec<u64> = Vec::new();
        let (mut speeds, mut accels) = (Vec::new(), Vec::new());
        for i in 0..s.len() {
            let rows = s.rows(i);
            if counts.len() <= rows.len() {
                counts.resize(rows.len() + 1, 0);
            }
            counts[rows.len()] += 1;
            let [a, b, c] =
                [now - 1, now, now + 1].map(|j| s.position(i, rows.start, j, p.history));
            let dist = |a: (f32, f32), b: (f32, f32)| {
                let (dx, dy) = ((b.0 - a.0) as f64, (b.1 - a.1) as f64);
                (dx * dx + dy * dy).sqrt()
            };
            speeds.push(dist(a, c) / (2.0 * dt));
            accels.push((dist(b, c) - dist(a, b)) / (dt * dt));
        }
        let (speed_mps, acceleration_mps2) = std::thread::scope(|sc| {
            let h = sc.spawn(|| SceneStats::of(accels));
            (SceneStats::of(speeds), h.join().expect("statistics thread"))
        });
        let n = s.len() as f64;
        Summary {
            scenes: s.len() as u64,
            vehicle_rows: s.row_track.len() as u64,
            mean_neighbours: if s.is_empty() {
                0.0
            } else {
                (s.row_track.len() as f64 - n) / n
            },
            vehicles_histogram: counts
                .into_iter()
                .enumerate()
                .filter(|&(_, c)| c > 0)
                .collect(),
            speed_mps,
            acceleration_mps2,
            lane_change_share: if s.is_empty() {
                0.0
            } else {
                s.lane_changes.iter().filter(|&&c| c > 0).count() as f64 / n
            },
        }
    }
}
