//! The R2GAN generator: GP sample paths → MLP → bidirectional layer-normalised GRU
//! whose initial states come from each vehicle's position condition → per-vehicle
//! code → mean pairwise interaction with the scene's other vehicles → tanh output of a
//! 41 × 2 window for every vehicle: positions (the reference), a start point and
//! per-step displacements summed along the window, or displacements around each
//! vehicle's grid cell at the current step (anchored, in grid units). An anchored
//! generator can also take each vehicle's mean velocity over the history, and its
//! lengthways acceleration, as conditions and keep to them exactly.

use super::gp::GaussianProcess;
use super::scenes::{history_acceleration, GanBatchLayout, CONDITION_WIDTH};
use serde::{Deserialize, Serialize};
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

/// Generator widths (the reference's defaults).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GeneratorConfig {
    /// Points per window (41).
    pub window: i64,
    /// GP sample paths per vehicle (2 × latent = 32).
    pub paths: i64,
    /// Width of the path embedding fed to the GRUs (64).
    pub embedding: i64,
    /// GRU width (128).
    pub hidden: i64,
    /// Per-vehicle code width (16).
    pub code: i64,
    /// What the tanh output means (generators saved before this option were
    /// `positions`).
    #[serde(default = "GeneratorOutput::reference")]
    pub output: GeneratorOutput,
    /// History points (16); `anchored` places every vehicle in its grid cell at the
    /// last one, the current step.
    #[serde(default = "GeneratorConfig::reference_history")]
    pub history: i64,
    /// Anchored only: each vehicle's condition also holds its mean velocity over the
    /// history (from the real scene, or the condition bank), which the generator is
    /// given and which its window keeps to exactly (see [`Generator::forward`]).
    /// Speeds, and the speed differences between a scene's vehicles, then come from
    /// the conditions instead of being learned.
    #[serde(default)]
    pub velocity_condition: bool,
    /// With a velocity condition only: each vehicle's condition also holds its
    /// lengthways acceleration over the history, which its window's history is bent
    /// to match exactly (see `with_acceleration`). Changes of speed then come from the
    /// conditions too, and with persistence the future continues a real trend.
    #[serde(default)]
    pub acceleration_condition: bool,
    /// Anchored only: the future keeps a share of the acceleration of the window's own
    /// history lengthways, a share in [0, 1] the generator chooses per vehicle (see
    /// `with_persistence`). Real traffic keeps much of its acceleration; a generator
    /// whose speeds fluctuate about a level makes futures that revert instead.
    #[serde(default)]
    pub acceleration_persistence: bool,
}

/// How the generator's tanh output becomes a window.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum GeneratorOutput {
    /// Every point's position (the reference): smooth motion must be learned point by
    /// point.
    Positions,
    /// The first point, then per-step displacements of at most
    /// [`MAX_STEP`] normalised units, summed: windows are continuous by construction
    /// and constant speed is a constant output.
    Displacements,
    /// Grid units (lateral in lane widths, longitudinal in the grid's half reach):
    /// per-step displacements of at most [`ANCHORED_MAX_STEP`], placed so that each
    /// vehicle's current point lies within [`ANCHOR_RESIDUAL`] of the centre of the
    /// grid cell its condition names. Gaps and lanes then come from the conditions
    /// instead of being learned, and the scene's scale from the grid.
    Anchored,
}

impl GeneratorOutput {
    fn reference() -> GeneratorOutput {
        GeneratorOutput::Positions
    }
}

/// Largest per-step displacement of [`GeneratorOutput::Displacements`] (normalised
/// units; 40 steps can cross the whole [−1, 1] scene).
pub const MAX_STEP: f64 = 0.05;

/// Largest per-step (lateral, longitudinal) displacement of
/// [`GeneratorOutput::Anchored`] in grid units: at 5 Hz and the default grid (3.7 m
/// lanes, 27.4 m half reach) 4.6 m/s sideways and 55 m/s forward.
pub const ANCHORED_MAX_STEP: [f64; 2] = [0.25, 0.4];

