//! Evaluation and prediction with a trained model.

use super::data::Samples;
use super::model::TaskModel;
use super::training::errors;
use crate::metrics::ErrorReport;
use crate::scenes::Split;
use crate::store::Task;
use anyhow::{ensure, Context, Result};
use std::path::Path;
use tch::{Device, Kind, Tensor};

/// Test-split errors of `model` on `task`, in metres.
pub fn evaluate(model: &TaskModel, task: &Task, device: Device) -> Result<ErrorReport> {
    let samples = Samples::from_tasks(&[task], Split::Test)?;
    ensure!(
        !samples.is_empty(),
        "task {} has no test scenes",
        task.manifest.name
    );
    Ok(errors(model, &samples, device, 1024)?.report(task.manifest.scene_params.rate_hz))
}

/// Writes the model's test-split predictions of `task` to a safetensors file: `pred`
/// and `truth` `[S, future, 2]` in metres in each scene's frame, and `scene` `[S]`, the
/// scene indices within the task.
pub fn predict(model: &TaskModel, task: &Task, device: Device, out: &Path) -> Result<usize> {
    let samples = Samples::from_tasks(&[task], Split::Test)?;
    ensure!(
        !samples.is_empty(),
        "task {} has no test scenes",
        task.manifest.name
    );
    let ids: Vec<i64> = (0..samples.len() as i64).collect();
    let (mut preds, mut truths) = (Vec::new(), Vec::new());
    tch::no_grad(|| {
        for chunk in ids.chunks(1024) {
            let b = samples.batch(chunk, device);
            let scale = b.scale.unsqueeze(1);
            preds.push((model.forward(&b.hist, &b.nbrs, &b.owner) * &scale).to_device(Device::Cpu));
            truths.push((&b.fut * &scale).to_device(Device::Cpu));
        }
    });
    let first = task.split_range(Split::Test).start as i64;
    let scene = Tensor::arange_start(first, first + ids.len() as i64, (Kind::Int64, Device::Cpu));
    let (pred, truth) = (Tensor::cat(&preds, 0), Tensor::cat(&truths, 0));
    let tmp = out.with_file_name(format!(".{}.tmp.safetensors", std::process::id()));
    Tensor::write_safetensors(
        &[("pred", &pred), ("truth", &truth), ("scene", &scene)],
        &tmp,
    )
    .with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, out).with_context(|| format!("cannot write {}", out.display()))?;
    Ok(ids.len())
}
