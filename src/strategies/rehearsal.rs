//! Replay from a buffer of real scenes of earlier tasks, filled by reservoir sampling
//! over every training scene seen and capped at the memory budget in bytes:
//! ER (random replay), DER++ (Buzzega et al. 2020: replay with the model's outputs
//! stored when the scene entered the buffer), MIR (Aljundi et al. 2019: replay the
//! buffer scenes whose loss a virtual update on the new batch would increase most) and
//! A-GEM (Chaudhry et al. 2019: the new batch's gradient, projected so that it does not
//! raise the loss of a reference batch from the buffer).

use super::{load_weights, Stage, StageOutcome, Strategy};
use crate::optim::trainable;
use crate::predictor::checkpoint::load_model;
use crate::predictor::inference::predict_samples;
use crate::predictor::model::TaskModel;
use crate::predictor::training::{scene_losses, Regime};
use crate::predictor::Precision;
use crate::samples::{Batch, Normalisation, Samples};
use crate::scenes::Split;
use crate::store::Task;
use crate::tensor_file::TensorFile;
use anyhow::{Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use tch::{nn::VarStore, Device, Kind, Tensor};

const BUFFER_FILE: &str = "buffer.json";
const OUTPUTS_FILE: &str = "buffer-outputs.safetensors";

/// Which training scenes the buffer holds: (task index, scene index within the task's
/// training split), sorted, plus the reservoir's count of scenes seen.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct Reservoir {
    items: Vec<(usize, i64)>,
    seen: u64,
    capacity: usize,
}

/// Bytes one buffered scene takes: its normalised sample tensors (and, for DER++, its
/// stored outputs).
fn scene_bytes(samples: &Samples, scene: i64, with_outputs: bool) -> u64 {
    let s = scene as usize;
    let (h, f) = (samples.hist.size()[1] as u64, samples.fut.size()[1] as u64);
    let nbrs = (samples.nbr_offsets[s + 1] - samples.nbr_offsets[s]) as u64;
    let outputs = if with_outputs { 2 * f } else { 0 };
    4 * (2 * h + 2 * f + 2 + 2 * h * nbrs + outputs) + 8
}

impl Reservoir {
    /// Streams the training scenes of task `task` through Algorithm R, then drops
    /// random items until the buffer fits `budget` bytes.
    fn insert_task(
        &mut self,
        task: usize,
        train: &[Samples],
        budget: u64,
        with_outputs: bool,
        rng: &mut ChaCha8Rng,
    ) {
        if self.capacity == 0 {
            let per_scene = (0..train[task].len() as i64)
                .map(|s| scene_bytes(&train[task], s, with_outputs))
                .sum::<u64>()
                / train[task].len().max(1) as u64;
            self.capacity = (budget / per_scene.max(1)) as usize;
        }
        for scene in 0..train[task].len() as i64 {
            self.seen += 1;
            if self.items.len() < self.capacity {
                self.items.push((task, scene));
            } else {
                let slot = rng.random_range(0..self.seen);
                if (slot as usize) < self.capacity {
                    self.items[slot as usize] = (task, scene);
                }
            }
        }
        let mut total = self.bytes(train, with_outputs);
        while total > budget && !self.items.is_empty() {
            let (t, s) = self
                .items
                .swap_remove(rng.random_range(0..self.items.len()));
            total -= scene_bytes(&train[t], s, with_outputs);
        }
        self.items.sort_unstable();
    }

    /// The buffered scenes as one sample set, in item order.
    fn samples(&self, train: &[Samples]) -> Result<Option<Samples>> {
        let parts: Vec<Samples> = (0..train.len())
            .filter_map(|t| {
                let ids: Vec<i64> = self
                    .items
                    .iter()
                    .filter(|i| i.0 == t)
                    .map(|i| i.1)
                    .collect();
                (!ids.is_empty()).then(|| train[t].select(&ids))
            })
            .collect();
        Samples::concat(&parts)
    }

    fn bytes(&self, train: &[Samples], with_outputs: bool) -> u64 {
        self.items
            .iter()
            .map(|&(t, s)| scene_bytes(&train[t], s, with_outputs))
            .sum()
    }
}