/// Largest (lateral, longitudinal) distance, in grid units, of an anchored vehicle's
/// current point from its cell centre: a lane (a neighbour changing lanes is up to
/// one lane off its lane's centre) and 0.1 half reach (half a cell is 1/12).
pub const ANCHOR_RESIDUAL: [f64; 2] = [1.0, 0.1];

impl Default for GeneratorConfig {
    fn default() -> Self {
        GeneratorConfig {
            window: 41,
            paths: 32,
            embedding: 64,
            hidden: 128,
            code: 16,
            output: GeneratorOutput::Displacements,
            history: 16,
            velocity_condition: false,
            acceleration_condition: false,
            acceleration_persistence: false,
        }
    }
}

impl GeneratorConfig {
    fn reference_history() -> i64 {
        16
    }

    /// Condition columns the generator reads: the grid cell, then the velocity and
    /// the acceleration when it has those conditions.
    pub fn condition_width(&self) -> i64 {
        match (self.velocity_condition, self.acceleration_condition) {
            (false, _) => 2,
            (true, false) => 4,
            (true, true) => CONDITION_WIDTH,
        }
    }
}

/// `Linear → LayerNorm (no affine) → LeakyReLU(0.1)`, the reference's building block.
#[derive(Debug)]
pub(crate) struct Block {
    linear: nn::Linear,
    width: i64,
}

impl Block {
    pub(crate) fn new(p: nn::Path, a: i64, b: i64) -> Block {
        Block {
            linear: nn::linear(p, a, b, Default::default()),
            width: b,
        }
    }
}

impl Module for Block {
    fn forward(&self, x: &Tensor) -> Tensor {
        layer_norm(&self.linear.forward(x), self.width).leaky_relu_with(0.1)
    }
}

trait LeakyRelu {
    fn leaky_relu_with(&self, slope: f64) -> Tensor;
}

impl LeakyRelu for Tensor {
    fn leaky_relu_with(&self, slope: f64) -> Tensor {
        self.maximum(&(self * slope))
    }
}

fn layer_norm(x: &Tensor, width: i64) -> Tensor {
    x.layer_norm(
        [width].as_slice(),
        None::<Tensor>,
        None::<Tensor>,
        1e-5,
        false,
    )
}

/// Two layer-normalised GRUs (forward and backward in time) run as one batched
/// recurrence: every weight has a leading direction axis of 2.
#[derive(Debug)]
struct BiGruLn {
    w_gates: Tensor,
    b_gates: Tensor,
    u_gates: Tensor,
    c_gates: Tensor,
    w_cand: Tensor,
    b_cand: Tensor,
    u_cand: Tensor,
    c_cand: Tensor,
    hidden: i64,
}

impl BiGruLn {
    fn new(p: &nn::Path, input: i64, hidden: i64) -> BiGruLn {
        let bound = 1.0 / (hidden as f64).sqrt();
        let init = nn::Init::Uniform {
            lo: -bound,
            up: bound,
        };
        let var = |name: &str, dims: &[i64]| p.var(name, dims, init);
        BiGruLn {
            w_gates: var("w_gates", &[2, input, 2 * hidden]),
            b_gates: var("b_gates", &[2, 1, 2 * hidden]),
            u_gates: var("u_gates", &[2, hidden, 2 * hidden]),
            c_gates: var("c_gates", &[2, 1, 2 * hidden]),
            w_cand: var("w_cand", &[2, input, hidden]),
            b_cand: var("b_cand", &[2, 1, hidden]),
            u_cand: var("u_cand", &[2, hidden, hidden]),
            c_cand: var("c_cand", &[2, 1, hidden]),
            hidden,
        }
    }

