//! Writers of the raw dataset formats: NGSIM classic text, highD csv triple and
//! INTERACTION csv. Every number is written with fixed decimals, every file
//! atomically.

use super::presets::Preset;
use super::record::{Sample, Track};
use super::road::Class;
use crate::atomic::write_file;
use anyhow::Result;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Metres per foot.
pub(crate) const FOOT: f64 = 0.3048;
/// NGSIM `Global_Time` of frame 0 (ms).
const NGSIM_EPOCH_MS: u64 = 1_118_846_978_900;
/// Rotation of NGSIM local coordinates into the state-plane-like global frame (rad).
const NGSIM_ROTATION: f64 = 0.35;
/// Offset of the NGSIM global frame (ft).
const NGSIM_ORIGIN: (f64, f64) = (6_451_000.0, 1_873_000.0);
/// highD image y of the top-most upper lane marking (m).
pub(crate) const HIGHD_TOP: f64 = 10.0;
/// highD width of the median between the carriageways (m).
pub(crate) const HIGHD_MEDIAN: f64 = 3.5;
/// highD `01_tracks.csv` header.
pub(crate) const HIGHD_TRACKS_HEADER: &str = "frame,id,x,y,width,height,xVelocity,yVelocity,xAcceleration,yAcceleration,frontSightDistance,backSightDistance,dhw,thw,ttc,precedingXVelocity,precedingId,followingId,leftPrecedingId,leftAlongsideId,leftFollowingId,rightPrecedingId,rightAlongsideId,rightFollowingId,laneId";
/// highD `01_tracksMeta.csv` header.
pub(crate) const HIGHD_META_HEADER: &str = "id,width,height,initialFrame,finalFrame,numFrames,class,drivingDirection,traveledDistance,minXVelocity,maxXVelocity,meanXVelocity,minDHW,minTHW,minTTC,numLaneChanges";
/// highD `01_recordingMeta.csv` header.
pub(crate) const HIGHD_RECORDING_HEADER: &str = "id,frameRate,locationId,speedLimit,month,weekDay,startTime,duration,totalDrivenDistance,totalDrivenTime,numVehicles,numCars,numTrucks,upperLaneMarkings,lowerLaneMarkings";
/// INTERACTION `vehicle_tracks_000.csv` header.
pub(crate) const INTERACTION_HEADER: &str =
    "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width";
/// Heading of the road in the INTERACTION map frame (rad).
pub(crate) const INTERACTION_ANGLE: f64 = 0.6;
/// Map position of the road's origin (left edge at s = 0) in the INTERACTION frame (m).
pub(crate) const INTERACTION_ORIGIN: (f64, f64) = (1000.0, 950.0);

/// Longitudinal speed floor (m/s) of the INTERACTION lane-change yaw.
const YAW_MIN_SPEED: f64 = 3.0;

/// Appends `x` with `decimals` fixed decimals, never as `-0.000`.
fn num(out: &mut String, x: f64, decimals: usize) {
    let half_ulp = 0.5 * 10f64.powi(-(decimals as i32));
    let x = if x.abs() < half_ulp { 0.0 } else { x };
    // Writing into a String cannot fail.
    let _ = write!(out, "{x:.decimals$}");
}

/// Appends `sep` then `x` with `decimals` fixed decimals.
fn field(out: &mut String, sep: char, x: f64, decimals: usize) {
    out.push(sep);
    num(out, x, decimals);
}

/// Appends `sep` then the integer `x`.
fn int(out: &mut String, sep: char, x: impl std::fmt::Display) {
    out.push(sep);
    let _ = write!(out, "{x}");
}