struct Rehearsal {
    strategy: Strategy,
    from: Option<PathBuf>,
    buffer: Option<Samples>,
    /// DER++: stored outputs of the buffered scenes, `[n, future, 2]` normalised.
    outputs: Option<Tensor>,
    batch_size: usize,
    alpha: f64,
    beta: f64,
    candidates: usize,
    virtual_lr: f64,
    rng: ChaCha8Rng,
}

impl Rehearsal {
    /// `n` buffer positions drawn uniformly from `0..len` (`len` ≥ 1).
    fn draw(&mut self, n: usize, len: usize) -> Vec<i64> {
        (0..n)
            .map(|_| self.rng.random_range(0..len) as i64)
            .collect()
    }

    /// MIR: the `batch_size` of `candidates` whose loss grows most under a virtual
    /// SGD step on the new batch's loss `plain` (weights restored exactly afterwards;
    /// `plain`'s graph is consumed).
    fn most_interfered(
        &mut self,
        model: &TaskModel,
        vs: &VarStore,
        plain: &Tensor,
        buffer: &Samples,
    ) -> Vec<i64> {
        let ids = self.draw(self.candidates * self.batch_size, buffer.len());
        let device = vs.device();
        let cand = buffer.batch(&ids, device);
        let vars = trainable(vs);
        let refs: Vec<&Tensor> = vars.iter().map(|v| &v.1).collect();
        let grads = Tensor::run_backward(&[plain], &refs, false, false);
        let increase = tch::no_grad(|| {
            let before = scene_losses(model, &cand);
            let saved: Vec<Tensor> = refs.iter().map(|v| v.copy()).collect();
            for (v, g) in refs.iter().zip(&grads) {
                let mut v = v.shallow_clone();
                let _ = v.g_sub_(&(g * self.virtual_lr));
            }
            let after = scene_losses(model, &cand);
            for (v, s) in refs.iter().zip(&saved) {
                let mut v = v.shallow_clone();
                v.copy_(s);
            }
            after - before
        });
        let k = self.batch_size.min(ids.len()) as i64;
        let (_, top) = increase.topk(k, 0, true, true);
        let top = Vec::<i64>::try_from(top.to_device(Device::Cpu)).unwrap_or_default();
        top.into_iter().map(|i| ids[i as usize]).collect()
    }
}

impl Regime for Rehearsal {
    fn prepare(&mut self, vs: &mut VarStore) -> Result<()> {
        load_weights(vs, self.from.as_deref())
    }

    fn start_epoch(&mut self, epoch_seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(epoch_seed ^ 0x5EED_5EED);
    }

    fn loss(&mut self, model: &TaskModel, vs: &VarStore, batch: &Batch, plain: Tensor) -> Tensor {
        let Some(buffer) = self.buffer.take() else {
            return plain;
        };
        let device = vs.device();
        let total = match self.strategy {
            Strategy::DerPp => {
                let ids = self.draw(self.batch_size, buffer.len());
                let b = buffer.batch(&ids, device);
                let idx = Tensor::from_slice(&ids).to_device(device);
                let stored = self
                    .outputs
                    .as_ref()
                    .expect("DER++ keeps outputs")
                    .index_select(0, &idx);
                let logits = (model.forward(&b) - stored)
                    .square()
                    .sum_dim_intlist([2i64].as_slice(), false, Kind::Float)
                    .mean(Kind::Float);
                let labels = buffer.batch(&self.draw(self.batch_size, buffer.len()), device);
                let replay = scene_losses(model, &labels).mean(Kind::Float);
                &plain + logits * self.alpha + replay * self.beta
            }
            Strategy::AGem => {
                let ids = self.draw(self.batch_size, buffer.len());
                let reference = scene_losses(model, &buffer.batch(&ids, device)).mean(Kind::Float);
                projected_loss(plain, &reference, vs)
            }
            Strategy::Mir => {
                let ids = self.most_interfered(model, vs, &plain, &buffer);
                // The virtual step changed the weights in place (then restored them),
                // so the new batch's loss is recomputed for the real step.
                let fresh = scene_losses(model, batch).mean(Kind::Float);
                let replay = scene_losses(model, &buffer.batch(&ids, device)).mean(Kind::Float);
                (fresh + replay) * 0.5
            }
            _ => {
                let ids = self.draw(self.batch_size, buffer.len());
                let replay = scene_losses(model, &buffer.batch(&ids, device)).mean(Kind::Float);
                (&plain + replay) * 0.5
            }
        };
        self.buffer = Some(buffer);
        total
    }
}