    /// `x` `[T, R, input]`, initial states `h0` `[2, R, hidden]` (forward, backward) →
    /// the average of the forward and the (re-reversed) backward outputs `[T, R, hidden]`.
    fn forward(&self, x: &Tensor, h0: &Tensor) -> Tensor {
        let (t, r, i) = {
            let s = x.size();
            (s[0], s[1], s[2])
        };
        let h = self.hidden;
        // Both directions' inputs, projected for all steps at once: [2, T, R, ·].
        let both = Tensor::stack(&[x.shallow_clone(), x.flip([0])], 0).view([2, t * r, i]);
        let gates_x =
            layer_norm(&(both.bmm(&self.w_gates) + &self.b_gates), 2 * h).view([2, t, r, 2 * h]);
        let cand_x = layer_norm(&(both.bmm(&self.w_cand) + &self.b_cand), h).view([2, t, r, h]);
        // Per-step views by `unbind`, whose backward stacks the step gradients once;
        // `select` per step would allocate a full-size zero gradient every step.
        let (gates_x, cand_x) = (gates_x.unbind(1), cand_x.unbind(1));
        let mut state = h0.shallow_clone();
        let mut outputs = Vec::with_capacity(t as usize);
        for k in 0..t as usize {
            let gates = (&gates_x[k]
                + layer_norm(&(state.bmm(&self.u_gates) + &self.c_gates), 2 * h))
            .sigmoid();
            let update = gates.narrow(2, 0, h);
            let reset = gates.narrow(2, h, h);
            let cand = (&cand_x[k]
                + reset * layer_norm(&(state.bmm(&self.u_cand) + &self.c_cand), h))
            .tanh();
            state = &state + update * (cand - &state);
            outputs.push(state.shallow_clone());
        }
        let out = Tensor::stack(&outputs, 1); // [2, T, R, H]
        (out.select(0, 0) + out.select(0, 1).flip([0])) * 0.5
    }
}

/// The generator; parameters live in the `VarStore` it was built on.
#[derive(Debug)]
pub struct Generator {
    path_embedding: (Block, Block),
    forward_state: (Block, Block),
    backward_state: (Block, Block),
    gru: BiGruLn,
    code: Block,
    pair: Block,
    output: (Block, nn::Linear),
    /// Head of the per-vehicle acceleration persistence, if enabled.
    persistence: Option<nn::Linear>,
    prior: GaussianProcess,
    config: GeneratorConfig,
}

impl Generator {
    /// A new generator with parameters under `p`.
    pub fn new(p: &nn::Path, config: GeneratorConfig) -> Generator {
        let (e, h, c) = (config.embedding, config.hidden, config.code);
        let w = config.condition_width();
        Generator {
            path_embedding: (
                Block::new(p / "path1", config.paths, config.paths),
                Block::new(p / "path2", config.paths, e),
            ),
            forward_state: (Block::new(p / "fwd1", w, 64), Block::new(p / "fwd2", 64, h)),
            backward_state: (Block::new(p / "bwd1", w, 64), Block::new(p / "bwd2", 64, h)),
            gru: BiGruLn::new(&(p / "gru"), e, h),
            code: Block::new(p / "code", h, c),
            pair: Block::new(p / "pair", c, c),
            output: (
                Block::new(p / "out1", 2 * c, 8),
                nn::linear(p / "out2", 8, 2, Default::default()),
            ),
            persistence: config
                .acceleration_persistence
                .then(|| nn::linear(p / "persistence", c, 1, Default::default())),
            prior: GaussianProcess::new(config.window as usize, 3.0, 1.0, 1.0),
            config,
        }
    }

    /// Its widths.
    pub fn config(&self) -> GeneratorConfig {
        self.config
    }

