//! The trajectory predictor on libtorch (`tch`): normalised samples gathered from the
//! task store ([`data`]), the task model ([`model`]), training with exact resume
//! ([`training`], [`checkpoint`]) and evaluation / prediction ([`inference`]).

pub mod checkpoint;
pub mod inference;
pub mod model;
pub mod settings;
pub mod training;

use anyhow::{bail, Result};
use tch::Device;

/// Compute device choice of the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DeviceChoice {
    /// CUDA when libtorch sees a GPU, else CPU.
    Auto,
    /// CPU.
    Cpu,
    /// The first CUDA GPU; an error when there is none.
    Cuda,
}

/// Arithmetic used for inference (training is always `f32`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// 32-bit floats, as trained.
    #[default]
    F32,
    /// bfloat16 weights and activations (AMX / AVX-512-BF16 CPUs, recent GPUs): faster,
    /// with errors changed by a few centimetres (see `grtp evaluate --precision`).
    Bf16,
}

impl Precision {
    /// The arithmetic to use on `device`: bf16 on a CPU without native bf16 (AMX or
    /// AVX-512-BF16) falls back to f32 with a one-line note, because libtorch would
    /// compute it with a scalar loop many times slower than f32.
    pub fn on(self, device: Device) -> Precision {
        if self != Precision::Bf16 || device != Device::Cpu {
            return self;
        }
        let cpu = crate::cpu::Cpu::this();
        if !cpu.native_bf16() {
            eprintln!(
                "--precision bf16: this CPU ({}) has no native bf16, using f32",
                cpu.model
            );
            return Precision::F32;
        }
        self
    }
}

/// The device for `choice`, with `threads` CPU threads for libtorch (0 = its default).
pub fn device(choice: DeviceChoice, threads: usize) -> Result<Device> {
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    anyhow::ensure!(
        threads <= 4 * cpus,
        "--threads {threads} is more than four per CPU this process may use ({cpus}); \
         use at most {} (0: libtorch's default)",
        4 * cpus
    );
    if threads > 0 {
        tch::set_num_threads(threads as i32);
    }
    Ok(match choice {
        DeviceChoice::Cpu => Device::Cpu,
        DeviceChoice::Auto => Device::cuda_if_available(),
        DeviceChoice::Cuda if tch::Cuda::is_available() => Device::Cuda(0),
        DeviceChoice::Cuda => {
            bail!("--device cuda: libtorch sees no CUDA GPU here (use --device cpu or auto)")
        }
    })
}
