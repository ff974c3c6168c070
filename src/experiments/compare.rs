//! `grtp compare`: the paper's Table II on any tasks. Every contender (the two
//! constant-velocity baselines, S-LSTM, CS-LSTM and the task model in both sizes) is
//! trained on each task's training split with the same settings, early-stopped on its
//! validation split and evaluated on its test split.

use crate::baseline::{self, CvParams, CvVariant};
use crate::metrics::ErrorReport;
use crate::predictor::checkpoint::load_model;
use crate::predictor::inference::evaluate;
use crate::predictor::model::{Architecture, ModelConfig, Output, Pooling};
use crate::predictor::settings::TrainOptions;
use crate::predictor::training::train;
use crate::predictor::Precision;
use crate::scenes::Split;
use crate::store::Task;
use anyhow::{ensure, Result};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use tch::Device;

/// One row of Table II.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Contender {
    /// Constant velocity of the last 0.4 s.
    CvPlain,
    /// Constant-velocity Kalman filter.
    CvKalman,
    /// S-LSTM (social grid, fully connected pooling), CS-LSTM's widths.
    SLstm,
    /// CS-LSTM (convolutional social pooling), its own widths.
    CsLstm,
    /// The GRTP task model, `small` preset.
    GrtpSmall,
    /// The GRTP task model, `large` preset.
    GrtpLarge,
}

impl Contender {
    /// Every contender, in Table II's order.
    pub const ALL: [Contender; 6] = [
        Contender::CvPlain,
        Contender::CvKalman,
        Contender::SLstm,
        Contender::CsLstm,
        Contender::GrtpSmall,
        Contender::GrtpLarge,
    ];

    /// Name as written in tables and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Contender::CvPlain => "cv-plain",
            Contender::CvKalman => "cv-kalman",
            Contender::SLstm => "s-lstm",
            Contender::CsLstm => "cs-lstm",
            Contender::GrtpSmall => "grtp-small",
            Contender::GrtpLarge => "grtp-large",
        }
    }

    /// The constant-velocity variant of a CV contender.
    pub fn cv(self) -> Option<CvVariant> {
        match self {
            Contender::CvPlain => Some(CvVariant::Plain),
            Contender::CvKalman => Some(CvVariant::Kalman),
            _ => None,
        }
    }

    /// The model of a learned contender, with `like`'s normalisation. The task model
    /// also takes `like`'s pooling and output; S-LSTM and CS-LSTM output positions, as
    /// published.
    pub fn model(self, like: &ModelConfig) -> Result<Option<ModelConfig>> {
        let (architecture, preset) = match self {
            Contender::CvPlain | Contender::CvKalman => return Ok(None),
            Contender::SLstm => (Architecture::SLstm, "small"),
            Contender::CsLstm => (Architecture::CsLstm, "small"),
            Contender::GrtpSmall => (Architecture::Grtp, "small"),
            Contender::GrtpLarge => (Architecture::Grtp, "large"),
        };
        let (pooling, output) = match architecture {
            Architecture::Grtp => (like.pooling, like.output),
            Architecture::CsLstm | Architecture::SLstm => (Pooling::Mean, Output::Positions),
        };
        Ok(Some(ModelConfig {
            architecture,
            pooling,
            normalisation: like.normalisation,
            output,
            ..ModelConfig::preset(preset)?
        }))
    }
}

/// One contender on one task.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Entry {
    /// Task name.
    pub task: String,
    /// Which contender.
    pub contender: Contender,
    /// Test-split errors (m).
    pub test: ErrorReport,
    /// Best epoch and epochs trained (learned contenders).
    pub epochs: Option<(usize, usize)>,
    /// Training seconds summed over its epochs (learned contenders).
    pub train_seconds: Option<f64>,
    /// Model directory (learned contenders).
    pub model: Option<PathBuf>,
}

/// Table II: every contender on every task.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Table2 {
    /// Tasks, in the order given.
    pub tasks: Vec<String>,
    /// Contenders, in the order given.
    pub contenders: Vec<Contender>,
    /// Training settings of the learned contenders (the model field is the template
    /// whose normalisation and pooling they share).
    pub train: TrainOptions,
    /// One entry per task and contender, task-major.
    pub entries: Vec<Entry>,
}

