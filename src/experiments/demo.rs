//! The demo (`grtp demo`): five simulated sites as a lifelong chain, the fifth the
//! first site at another time, as the paper's chain. Simulates and ingests its tasks
//! and writes the chain config every strategy then runs.

use super::config::{ChainConfig, TaskSpec};
use crate::divergence::settings::DivergenceSettings;
use crate::generative::generator::GeneratorStart;
use crate::generative::options::{CkldBar, GanSettings};
use crate::ingest::{ingest, Format, ReaderOptions};
use crate::predictor::settings::TrainSettings;
use crate::scenes::SceneParams;
use crate::store;
use crate::strategies::{Strategy, StrategySettings};
use anyhow::{bail, Result};
use std::path::{Path, PathBuf};

/// The demo's tasks: (task name, simulator preset, seed offset, recorded minutes per
/// demo minute). The fifth is the us-dense site at another time: the same preset,
/// another random period. The urban merge's 200-m road holds about nine vehicles at a
/// time, so it is recorded four times as long: 10 minutes gave 3084 training scenes,
/// too few for a task model to beat constant velocity by more than 8 %
/// (docs/experiments.md).
pub const TASKS: [(&str, &str, u64, f64); 5] = [
    ("us-dense", "us-dense", 0, 1.0),
    ("us-congested", "us-congested", 0, 1.0),
    ("autobahn", "autobahn", 0, 1.0),
    ("urban-merge", "urban-merge", 0, 4.0),
    ("us-dense-later", "us-dense", 1000, 1.0),
];

/// How big a demo is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DemoSize {
    /// Simulated minutes per preset (times each task's factor in [`TASKS`]).
    pub minutes: f64,
    /// The paper's sizes: large task model, the recipe's GAN training, every scene.
    pub full: bool,
    /// Seed of the simulation and of every training run.
    pub seed: u64,
}

impl DemoSize {
    /// A scene every this many 0.2 s steps: every step with `full`, else every second,
    /// which keeps the small demo to a few thousand scenes per task without
    /// shortening the recordings.
    fn scene_stride(&self) -> usize {
        if self.full {
            1
        } else {
            5
        }
    }
}

/// Simulates and ingests the demo's tasks into `out/tasks` (kept when `demo.json`
/// records the same settings), writes `demo.json` and `demo.md` (their counts and
/// statistics) and returns the chain's task entries and that table.
pub fn tasks(out: &Path, size: &DemoSize, quiet: bool) -> Result<(Vec<TaskSpec>, String)> {
    let stride = size.scene_stride();
    let settings = serde_json::json!({
        "minutes": size.minutes, "scene_stride": stride, "seed": size.seed, "tasks": TASKS,
    });
    let summary = out.join("demo.json");
    let reuse = std::fs::read(&summary)
        .ok()
        .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
        .is_some_and(|v| v.get("settings") == Some(&settings));
    let params = SceneParams {
        scene_stride: stride,
        ..SceneParams::default()
    };
    let mut specs = Vec::new();
    let mut table = String::from(
        "| task | preset | format | train | val | test | neighbours/scene | speed p50 (m/s) | lane changes |\n\
         |---|---|---|---:|---:|---:|---:|---:|---:|\n",
    );
    let mut entries = Vec::new();
    for (name, preset, offset, factor) in TASKS {
        let dir = out.join("tasks").join(name);
        if !(reuse && dir.join(store::MANIFEST_FILE).exists()) {
            let raw = out.join("raw").join(name);
            let sim = crate::sim::simulate(
                preset,
                size.minutes * factor,
                size.seed + offset,
                &raw,
                !quiet,
            )?;
            let format = match sim.format.as_str() {
                "ngsim" => Format::Ngsim,
                "highd" => Format::Highd,
                "interaction" => Format::Interaction,
                other => bail!("simulator wrote unknown format {other}"),
            };
            let reader = ReaderOptions {
                format,
                location: None,
                csv: None,
            };
            let (mut manifest, scenes) = ingest(&sim.files[..1], &reader, &params, name, quiet)?;
            store::write_task(&dir, &mut manifest, &scenes, true)?;
        }
        let m = store::read_manifest(&dir)?;
        let (c, s) = (m.counts, &m.summary);
        table.push_str(&format!(
            "| {name} | {preset} | {} | {} | {} | {} | {:.2} | {:.1} | {:.1} % |\n",
            m.reader
                .get("format")
                .and_then(|f| f.as_str())
                .unwrap_or("-"),
            c.train,
            c.val,
            c.test,
            s.mean_neighbours,
            s.speed_mps.p50,
            100.0 * s.lane_change_share
        ));
        entries.push(serde_json::json!({
            "task": name, "preset": preset, "seed": size.seed + offset, "task_dir": dir,
            "train": c.train, "val": c.val, "test": c.test, "summary": s,
        }));
        specs.push(TaskSpec {
            name: name.to_string(),
            store: Some(PathBuf::from("tasks").join(name)),
            files: Vec::new(),
            format: None,
            location: None,
            from: None,
            to: None,
            scene_stride: None,
            max_lane: None,
            vehicles: None,
        });
    }
    let json = serde_json::json!({ "settings": settings, "tasks": entries });
    crate::atomic::write_file(&summary, &serde_json::to_vec_pretty(&json)?)?;
    crate::atomic::write_file(&out.join("demo.md"), table.as_bytes())?;
    Ok((specs, table))
}

