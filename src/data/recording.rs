//! The internal recording model every reader produces.

use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// What the two position coordinates of a recording mean.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum CoordFrame {
    /// `x` is lateral (grows to the right of the driving direction), `y` is
    /// longitudinal (grows in the driving direction). NGSIM and highD.
    Road,
    /// `x`, `y` are map coordinates; scenes are rotated into the target's heading.
    /// INTERACTION and CommonRoad.
    Map,
}

/// Vehicle class, as far as the source tells.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "lowercase")]
pub enum VehicleClass {
    /// Class not given by the source.
    #[default]
    Unknown,
    /// Motorcycle.
    Motorcycle,
    /// Passenger car.
    Car,
    /// Truck or bus.
    Truck,
}

/// One vehicle's contiguous run of frames at the recording's native rate.
#[derive(Debug, Clone)]
pub struct Track {
    /// Vehicle id within its source file.
    pub id: i64,
    /// Vehicles are neighbours only within one group: a driving direction (highD),
    /// a recording period (NGSIM DOT export) or a case (INTERACTION v1.2).
    pub group: i64,
    /// Vehicle class.
    pub class: VehicleClass,
    /// Vehicle length in metres (0 when unknown).
    pub length_m: f32,
    /// Vehicle width in metres (0 when unknown).
    pub width_m: f32,
    /// Frame number of the first sample; samples are one frame apart.
    pub first_frame: i64,
    /// Lateral (road frame) or map x position per frame, metres.
    pub x: Vec<f64>,
    /// Longitudinal (road frame) or map y position per frame, metres.
    pub y: Vec<f64>,
    /// Lane id per frame (1 = left-most, growing to the right); empty if unknown.
    pub lane: Vec<i32>,
    /// Heading in radians in the map frame per frame; empty if unknown.
    pub heading: Vec<f32>,
}

impl Track {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.x.len()
    }

    /// True when the track holds no frame.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// Frame number of the last sample.
    pub fn last_frame(&self) -> i64 {
        self.first_frame + self.len() as i64 - 1
    }
}

/// All tracks read from one source file, in metres, at the native frame rate.
#[derive(Debug, Clone)]
pub struct Recording {
    /// The file the tracks were read from.
    pub source: PathBuf,
    /// Reader that produced it (`ngsim`, `highd`, `interaction`, `commonroad`, `csv`).
    pub format: String,
    /// Native sampling rate in Hz (frame n is at time n / rate).
    pub frame_rate_hz: f64,
    /// Meaning of the coordinates.
    pub frame: CoordFrame,
    /// Tracks sorted by (group, id, first frame).
    pub tracks: Vec<Track>,
    /// Number of data rows read.
    pub rows: u64,
}

impl Recording {
    /// Checks that speeds, vehicle sizes and the road's width are physically
    /// plausible; implausible values almost always mean the units were declared wrongly
    /// (feet read as metres). `units_hint` names the declared units in the message.
    pub fn check_units(&self, units_hint: &str) -> anyhow::Result<()> {
        let fail = |what: String| {
            Err(super::input_error(
                &self.source,
                None,
                format!(
                    "{what}: the positions are probably not in the units declared ({units_hint}); \
                     feet data declared as metres looks like this (try --units ft)"
                ),
            ))
        };
        let stride = ((self.frame_rate_hz / 5.0).round() as usize).max(1);
        let dt = stride as f64 / self.frame_rate_hz;
        let mut speeds = Vec::new();
        for t in &self.tracks {
            // Every fifth speed is plenty to judge the units.
            for i in (stride..t.len()).step_by(5 * stride) {
                let (dx, dy) = (t.x[i] - t.x[i - stride], t.y[i] - t.y[i - stride]);
                speeds.push(dx.hypot(dy) / dt);
            }
        }
        if let Some(v) = quantile(&mut speeds, 0.95).filter(|&v| v > 70.0) {
            return fail(format!(
                "95th-percentile speed is {v:.1} m/s ({:.0} km/h), which road traffic does not reach",
                v * 3.6
            ));
        }
        let mut lengths: Vec<f64> = self
            .tracks
            .iter()
            .map(|t| t.length_m as f64)
            .filter(|&l| l > 0.0)
            .collect();
        if let Some(l) = quantile(&mut lengths, 0.5).filter(|&l| l > 9.0) {
            return fail(format!("the median vehicle is {l:.1} m long"));
        }
        if self.frame == CoordFrame::Road {
            let mut groups: Vec<i64> = self.tracks.iter().map(|t| t.group).collect();
            groups.dedup();
            for g in groups {
                let mut xs: Vec<f64> = self
                    .tracks
                    .iter()
                    .filter(|t| t.group == g)
                    .flat_map(|t| t.x.iter().step_by(10).copied())
                    .collect();
                if let (Some(lo), Some(hi)) = (quantile(&mut xs, 0.005), quantile(&mut xs, 0.995)) {
                    if hi - lo > 48.0 {
                        return fail(format!(
                            "vehicles spread over {:.0} m laterally, more than 13 lanes of 3.7 m",
                            hi - lo
                        ));
                    }
                }
            }
        }
        Ok(())
    }
}

/// The `q` quantile of `v`, or None for fewer than 20 values (too few to judge).
fn quantile(v: &mut [f64], q: f64) -> Option<f64> {
    if v.len() < 20 {
        return None;
    }
    crate::numeric::quantile(v, q)
}
