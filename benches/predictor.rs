//! Task-model benchmark: training steps/s and inference scenes/s (f32 and bfloat16) of
//! grtp (tch) side by side with the same model in PyTorch
//! (`bench/pytorch_task_model.py`), same shapes and threads, alternating in rounds and
//! reporting medians (this machine's speed drifts). grtp's batches are gathered from a
//! real task store (a simulated us-dense task); PyTorch gets ready-made synthetic
//! tensors, which favours it.
//!
//! bf16 inference is timed only where the CPU computes bf16 natively (AMX or
//! AVX-512-BF16); elsewhere libtorch takes a scalar path many times slower than f32
//! and the case is skipped.
//!
//! Run: `scripts/with-torch.sh cargo bench --bench predictor` (`GRTP_BENCH_THREADS`
//! sets the threads, default 2; `GRTP_BENCH_ROUNDS` the rounds, default 3).

mod common;

use common::{env_or, machine, median, peak_rss_mb, us_dense_task};
use grtp::optim::Adam;
use grtp::predictor::model::{ModelConfig, TaskModel};
use grtp::samples::{Batch, Samples};
use grtp::scenes::Split;
use rand::{Rng, SeedableRng};
use std::process::Command;
use std::time::Instant;
use tch::{nn::VarStore, Device, Kind};

const BATCH: usize = 128;
const CHUNK: usize = 4096;

/// Median steps/s over 40 timed training steps (after 5 warm-up steps).
fn train_rate(
    model: &TaskModel,
    adam: &mut Adam,
    train: &Samples,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> f64 {
    let mut step = || {
        let ids: Vec<i64> = (0..BATCH)
            .map(|_| rng.random_range(0..train.len() as i64))
            .collect();
        let b = train.batch(&ids, Device::Cpu);
        let loss = (model.forward(&b) - &b.fut)
            .square()
            .sum_dim_intlist([2i64].as_slice(), false, Kind::Float)
            .mean(Kind::Float);
        adam.zero_grad();
        loss.backward();
        adam.clip_grad_norm(10.0);
        adam.step();
        loss.double_value(&[])
    };
    for _ in 0..5 {
        step();
    }
    median(
        (0..40)
            .map(|_| {
                let t = Instant::now();
                step();
                1.0 / t.elapsed().as_secs_f64()
            })
            .collect(),
    )
}

/// Scenes/s predicting 16 batches of `CHUNK` scenes.
fn infer_rate(model: &TaskModel, batches: &[Batch]) -> f64 {
    tch::no_grad(|| {
        let _ = model.forward(&batches[0]);
        let t = Instant::now();
        for k in 0..16 {
            let b = &batches[k % batches.len()];
            let _ = model.forward(b);
        }
        (16 * CHUNK) as f64 / t.elapsed().as_secs_f64()
    })
}

/// A bf16 rate, or "skipped" where the CPU has no native bf16 (the rate is NaN).
fn bf16_cell(rate: f64) -> String {
    if rate.is_nan() {
        "skipped (no native bf16)".into()
    } else {
        format!("{rate:.0}")
    }
}

fn main() -> anyhow::Result<()> {
    grtp::cpu::configure_process();
    let (threads, rounds) = (
        env_or("GRTP_BENCH_THREADS", 2),
        env_or("GRTP_BENCH_ROUNDS", 3).max(1),
    );
    tch::set_num_threads(threads as i32);
    let bf16 = grtp::cpu::Cpu::this().native_bf16();
    println!("machine: {}", machine());
    if !bf16 {
        println!("no native bf16 on this CPU: the bf16 inference cases are skipped");
    }
    let dir = tempfile::tempdir()?;
    let task = us_dense_task(3.0, dir.path())?;
    let norm = ModelConfig::preset("small")?.normalisation;
    let train = Samples::from_tasks(&[&task], Split::Train, norm)?;
    let per_scene = train.nbr_offsets.last().copied().unwrap_or(0) as f64 / train.len() as f64;
    println!("task: {} training scenes, {per_scene:.2} neighbours per scene, {threads} threads, {rounds} rounds", train.len());

    let build = || -> anyhow::Result<(VarStore, TaskModel)> {
        tch::manual_seed(1);
        let vs = VarStore::new(Device::Cpu);
        let model = TaskModel::new(&vs.root(), ModelConfig::preset("small")?);
        Ok((vs, model))
    };
    let (vs, model) = build()?;
    let (mut vs_bf16, model_bf16) = build()?;
    vs_bf16.bfloat16();
    let mut adam = Adam::new(&vs, 1e-3);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let ids: Vec<i64> = (0..CHUNK as i64).map(|i| i % train.len() as i64).collect();
    let batches: Vec<Batch> = (0..4).map(|_| train.batch(&ids, Device::Cpu)).collect();

    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/bench/pytorch_task_model.py");
    let py = std::env::var("GRTP_PYTHON").unwrap_or_else(|_| "python3".into());
    let (mut g, mut p): (Vec<[f64; 3]>, Vec<[f64; 3]>) = (Vec::new(), Vec::new());
    let mut torch_version = String::new();
    for _ in 0..rounds {
        g.push([
            train_rate(&model, &mut adam, &train, &mut rng),
            infer_rate(&model, &batches),
            if bf16 {
                infer_rate(&model_bf16, &batches)
            } else {
                f64::NAN
            },
        ]);
        let out = Command::new(&py)
            .args([
                script,
                "--threads",
                &threads.to_string(),
                "--batch",
                &BATCH.to_string(),
                "--neighbours",
                &format!("{per_scene:.3}"),
                "--bf16",
                if bf16 { "1" } else { "0" },
            ])
            .output()?;
        if !out.status.success() {
            println!(
                "PyTorch run failed ({py}): {}",
                String::from_utf8_lossy(&out.stderr)
                    .lines()
                    .last()
                    .unwrap_or("")
            );
            continue;
        }
        let v: serde_json::Value = serde_json::from_slice(&out.stdout)?;
        let num = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
        torch_version = v["torch"].as_str().unwrap_or("?").to_string();
        p.push([
            num("train_steps_per_s"),
            num("inference_scenes_per_s"),
            num("inference_bf16_scenes_per_s"),
        ]);
    }
    let col = |rows: &[[f64; 3]], i: usize| median(rows.iter().map(|r| r[i]).collect());
    println!();
    println!("| task model (small preset), {threads} threads, median of {rounds} | training steps/s (batch {BATCH}) | inference scenes/s f32 | inference scenes/s bf16 |");
    println!("|---|---:|---:|---:|");
    println!(
        "| grtp (tch, batches gathered from the task store) | {:.1} | {:.0} | {} |",
        col(&g, 0),
        col(&g, 1),
        bf16_cell(col(&g, 2))
    );
    let mut json = serde_json::json!({ "machine": machine(), "threads": threads, "rounds": g,
        "grtp": [col(&g, 0), col(&g, 1), col(&g, 2)], "grtp_peak_rss_mb": peak_rss_mb() });
    if !p.is_empty() {
        println!(
            "| PyTorch {torch_version} (synthetic tensors) | {:.1} | {:.0} | {} |",
            col(&p, 0),
            col(&p, 1),
            bf16_cell(col(&p, 2))
        );
        json["pytorch"] = serde_json::json!({ "version": torch_version, "rounds": p, "median": [col(&p, 0), col(&p, 1), col(&p, 2)] });
    }
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/target/bench-predictor.json");
    std::fs::write(path, serde_json::to_vec_pretty(&json)?)?;
    println!("JSON: {path}");
    Ok(())
}
