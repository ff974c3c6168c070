//! The teacher of `gan train --teacher-weight`: a small network, fitted on the task's
//! real training scenes before the GAN, that predicts the target's future departure
//! from constant velocity (in metres) from its history (in metres from its current
//! point). The generator loss then pulls each generated target's future toward the
//! teacher's prediction for the generated history: generated futures continue their
//! histories as real ones do on average, which is what a predictor trained on them
//! learns.

use super::discriminator::departure_from_constant_velocity;
use super::scenes::{GanBatchLayout, GanScenes};
use crate::predictor::Adam;
use anyhow::{ensure, Context, Result};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::Path;
use tch::nn::{self, Module, VarStore};
use tch::{Device, Kind, Tensor};

/// Passes over the real targets when fitting.
const FIT_EPOCHS: usize = 40;
/// Targets per fitting step.
const FIT_BATCH: usize = 256;
/// Share of the real targets held out to report the fit.
const HELD_OUT: f64 = 0.1;
/// Metres per unit of the teacher's input.
const INPUT_METRES: f64 = 10.0;

/// The fitted teacher.
pub struct Teacher {
    vs: VarStore,
    net: nn::Sequential,
    history: i64,
}

/// Each scene's target's history, in units of [`INPUT_METRES`] from its current point,
/// `[B, 2·history]`, and its future's departure from constant velocity in metres
/// `[B, 2·future]`, from `windows` `[R, window, 2]` of scenes with `scale` `[B, 2]`
/// (or `[1, 2]` for all) metres per unit.
fn target_pairs(
    windows: &Tensor,
    layout: &GanBatchLayout,
    scale: &Tensor,
    history: i64,
) -> (Tensor, Tensor) {
    let target = windows.index_select(0, &layout.targets);
    let current = target.select(1, history - 1).unsqueeze(1);
    let metres = (target - current) * scale.unsqueeze(1);
    let hist = (metres.narrow(1, 0, history) / INPUT_METRES).flatten(1, -1);
    let departure = departure_from_constant_velocity(&metres, history).flatten(1, -1);
    (hist, departure)
}

impl Teacher {
    /// An unfitted teacher for windows of `history` + `future` points.
    pub fn new(history: i64, future: i64, device: Device) -> Teacher {
        let vs = VarStore::new(device);
        let p = vs.root() / "teacher";
        let c = Default::default();
        let net = nn::seq()
            .add(nn::linear(&p / "l1", 2 * history, 256, c))
            .add_fn(|x| x.maximum(&(x * 0.1)))
            .add(nn::linear(&p / "l2", 256, 256, c))
            .add_fn(|x| x.maximum(&(x * 0.1)))
            .add(nn::linear(&p / "l3", 256, 2 * future, c));
        Teacher { vs, net, history }
    }