/// Writes the files of `preset`'s format into `dir`; returns their paths.
pub(crate) fn write_all(
    preset: &Preset,
    tracks: &[Track],
    frames: u32,
    dir: &Path,
) -> Result<Vec<PathBuf>> {
    use super::presets::Format;
    match preset.format {
        Format::Ngsim => {
            let path = dir.join(format!("trajectories-{}.txt", preset.name));
            write_file(&path, ngsim(tracks).as_bytes())?;
            Ok(vec![path])
        }
        Format::Highd => highd(preset, tracks, frames, dir),
        Format::Interaction => {
            let path = dir.join("vehicle_tracks_000.csv");
            write_file(&path, interaction(tracks).as_bytes())?;
            Ok(vec![path])
        }
    }
}

/// NGSIM classic text: 18 whitespace-separated columns, feet, no header.
fn ngsim(tracks: &[Track]) -> String {
    let rows: usize = tracks.iter().map(|t| t.samples.len()).sum();
    let mut out = String::with_capacity(rows * 150);
    let (sin, cos) = NGSIM_ROTATION.sin_cos();
    for t in tracks {
        let total = t.samples.len();
        for s in &t.samples {
            let (lx, ly) = (s.lat / FOOT, s.s / FOOT);
            let _ = write!(out, "{}", t.id);
            int(&mut out, ' ', s.frame);
            int(&mut out, ' ', total);
            int(&mut out, ' ', NGSIM_EPOCH_MS + 100 * u64::from(s.frame));
            field(&mut out, ' ', lx, 3);
            field(&mut out, ' ', ly, 3);
            field(&mut out, ' ', NGSIM_ORIGIN.0 + lx * cos + ly * sin, 3);
            field(&mut out, ' ', NGSIM_ORIGIN.1 - lx * sin + ly * cos, 3);
            field(&mut out, ' ', t.length / FOOT, 1);
            field(&mut out, ' ', t.width / FOOT, 1);
            int(&mut out, ' ', t.class.ngsim_code());
            field(&mut out, ' ', s.v / FOOT, 3);
            field(&mut out, ' ', s.a / FOOT, 3);
            int(&mut out, ' ', s.lane);
            int(&mut out, ' ', s.leader);
            int(&mut out, ' ', s.follower);
            let (space, time) = match (s.leader, s.v) {
                (0, _) => (0.0, 0.0),
                (_, v) if v <= 0.0 => (s.headway / FOOT, 9999.99),
                (_, v) => (s.headway / FOOT, s.headway / v),
            };
            field(&mut out, ' ', space, 2);
            field(&mut out, ' ', time, 2);
            out.push('\n');
        }
    }
    out
}

/// highD image geometry of one driving direction.
struct Carriageway {
    /// highD drivingDirection (1 = upper, toward −x; 2 = lower, toward +x).
    driving_direction: u8,
    /// Image y of the carriageway's left road edge (m).
    left_edge_y: f64,
    /// +1 when the driver's right is +y, −1 otherwise.
    right_sign: f64,
    /// highD laneId of the median.
    median_lane_id: u8,
}

impl Carriageway {
    /// Geometry of simulated direction `dir` (0 = upper, 1 = lower).
    fn new(dir: usize, lanes: u8, lane_width: f64) -> Self {
        let upper_bottom = HIGHD_TOP + f64::from(lanes) * lane_width;
        if dir == 0 {
            Carriageway {
                driving_direction: 1,
                left_edge_y: upper_bottom,
                right_sign: -1.0,
                median_lane_id: lanes + 2,
            }
        } else {
            Carriageway {
                driving_direction: 2,
                left_edge_y: upper_bottom + HIGHD_MEDIAN,
                right_sign: 1.0,
                median_lane_id: lanes + 2,
            }
        }
    }

    /// highD laneId of simulated lane `lane`.
    fn lane_id(&self, lane: u8) -> u8 {
        if self.driving_direction == 1 {
            self.median_lane_id - lane
        } else {
            self.median_lane_id + lane
        }
    }

    /// +1 when the carriageway drives toward +x, −1 otherwise.
    fn x_sign(&self) -> f64 {
        if self.driving_direction == 2 {
            1.0
        } else {
            -1.0
        }
    }
}