/// A-GEM's projection of the gradient `g` away from the reference gradient `g_ref`:
/// `g − (g·g_ref / g_ref·g_ref) g_ref` where `g·g_ref < 0`, else `g` unchanged. The
/// result never raises the reference loss to first order: `g̃·g_ref ≥ 0`.
fn project(g: &[Tensor], g_ref: &[Tensor]) -> Vec<Tensor> {
    let dot = |a: &[Tensor], b: &[Tensor]| -> f64 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x * y).sum(Kind::Double).double_value(&[]))
            .sum()
    };
    let (along, norm) = (dot(g, g_ref), dot(g_ref, g_ref));
    if along >= 0.0 || norm == 0.0 {
        return g.iter().map(Tensor::shallow_clone).collect();
    }
    let c = along / norm;
    g.iter().zip(g_ref).map(|(x, r)| x - r * c).collect()
}

/// A loss whose value is `plain`'s and whose gradient is A-GEM's [`project`]ion of
/// `plain`'s gradient against `reference`'s (both graphs are consumed).
fn projected_loss(plain: Tensor, reference: &Tensor, vs: &VarStore) -> Tensor {
    let vars = trainable(vs);
    let refs: Vec<&Tensor> = vars.iter().map(|v| &v.1).collect();
    let g = Tensor::run_backward(&[&plain], &refs, false, false);
    let g_ref = Tensor::run_backward(&[reference], &refs, false, false);
    let projected = project(&g, &g_ref);
    // Σ θ·g̃ has gradient g̃; subtracting its value leaves plain's value to report.
    let surrogate = refs
        .iter()
        .zip(&projected)
        .map(|(v, g)| (*v * g).sum(Kind::Float))
        .fold(Tensor::zeros([], (Kind::Float, vs.device())), |a, b| a + b);
    plain.detach() + (&surrogate - surrogate.detach())
}

fn read_reservoir(dir: &Path) -> Result<Reservoir> {
    let path = dir.join(BUFFER_FILE);
    let bytes = std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_slice(&bytes)
        .with_context(|| format!("{}: damaged buffer index", path.display()))
}

fn read_outputs(dir: &Path, device: Device) -> Result<Tensor> {
    let path = dir.join(OUTPUTS_FILE);
    let file = TensorFile::read(&path, "DER++ output store")?;
    Ok(file.get("outputs")?.to_device(device))
}

fn train_samples(tasks: &[Task], upto: usize, norm: Normalisation) -> Result<Vec<Samples>> {
    tasks[..=upto]
        .iter()
        .map(|t| Samples::from_tasks(&[t], Split::Train, norm))
        .collect()
}

