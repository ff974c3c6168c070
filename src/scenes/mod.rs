//! Scene extraction: cuts recordings into prediction scenes on a 5 Hz grid, following
//! the CS-LSTM / GRTP convention: 16 history points (3 s, current included), 25 future
//! points (5 s), neighbours from a 3-lane × 13-cell grid (15 ft cells, ±90 ft) around the
//! target, a per-vehicle position condition, and the full 41-point window of every
//! vehicle for the generator.

mod extract;
mod resample;
mod split;

pub use extract::{extract, SceneSet};
pub use resample::{resample, GridTrack, Resampling};
pub use split::{split_by_vehicle, Split};

use serde::{Deserialize, Serialize};

/// Parameters of scene extraction; every field is recorded in the task manifest.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SceneParams {
    /// Scene grid rate (Hz).
    pub rate_hz: f64,
    /// History points including the current one.
    pub history: usize,
    /// Future points.
    pub future: usize,
    /// Longitudinal cell length (m); 15 ft.
    pub cell_m: f64,
    /// Cells per lane row (odd; the target sits in the middle one).
    pub cells: usize,
    /// Lane width used when lanes must be assigned by lateral offset (m).
    pub lane_width_m: f64,
    /// Keep scenes whose vehicle count (target included) is in this inclusive range.
    pub vehicles: Option<(usize, usize)>,
    /// Keep scenes whose whole window starts at or after this time (s from the
    /// recording's first frame).
    pub from_s: Option<f64>,
    /// Keep scenes whose whole window ends at or before this time (s).
    pub to_s: Option<f64>,
    /// Take a scene every this many grid steps (1 = every 0.2 s).
    pub scene_stride: usize,
    /// Clamp lane ids above this value to it (CS-LSTM uses 6 on US-101, merging the
    /// auxiliary lane and the ramps).
    pub max_lane: Option<i32>,
}

impl Default for SceneParams {
    fn default() -> Self {
        SceneParams {
            rate_hz: 5.0,
            history: 16,
            future: 25,
            cell_m: 15.0 * crate::data::FEET,
            cells: 13,
            lane_width_m: 3.7,
            vehicles: None,
            from_s: None,
            to_s: None,
            scene_stride: 1,
            max_lane: None,
        }
    }
}

impl SceneParams {
    /// Points per vehicle window (history + future).
    pub fn window(&self) -> usize {
        self.history + self.future
    }

    /// Grid index of the target: lane row 1 (own lane), middle cell; 19 by default.
    pub fn target_cell(&self) -> usize {
        self.cells + self.cells / 2
    }

    /// Half the grid's longitudinal reach (m); 90 ft by default.
    pub fn reach_m(&self) -> f64 {
        self.cell_m * (self.cells / 2) as f64
    }

    /// Checks that the parameters make sense.
    pub fn validate(&self) -> anyhow::Result<()> {
        use anyhow::ensure;
        ensure!(
            self.rate_hz.is_finite() && (0.1..=100.0).contains(&self.rate_hz),
            "the scene rate must be 0.1 to 100 Hz (got {})",
            self.rate_hz
        );
        ensure!(
            self.history >= 2 && self.future >= 1,
            "history needs ≥ 2 points and future ≥ 1"
        );
        ensure!(
            self.cells % 2 == 1 && (3..=21).contains(&self.cells),
            "the grid needs an odd number of cells from 3 to 21"
        );
        ensure!(
            self.cell_m > 0.0 && self.lane_width_m > 0.0,
            "cell length and lane width must be positive"
        );
        ensure!(self.scene_stride >= 1, "--scene-stride must be at least 1");
        if let Some((a, b)) = self.vehicles {
            ensure!(
                a >= 1 && a <= b,
                "--vehicles MIN..MAX needs 1 ≤ MIN ≤ MAX (got {a}..{b})"
            );
        }
        if let (Some(a), Some(b)) = (self.from_s, self.to_s) {
            ensure!(a < b, "--from ({a} s) must be before --to ({b} s)");
        }
        Ok(())
    }
}
