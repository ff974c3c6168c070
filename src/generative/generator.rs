//! The R2GAN generator: GP sample paths → MLP → bidirectional layer-normalised GRU
//! whose initial states come from each vehicle's position condition → per-vehicle
//! code → mean pairwise interaction with the scene's other vehicles → tanh output of a
//! 41 × 2 window for every vehicle: positions (the reference), a start point and
//! per-step displacements summed along the window, or displacements around each
//! vehicle's grid cell at the current step (anchored, in grid units). An anchored
//! generator can also take each vehicle's mean velocity over the history, and its
//! lengthways acceleration, as conditions and keep to them exactly.

use super::gp::GaussianProcess;
use super::kinematics::{with_acceleration, with_persistence, with_velocity};
use super::scenes::{GanBatchLayout, CONDITION_WIDTH};
use crate::numeric::leaky_relu;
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
    /// to match exactly (see [`with_acceleration`]). Changes of speed then come from the
    /// conditions too, and with persistence the future continues a real trend.
    #[serde(default)]
    pub acceleration_condition: bool,
    /// Anchored only: the future keeps a share of the acceleration of the window's own
    /// history lengthways, a share in [0, 1] the generator chooses per vehicle (see
    /// [`with_persistence`]). Real traffic keeps much of its acceleration; a generator
    /// whose speeds fluctuate about a level makes futures that revert instead.
    #[serde(default)]
    pub acceleration_persistence: bool,
    /// How the output layer starts (generators saved before this option: `random`).
    #[serde(default)]
    pub start: GeneratorStart,
}