impl Table2 {
    /// The entries of `task`.
    pub fn of_task<'a>(&'a self, task: &'a str) -> impl Iterator<Item = &'a Entry> + 'a {
        self.entries.iter().filter(move |e| e.task == task)
    }

    /// The lowest RMSE at the last horizon among the CV contenders of `task`.
    pub fn best_cv_m(&self, task: &str) -> Option<f64> {
        self.of_task(task)
            .filter(|e| e.contender.cv().is_some())
            .filter_map(|e| e.test.rmse_m.last().copied())
            .min_by(f64::total_cmp)
    }

    /// One Markdown table per task: RMSE at 1–5 s, ADE, FDE, the last step's RMSE per
    /// axis, the change against the best CV at the last horizon, and training time.
    pub fn markdown(&self) -> String {
        let mut s = String::from("# Table II: prediction errors on the test splits\n");
        let t = &self.train;
        let _ = writeln!(
            s,
            "\nLearned models: at most {} epochs, batch {}, Adam {} (×{} after an epoch without \
             progress), clip {}, patience {}, seed {}, {:?} normalisation.",
            t.epochs,
            t.batch_size,
            t.learning_rate,
            t.lr_decay,
            t.clip_norm,
            t.patience,
            t.seed,
            t.model.normalisation
        );
        for task in &self.tasks {
            let entries: Vec<&Entry> = self.of_task(task).collect();
            let Some(first) = entries.first() else {
                continue;
            };
            let scenes = first.test.scenes;
            let _ = writeln!(s, "\n## {task} ({scenes} test scenes)\n");
            let horizons = &first.test.horizons_s;
            let _ = write!(s, "| model |");
            for h in horizons {
                let _ = write!(s, " {h} s |");
            }
            let _ = writeln!(
                s,
                " ADE | FDE | lat. / lon. at end | vs best CV | epochs | train s |"
            );
            let _ = writeln!(s, "|---|{}", "---:|".repeat(horizons.len() + 6));
            let cv = self.best_cv_m(task);
            for e in entries {
                let _ = write!(s, "| {} |", e.contender.name());
                for r in &e.test.rmse_m {
                    let _ = write!(s, " {r:.2} |");
                }
                let ax = e.test.final_per_axis.rmse_m;
                let vs = match (cv, e.test.rmse_m.last()) {
                    (Some(c), Some(r)) if c > 0.0 => format!("{:+.1} %", 100.0 * (r / c - 1.0)),
                    _ => "–".into(),
                };
                let epochs = e
                    .epochs
                    .map_or("–".into(), |(best, of)| format!("{best} of {of}"));
                let secs = e.train_seconds.map_or("–".into(), |x| format!("{x:.0}"));
                let _ = writeln!(
                    s,
                    " {:.2} | {:.2} | {:.2} / {:.2} | {vs} | {epochs} | {secs} |",
                    e.test.ade_m, e.test.fde_m, ax[0], ax[1]
                );
            }
        }
        s
    }
}

/// Trains (or resumes, or reuses when finished) and evaluates every contender of
/// `contenders` on every task of `tasks`, models under `out/models/TASK/CONTENDER`.
/// Learned contenders train with `train` (its model gives the shared normalisation
/// and pooling).
pub fn run(
    tasks: &[Task],
    contenders: &[Contender],
    train_opts: &TrainOptions,
    out: &Path,
    device: Device,
    quiet: bool,
) -> Result<Table2> {
    ensure!(!tasks.is_empty(), "no task given (use --task TASK)");
    ensure!(!contenders.is_empty(), "no model given (use --models)");
    let mut entries = Vec::new();
    for task in tasks {
        let name = &task.manifest.name;
        for &c in contenders {
            let entry = if let Some(variant) = c.cv() {
                Entry {
                    task: name.clone(),
                    contender: c,
                    test: baseline::evaluate(task, Split::Test, variant, &CvParams::default())?,
                    epochs: None,
                    train_seconds: None,
                    model: None,
                }
            } else {
                let model = c
                    .model(&train_opts.model)?
                    .expect("learned contenders have a model");
                let opts = TrainOptions {
                    model,
                    ..train_opts.clone()
                };
                let dir = out.join("models").join(name).join(c.name());
                if !quiet {
                    eprintln!("{name}: training {}", c.name());
                }
                let card = train(std::slice::from_ref(task), &dir, &opts, device, quiet)?;
                let (_vs, m, _) = load_model(&dir, device, Precision::F32)?;
                Entry {
                    task: name.clone(),
                    contender: c,
                    test: evaluate(&m, task, Split::Test, device)?,
                    epochs: Some((card.epoch, card.log.len())),
                    train_seconds: Some(card.log.iter().map(|l| l.seconds).sum()),
                    model: Some(dir),
                }
            };
            if !quiet {
                eprintln!(
                    "{name}: {} RMSE at 5 s {:.3} m",
                    c.name(),
                    entry.test.last_rmse_m()
                );
            }
            entries.push(entry);
        }
    }
    Ok(Table2 {
        tasks: tasks.iter().map(|t| t.manifest.name.clone()).collect(),
        contenders: contenders.to_vec(),
        train: train_opts.clone(),
        entries,
    })
}

/// Writes `table2.json`, `table2.md` and `rmse_by_horizon.png` of `table` into `out`;
/// returns the files written.
pub fn write(table: &Table2, out: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(out)
        .map_err(|e| anyhow::anyhow!("cannot create {}: {e}", out.display()))?;
    let json = out.join("table2.json");
    crate::atomic::write_file(&json, &serde_json::to_vec_pretty(table)?)?;
    let md = out.join("table2.md");
    let mut text = table.markdown();
    let _ = writeln!(
        text,
        "\n![RMSE against horizon per task](rmse_by_horizon.png)"
    );
    crate::atomic::write_file(&md, text.as_bytes())?;
    let png = out.join("rmse_by_horizon.png");
    let panels: Vec<crate::report::horizon::Panel> = table
        .tasks
        .iter()
        .map(|t| crate::report::horizon::Panel {
            title: t.clone(),
            lines: table
                .of_task(t)
                .map(|e| (e.contender.name().to_string(), e.test.clone()))
                .collect(),
        })
        .collect();
    crate::report::horizon::figure(&panels, &png)?;
    Ok(vec![json, md, png])
}