    /// Windows `[R, window, 2]` for the rows' conditions `[R, CONDITION_WIDTH]` (see
    /// [`CONDITION_WIDTH`]), grouped into scenes by `layout`: normalised, in [−1, 1]
    /// for `positions` and a start in [−1, 1] plus at most 40 · [`MAX_STEP`] for
    /// `displacements`; in grid units for `anchored`. With an acceleration condition
    /// the anchored history is first bent to the condition's acceleration; with a
    /// velocity condition the window is then tilted about its current point by a
    /// constant velocity so that its mean velocity over the history is the
    /// condition's (see `with_velocity` for the future). Noise comes from libtorch's
    /// generator.
    pub fn forward(&self, conditions: &Tensor, layout: &GanBatchLayout) -> Tensor {
        let rows = conditions.size()[0];
        let device = conditions.device();
        let (cells, conditions) = (
            conditions.narrow(1, 0, 2),
            conditions.narrow(1, 0, self.config.condition_width()),
        );
        let z = self.prior.sample(rows, self.config.paths, device); // [T, R, paths]
        let e = self
            .path_embedding
            .1
            .forward(&self.path_embedding.0.forward(&z));
        let h0 = Tensor::stack(
            &[
                self.forward_state
                    .1
                    .forward(&self.forward_state.0.forward(&conditions)),
                self.backward_state
                    .1
                    .forward(&self.backward_state.0.forward(&conditions)),
            ],
            0,
        );
        let q = self.code.forward(&self.gru.forward(&e, &h0)); // [T, R, code]
        let persistence = self
            .persistence
            .as_ref()
            .map(|head| head.forward(&q.mean_dim(0, false, Kind::Float)).sigmoid()); // [R, 1]
        let interaction = if layout.pair_first.size()[0] > 0 {
            let diff =
                q.index_select(1, &layout.pair_first) - q.index_select(1, &layout.pair_second);
            q.zeros_like()
                .index_add(1, &layout.pair_first, &self.pair.forward(&diff))
                / &layout.others
        } else {
            q.zeros_like()
        };
        let out = self
            .output
            .1
            .forward(&self.output.0.forward(&Tensor::cat(&[q, interaction], 2)))
            .tanh(); // [T, R, 2]
        let windows = match self.config.output {
            GeneratorOutput::Positions => out,
            GeneratorOutput::Displacements => {
                out.narrow(0, 0, 1) + summed_steps(&out, &[MAX_STEP, MAX_STEP])
            }
            GeneratorOutput::Anchored => {
                let mut anchored = self.anchored(&out, &cells, layout);
                if self.config.acceleration_condition {
                    anchored = self.with_acceleration(&anchored, &conditions.select(1, 4));
                }
                if let Some(share) = &persistence {
                    anchored = self.with_persistence(&anchored, share);
                }
                if self.config.velocity_condition {
                    self.with_velocity(&anchored, &conditions.narrow(1, 2, 2))
                } else {
                    anchored
                }
            }
        };
        windows.permute([1, 0, 2]).to_kind(Kind::Float)
    }

    /// The anchored window `[T, R, 2]` from the tanh output `out` `[T, R, 2]`: the
    /// summed steps, shifted so that the current point is the row's cell centre
    /// (its condition) plus, for neighbours, the first output times
    /// [`ANCHOR_RESIDUAL`]; the target sits exactly at its cell.
    fn anchored(&self, out: &Tensor, conditions: &Tensor, layout: &GanBatchLayout) -> Tensor {
        let (rows, device) = (conditions.size()[0], conditions.device());
        let path = summed_steps(out, &ANCHORED_MAX_STEP);
        let current = path.narrow(0, self.config.history - 1, 1);
        let is_neighbour =
            Tensor::ones([1, rows, 1], (Kind::Float, device)).index_fill(1, &layout.targets, 0.0);
        let residual = out.narrow(0, 0, 1) * per_axis(&ANCHOR_RESIDUAL, device) * is_neighbour;
        path - current + (conditions.unsqueeze(0) + residual)
    }

    /// `window` `[T, R, 2]` whose future also keeps the share `share` `[R, 1]` of its
    /// history's lengthways acceleration: the change between the mean velocities of
    /// the history's first and last thirds, over the steps between their centres, adds
    /// `share · a · s² / 2` at s steps after the current point. The history is
    /// unchanged, so the velocity tilt after it still sees the generator's own.
    fn with_persistence(&self, window: &Tensor, share: &Tensor) -> Tensor {
        let acceleration = self.history_acceleration(window); // [R]
        let after = self.steps_from_current(window).clamp_min(0.0);
        let added =
            after.square().unsqueeze(1) * 0.5 * acceleration.unsqueeze(0) * share.view([1, -1]);
        plus_lengthways(window, &added)
    }

