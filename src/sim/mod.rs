//! Built-in multi-lane microscopic traffic simulator.
//!
//! IDM car following and MOBIL lane changes for motorcycles, cars and trucks on a
//! straight road with optional on-ramp merge lane and bottleneck zone. Five presets
//! imitate five real recording sites and write their output in the real raw
//! dataset formats (NGSIM text, highD csv, INTERACTION csv), so the project's
//! readers are exercised on it. Output is a pure function of (preset, minutes, seed).

mod presets;
mod record;
mod road;
mod traffic;
mod writers;

#[cfg(test)]
mod tests;

use anyhow::{anyhow, ensure, Context, Result};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Names of the built-in presets, in the demo's chain order.
pub const PRESETS: [&str; 5] = [
    "us-dense",
    "us-congested",
    "autobahn",
    "urban-merge",
    "us-dense-late",
];

/// What a simulation wrote.
#[derive(Debug, Clone, Serialize)]
pub struct SimulationOutput {
    /// Preset name.
    pub preset: String,
    /// Raw format written: `"ngsim"`, `"highd"` or `"interaction"`.
    pub format: String,
    /// The dataset files written (not counting `simulation.json`).
    pub files: Vec<PathBuf>,
    /// Trajectory rows written (one per vehicle per frame).
    pub rows: u64,
    /// Distinct vehicles recorded.
    pub vehicles: u64,
    /// Recorded (simulated after warm-up) duration in seconds.
    pub simulated_s: f64,
    /// The seed the caller passed.
    pub seed: u64,
}

/// Contents of `simulation.json`.
#[derive(Serialize)]
struct Manifest<'a> {
    #[serde(flatten)]
    output: &'a SimulationOutput,
    /// Seed actually used (caller seed mixed with the preset name).
    effective_seed: u64,
    /// Lane changes started over warm-up and recording.
    lane_changes: u64,
    parameters: &'a presets::Preset,
}

/// SplitMix64 finaliser, used to derive independent seeds.
fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// `seed` mixed with (FNV-1a of) the preset name, so presets sharing a seed differ.
fn mix_seed(seed: u64, preset: &str) -> u64 {
    let fnv = preset.bytes().fold(0xCBF2_9CE4_8422_2325_u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01B3)
    });
    splitmix(seed ^ splitmix(fnv))
}

/// Simulates `minutes` of recorded traffic (after an unrecorded warm-up that fills
/// the road) for `preset` and writes the raw files into `out_dir` (created if
/// missing), plus `out_dir/simulation.json` with the output summary and the preset's
/// parameters. Unknown preset → error listing the valid names. `minutes` must be
/// > 0 and finite. The same arguments always give byte-identical files.
pub fn simulate(
    preset: &str,
    minutes: f64,
    seed: u64,
    out_dir: &Path,
    show_progress: bool,
) -> Result<SimulationOutput> {
    let p = presets::preset(preset).ok_or_else(|| {
        anyhow!(
            "unknown simulation preset `{preset}`; valid presets: {}",
            PRESETS.join(", ")
        )
    })?;
    ensure!(
        minutes.is_finite() && minutes > 0.0,
        "simulation length must be a positive number of minutes, got {minutes}"
    );
    std::fs::create_dir_all(out_dir)
        .with_context(|| format!("cannot create directory {}", out_dir.display()))?;
    let effective_seed = mix_seed(seed, preset);
    let frames = ((minutes * 60.0 / p.dt).round() as u64).max(1);
    ensure!(
        frames <= u64::from(u32::MAX),
        "simulation too long: {minutes} minutes"
    );
    let warmup = (p.warmup_s / p.dt).round() as u64;
    let mut roads: Vec<traffic::Traffic> = (0..u64::from(p.directions))
        .map(|d| traffic::Traffic::new(&p, ChaCha8Rng::seed_from_u64(splitmix(effective_seed ^ d))))
        .collect();
    let total_s = (warmup + frames) as f64 * p.dt;
    let bar = crate::progress::bar(
        total_s.ceil() as u64,
        "simulating {msg} [{bar:40}] {pos}/{len} s ({eta})",
        !show_progress,
    );
    bar.set_message(preset.to_string());
    let mut recorder = record::Recorder::new(roads.len());
    for step in 0..warmup + frames {
        for (dir, road) in roads.iter_mut().enumerate() {
            road.step();
            if step >= warmup {
                recorder.record(dir, (step - warmup + 1) as u32, road);
            }
        }
        bar.set_position(((step + 1) as f64 * p.dt) as u64);
    }
    bar.finish_and_clear();
    let tracks = recorder.finish();
    let files = writers::write_all(&p, &tracks, frames as u32, out_dir)?;
    let output = SimulationOutput {
        preset: preset.to_string(),
        format: p.format.name().to_string(),
        files,
        rows: tracks.iter().map(|t| t.samples.len() as u64).sum(),
        vehicles: tracks.len() as u64,
        simulated_s: frames as f64 * p.dt,
        seed,
    };
    let manifest = Manifest {
        output: &output,
        effective_seed,
        lane_changes: roads.iter().map(|r| r.lane_changes).sum(),
        parameters: &p,
    };
    let json = serde_json::to_vec_pretty(&manifest)?;
    crate::atomic::write_file(&out_dir.join("simulation.json"), &json)?;
    Ok(output)
}