pub(super) fn run(strategy: Strategy, stage: &Stage) -> Result<StageOutcome> {
    let with_outputs = strategy == Strategy::DerPp;
    let train = train_samples(stage.tasks, stage.index, stage.train.model.normalisation)?;
    let (reservoir, outputs) = match stage.previous() {
        Some(p) => {
            let r = read_reservoir(&p)?;
            let o = if with_outputs {
                Some(read_outputs(&p, stage.device)?)
            } else {
                None
            };
            (r, o)
        }
        None => (Reservoir::default(), None),
    };
    let settings = stage.settings;
    let mut regime = Rehearsal {
        strategy,
        from: stage.previous_model(),
        buffer: reservoir.samples(&train)?,
        outputs,
        batch_size: stage.train.batch_size,
        alpha: settings.der_alpha,
        beta: settings.der_beta,
        candidates: settings.mir_candidates.max(1),
        virtual_lr: settings.mir_virtual_lr,
        rng: ChaCha8Rng::seed_from_u64(0),
    };
    let model_dir = match stage.index {
        0 => stage.first_model()?,
        _ => stage.fit(&[stage.task()], &mut regime)?,
    };

    // The new task's scenes enter the buffer.
    let mut next = reservoir.clone();
    let mut rng = ChaCha8Rng::seed_from_u64(stage.options().seed ^ 0x00B0_FFE4);
    next.insert_task(
        stage.index,
        &train,
        stage.memory_budget,
        with_outputs,
        &mut rng,
    );
    let dir = stage.made_dir()?;
    if with_outputs {
        // Kept items keep their stored outputs; new ones get this model's outputs.
        let kept: Vec<i64> = next
            .items
            .iter()
            .filter(|i| i.0 < stage.index)
            .map(|i| {
                reservoir
                    .items
                    .binary_search(i)
                    .expect("kept item was buffered") as i64
            })
            .collect();
        let new_ids: Vec<i64> = next
            .items
            .iter()
            .filter(|i| i.0 == stage.index)
            .map(|i| i.1)
            .collect();
        let (_vs, model, _) = load_model(&model_dir, stage.device, Precision::F32)?;
        let new_samples = train[stage.index].select(&new_ids);
        let mut parts = Vec::new();
        if let (Some(old), false) = (&regime.outputs, kept.is_empty()) {
            parts.push(
                old.index_select(0, &Tensor::from_slice(&kept).to_device(old.device()))
                    .to_device(Device::Cpu),
            );
        }
        if !new_ids.is_empty() {
            let (pred, _) = predict_samples(&model, &new_samples, stage.device, 1024);
            // Back to normalised units, as the model outputs them.
            parts.push(pred / new_samples.scale.unsqueeze(1));
        }
        let outputs = Tensor::cat(&parts, 0);
        crate::atomic::write_via(&dir.join(OUTPUTS_FILE), |tmp| {
            Tensor::write_safetensors(&[("outputs", &outputs)], tmp)
                .with_context(|| format!("cannot write {}", tmp.display()))
        })?;
    }
    crate::atomic::write_file(&dir.join(BUFFER_FILE), &serde_json::to_vec(&next)?)?;
    Ok(StageOutcome {
        model: model_dir,
        memory_bytes: next.bytes(&train, with_outputs),
        memory: format!("{} buffered scenes", next.items.len()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn random(seed: i64) -> Vec<Tensor> {
        tch::manual_seed(seed);
        vec![
            Tensor::randn([3, 4], (Kind::Float, Device::Cpu)),
            Tensor::randn([5], (Kind::Float, Device::Cpu)),
        ]
    }

    fn dot(a: &[Tensor], b: &[Tensor]) -> f64 {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x * y).sum(Kind::Double).double_value(&[]))
            .sum()
    }

    #[test]
    fn agem_projection_never_raises_the_reference_loss_to_first_order() {
        let mut projected_some = 0;
        for seed in 0..50 {
            let (g, g_ref) = (random(2 * seed), random(2 * seed + 1));
            let p = project(&g, &g_ref);
            let scale = dot(&g, &g).sqrt() * dot(&g_ref, &g_ref).sqrt();
            assert!(dot(&p, &g_ref) >= -1e-5 * scale, "seed {seed}");
            if dot(&g, &g_ref) >= 0.0 {
                assert_eq!(dot(&p, &p), dot(&g, &g), "an agreeing gradient is kept");
            } else {
                projected_some += 1;
                // Only the component along g_ref is removed.
                let removed: Vec<Tensor> = g.iter().zip(&p).map(|(a, b)| a - b).collect();
                let cos = dot(&removed, &g_ref)
                    / (dot(&removed, &removed).sqrt() * dot(&g_ref, &g_ref).sqrt());
                assert!((cos.abs() - 1.0).abs() < 1e-4, "seed {seed}: {cos}");
            }
        }
        assert!(projected_some > 10, "{projected_some} of 50 conflicted");
    }

    #[test]
    fn the_projected_loss_has_the_projected_gradient_and_the_plain_value() {
        let vs = VarStore::new(Device::Cpu);
        let w = vs.root().var("w", &[4], tch::nn::Init::Const(0.5));
        let target = Tensor::from_slice(&[1.0f32, -2.0, 0.0, 3.0]);
        let plain = (&w - &target).square().sum(Kind::Float);
        // A reference loss pulling the other way.
        let reference = (&w + &target).square().sum(Kind::Float);
        let value = plain.double_value(&[]);
        let g = vec![(&w - &target) * 2.0];
        let g_ref = vec![(&w + &target) * 2.0];
        assert!(dot(&g, &g_ref) < 0.0);
        let want = project(&g, &g_ref);
        let loss = projected_loss(plain, &reference, &vs);
        assert!((loss.double_value(&[]) - value).abs() < 1e-9);
        loss.backward();
        let got = w.grad();
        let diff = (&got - &want[0]).abs().max().double_value(&[]);
        assert!(diff < 1e-5, "gradient off by {diff}");
        assert!(dot(&[got], &g_ref) >= -1e-4);
    }
}