    /// Steps from the current point at each point of `window` `[T, R, 2]`, `[T]`
    /// (negative in the history).
    fn steps_from_current(&self, window: &Tensor) -> Tensor {
        let t = window.size()[0];
        Tensor::arange(t, (Kind::Float, window.device())) - (self.config.history - 1) as f64
    }

    /// The lengthways acceleration `[R]` of the history of `window` `[T, R, 2]`
    /// (per step², see [`history_acceleration`]).
    fn history_acceleration(&self, window: &Tensor) -> Tensor {
        let lengthways = window.select(2, 1); // [T, R]
        let terms: Vec<Tensor> = history_acceleration(self.config.history as usize - 1)
            .iter()
            .map(|&(j, w)| lengthways.get(j as i64) * w)
            .collect();
        Tensor::stack(&terms, 0).sum_dim_intlist(0, false, Kind::Float)
    }

    /// `window` `[T, R, 2]` whose history is bent lengthways to the acceleration
    /// `acceleration` `[R]` (per step²): `b · s² / 2` at s steps before the current
    /// point, with `b` the condition's acceleration less the window's own. The current
    /// point, the velocity there and the future stay as they were.
    fn with_acceleration(&self, window: &Tensor, acceleration: &Tensor) -> Tensor {
        let bend = acceleration - self.history_acceleration(window);
        let before = self.steps_from_current(window).clamp_max(0.0);
        let added = before.square().unsqueeze(1) * 0.5 * bend.unsqueeze(0);
        plus_lengthways(window, &added)
    }

    /// `window` `[T, R, 2]` tilted about its current point by the constant velocity
    /// that makes its mean velocity over the history `velocity` `[R, 2]` (per step).
    /// Lengthways the tilt runs through the future too (speed persists, so the future
    /// keeps its speed relative to the history); sideways it stops at the current
    /// point and the future keeps the generator's own course, because sideways motion
    /// does not persist: real autobahn targets that moved more than 1 m sideways in
    /// their history move on sideways by a median 0 of their history rate, and a tilt
    /// through the future made every generated one move on at exactly that rate.
    fn with_velocity(&self, window: &Tensor, velocity: &Tensor) -> Tensor {
        let last = self.config.history - 1;
        let own = (window.get(last) - window.get(0)) / last as f64;
        let from_current = self.steps_from_current(window);
        let tilt = Tensor::stack(&[from_current.clamp_max(0.0), from_current], 1);
        window + tilt.unsqueeze(1) * (velocity - own).unsqueeze(0)
    }
}

/// `window` `[T, R, 2]` with `added` `[T, R]` added to its lengthways axis.
fn plus_lengthways(window: &Tensor, added: &Tensor) -> Tensor {
    window + Tensor::stack(&[added.zeros_like(), added.shallow_clone()], 2)
}

/// `[lateral, longitudinal]` as a float tensor on `device`, broadcasting over the
/// last axis.
fn per_axis(values: &[f64; 2], device: Device) -> Tensor {
    Tensor::from_slice(values)
        .to_kind(Kind::Float)
        .to_device(device)
}

