//! `grtp divergence`: the CKLD matrix of N tasks.

use super::DeviceArgs;
use anyhow::Result;
use clap::Args;
use grtp::divergence::condition::ConditionParams;
use grtp::divergence::mdn::FitOptions;
use grtp::divergence::{self, DivergenceOptions};
use grtp::store;
use std::path::PathBuf;

/// Arguments of `grtp divergence` (defaults: the paper's settings, see
/// [`DivergenceOptions::default`]).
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
    /// Vehicles in the Laplacian, target included (n_v).
    #[arg(long, default_value_t = ConditionParams::default().vehicles)]
    nv: usize,
    /// Eigenvectors of the largest eigenvalues kept (k).
    #[arg(long, default_value_t = ConditionParams::default().eigenvectors)]
    eigenvectors: usize,
    /// Time decay λ of the Laplacian's distance weights.
    #[arg(long, default_value_t = ConditionParams::default().decay)]
    decay: f64,
    /// Gaussian components of each MDN.
    #[arg(long, default_value_t = DivergenceOptions::default().components)]
    components: i64,
    /// Width of the MDN's two tanh layers.
    #[arg(long, default_value_t = DivergenceOptions::default().hidden)]
    hidden: i64,
    /// Floor added to every σ (normalised units).
    #[arg(long, default_value_t = DivergenceOptions::default().min_sigma)]
    min_sigma: f64,
    /// Most MDN epochs.
    #[arg(long, default_value_t = DivergenceOptions::default().fit.epochs)]
    epochs: usize,
    /// Early stopping: epochs without a better validation NLL.
    #[arg(long, default_value_t = DivergenceOptions::default().fit.patience)]
    patience: usize,
    /// MDN batch size.
    #[arg(long, default_value_t = DivergenceOptions::default().fit.batch_size)]
    batch_size: usize,
    /// MDN Adam learning rate.
    #[arg(long = "mdn-lr", default_value_t = DivergenceOptions::default().fit.learning_rate)]
    lr: f64,
    /// Weight of the L2-norm penalty on the MDN heads (the reference's 0.1).
    #[arg(long, default_value_t = DivergenceOptions::default().fit.head_l2)]
    head_l2: f64,
    /// Global gradient-norm clip of the MDN fit (0: none, as the reference).
    #[arg(long, default_value_t = DivergenceOptions::default().fit.clip_norm)]
    clip: f64,
    /// Training and validation scenes per task for the fit (seeded random subsets; 0: all).
    #[arg(long, default_value_t = DivergenceOptions::default().max_fit_scenes)]
    max_fit_scenes: usize,
    /// Test conditions per task the CKLD is averaged over (seeded subset; 0: all).
    #[arg(long, default_value_t = DivergenceOptions::default().conditions)]
    conditions: usize,
    /// Monte-Carlo samples per condition.
    #[arg(long, default_value_t = DivergenceOptions::default().mc_samples)]
    mc_samples: i64,
    /// Also fit each task's two halves (alternate twentieths of its scenes in time order)
    /// and report the CKLD between them: the floor a perfect copy of the task would
    /// score, so the matrix's resolution. Two more fits per task.
    #[arg(long)]
    floor: bool,
    /// Seed of the MDN initialisation, batch order, subsets and Monte-Carlo draws.
    #[arg(long, default_value_t = DivergenceOptions::default().fit.seed)]
    seed: u64,
    #[command(flatten)]
    device: DeviceArgs,
}

impl DivergenceArgs {
    fn options(&self) -> DivergenceOptions {
        DivergenceOptions {
            condition: ConditionParams {
                vehicles: self.nv,
                eigenvectors: self.eigenvectors,
                decay: self.decay,
                ..ConditionParams::default()
            },
            hidden: self.hidden,
            components: self.components,
            min_sigma: self.min_sigma,
            fit: FitOptions {
                epochs: self.epochs,
                patience: self.patience,
                batch_size: self.batch_size,
                learning_rate: self.lr,
                head_l2: self.head_l2,
                clip_norm: self.clip,
                seed: self.seed,
            },
            max_fit_scenes: self.max_fit_scenes,
            conditions: self.conditions,
            mc_samples: self.mc_samples,
        }
    }
}

/// Runs `grtp divergence`.
pub fn run(a: DivergenceArgs, quiet: bool) -> Result<()> {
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
    let mut report = divergence::divergence(&refs, &cache, &a.options(), device, quiet)?;
    if a.floor {
        report.add_floors(&refs, &cache, device, quiet)?;
    }
    let files = divergence::write_report(&report, &a.out)?;
    print!("{}", report.markdown_table());
    if let Some(warning) = report.convergence_warning("--epochs") {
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
