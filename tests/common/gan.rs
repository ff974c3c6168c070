//! GAN test helpers: small simulated tasks, small GAN settings and exclusive,
//! single-threaded use of libtorch.

use grtp::generative::discriminator::DiscriminatorConfig;
use grtp::generative::generator::{GeneratorConfig, GeneratorOutput};
use grtp::generative::options::{GanOptions, Kinematics};
use grtp::ingest::{ingest, Format, ReaderOptions};
use grtp::scenes::SceneParams;
use grtp::store::Task;
use std::path::Path;
use std::sync::{Mutex, MutexGuard};

/// libtorch's random generator is global: tests that seed it run one at a time.
static TORCH_RNG: Mutex<()> = Mutex::new(());

/// Holds libtorch for the calling test alone, on one CPU thread, with subnormal floats
/// flushed as the grtp binary has them. Its random generator is global, and with several
/// threads its MKL and OpenMP kernels may add up in another order from one call to the
/// next on some CPUs (in CI a resumed GAN run once ended with other weights than the
/// uninterrupted one), so runs agree bit for bit only on one thread.
pub fn exclusive_torch() -> MutexGuard<'static, ()> {
    let guard = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    tch::set_num_threads(1);
    grtp::cpu::flush_subnormals();
    guard
}

/// A task of two simulated minutes of `preset`, ingested in memory as `name`.
pub fn task(dir: &Path, preset: &str, name: &str) -> Task {
    let sim = grtp::sim::simulate(preset, 2.0, 4, &dir.join(name), false).unwrap();
    let format = if sim.format == "highd" {
        Format::Highd
    } else {
        Format::Ngsim
    };
    let reader = ReaderOptions {
        format,
        location: None,
        csv: None,
    };
    let (manifest, scenes) = ingest(
        &sim.files[..1],
        &reader,
        &SceneParams::default(),
        name,
        true,
    )
    .unwrap();
    Task { manifest, scenes }
}

/// GAN settings small enough for a test: `epochs` epochs of 128 scenes of a narrow
/// displacement generator (32-wide GRUs on a 16-wide path embedding, a sixteenth of the
/// default's recurrent work) with a weight average and a constant learning rate. These
/// tests check bookkeeping (selection, resume, evolution), which does not depend on the
/// width; the recommended recipe is tested apart.
pub fn small(epochs: usize) -> GanOptions {
    GanOptions {
        generator: GeneratorConfig {
            output: GeneratorOutput::Displacements,
            hidden: 32,
            embedding: 16,
            ..Kinematics::None.apply(GeneratorConfig::default())
        },
        discriminator: DiscriminatorConfig::default(),
        epochs,
        batch_size: 32,
        learning_rate: 5e-4,
        critic_steps: 2,
        max_scenes: 128,
        bank_scenes: 64,
        seed: 1,
        ema_decay: 0.995,
        lr_decay_start: 1.0,
        selection: None,
    }
}
