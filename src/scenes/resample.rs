//! Resampling native-rate tracks onto the global 5 Hz step grid.

use crate::data::{Recording, Track};

/// A track on the scene grid: sample `i` is at global step `first_step + i`, i.e. at
/// time `(first_step + i) / rate` seconds of the recording's clock.
#[derive(Debug, Clone)]
pub struct GridTrack {
    /// Index of the native track in its recording.
    pub track: usize,
    /// First global step.
    pub first_step: i64,
    /// Lateral / map x (m).
    pub x: Vec<f64>,
    /// Longitudinal / map y (m).
    pub y: Vec<f64>,
    /// Lane per step (empty if unknown).
    pub lane: Vec<i32>,
    /// Heading per step (empty if unknown).
    pub heading: Vec<f32>,
}

impl GridTrack {
    /// Last global step.
    pub fn last_step(&self) -> i64 {
        self.first_step + self.x.len() as i64 - 1
    }
}

/// How native frames map onto the step grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Resampling {
    /// Keep every `n`-th frame (the native rate is an integer multiple of the grid's).
    Stride(i64),
    /// Linear interpolation (lanes and headings from the nearest frame).
    Interpolate,
}

impl Resampling {
    /// Chooses striding when `native_hz` is a multiple of `grid_hz`, else interpolation.
    pub fn choose(native_hz: f64, grid_hz: f64) -> Resampling {
        let ratio = native_hz / grid_hz;
        if ratio >= 1.0 && (ratio - ratio.round()).abs() < 1e-6 {
            Resampling::Stride(ratio.round() as i64)
        } else {
            Resampling::Interpolate
        }
    }
}

/// Resamples every track of `rec` onto the `grid_hz` step grid; tracks that cover no
/// grid step are dropped.
pub fn resample(rec: &Recording, grid_hz: f64) -> Vec<GridTrack> {
    let mode = Resampling::choose(rec.frame_rate_hz, grid_hz);
    rec.tracks
        .iter()
        .enumerate()
        .filter_map(|(i, t)| match mode {
            Resampling::Stride(s) => stride(i, t, s),
            Resampling::Interpolate => interpolate(i, t, rec.frame_rate_hz, grid_hz),
        })
        .collect()
}

fn stride(index: usize, t: &Track, s: i64) -> Option<GridTrack> {
    let first = t.first_frame + (s - t.first_frame.rem_euclid(s)) % s;
    if first > t.last_frame() {
        return None;
    }
    let idx: Vec<usize> = (first..=t.last_frame())
        .step_by(s as usize)
        .map(|f| (f - t.first_frame) as usize)
        .collect();
    let pick = |v: &[f64]| idx.iter().map(|&i| v[i]).collect::<Vec<_>>();
    Some(GridTrack {
        track: index,
        first_step: first / s,
        x: pick(&t.x),
        y: pick(&t.y),
        lane: if t.lane.is_empty() {
            Vec::new()
        } else {
            idx.iter().map(|&i| t.lane[i]).collect()
        },
        heading: if t.heading.is_empty() {
            Vec::new()
        } else {
            idx.iter().map(|&i| t.heading[i]).collect()
        },
    })
}

fn interpolate(index: usize, t: &Track, native_hz: f64, grid_hz: f64) -> Option<GridTrack> {
    let t0 = t.first_frame as f64 / native_hz;
    let t1 = t.last_frame() as f64 / native_hz;
    let k0 = (t0 * grid_hz - 1e-9).ceil() as i64;
    let k1 = (t1 * grid_hz + 1e-9).floor() as i64;
    if k1 < k0 {
        return None;
    }
    let n = t.len();
    let mut g = GridTrack {
        track: index,
        first_step: k0,
        x: Vec::new(),
        y: Vec::new(),
        lane: Vec::new(),
        heading: Vec::new(),
    };
    for k in k0..=k1 {
        let f = (k as f64 / grid_hz) * native_hz - t.first_frame as f64;
        let f = f.clamp(0.0, (n - 1) as f64);
        let i = (f.floor() as usize).min(n - 1);
        let j = (i + 1).min(n - 1);
        let w = f - i as f64;
        g.x.push(t.x[i] * (1.0 - w) + t.x[j] * w);
        g.y.push(t.y[i] * (1.0 - w) + t.y[j] * w);
        let nearest = if w < 0.5 { i } else { j };
        if !t.lane.is_empty() {
            g.lane.push(t.lane[nearest]);
        }
        if !t.heading.is_empty() {
            g.heading.push(t.heading[nearest]);
        }
    }
    Some(g)
}