/// The path `[T, R, 2]` that starts at 0 and moves by `out[1..]` × `step_bound` (per
/// axis) at each step.
fn summed_steps(out: &Tensor, step_bound: &[f64; 2]) -> Tensor {
    let t = out.size()[0];
    let bound = per_axis(step_bound, out.device());
    let steps = (out.narrow(0, 1, t - 1) * bound).cumsum(0, Kind::Float);
    Tensor::cat(&[out.narrow(0, 0, 1).zeros_like(), steps], 0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn shapes_range_and_scene_independence() {
        for output in [
            GeneratorOutput::Positions,
            GeneratorOutput::Displacements,
            GeneratorOutput::Anchored,
        ] {
            check_output(output, false, false);
        }
        check_output(GeneratorOutput::Anchored, true, false);
        check_output(GeneratorOutput::Anchored, true, true);
    }

    fn check_output(output: GeneratorOutput, velocity_condition: bool, acceleration: bool) {
        tch::manual_seed(0);
        let vs = nn::VarStore::new(Device::Cpu);
        let config = GeneratorConfig {
            output,
            velocity_condition,
            acceleration_condition: acceleration,
            acceleration_persistence: acceleration,
            ..GeneratorConfig::default()
        };
        let g = Generator::new(&vs.root(), config);
        let cells =
            Tensor::from_slice(&[0f32, 0.0, -1.0, 0.5, 0.0, 0.0, 0.0, 0.0, 1.0, -1.0]).view([5, 2]);
        let velocity =
            Tensor::from_slice(&[0f32, 0.2, 0.03, 0.1, -0.05, 0.3, 0.0, 0.0, 0.01, 0.25])
                .view([5, 2]);
        let change = Tensor::from_slice(&[0.002f32, -0.001, 0.0, 0.004, -0.003]).view([5, 1]);
        let cond = Tensor::cat(&[&cells, &velocity, &change], 1);
        let layout = GanBatchLayout::new(&[0, 2, 3, 5], Device::Cpu);
        assert_eq!(layout.pair_first.size(), vec![4]);
        tch::manual_seed(1);
        let out = g.forward(&cond, &layout);
        assert_eq!(out.size(), vec![5, 41, 2]);
        let largest = out.abs().max().double_value(&[]);
        let step = (out.narrow(1, 1, 40) - out.narrow(1, 0, 40))
            .abs()
            .max()
            .double_value(&[]);
        if velocity_condition {
            let own = (out.select(1, 15) - out.select(1, 0)) / 15.0;
            let off = (own - &velocity).abs().max().double_value(&[]);
            assert!(off < 1e-5, "mean history velocity {off} off its condition");
        }
        if acceleration {
            let own = g.history_acceleration(&out.permute([1, 0, 2]));
            let off = (own - change.squeeze_dim(1)).abs().max().double_value(&[]);
            assert!(off < 1e-5, "history acceleration {off} off its condition");
        }
        match output {
            GeneratorOutput::Positions => assert!(largest <= 1.0),
            GeneratorOutput::Displacements => {
                assert!(largest <= 1.0 + 40.0 * MAX_STEP + 1e-6);
                assert!(step <= MAX_STEP + 1e-6, "a step of {step}");
            }
            GeneratorOutput::Anchored => {
                let per_axis =
                    |t: Tensor| Vec::<f64>::try_from(t.amax([0i64, 1].as_slice(), false)).unwrap();
                let steps = per_axis((out.narrow(1, 1, 40) - out.narrow(1, 0, 40)).abs());
                let off = per_axis((out.select(1, 15) - &cells).abs().unsqueeze(1));
                let targets = out.select(1, 15).index_select(0, &layout.targets);
                assert_eq!(
                    targets.abs().max().double_value(&[]),
                    0.0,
                    "targets off their cell"
                );
                for a in 0..2 {
                    assert!(
                        velocity_condition || steps[a] <= ANCHORED_MAX_STEP[a] + 1e-6,
                        "axis {a}: a step of {}",
                        steps[a]
                    );
                    assert!(
                        off[a] <= ANCHOR_RESIDUAL[a] + 1e-6,
                        "axis {a}: {} off the anchor",
                        off[a]
                    );
                }
            }
        }
        // A row's output depends on its own scene only: with the same noise, changing
        // scene 2's conditions leaves scenes 0 and 1 as they were.
        let moved = cond.copy();
        let _ = moved.narrow(0, 3, 2).fill_(0.5);
        tch::manual_seed(1);
        let again = g.forward(&moved, &layout);
        let same = (again.narrow(0, 0, 3) - out.narrow(0, 0, 3)).abs().max();
        assert!(same.double_value(&[]) < 1e-6);
        let changed = (again.narrow(0, 3, 2) - out.narrow(0, 3, 2)).abs().max();
        assert!(changed.double_value(&[]) > 1e-4);
        // Backward flows into every parameter.
        let loss = out.square().sum(Kind::Float);
        loss.backward();
        for (name, v) in vs.variables() {
            assert!(v.grad().defined(), "{name} has no gradient");
        }
    }

    /// An anchored generator of `config` (its output replaced by anchored) on the CPU.
    fn anchored(config: GeneratorConfig) -> Generator {
        let vs = nn::VarStore::new(Device::Cpu);
        let config = GeneratorConfig {
            output: GeneratorOutput::Anchored,
            ..config
        };
        Generator::new(&vs.root(), config)
    }

    #[test]
    fn persistence_continues_the_history_acceleration_by_its_share() {
        let g = anchored(GeneratorConfig {
            acceleration_persistence: true,
            ..GeneratorConfig::default()
        });
        // Lengthways 0.01 · t² / 2 (acceleration 0.01 per step²) over the history, then
        // constant speed; sideways a ramp. Shares 0 and 0.5.
        let t = Tensor::arange(41, (Kind::Float, Device::Cpu));
        let hist = t.clamp_max(15.0);
        let lengthways = hist.square() * 0.005 + (&t - 15.0).clamp_min(0.0) * 0.15;
        let one = Tensor::stack(&[&t * 0.1, lengthways], 1).unsqueeze(1);
        let window = Tensor::cat(&[one.shallow_clone(), one.shallow_clone()], 1);
        let out = g.with_persistence(&window, &Tensor::from_slice(&[0f32, 0.5]).view([2, 1]));
        let diff = Vec::<Vec<Vec<f32>>>::try_from(out - &window).unwrap();
        for (s, step) in diff.iter().enumerate() {
            let after = (s as f32 - 15.0).max(0.0);
            let [kept, half] = [&step[0], &step[1]];
            assert!(kept.iter().all(|v| v.abs() < 1e-6), "step {s}: {kept:?}");
            assert!(half[0].abs() < 1e-6, "sideways untouched: {half:?}");
            let want = 0.5 * 0.01 * after * after / 2.0;
            assert!(
                (half[1] - want).abs() < 1e-4,
                "step {s}: {} against {want}",
                half[1]
            );
        }
    }

    #[test]
    fn the_acceleration_bend_reshapes_the_history_alone() {
        let g = anchored(GeneratorConfig {
            velocity_condition: true,
            acceleration_condition: true,
            ..GeneratorConfig::default()
        });
        // A vehicle at constant speed, bent to 0.01 half reaches per step².
        let t = Tensor::arange(41, (Kind::Float, Device::Cpu));
        let window = Tensor::stack(&[t.zeros_like(), &t * 0.2], 1).unsqueeze(1);
        let bent = g.with_acceleration(&window, &Tensor::from_slice(&[0.01f32]));
        let diff = Vec::<f32>::try_from((&bent - &window).flatten(0, -1)).unwrap();
        for s in 0..41 {
            let before = (s as f32 - 15.0).min(0.0);
            assert!(diff[2 * s].abs() < 1e-6, "step {s}: sideways moved");
            let want = 0.005 * before * before;
            assert!(
                (diff[2 * s + 1] - want).abs() < 1e-5,
                "step {s}: {}",
                diff[2 * s + 1]
            );
        }
        let measured = g.history_acceleration(&bent).double_value(&[0]);
        assert!((measured - 0.01).abs() < 1e-6, "measured {measured}");
    }

    #[test]
    fn the_velocity_tilt_runs_lengthways_through_the_window_and_sideways_up_to_now() {
        let g = anchored(GeneratorConfig {
            velocity_condition: true,
            ..GeneratorConfig::default()
        });
        // A standing vehicle given 0.1 lanes and 0.2 half reaches per step.
        let window = Tensor::zeros([41, 1, 2], (Kind::Float, Device::Cpu));
        let tilted = g.with_velocity(&window, &Tensor::from_slice(&[0.1f32, 0.2]).view([1, 2]));
        let xy = Vec::<f32>::try_from(tilted.flatten(0, -1)).unwrap();
        for t in 0..41 {
            let from_now = t as f32 - 15.0;
            let (x, y) = (xy[2 * t], xy[2 * t + 1]);
            assert!(
                (x - 0.1 * from_now.min(0.0)).abs() < 1e-5,
                "step {t}: x {x}"
            );
            assert!((y - 0.2 * from_now).abs() < 1e-5, "step {t}: y {y}");
        }
    }
}
