//! Task-model benchmark: training steps/s and inference scenes/s of grtp (tch) side by
//! side in one run with the same model in PyTorch (`bench/pytorch_task_model.py`), same
//! shapes and threads. grtp's batches are gathered from a real task store (a simulated
//! us-dense task); PyTorch gets ready-made synthetic tensors, which favours it.
//!
//! Run: `scripts/with-torch.sh cargo bench --bench predictor` (`GRTP_BENCH_THREADS`
//! sets the threads, default 2).

use grtp::ingest::{ingest, Format, ReaderOptions};
use grtp::predictor::data::Samples;
use grtp::predictor::model::{ModelConfig, TaskModel};
use grtp::predictor::Adam;
use grtp::scenes::{SceneParams, Split};
use grtp::store::Task;
use rand::{Rng, SeedableRng};
use std::process::Command;
use std::time::Instant;
use tch::{nn::VarStore, Device, Kind};

fn main() -> anyhow::Result<()> {
    let threads: usize = std::env::var("GRTP_BENCH_THREADS")
        .ok()
        .and_then(|t| t.parse().ok())
        .unwrap_or(2);
    tch::set_num_threads(threads as i32);
    let dir = tempfile::tempdir()?;
    let sim = grtp::sim::simulate("us-dense", 3.0, 1, dir.path(), false)?;
    let reader = ReaderOptions {
        format: Format::Ngsim,
        location: None,
        csv: None,
    };
    let (manifest, scenes) = ingest(&sim.files, &reader, &SceneParams::default(), "bench", true)?;
    let task = Task { manifest, scenes };
    let train = Samples::from_tasks(&[&task], Split::Train)?;
    let per_scene = train.nbr_offsets.last().copied().unwrap_or(0) as f64 / train.len() as f64;
    println!(
        "task: {} training scenes, {per_scene:.2} neighbours per scene, {threads} threads",
        train.len()
    );

    tch::manual_seed(1);
    let mut vs = VarStore::new(Device::Cpu);
    let model = TaskModel::new(&vs.root(), ModelConfig::preset("small")?);
    let mut adam = Adam::new(&vs, 1e-3);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let batch = 128;
    let mut step = || {
        let ids: Vec<i64> = (0..batch)
            .map(|_| rng.random_range(0..train.len() as i64))
            .collect();
        let b = train.batch(&ids, Device::Cpu);
        let pred = model.forward(&b.hist, &b.nbrs, &b.owner);
        let loss = (pred - &b.fut)
            .square()
            .sum_dim_intlist([2i64].as_slice(), false, Kind::Float)
            .mean(Kind::Float);
        adam.zero_grad();
        loss.backward();
        adam.clip_grad_norm(10.0);
        adam.step();
        loss.double_value(&[])
    };
    for _ in 0..10 {
        step();
    }
    let mut times: Vec<f64> = (0..60)
        .map(|_| {
            let t = Instant::now();
            step();
            t.elapsed().as_secs_f64()
        })
        .collect();
    times.sort_by(f64::total_cmp);
    let grtp_train = 1.0 / times[times.len() / 2];

    let chunk = 4096usize;
    let ids: Vec<i64> = (0..chunk as i64).map(|i| i % train.len() as i64).collect();
    let batches: Vec<_> = (0..4).map(|_| train.batch(&ids, Device::Cpu)).collect();
    let infer = |model: &TaskModel| {
        tch::no_grad(|| {
            let _ = model.forward(&batches[0].hist, &batches[0].nbrs, &batches[0].owner);
            let t = Instant::now();
            let mut done = 0;
            while done < 65536 {
                let b = &batches[(done / chunk) % 4];
                let _ = model.forward(&b.hist, &b.nbrs, &b.owner);
                done += chunk;
            }
            done as f64 / t.elapsed().as_secs_f64()
        })
    };
    let grtp_infer = infer(&model);
    vs.bfloat16();
    let grtp_infer_bf16 = infer(&model);

    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/bench/pytorch_task_model.py");
    let py = std::env::var("GRTP_PYTHON").unwrap_or_else(|_| "python3".into());
    let out = Command::new(&py)
        .args([
            script,
            "--threads",
            &threads.to_string(),
            "--batch",
            &batch.to_string(),
            "--neighbours",
            &format!("{per_scene:.3}"),
        ])
        .output()?;
    println!();
    println!("| task model (small preset), {threads} threads | training steps/s (batch {batch}) | inference scenes/s f32 | inference scenes/s bf16 |");
    println!("|---|---:|---:|---:|");
    println!("| grtp (tch, batches gathered from the task store) | {grtp_train:.1} | {grtp_infer:.0} | {grtp_infer_bf16:.0} |");
    let mut json = serde_json::json!({
        "threads": threads,
        "grtp_train_steps_per_s": grtp_train,
        "grtp_inference_scenes_per_s": grtp_infer,
        "grtp_inference_bf16_scenes_per_s": grtp_infer_bf16,
    });
    if out.status.success() {
        let v: serde_json::Value = serde_json::from_slice(&out.stdout)?;
        let num = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
        println!(
            "| PyTorch {} (synthetic tensors) | {:.1} | {:.0} | {:.0} |",
            v["torch"].as_str().unwrap_or("?"),
            num("train_steps_per_s"),
            num("inference_scenes_per_s"),
            num("inference_bf16_scenes_per_s")
        );
        json["pytorch"] = v;
    } else {
        println!(
            "\nPyTorch run failed ({py}): {}",
            String::from_utf8_lossy(&out.stderr)
                .lines()
                .last()
                .unwrap_or("")
        );
    }
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/target/bench-predictor.json");
    std::fs::write(path, serde_json::to_vec_pretty(&json)?)?;
    println!("JSON: {path}");
    Ok(())
}
