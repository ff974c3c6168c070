//! `grtp lifelong` (a chain config) and `grtp demo` (the built-in chain).

use crate::DeviceArgs;
use anyhow::Result;
use clap::Args;
use grtp::experiments::config::ChainConfig;
use grtp::experiments::demo::{self, DemoSize};
use grtp::experiments::parallel::{Jobs, Workers};
use grtp::experiments::runner::{self, Scope};
use grtp::experiments::write_report;
use grtp::strategies::Strategy;
use std::path::{Path, PathBuf};
use std::process::Command;

#[derive(Args)]
pub struct LifelongArgs {
    /// Chain config (TOML; see README "Lifelong runs").
    #[arg(long)]
    config: PathBuf,
    /// Run directory (resumed when it holds an unfinished run of the same config).
    #[arg(long)]
    out: PathBuf,
    /// Run only these strategies' stages (comma-separated, e.g. `ER,A-GEM`), as one of
    /// several jobs on the same --out; no report (merge with --report-only).
    #[arg(long, value_delimiter = ',', conflicts_with = "report_only")]
    only: Vec<String>,
    /// Train nothing: write the report from the stage results that --only jobs left
    /// in --out (refused, naming them, while any stage is missing).
    #[arg(long)]
    report_only: bool,
    /// --only as a job of a run that another grtp process leads (and has cleaned).
    #[arg(long, hide = true, requires = "only")]
    job: bool,
    #[command(flatten)]
    jobs: JobsArgs,
    #[command(flatten)]
    device: DeviceArgs,
}

/// How many processes a chain trains in.
#[derive(Args)]
pub struct JobsArgs {
    /// Strategies trained at once, each job a process with an even share of --threads
    /// (0: one job per thread on a CPU, where a second libtorch thread gains little,
    /// and one on a GPU).
    #[arg(long, default_value_t = 0)]
    jobs: usize,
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
    jobs: JobsArgs,
    #[command(flatten)]
    device: DeviceArgs,
}

/// Runs the chain of a config file and writes its report.
pub fn run(a: LifelongArgs, quiet: bool) -> Result<()> {
    let device = a
        .device
        .f32_device("grtp lifelong trains in f32; drop --precision")?;
    let config = ChainConfig::read(&a.config)?;
    let scope = if a.report_only {
        Scope::ReportOnly
    } else if a.only.is_empty() {
        Scope::All
    } else {
        let list = a
            .only
            .iter()
            .map(|n| Strategy::from_name(n).map_err(|e| anyhow::anyhow!("--only: {e}")))
            .collect::<Result<_>>()?;
        if a.job {
            Scope::Job(list)
        } else {
            Scope::Only(list)
        }
    };
    let run = Run {
        config_file: &a.config,
        out: &a.out,
        jobs: a.jobs.jobs,
        threads: a.device.threads,
    };
    run.chain(&config, &scope, device, quiet)
}

/// Where a chain runs, from the command line.
struct Run<'a> {
    config_file: &'a Path,
    out: &'a Path,
    /// `--jobs` and `--threads` as given.
    jobs: usize,
    threads: usize,
}

impl Run<'_> {
    /// A child job: `program` (this one) running `strategies` of the same chain on
    /// `threads` threads, quietly.
    fn worker(
        &self,
        program: &Path,
        strategies: &[Strategy],
        threads: usize,
        device: tch::Device,
    ) -> Command {
        let names: Vec<&str> = strategies.iter().map(|s| s.name()).collect();
        let mut c = Command::new(program);
        c.args(["-q", "lifelong", "--config"])
            .arg(self.config_file)
            .arg("--out")
            .arg(self.out)
            .args(["--only", &names.join(","), "--job", "--jobs", "1"])
            .args(["--threads", &threads.to_string()])
            .args(["--device", if device.is_cuda() { "cuda" } else { "cpu" }]);
        c
    }

    fn chain(
        &self,
        config: &ChainConfig,
        scope: &Scope,
        device: tch::Device,
        quiet: bool,
    ) -> Result<()> {
        let jobs = Jobs::resolve(self.jobs, self.threads, device);
        let program = std::env::current_exe().map_err(|e| {
            grtp::error::failure(format!("cannot find this program to start its jobs: {e}"))
        })?;
        let command = |s: &[Strategy], threads| self.worker(&program, s, threads, device);
        let workers = Workers {
            jobs,
            command: &command,
        };
        let out = self.out;
        let Some(results) = runner::run(config, out, scope, device, quiet, Some(&workers))? else {
            println!(
                "stages done in {}; merge every job's with `grtp lifelong --report-only`",
                out.display()
            );
            return Ok(());
        };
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
}

/// The demo: the five presets as a chain, every strategy, the report in `out`.
pub fn run_demo(a: DemoArgs, quiet: bool) -> Result<()> {
    let device = a
        .device
        .f32_device("grtp demo trains in f32; drop --precision")?;
    let size = DemoSize {
        minutes: a.minutes.unwrap_or(if a.full { 30.0 } else { 10.0 }),
        full: a.full,
        seed: a.seed,
    };
    if a.tasks_only {
        let (_, table) = demo::tasks(&a.out, &size, quiet)?;
        print!("{table}");
        println!("tasks in {}", a.out.join("tasks").display());
        return Ok(());
    }
    let (config, table) = demo::prepare(&a.out, &size, quiet)?;
    if !quiet {
        eprintln!("{table}");
    }
    let run = Run {
        config_file: &a.out.join("chain.toml"),
        out: &a.out,
        jobs: a.jobs.jobs,
        threads: a.device.threads,
    };
    run.chain(&config, &Scope::All, device, quiet)
}