/// Per-frame headway measures of a highD sample: (dhw, thw, ttc).
fn highd_headways(s: &Sample) -> (f64, f64, f64) {
    if s.leader == 0 {
        return (0.0, 0.0, 0.0);
    }
    let dhw = s.gap.max(0.0);
    let thw = if s.v > 0.0 { dhw / s.v } else { 0.0 };
    let ttc = if s.v > s.leader_v {
        dhw / (s.v - s.leader_v)
    } else {
        -1.0
    };
    (dhw, thw, ttc)
}

/// Semicolon-separated lane-marking list with at most two decimals.
fn markings(first: f64, lanes: u8, lane_width: f64) -> String {
    (0..=lanes)
        .map(|k| {
            let y = format!("{:.2}", first + f64::from(k) * lane_width);
            match y.strip_suffix('0') {
                Some(trimmed) => trimmed.to_owned(),
                None => y,
            }
        })
        .collect::<Vec<_>>()
        .join(";")
}

/// highD files: `01_tracks.csv`, `01_tracksMeta.csv`, `01_recordingMeta.csv`.
fn highd(p: &Preset, tracks: &[Track], frames: u32, dir: &Path) -> Result<Vec<PathBuf>> {
    let rows: usize = tracks.iter().map(|t| t.samples.len()).sum();
    let mut out = String::with_capacity(rows * 160);
    let mut meta = String::new();
    out.push_str(HIGHD_TRACKS_HEADER);
    out.push('\n');
    meta.push_str(HIGHD_META_HEADER);
    meta.push('\n');
    let fps = 1.0 / p.dt;
    let (mut distance, mut time, mut trucks) = (0.0, 0.0, 0u64);
    for t in tracks {
        let cw = Carriageway::new(t.direction, p.main_lanes, p.lane_width);
        let xs = cw.x_sign();
        let ys = cw.right_sign;
        let (mut min_dhw, mut min_thw, mut min_ttc) = (f64::INFINITY, f64::INFINITY, f64::INFINITY);
        let (mut vmin, mut vmax, mut vsum) = (f64::INFINITY, 0.0_f64, 0.0);
        for s in &t.samples {
            let x = if xs > 0.0 {
                s.s - t.length
            } else {
                p.road_length - s.s
            };
            let y = cw.left_edge_y + ys * s.lat - t.width / 2.0;
            let (dhw, thw, ttc) = highd_headways(s);
            if s.leader != 0 {
                min_dhw = min_dhw.min(dhw);
                if thw > 0.0 {
                    min_thw = min_thw.min(thw);
                }
                if ttc > 0.0 {
                    min_ttc = min_ttc.min(ttc);
                }
            }
            vmin = vmin.min(s.v);
            vmax = vmax.max(s.v);
            vsum += s.v;
            let _ = write!(out, "{}", s.frame);
            int(&mut out, ',', t.id);
            for (value, decimals) in [
                (x, 3),
                (y, 3),
                (t.length, 3),
                (t.width, 3),
                (xs * s.v, 3),
                (ys * s.lat_v, 3),
                (xs * s.a, 3),
                (ys * s.lat_a, 3),
                ((p.road_length - s.s).max(0.0), 3),
                ((s.s - t.length).max(0.0), 3),
                (dhw, 3),
                (thw, 3),
                (ttc, 3),
                (xs * s.leader_v, 3),
            ] {
                field(&mut out, ',', value, decimals);
            }
            int(&mut out, ',', s.leader);
            int(&mut out, ',', s.follower);
            // The driver's left is −y on the lower carriageway, +y on the upper one;
            // the side slots are in simulation (driver) terms already.
            for n in s.side {
                int(&mut out, ',', n);
            }
            int(&mut out, ',', cw.lane_id(s.lane));
            out.push('\n');
        }
        let (first, last) = match (t.samples.first(), t.samples.last()) {
            (Some(f), Some(l)) => (f, l),
            _ => continue,
        };
        let n = t.samples.len();
        let travelled = last.s - first.s;
        distance += travelled;
        time += n as f64 / fps;
        let truck = t.class == Class::Truck;
        trucks += u64::from(truck);
        let lane_changes = t
            .samples
            .windows(2)
            .filter(|w| w[0].lane != w[1].lane)
            .count();
        let or_none = |x: f64| if x.is_finite() { x } else { -1.0 };
        let _ = write!(meta, "{}", t.id);
        field(&mut meta, ',', t.length, 3);
        field(&mut meta, ',', t.width, 3);
        int(&mut meta, ',', first.frame);
        int(&mut meta, ',', last.frame);
        int(&mut meta, ',', n);
        int(&mut meta, ',', if truck { "Truck" } else { "Car" });
        int(&mut meta, ',', cw.driving_direction);
        for value in [
            travelled,
            vmin,
            vmax,
            vsum / n as f64,
            or_none(min_dhw),
            or_none(min_thw),
            or_none(min_ttc),
        ] {
            field(&mut meta, ',', value, 3);
        }
        int(&mut meta, ',', lane_changes);
        meta.push('\n');
    }
    let upper = markings(HIGHD_TOP, p.main_lanes, p.lane_width);
    let lower_top = HIGHD_TOP + f64::from(p.main_lanes) * p.lane_width + HIGHD_MEDIAN;
    let lower = markings(lower_top, p.main_lanes, p.lane_width);
    let vehicles = tracks.len() as u64;
    let mut rec = String::new();
    rec.push_str(HIGHD_RECORDING_HEADER);
    rec.push('\n');
    let _ = write!(rec, "1,{fps:.0},2,-1.00,09.2017,Wed,08:38");
    field(&mut rec, ',', f64::from(frames) / fps, 2);
    field(&mut rec, ',', distance, 2);
    field(&mut rec, ',', time, 2);
    let _ = writeln!(
        rec,
        ",{vehicles},{},{trucks},{upper},{lower}",
        vehicles - trucks
    );
    let paths = [
        (dir.join("01_tracks.csv"), out),
        (dir.join("01_tracksMeta.csv"), meta),
        (dir.join("01_recordingMeta.csv"), rec),
    ];
    let mut files = Vec::new();
    for (path, text) in paths {
        write_file(&path, text.as_bytes())?;
        files.push(path);
    }
    Ok(files)
}

