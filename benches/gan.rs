//! R2GAN benchmark: where a training iteration's time goes. For batches of real
//! scenes of a simulated us-dense task it times, as medians over repeats, the
//! generator forward without gradients, the generator forward + backward, the
//! discriminator forward + backward on real scenes, and one full training iteration
//! (discriminator step, then generator step on the same draw), for both generator
//! outputs, and prints a table (ms per batch, scenes/s).
//!
//! Run: `scripts/with-torch.sh cargo bench --bench gan` (`GRTP_BENCH_THREADS` sets the
//! threads, default 2; `GRTP_BENCH_BATCH` the scenes per batch, default 128).

mod common;

use common::{env_or, us_dense_task};
use grtp::generative::discriminator::{Discriminator, DiscriminatorConfig};
use grtp::generative::generator::{Generator, GeneratorConfig, GeneratorOutput};
use grtp::generative::scenes::GanScenes;
use grtp::generative::training::bce;
use grtp::optim::Adam;
use grtp::scenes::Split;
use std::time::Instant;
use tch::{nn::VarStore, Device, Kind};

/// Median milliseconds of `f` over 12 timed calls (after 2 warm-up calls).
fn median_ms(mut f: impl FnMut()) -> f64 {
    for _ in 0..2 {
        f();
    }
    let mut v: Vec<f64> = (0..12)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    grtp::numeric::quantile(&mut v, 0.5).unwrap_or(f64::NAN)
}

fn main() -> anyhow::Result<()> {
    let threads = env_or("GRTP_BENCH_THREADS", 2);
    let batch = env_or("GRTP_BENCH_BATCH", 128) as i64;
    tch::set_num_threads(threads as i32);
    let dir = tempfile::tempdir()?;
    let task = us_dense_task(3.0, dir.path())?;
    let gan = GanScenes::from_task(&task, Split::Train)?;
    let ids: Vec<i64> = (0..batch).map(|i| i % gan.len() as i64).collect();
    let b = gan.batch(&ids, Device::Cpu);
    println!(
        "{} scenes per batch ({} vehicles), {threads} threads",
        batch,
        b.conditions.size()[0]
    );
    println!("| generator output | G forward | G fwd+bwd | D fwd+bwd | iteration | scenes/s |");
    println!("|---|---:|---:|---:|---:|---:|");
    for output in [GeneratorOutput::Positions, GeneratorOutput::Displacements] {
        tch::manual_seed(1);
        let g_vs = VarStore::new(Device::Cpu);
        let g = Generator::new(
            &g_vs.root(),
            GeneratorConfig {
                output,
                ..GeneratorConfig::default()
            },
        );
        let d_vs = VarStore::new(Device::Cpu);
        let d = Discriminator::new(&d_vs.root(), DiscriminatorConfig::default());
        let (mut g_adam, mut d_adam) = (Adam::new(&g_vs, 1e-4), Adam::new(&d_vs, 1e-4));
        let forward = median_ms(|| {
            let _ = tch::no_grad(|| g.forward(&b.conditions, &b.layout));
        });
        let g_both = median_ms(|| {
            g_adam.zero_grad();
            g.forward(&b.conditions, &b.layout)
                .square()
                .sum(Kind::Float)
                .backward();
        });
        let d_both = median_ms(|| {
            d_adam.zero_grad();
            bce(&d.forward(&b.windows, &b.layout), true).backward();
        });
        let iteration = median_ms(|| {
            let fake = g.forward(&b.conditions, &b.layout);
            let d_loss = (bce(&d.forward(&b.windows, &b.layout), true)
                + bce(&d.forward(&fake.detach(), &b.layout), false))
                * 0.5;
            d_adam.zero_grad();
            d_loss.backward();
            d_adam.step();
            let g_loss = bce(&d.forward(&fake, &b.layout), true);
            g_adam.zero_grad();
            d_adam.zero_grad();
            g_loss.backward();
            g_adam.step();
        });
        println!(
            "| {output:?} | {forward:.1} ms | {g_both:.1} ms | {d_both:.1} ms | {iteration:.1} ms | {:.0} |",
            2.0 * batch as f64 / (iteration / 1e3)
        );
    }
    Ok(())
}
