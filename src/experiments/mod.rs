//! Experiments: the lifelong chain run (`grtp lifelong`, `grtp demo`) from a TOML
//! chain config ([`config`], [`demo`]), its runner ([`runner`]), the continual-learning
//! metrics ([`metrics`]), its headline ([`summary`]) and its report ([`report`]); [`write_report`] writes what a
//! run reports. [`compare`] is the paper's Table II (`grtp compare`).

pub mod compare;
pub mod config;
pub mod demo;
pub mod metrics;
pub mod parallel;
pub mod report;
pub mod runner;
pub mod summary;

use crate::predictor::checkpoint::load_model;
use crate::predictor::Precision;
use crate::report::plot;
use crate::store;
use anyhow::{Context, Result};
use runner::LifelongResults;
use std::path::{Path, PathBuf};
use tch::Device;

/// Writes `results.json`, `report.md`, the chain figure and example predictions of each
/// strategy's final model on the first task into `out`; returns the files written.
pub fn write_report(results: &LifelongResults, out: &Path, device: Device) -> Result<Vec<PathBuf>> {
    let json = out.join("results.json");
    crate::atomic::write_file(&json, &serde_json::to_vec_pretty(results)?)?;
    let mut figures: Vec<(&str, String)> = Vec::new();
    let chain = out.join("rmse_through_chain.png");
    report::chain_figure(results, &chain)?;
    figures.push((
        "RMSE through the chain per task (Fig. 7)",
        "rmse_through_chain.png".into(),
    ));
    if results.ckld.is_some() {
        figures.push(("CKLD heat map", "ckld/ckld.png".into()));
    }
    let examples = out.join("examples");
    std::fs::create_dir_all(&examples)
        .with_context(|| format!("cannot create {}", examples.display()))?;
    let first = &results.config.tasks[0];
    let task = store::read_task(&first.dir(out))?;
    let mut written = vec![json, chain];
    for st in &results.strategies {
        let Some(last) = st.stages.last() else {
            continue;
        };
        let (_vs, model, _) = load_model(&last.outcome.model, device, Precision::F32)?;
        let file = format!("{}-on-{}.png", st.name.replace('+', "p"), first.name);
        let path = examples.join(&file);
        let drawn = plot::predictions(&model, &task, device, 4, &path)?;
        crate::atomic::write_file(
            &path.with_extension("json"),
            &serde_json::to_vec_pretty(&drawn)?,
        )?;
        written.push(path);
    }
    figures.push((
        "example predictions of each final model on the first task",
        "examples/".into(),
    ));
    let md = out.join("report.md");
    crate::atomic::write_file(&md, report::markdown(results, &figures).as_bytes())?;
    written.push(md);
    Ok(written)
}
