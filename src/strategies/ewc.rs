//! EWC (Kirkpatrick et al. 2017), online form: after every task the diagonal empirical
//! Fisher information of its training scenes is added to the running sum, and the
//! weights are anchored at their values after that task.

use super::{load_weights, Stage, StageOutcome};
use crate::optim::trainable;
use crate::predictor::checkpoint::load_model;
use crate::predictor::model::TaskModel;
use crate::predictor::training::{scene_losses, Regime};
use crate::predictor::Precision;
use crate::samples::{Batch, Samples};
use crate::scenes::Split;
use anyhow::{Context, Result};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use tch::{nn::VarStore, Device, Kind, Tensor};

const STATE_FILE: &str = "ewc.safetensors";
/// Scenes per Fisher mini-batch.
const FISHER_BATCH: usize = 16;

/// Fisher information and anchor weights by variable name.
struct Consolidation {
    fisher: HashMap<String, Tensor>,
    anchor: HashMap<String, Tensor>,
}

impl Consolidation {
    fn load(path: &Path, device: Device) -> Result<Consolidation> {
        let named = crate::tensor_file::TensorFile::read(path, "EWC state")?;
        let (mut fisher, mut anchor) = (HashMap::new(), HashMap::new());
        for (name, t) in named.into_tensors() {
            let t = t.to_device(device);
            if let Some(n) = name.strip_prefix("fisher/") {
                fisher.insert(n.to_string(), t);
            } else if let Some(n) = name.strip_prefix("anchor/") {
                anchor.insert(n.to_string(), t);
            }
        }
        Ok(Consolidation { fisher, anchor })
    }

    fn save(&self, path: &Path) -> Result<()> {
        let mut named: Vec<(String, &Tensor)> = Vec::new();
        for (n, t) in &self.fisher {
            named.push((format!("fisher/{n}"), t));
        }
        for (n, t) in &self.anchor {
            named.push((format!("anchor/{n}"), t));
        }
        named.sort_by(|a, b| a.0.cmp(&b.0));
        crate::atomic::write_via(path, |tmp| {
            Tensor::write_safetensors(&named, tmp)
                .with_context(|| format!("cannot write {}", tmp.display()))
        })
    }

    fn bytes(&self) -> u64 {
        let values: i64 = self
            .fisher
            .values()
            .chain(self.anchor.values())
            .map(|t| t.numel() as i64)
            .sum();
        4 * values as u64
    }
}

struct EwcRegime {
    from: Option<PathBuf>,
    lambda: f64,
    state: Option<Consolidation>,
}

impl Regime for EwcRegime {
    fn prepare(&mut self, vs: &mut VarStore) -> Result<()> {
        load_weights(vs, self.from.as_deref())
    }

    fn loss(&mut self, _model: &TaskModel, vs: &VarStore, _batch: &Batch, plain: Tensor) -> Tensor {
        let Some(state) = &self.state else {
            return plain;
        };
        let mut penalty = Tensor::zeros([], (Kind::Float, vs.device()));
        for (name, v) in trainable(vs) {
            if let (Some(f), Some(a)) = (state.fisher.get(&name), state.anchor.get(&name)) {
                penalty += (f * (&v - a).square()).sum(Kind::Float);
            }
        }
        plain + penalty * (self.lambda / 2.0)
    }
}

/// Diagonal empirical Fisher of `model` on up to `scenes` seeded training scenes:
/// the mean over mini-batches of the squared gradient of the batch loss.
fn fisher(
    model: &TaskModel,
    vs: &VarStore,
    samples: &Samples,
    scenes: usize,
    seed: u64,
) -> HashMap<String, Tensor> {
    let vars = trainable(vs);
    let mut ids: Vec<i64> = (0..samples.len() as i64).collect();
    ids.shuffle(&mut rand_chacha::ChaCha8Rng::seed_from_u64(seed));
    ids.truncate(scenes.max(1));
    let mut sums: Vec<Tensor> = vars.iter().map(|(_, v)| v.zeros_like()).collect();
    let chunks = ids.chunks(FISHER_BATCH);
    let count = chunks.len().max(1) as f64;
    for chunk in chunks {
        let b = samples.batch(chunk, vs.device());
        let l = scene_losses(model, &b).mean(Kind::Float);
        let grads = Tensor::run_backward(
            &[&l],
            &vars.iter().map(|v| &v.1).collect::<Vec<_>>(),
            false,
            false,
        );
        for (s, g) in sums.iter_mut().zip(grads) {
            *s += g.square();
        }
    }
    vars.into_iter()
        .zip(sums)
        .map(|((n, _), s)| (n, s / count))
        .collect()
}

pub(super) fn run(stage: &Stage) -> Result<StageOutcome> {
    let previous = stage.previous();
    let state = match &previous {
        Some(p) => Some(Consolidation::load(&p.join(STATE_FILE), stage.device)?),
        None => None,
    };
    let mut regime = EwcRegime {
        from: stage.previous_model(),
        lambda: stage.settings.ewc_lambda,
        state,
    };
    let model_dir = match stage.index {
        0 => stage.first_model()?,
        _ => stage.fit(&[stage.task()], &mut regime)?,
    };
    // Consolidate this task: add its Fisher, anchor at the trained weights.
    let (vs, model, _) = load_model(&model_dir, stage.device, Precision::F32)?;
    let samples = Samples::from_tasks(&[stage.task()], Split::Train, model.config.normalisation)?;
    let new = fisher(
        &model,
        &vs,
        &samples,
        stage.settings.ewc_fisher_scenes,
        stage.options().seed,
    );
    let mut fisher_sum = regime.state.map(|s| s.fisher).unwrap_or_default();
    for (n, f) in new {
        let total = match fisher_sum.remove(&n) {
            Some(old) => old + f,
            None => f,
        };
        fisher_sum.insert(n, total);
    }
    let anchor = trainable(&vs)
        .into_iter()
        .map(|(n, v)| (n, v.detach().copy()))
        .collect();
    let state = Consolidation {
        fisher: fisher_sum,
        anchor,
    };
    state.save(&stage.made_dir()?.join(STATE_FILE))?;
    Ok(StageOutcome {
        model: model_dir,
        memory_bytes: state.bytes(),
        memory: "Fisher diagonal + anchor weights".into(),
    })
}