/// INTERACTION csv: vehicle centres in a rotated, translated map frame.
fn interaction(tracks: &[Track]) -> String {
    let rows: usize = tracks.iter().map(|t| t.samples.len()).sum();
    let mut out = String::with_capacity(rows * 90);
    out.push_str(INTERACTION_HEADER);
    out.push('\n');
    let (sin, cos) = INTERACTION_ANGLE.sin_cos();
    for t in tracks {
        for s in &t.samples {
            // Road frame: u along the road, w to the driver's left.
            let (u, w) = (s.s - t.length / 2.0, -s.lat);
            let (vu, vw) = (s.v, -s.lat_v);
            let x = INTERACTION_ORIGIN.0 + u * cos - w * sin;
            let y = INTERACTION_ORIGIN.1 + u * sin + w * cos;
            // Body heading: road angle + lane-change yaw; a creeping vehicle's
            // body does not turn sideways, so the yaw uses a floored speed.
            let yaw = (vw / vu.max(YAW_MIN_SPEED)).atan();
            let psi = (INTERACTION_ANGLE + yaw + std::f64::consts::PI)
                .rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            let _ = write!(out, "{},{},{},car", t.id, s.frame, 100 * u64::from(s.frame));
            for value in [
                x,
                y,
                vu * cos - vw * sin,
                vu * sin + vw * cos,
                psi,
                t.length,
                t.width,
            ] {
                field(&mut out, ',', value, 3);
            }
            out.push('\n');
        }
    }
    out
}
