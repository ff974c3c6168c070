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
        v.sort_by(f64::total_cmp);
        let q = |f: f64| v[((v.len() - 1) as f64 * f).round() as usize];
        SceneStats {
            mean: v.iter().sum::<f64>() / v.len() as f64,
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
    /// Share of scenes whose target changes lane within its 8 s window.
    pub lane_change_share: f64,
}

impl Summary {
    /// Computes the summary of `s`.
    pub fn of(s: &SceneSet, p: &SceneParams) -> Summary {
        let w = p.window();
        let dt = 1.0 / p.rate_hz;
        let now = p.history - 1;
        let mut hist = BTreeMap::new();
        let (mut speeds, mut accels) = (Vec::new(), Vec::new());
        for i in 0..s.len() {
            let (a, b) = (s.offsets[i] as usize, s.offsets[i + 1] as usize);
            *hist.entry(b - a).or_insert(0u64) += 1;
            let pt = |j: usize| {
                let k = (a * w + j) * 2;
                (s.windows[k] as f64, s.windows[k + 1] as f64)
            };
            let dist = |j: usize, k: usize| {
                let (p, q) = (pt(j), pt(k));
                (q.0 - p.0).hypot(q.1 - p.1)
            };
            speeds.push(dist(now - 1, now + 1) / (2.0 * dt));
            accels.push((dist(now, now + 1) - dist(now - 1, now)) / (dt * dt));
        }
        let n = s.len() as f64;
        Summary {
            scenes: s.len() as u64,
            vehicle_rows: s.grid.len() as u64,
            mean_neighbours: if s.is_empty() {
                0.0
            } else {
                (s.grid.len() as f64 - n) / n
            },
            vehicles_histogram: hist,
            speed_mps: SceneStats::of(speeds),
            acceleration_mps2: SceneStats::of(accels),
            lane_change_share: if s.is_empty() {
                0.0
            } else {
                s.lane_changes.iter().filter(|&&c| c > 0).count() as f64 / n
            },
        }
    }
}
