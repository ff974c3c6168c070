//! Evaluation and prediction with a trained model.

use super::model::TaskModel;
use crate::metrics::{ErrorReport, HorizonErrors};
use crate::samples::Samples;
use crate::scenes::Split;
use crate::store::Task;
use anyhow::{ensure, Context, Result};
use std::path::Path;
use tch::{Device, Kind, Tensor};

/// Predicted and true futures `[S, future, 2]` of every scene of `samples`, in metres
/// in each scene's frame, on the CPU; computed in batches of `batch_size`.
pub fn predict_samples(
    model: &TaskModel,
    samples: &Samples,
    device: Device,
    batch_size: usize,
) -> (Tensor, Tensor) {
    let ids: Vec<i64> = (0..samples.len() as i64).collect();
    let (mut preds, mut truths) = (Vec::new(), Vec::new());
    tch::no_grad(|| {
        for chunk in ids.chunks(batch_size.max(1)) {
            let b = samples.batch(chunk, device);
            let scale = b.scale.unsqueeze(1);
            preds.push((model.forward(&b) * &scale).to_device(Device::Cpu));
            truths.push((&b.fut * &scale).to_device(Device::Cpu));
        }
    });
    (Tensor::cat(&preds, 0), Tensor::cat(&truths, 0))
}

/// Errors per horizon of `model` on `samples`, in metres.
pub fn errors(
    model: &TaskModel,
    samples: &Samples,
    device: Device,
    batch_size: usize,
) -> Result<HorizonErrors> {
    let steps = model.config.future as usize;
    let mut errors = HorizonErrors::new(steps);
    if samples.is_empty() {
        return Ok(errors);
    }
    let (pred, truth) = predict_samples(model, samples, device, batch_size);
    let (p, t) = (
        Vec::<f32>::try_from(pred.flatten(0, -1))?,
        Vec::<f32>::try_from(truth.flatten(0, -1))?,
    );
    for (p, t) in p.chunks(steps * 2).zip(t.chunks(steps * 2)) {
        errors.add(p, t)?;
    }
    Ok(errors)
}

/// Errors of `model` on `task`'s `split` (the test split, but for choices made on
/// validation), in metres.
pub fn evaluate(
    model: &TaskModel,
    task: &Task,
    split: Split,
    device: Device,
) -> Result<ErrorReport> {
    let samples = Samples::from_tasks(&[task], split, model.config.normalisation)?;
    ensure!(
        !samples.is_empty(),
        "task {} has no {} scenes",
        task.manifest.name,
        split.name()
    );
    Ok(errors(model, &samples, device, 1024)?.report(task.manifest.scene_params.rate_hz))
}

/// Writes the model's test-split predictions of `task` to a safetensors file: `pred`
/// and `truth` `[S, future, 2]` in metres in each scene's frame, and `scene` `[S]`, the
/// scene indices within the task.
pub fn predict(model: &TaskModel, task: &Task, device: Device, out: &Path) -> Result<usize> {
    let samples = Samples::from_tasks(&[task], Split::Test, model.config.normalisation)?;
    ensure!(
        !samples.is_empty(),
        "task {} has no test scenes",
        task.manifest.name
    );
    let (pred, truth) = predict_samples(model, &samples, device, 1024);
    let n = samples.len() as i64;
    let first = task.split_range(Split::Test).start as i64;
    let scene = Tensor::arange_start(first, first + n, (Kind::Int64, Device::Cpu));
    crate::atomic::write_via(out, |tmp| {
        Tensor::write_safetensors(
            &[("pred", &pred), ("truth", &truth), ("scene", &scene)],
            tmp,
        )
        .with_context(|| format!("cannot write {}", tmp.display()))
    })?;
    Ok(n as usize)
}