/// The demo's chain config over `tasks`: every default, with the budget of about half
/// an hour on two CPU cores (or the paper's sizes with `full`). Task models learn 6000
/// scenes per task for 10 epochs. The GAN is the recommended recipe; the small demo
/// trains on 1024 scenes per epoch, the first task's generator for 32 epochs, keeping
/// the epoch (of every 8th) whose scenes teach the best validation TSTR to a scoring
/// predictor of 3000 scenes and 6 epochs, and each merge (and LTM temporary), which
/// continues the old GAN, for 4, all with the kinematics start, which such short runs
/// need.
pub fn config(tasks: Vec<TaskSpec>, size: &DemoSize) -> ChainConfig {
    let (predictor, gan, divergence) = if size.full {
        (
            TrainSettings {
                preset: Some("large".into()),
                epochs: 15,
                ..TrainSettings::default()
            },
            GanSettings::default(),
            DivergenceSettings::default(),
        )
    } else {
        // 3000 scenes × 6 epochs left the task model 8–21 % better than CV per task;
        // 6000 × 10 makes it 27–40 % better (docs/experiments.md).
        let predictor = TrainSettings {
            epochs: 10,
            patience: 3,
            max_train_scenes: 6000,
            ..TrainSettings::default()
        };
        let gan = GanSettings {
            epochs: Some(32),
            merge_epochs: Some(4),
            max_scenes: Some(1024),
            select_every: Some(8),
            select_scenes: Some(3000),
            select_epochs: Some(6),
            select_patience: Some(2),
            select_ckld_within: Some(CkldBar::Off),
            generator_start: Some(GeneratorStart::Kinematics),
            ..GanSettings::default()
        };
        (
            predictor,
            gan,
            DivergenceSettings {
                conditions: 512,
                mc_samples: 256,
                ..DivergenceSettings::default()
            },
        )
    };
    ChainConfig {
        seed: size.seed,
        strategies: Strategy::ALL.to_vec(),
        tasks,
        predictor,
        gan,
        baselines: StrategySettings::default(),
        divergence,
    }
}

/// Writes the demo's tasks and `out/chain.toml`, and returns that config as
/// `grtp lifelong` would read it, with the task table.
pub fn prepare(out: &Path, size: &DemoSize, quiet: bool) -> Result<(ChainConfig, String)> {
    let (tasks, table) = tasks(out, size, quiet)?;
    let path = out.join("chain.toml");
    crate::atomic::write_file(&path, toml::to_string(&config(tasks, size))?.as_bytes())?;
    Ok((ChainConfig::read(&path)?, table))
}