    /// Fits a teacher on the targets of `scenes` (seeded); returns it with the root mean
    /// square error of its departures on the held-out targets against that of constant
    /// velocity (predicting no departure), in metres over every future point and axis.
    pub fn fit(
        scenes: &GanScenes,
        history: i64,
        future: i64,
        seed: u64,
        device: Device,
    ) -> Result<(Teacher, [f64; 2])> {
        ensure!(
            scenes.len() >= 10,
            "the teacher needs at least 10 training scenes, the task has {}",
            scenes.len()
        );
        tch::manual_seed(seed as i64);
        let mut teacher = Teacher::new(history, future, device);
        let mut ids: Vec<i64> = (0..scenes.len() as i64).collect();
        ids.shuffle(&mut ChaCha8Rng::seed_from_u64(seed ^ 0x7EAC_4E55));
        let (mut hist, mut dep) = (Vec::new(), Vec::new());
        for chunk in ids.chunks(1024) {
            let batch = scenes.batch(chunk, device);
            let (h, d) =
                tch::no_grad(|| target_pairs(&batch.windows, &batch.layout, &batch.scale, history));
            hist.push(h);
            dep.push(d);
        }
        let (hist, dep) = (Tensor::cat(&hist, 0), Tensor::cat(&dep, 0));
        let n = hist.size()[0];
        let held = ((n as f64 * HELD_OUT).round() as i64).max(1);
        let (train_n, val) = (n - held, (hist.narrow(0, 0, held), dep.narrow(0, 0, held)));
        let mut adam = Adam::new(&teacher.vs, 1e-3);
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7EAC_4E56);
        let mut order: Vec<i64> = (held..n).collect();
        for _ in 0..FIT_EPOCHS {
            order.shuffle(&mut rng);
            for rows in order.chunks(FIT_BATCH) {
                let rows = Tensor::from_slice(rows).to_device(device);
                let (h, d) = (hist.index_select(0, &rows), dep.index_select(0, &rows));
                let loss = (teacher.net.forward(&h) - d).square().mean(Kind::Float);
                adam.zero_grad();
                loss.backward();
                adam.step();
            }
        }
        let rms = |x: Tensor| x.square().mean(Kind::Float).sqrt().double_value(&[]);
        let fitted = tch::no_grad(|| rms(teacher.net.forward(&val.0) - &val.1));
        let constant_velocity = rms(val.1.shallow_clone());
        ensure!(
            fitted.is_finite() && train_n > 0,
            "the teacher's fit diverged (held-out error {fitted})"
        );
        teacher.vs.freeze();
        Ok((teacher, [fitted, constant_velocity]))
    }

    /// Mean Huber distance (quadratic within 1 m, linear beyond, so that the wild
    /// windows of an untrained generator do not drown the adversarial loss) between the
    /// generated targets' future departures and the teacher's predictions for their
    /// histories (which it leaves alone), for scenes `windows` with `scale` `[B, 2]`
    /// (or `[1, 2]` for all) metres per unit.
    pub fn pull(&self, windows: &Tensor, layout: &GanBatchLayout, scale: &Tensor) -> Tensor {
        let (hist, departure) = target_pairs(windows, layout, scale, self.history);
        let wanted = tch::no_grad(|| self.net.forward(&hist.detach()));
        departure.huber_loss(&wanted, tch::Reduction::Mean, 1.0)
    }

    /// Writes the weights to `path`.
    pub fn save(&self, path: &Path) -> Result<()> {
        self.vs
            .save(path)
            .with_context(|| format!("cannot write the teacher {}", path.display()))
    }

    /// Loads the weights written by [`Teacher::save`].
    pub fn load(&mut self, path: &Path) -> Result<()> {
        self.vs
            .load(path)
            .with_context(|| format!("{}: cannot load the teacher", path.display()))?;
        self.vs.freeze();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Straight-line scenes with a fixed acceleration: the teacher learns the departure
    /// and pulls a generated future toward it (zero pull for the real windows).
    #[test]
    fn the_teacher_learns_the_departure_and_pulls_toward_it() {
        let (hl, fl) = (16i64, 25i64);
        let t = Tensor::arange(hl + fl, (Kind::Float, Device::Cpu)) * 0.1;
        // Scenes of one vehicle with speeds 1..3 and acceleration 0.5 (units / step²).
        let rows: Vec<Tensor> = (0..1000)
            .map(|i| {
                let v = 1.0 + (i % 20) as f64 * 0.1;
                let x = &t * v + t.square() * 0.5;
                Tensor::stack(&[x, t.zeros_like()], 1)
            })
            .collect();
        let windows = Tensor::stack(&rows, 0);
        let offsets: Vec<i64> = (0..=1000).collect();
        let layout = GanBatchLayout::new(&offsets, Device::Cpu);
        let scale = Tensor::ones([1000, 2], (Kind::Float, Device::Cpu)) * 2.0;
        let (_, departure) = target_pairs(&windows, &layout, &scale, hl);
        assert!(departure.abs().max().double_value(&[]) > 0.1);
        let scenes = GanScenes {
            windows: windows.shallow_clone(),
            conditions: Tensor::zeros([1000, 4], (Kind::Float, Device::Cpu)),
            offsets,
            scale: scale.shallow_clone(),
        };
        let (teacher, [fitted, cv]) = Teacher::fit(&scenes, hl, fl, 3, Device::Cpu).unwrap();
        assert!(
            fitted < 0.25 * cv,
            "teacher {fitted} against constant velocity {cv}"
        );
        let real = teacher.pull(&windows, &layout, &scale).double_value(&[]);
        // The same histories continued at constant velocity are pulled back.
        let straight = Tensor::cat(
            &[
                windows.narrow(1, 0, hl),
                windows.narrow(1, hl - 1, 1)
                    + (windows.narrow(1, hl - 1, 1) - windows.narrow(1, hl - 2, 1))
                        * Tensor::arange_start(1, fl + 1, (Kind::Float, Device::Cpu))
                            .view([1, fl, 1]),
            ],
            1,
        );
        let off = teacher.pull(&straight, &layout, &scale).double_value(&[]);
        assert!(real < 0.1 * off, "real {real} against straight {off}");
    }
}