/// How a generator's output layer is initialised.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum GeneratorStart {
    /// libtorch's default random initialisation: an untrained anchored generator is a
    /// random walk of up to [`ANCHORED_MAX_STEP`] per step.
    #[default]
    Random,
    /// Anchored only: zero weights and bias, so that an untrained generator outputs 0
    /// at every step, which the anchored output turns into the kinematics of its
    /// conditions (their speed and acceleration, no sideways motion after the current
    /// step). Training then starts from plausible scenes, which short runs need: on
    /// the demo's us-dense, 4 epochs of 1024 scenes, lane changes fell from 99.7 % of
    /// generated scenes to 6.5 % (real 10.5 %) and the solver trained on them from
    /// 8.13 to 4.57 m at 5 s; at epochs 10 and 20 of the 80-epoch recipe on
    /// urban-merge its CKLD was worse (100 and 41 against 30 and 18;
    /// docs/experiments.md, 2026-12-18 evening).
    Kinematics,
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
            start: GeneratorStart::Random,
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
        leaky_relu(&layer_norm(&self.linear.forward(x), self.width), 0.1)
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
    /// Factor on the prior's sample paths (1: as trained).
    noise_scale: f64,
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
                nn::linear(p / "out2", 8, 2, output_init(config.start)),
            ),
            persistence: config
                .acceleration_persistence
                .then(|| nn::linear(p / "persistence", c, 1, Default::default())),
            prior: GaussianProcess::new(config.window as usize, 3.0, 1.0, 1.0),
            noise_scale: 1.0,
            config,
        }
    }

    /// Scales the prior's sample paths by `scale` from now on (the truncation trick:
    /// below 1 the generator draws nearer its typical output, trading variety for
    /// fidelity; 0 makes it deterministic). Training keeps 1.
    pub fn set_noise_scale(&mut self, scale: f64) {
        self.noise_scale = scale;
    }

    /// The factor on the prior's sample paths (see [`Generator::set_noise_scale`]).
    pub fn noise_scale(&self) -> f64 {
        self.noise_scale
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
    /// condition's (see [`with_velocity`] for the future). Noise comes from libtorch's
    /// generator ([`Generator::noise`]).
    pub fn forward(&self, conditions: &Tensor, layout: &GanBatchLayout) -> Tensor {
        let z = self.noise(conditions.size()[0], conditions.device());
        self.forward_with_noise(conditions, layout, &z)
    }

    /// The prior's sample paths `[T, rows, paths]` for `rows` vehicles, scaled by the
    /// noise scale; the rows of a sub-range are those of the sub-range of vehicles.
    pub fn noise(&self, rows: i64, device: Device) -> Tensor {
        self.prior.sample(rows, self.config.paths, device) * self.noise_scale
    }

    /// [`Generator::forward`] with the noise `z` ([`Generator::noise`]) given.
    pub fn forward_with_noise(
        &self,
        conditions: &Tensor,
        layout: &GanBatchLayout,
        z: &Tensor,
    ) -> Tensor {
        let (cells, conditions) = (
            conditions.narrow(1, 0, 2),
            conditions.narrow(1, 0, self.config.condition_width()),
        );
        let e = self
            .path_embedding
            .1
            .forward(&self.path_embedding.0.forward(z));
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
                let history = self.config.history;
                let mut anchored = self.anchored(&out, &cells, layout);
                if self.config.acceleration_condition {
                    anchored = with_acceleration(&anchored, &conditions.select(1, 4), history);
                }
                if let Some(share) = &persistence {
                    anchored = with_persistence(&anchored, share, history);
                }
                if self.config.velocity_condition {
                    with_velocity(&anchored, &conditions.narrow(1, 2, 2), history)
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
}

/// The output layer's initialisation for `start` (see [`GeneratorStart`]).
fn output_init(start: GeneratorStart) -> nn::LinearConfig {
    match start {
        GeneratorStart::Random => Default::default(),
        GeneratorStart::Kinematics => nn::LinearConfig {
            ws_init: nn::Init::Const(0.0),
            bs_init: Some(nn::Init::Const(0.0)),
            bias: true,
        },
    }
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
    use super::super::kinematics::window_acceleration;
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
        let mut g = Generator::new(&vs.root(), config);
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
            let own = window_acceleration(&out.permute([1, 0, 2]), 16);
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
        // Backward flows into every parameter.
        let loss = out.square().sum(Kind::Float);
        loss.backward();
        for (name, v) in vs.variables() {
            assert!(v.grad().defined(), "{name} has no gradient");
        }
        // A row's output depends on its own scene only: changing scene 2's conditions
        // leaves scenes 0 and 1 as they were. Compared without noise: re-seeding
        // libtorch's global generator does not repeat the noise while tests in other
        // threads draw from it.
        g.set_noise_scale(0.0);
        let moved = cond.copy();
        let _ = moved.narrow(0, 3, 2).fill_(0.5);
        let (before, again) =
            tch::no_grad(|| (g.forward(&cond, &layout), g.forward(&moved, &layout)));
        let same = (again.narrow(0, 0, 3) - before.narrow(0, 0, 3)).abs().max();
        assert!(same.double_value(&[]) < 1e-6);
        let changed = (again.narrow(0, 3, 2) - before.narrow(0, 3, 2)).abs().max();
        assert!(changed.double_value(&[]) > 1e-4);
        // With noise, a sub-range of scenes given its rows of the noise gives those
        // rows of the whole batch (sampling runs the network on parts of a draw).
        g.set_noise_scale(1.0);
        let z = g.noise(5, Device::Cpu);
        let whole = tch::no_grad(|| g.forward_with_noise(&cond, &layout, &z));
        let parts = [(0, vec![0, 2, 3]), (3, vec![0, 2])];
        for (first, offsets) in parts {
            let rows = *offsets.last().unwrap();
            let sub = GanBatchLayout::new(&offsets, Device::Cpu);
            let part = tch::no_grad(|| {
                g.forward_with_noise(
                    &cond.narrow(0, first, rows),
                    &sub,
                    &z.narrow(1, first, rows),
                )
            });
            let off = (part - whole.narrow(0, first, rows)).abs().max();
            assert!(off.double_value(&[]) < 1e-5, "rows from {first}: {off}");
        }
    }

    /// An untrained anchored generator of the kinematics start draws its conditions'
    /// kinematics. Called by
    /// the noise test: both draw from libtorch's global generator, which tests in
    /// parallel threads would share.
    fn check_untrained_kinematics() {
        let vs = nn::VarStore::new(Device::Cpu);
        let config = GeneratorConfig {
            output: GeneratorOutput::Anchored,
            velocity_condition: true,
            acceleration_condition: true,
            acceleration_persistence: true,
            start: GeneratorStart::Kinematics,
            ..GeneratorConfig::default()
        };
        let g = Generator::new(&vs.root(), config);
        let cond =
            Tensor::from_slice(&[0f32, 0.0, 0.01, 0.2, 0.002, 1.0, -0.5, -0.02, 0.3, -0.001])
                .view([2, 5]);
        let layout = GanBatchLayout::new(&[0, 2], Device::Cpu);
        let out = g.forward(&cond, &layout);
        // The noise only reaches the persistence share, not the sideways course.
        let again = g.forward(&cond, &layout);
        let gap = (out.select(2, 0) - again.select(2, 0)).abs().max();
        assert_eq!(
            gap.double_value(&[]),
            0.0,
            "sideways course depends on noise"
        );
        // No sideways motion after the current step (15); the history keeps the
        // condition's mean sideways velocity.
        let future = out.narrow(1, 15, 26).select(2, 0);
        let sideways = (&future - future.narrow(1, 0, 1)).abs().max();
        assert!(sideways.double_value(&[]) < 1e-6);
        let own = (out.select(1, 15) - out.select(1, 0)) / 15.0;
        let off = (own - cond.narrow(1, 2, 2)).abs().max().double_value(&[]);
        assert!(off < 1e-5, "mean history velocity {off} off its condition");
    }

    #[test]
    fn noise_scale_zero_is_deterministic_and_one_is_as_trained() {
        check_untrained_kinematics();
        tch::manual_seed(0);
        let vs = nn::VarStore::new(Device::Cpu);
        let config = GeneratorConfig {
            output: GeneratorOutput::Anchored,
            ..GeneratorConfig::default()
        };
        let mut g = Generator::new(&vs.root(), config);
        let cond = Tensor::from_slice(&[0f32, 0.0, -1.0, 0.5, 1.0, -0.5]).view([3, 2]);
        let layout = GanBatchLayout::new(&[0, 2, 3], Device::Cpu);
        // No re-seeding: tests in other threads draw from libtorch's global generator
        // too, so the same seed need not give the same noise.
        let gap = |a: &Tensor, b: &Tensor| (a - b).abs().max().double_value(&[]);
        let first = g.forward(&cond, &layout);
        assert!(
            gap(&first, &g.forward(&cond, &layout)) > 1e-4,
            "draws should differ"
        );
        g.set_noise_scale(0.0);
        assert_eq!(
            gap(&g.forward(&cond, &layout), &g.forward(&cond, &layout)),
            0.0
        );
        // The scale multiplies the prior's paths (unit variance as trained).
        for scale in [0.5, 1.0] {
            g.set_noise_scale(scale);
            let sd = g.noise(20_000, Device::Cpu).std(true).double_value(&[]);
            assert!((sd - scale).abs() < 0.02 * scale, "scale {scale}: sd {sd}");
        }
    }
}
