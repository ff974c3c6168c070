//! GAN test helpers: small simulated tasks, small GAN settings and the lock around
//! libtorch's global random generator.

use grtp::generative::options::GanOptions;
use grtp::ingest::{ingest, Format, ReaderOptions};
use grtp::scenes::SceneParams;
use grtp::store::Task;
use std::path::Path;
use std::sync::Mutex;

/// libtorch's random generator is global: tests that seed it run one at a time.
pub static TORCH_RNG: Mutex<()> = Mutex::new(());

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

/// GAN settings small enough for a test: `epochs` epochs of 128 scenes.
pub fn small(epochs: usize) -> GanOptions {
    GanOptions {
        epochs,
        batch_size: 32,
        max_scenes: 128,
        bank_scenes: 64,
        critic_steps: 2,
        learning_rate: 5e-4,
        ..GanOptions::default()
    }
}
