//! `grtp divergence`: the CKLD matrix of N tasks.

use super::DeviceArgs;
use anyhow::Result;
use clap::Args;
use grtp::divergence;
use grtp::divergence::settings::DivergenceSettings;
use grtp::store;
use std::path::PathBuf;

/// Arguments of `grtp divergence`.
#[derive(Args)]
pub struct DivergenceArgs {
    /// Task directories (two or more for a useful matrix).
    #[arg(required = true)]
    tasks: Vec<PathBuf>,
    /// Output directory: ckld.json, ckld.md, ckld.png and the fitted MDNs (mdn/).
    #[arg(long)]
    out: PathBuf,
    /// Folder of cached MDN fits (default: OUT/mdn); fits with the same task and
    /// settings are reused.
    #[arg(long)]
    mdn_cache: Option<PathBuf>,
    #[command(flatten)]
    ckld: DivergenceSettings,
    /// Also fit each task's two halves (alternate twentieths of its scenes in time order)
    /// and report the CKLD between them: the floor a perfect copy of the task would
    /// score, so the matrix's resolution. Two more fits per task.
    #[arg(long)]
    floor: bool,
    /// Seed of the MDN initialisation, batch order, subsets and Monte-Carlo draws.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[command(flatten)]
    device: DeviceArgs,
}

/// Runs `grtp divergence`.
pub fn run(a: DivergenceArgs, quiet: bool) -> Result<()> {
    let opts = a.ckld.check(a.seed)?;
    let device = a
        .device
        .f32_device("--precision does not apply to divergence (it runs in f32 / f64)")?;
    let tasks = super::read_tasks(&a.tasks)?;
    let cache = a
        .mdn_cache
        .clone()
        .unwrap_or_else(|| divergence::cache_in(&a.out));
    let started = std::time::Instant::now();
    let refs: Vec<&store::Task> = tasks.iter().collect();
    let mut report = divergence::divergence(&refs, &cache, &opts, device, quiet)?;
    if a.floor {
        report.add_floors(&refs, &cache, device, quiet)?;
    }
    let files = divergence::write_report(&report, &a.out)?;
    print!("{}", report.markdown_table());
    if let Some(warning) = report.convergence_warning("--mdn-epochs") {
        eprintln!("{warning}");
    }
    println!(
        "MDN fits {:.1} s, CKLD {:.1} s, total {:.1} s → {}",
        report.fit_seconds,
        report.ckld_seconds,
        started.elapsed().as_secs_f64(),
        files
            .iter()
            .map(|f| f.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(())
}
