//! `grtp lifelong` (a chain config) and `grtp demo` (the built-in chain).

use crate::DeviceArgs;
use anyhow::{bail, Result};
use clap::Args;
use grtp::experiments::config::{
    ChainConfig, DivergenceSection, GanSection, PredictorSection, TaskSpec,
};
use grtp::experiments::{runner, write_report};
use grtp::ingest::{ingest, Format, ReaderOptions};
use grtp::scenes::SceneParams;
use grtp::store;
use grtp::strategies::{Strategy, StrategySettings};
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct LifelongArgs {
    /// Chain config (TOML; see README "Lifelong runs").
    #[arg(long)]
    config: PathBuf,
    /// Run directory (resumed when it holds an unfinished run of the same config).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    device: DeviceArgs,
}

#[derive(Args)]
pub struct DemoArgs {
    /// Working directory for the demo's files.
    #[arg(long, default_value = "demo-run")]
    out: PathBuf,
    /// Simulated minutes per preset (default 10, or 30 with --full).
    #[arg(long)]
    minutes: Option<f64>,
    /// Seed of the simulation and of every training run.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Paper-sized settings: large task model, long GAN training, every scene
    /// (hours on a CPU; a GPU is advised).
    #[arg(long)]
    full: bool,
    /// Only simulate and ingest the five tasks.
    #[arg(long)]
    tasks_only: bool,
    #[command(flatten)]
    device: DeviceArgs,
}

/// Runs the chain of a config file and writes its report.
pub fn run(a: LifelongArgs, quiet: bool) -> Result<()> {
    let device = a
        .device
        .f32_device("grtp lifelong trains in f32; drop --precision")?;
    let config = ChainConfig::read(&a.config)?;
    run_chain(&config, &a.out, device, quiet)
}

fn run_chain(config: &ChainConfig, out: &Path, device: tch::Device, quiet: bool) -> Result<()> {
    let results = runner::run(config, out, device, quiet)?;
    let files = write_report(&results, out, device)?;
    println!("| strategy | final mean RMSE@5s (m) | BWT (m, + = forgetting) | memory (kB) |");
    println!("|---|---:|---:|---:|");
    for s in &results.strategies {
        println!(
            "| {} | {:.3} | {} | {:.1} |",
            s.name,
            s.metrics.final_rmse_m,
            s.metrics.bwt_m.map_or("–".into(), |v| format!("{v:+.3}")),
            s.memory_bytes as f64 / 1024.0
        );
    }
    println!(
        "report: {}; results: {}",
        out.join("report.md").display(),
        files[0].display()
    );
    Ok(())
}

/// The demo's tasks: (task name, simulator preset, seed offset). The fifth is the
/// us-dense site at another time: the same preset, another random period.
const DEMO_TASKS: [(&str, &str, u64); 5] = [
    ("us-dense", "us-dense", 0),
    ("us-congested", "us-congested", 0),
    ("autobahn", "autobahn", 0),
    ("urban-merge", "urban-merge", 0),
    ("us-dense-later", "us-dense", 1000),
];

/// Simulates and ingests the demo's tasks into `out/tasks` (kept when `demo.json`
/// records the same settings); returns the chain's task entries.
fn demo_tasks(
    out: &Path,
    minutes: f64,
    stride: usize,
    seed: u64,
    quiet: bool,
) -> Result<Vec<TaskSpec>> {
    let settings = serde_json::json!({ "minutes": minutes, "scene_stride": stride, "seed": seed });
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
    for (name, preset, offset) in DEMO_TASKS {
        let dir = out.join("tasks").join(name);
        if !(reuse && dir.join(store::MANIFEST_FILE).exists()) {
            let raw = out.join("raw").join(name);
            let sim = grtp::sim::simulate(preset, minutes, seed + offset, &raw, !quiet)?;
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
            "task": name, "preset": preset, "seed": seed + offset, "task_dir": dir,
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
    grtp::atomic::write_file(&summary, &serde_json::to_vec_pretty(&json)?)?;
    grtp::atomic::write_file(&out.join("demo.md"), table.as_bytes())?;
    if !quiet {
        eprintln!("{table}");
    }
    Ok(specs)
}

/// The demo: the five presets as a chain, every strategy, the report in `out`.
pub fn run_demo(a: DemoArgs, quiet: bool) -> Result<()> {
    let device = a
        .device
        .f32_device("grtp demo trains in f32; drop --precision")?;
    let minutes = a.minutes.unwrap_or(if a.full { 30.0 } else { 10.0 });
    // A scene every second (5 steps) keeps the small demo to a few thousand scenes
    // per task without shortening the recordings.
    let stride = if a.full { 1 } else { 5 };
    let tasks = demo_tasks(&a.out, minutes, stride, a.seed, quiet)?;
    if a.tasks_only {
        println!("tasks in {}", a.out.join("tasks").display());
        return Ok(());
    }
    let config = demo_config(tasks, a.seed, a.full);
    let path = a.out.join("chain.toml");
    grtp::atomic::write_file(&path, toml::to_string(&config)?.as_bytes())?;
    let config = ChainConfig::read(&path)?;
    run_chain(&config, &a.out, device, quiet)
}

/// The demo's chain config: small enough for about 20 minutes on two CPU cores, or
/// the paper's sizes with `full`.
fn demo_config(tasks: Vec<TaskSpec>, seed: u64, full: bool) -> ChainConfig {
    let (predictor, gan, divergence) = if full {
        (
            PredictorSection {
                preset: "large".into(),
                epochs: 15,
                ..PredictorSection::default()
            },
            GanSection {
                epochs: 100,
                ..GanSection::default()
            },
            DivergenceSection::default(),
        )
    } else {
        (
            PredictorSection {
                epochs: 6,
                patience: 2,
                max_train_scenes: 3000,
                ..PredictorSection::default()
            },
            GanSection {
                epochs: 4,
                batch_size: 128,
                learning_rate: 2e-4,
                critic_steps: 1,
                max_scenes: 1024,
                bank_scenes: 1024,
                ..GanSection::default()
            },
            // Fits run to early stopping (at 60 epochs they were far from converged) on
            // 5000 scenes, the size CKLD's resolution was measured with.
            DivergenceSection {
                max_fit_scenes: 5000,
                conditions: 512,
                mc_samples: 256,
                ..DivergenceSection::default()
            },
        )
    };
    ChainConfig {
        seed,
        strategies: Strategy::ALL.to_vec(),
        tasks,
        predictor,
        gan,
        baselines: StrategySettings::default(),
        divergence,
    }
}
