//! Adam with its state kept in named tensors, so training resumes exactly from a
//! checkpoint (tch's built-in optimiser cannot save its moments).

use anyhow::{Context, Result};
use std::path::Path;
use tch::{nn::VarStore, Tensor};

/// Adam (Kingma & Ba) over the trainable variables of a `VarStore`, with PyTorch's
/// defaults (β = 0.9, 0.999, ε = 1e-8) and global-norm gradient clipping.
pub struct Adam {
    lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    /// Steps taken.
    pub steps: i64,
    /// (name, variable, first moment, second moment), sorted by name.
    slots: Vec<(String, Tensor, Tensor, Tensor)>,
}

impl Adam {
    /// Adam over every trainable variable of `vs`.
    pub fn new(vs: &VarStore, lr: f64) -> Adam {
        let slots = trainable(vs)
            .into_iter()
            .map(|(n, v)| {
                let (m, s) = (v.zeros_like(), v.zeros_like());
                (n, v, m, s)
            })
            .collect();
        Adam {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            steps: 0,
            slots,
        }
    }

    /// Sets the learning rate for the next steps.
    pub fn set_learning_rate(&mut self, lr: f64) {
        self.lr = lr;
    }

    /// Clears the gradients.
    pub fn zero_grad(&mut self) {
        for (_, v, _, _) in &mut self.slots {
            let mut g = v.grad();
            if g.defined() {
                let _ = g.detach_().zero_();
            }
        }
    }

    /// Scales the gradients so that their global L2 norm is at most `max_norm`;
    /// returns the norm before clipping.
    pub fn clip_grad_norm(&mut self, max_norm: f64) -> f64 {
        let grads: Vec<Tensor> = self
            .slots
            .iter()
            .map(|s| s.1.grad())
            .filter(|g| g.defined())
            .collect();
        if grads.is_empty() {
            return 0.0;
        }
        let norm = Tensor::stack(&grads.iter().map(|g| g.norm()).collect::<Vec<_>>(), 0)
            .norm()
            .double_value(&[]);
        if norm > max_norm {
            let factor = max_norm / (norm + 1e-6);
            tch::no_grad(|| {
                for mut g in grads {
                    let _ = g.g_mul_scalar_(factor);
                }
            });
        }
        norm
    }

    /// One Adam update from the current gradients.
    pub fn step(&mut self) {
        self.steps += 1;
        let t = self.steps as i32;
        let (b1, b2) = (self.beta1, self.beta2);
        let (c1, c2) = (1.0 - b1.powi(t), 1.0 - b2.powi(t));
        let (lr, eps) = (self.lr, self.eps);
        let (step_size, c2_sqrt) = (lr / c1, c2.sqrt());
        tch::no_grad(|| {
            for (_, v, m, s) in &mut self.slots {
                let g = v.grad();
                if !g.defined() {
                    continue;
                }
                // In place, as PyTorch's single-tensor Adam: m ← β1 m + (1−β1) g,
                // s ← β2 s + (1−β2) g², v ← v − lr/c1 · m / (√(s/c2) + ε).
                let _ = m.lerp_(&g, 1.0 - b1);
                let _ = s.g_mul_scalar_(b2).addcmul_(&(&g * (1.0 - b2)), &g);
                let mut denom = s.sqrt();
                let _ = denom.g_div_scalar_(c2_sqrt).g_add_scalar_(eps);
                let _ = v.addcdiv_(&(&*m * -step_size), &denom);
            }
        });
    }

    /// Writes the moments and the step count to a safetensors file.
    pub fn save(&self, path: &Path) -> Result<()> {
        let steps = Tensor::from_slice(&[self.steps]);
        let mut named: Vec<(String, &Tensor)> = vec![("steps".to_string(), &steps)];
        for (n, _, m, s) in &self.slots {
            named.push((format!("m.{n}"), m));
            named.push((format!("v.{n}"), s));
        }
        let refs: Vec<(&str, &Tensor)> = named.iter().map(|(n, t)| (n.as_str(), *t)).collect();
        Tensor::write_safetensors(&refs, path)
            .with_context(|| format!("cannot write {}", path.display()))
    }

    /// Restores the moments and the step count written by [`Adam::save`].
    pub fn load(&mut self, path: &Path) -> Result<()> {
        let file = crate::tensor_file::TensorFile::read(path, "optimiser state")?;
        let get = |name: &str| file.get(name);
        self.steps = get("steps")?.int64_value(&[0]);
        for (n, _, m, s) in &mut self.slots {
            let (lm, ls) = (get(&format!("m.{n}"))?, get(&format!("v.{n}"))?);
            anyhow::ensure!(
                lm.size() == m.size(),
                "{}: optimiser state for {n} has the wrong shape",
                path.display()
            );
            tch::no_grad(|| {
                m.copy_(&lm);
                s.copy_(&ls);
            });
        }
        Ok(())
    }
}

/// Trainable variables of `vs`, sorted by name (the order optimiser state and
/// per-variable statistics are kept in).
pub fn trainable(vs: &tch::nn::VarStore) -> Vec<(String, tch::Tensor)> {
    let mut vars: Vec<(String, tch::Tensor)> = vs
        .variables()
        .into_iter()
        .filter(|(_, v)| v.requires_grad())
        .collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    vars
}
