//! CKLD's MDN fit: milliseconds per epoch over 5000 conditions (and per 1000
//! conditions) of grtp's `divergence::mdn::fit` side by side with the same network,
//! loss and optimiser in PyTorch (`bench/pytorch_mdn.py`), CKLD's default settings
//! (two tanh layers of 64, 20 components, batches of 1024, Adam 4e-4, head penalty
//! 0.1), synthetic conditions of CKLD's shapes (47 inputs, 50 outputs), alternating in
//! rounds, each case in its own process. Prints the machine and a table, and writes
//! `target/bench-mdn.json`.
//!
//! Run: `scripts/with-torch.sh cargo bench --bench mdn` (`GRTP_BENCH_THREADS` sets the
//! threads, default 2; `GRTP_BENCH_ROUNDS` the rounds, default 3).

mod common;

use common::{env_or, machine, median, peak_rss_mb, run_case};
use grtp::divergence::mdn::{fit, MdnConfig};
use grtp::divergence::DivergenceOptions;
use serde_json::json;
use std::process::Command;
use std::time::Instant;
use tch::{Device, Kind, Tensor};

const CONDITIONS: i64 = 5000;
const INPUTS: i64 = 47;
const OUTPUTS: i64 = 50;
/// Timed epochs per case and round (after one warm-up epoch).
const EPOCHS: usize = 20;

/// The child process: times grtp's fit and prints one JSON line.
fn grtp_case() -> anyhow::Result<()> {
    tch::manual_seed(1);
    let x = Tensor::randn([CONDITIONS, INPUTS], (Kind::Float, Device::Cpu));
    let y = x.narrow(1, 0, 1).tanh().repeat([1, OUTPUTS])
        + Tensor::randn([CONDITIONS, OUTPUTS], (Kind::Float, Device::Cpu)) * 0.1;
    let d = DivergenceOptions::DEFAULT;
    let config = MdnConfig {
        input: INPUTS,
        output: OUTPUTS,
        hidden: d.hidden,
        components: d.components,
        min_sigma: d.min_sigma,
    };
    let bar = indicatif::ProgressBar::hidden();
    let mut times = Vec::new();
    for epochs in [1, EPOCHS + 1] {
        let opts = grtp::divergence::mdn::FitOptions {
            epochs,
            patience: epochs,
            ..d.fit
        };
        let start = Instant::now();
        fit(config, &opts, (&x, &y), None, Device::Cpu, &bar)?;
        times.push(start.elapsed().as_secs_f64() * 1e3);
    }
    // The second fit's epochs beyond the first (its warm-up, as the PyTorch side skips).
    let epoch_ms = (times[1] - times[0]) / EPOCHS as f64;
    println!(
        "{}",
        json!({ "epoch_ms": epoch_ms, "peak_rss_mb": peak_rss_mb() })
    );
    Ok(())
}

fn main() -> anyhow::Result<()> {
    grtp::cpu::configure_process();
    let threads = env_or("GRTP_BENCH_THREADS", 2);
    tch::set_num_threads(threads as i32);
    if std::env::var_os("GRTP_BENCH_MDN_CASE").is_some() {
        return grtp_case();
    }
    let rounds = env_or("GRTP_BENCH_ROUNDS", 3).max(1);
    println!("machine: {}", machine());
    println!("MDN fit, CKLD defaults, {CONDITIONS} conditions, {threads} threads, {rounds} rounds of {EPOCHS} epochs");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/bench/pytorch_mdn.py");
    let py = std::env::var("GRTP_PYTHON").unwrap_or_else(|_| "python3".into());
    let (mut g, mut p, mut torch) = (Vec::new(), Vec::new(), String::new());
    let (mut g_rss, mut p_rss) = (0.0f64, 0.0f64);
    for _ in 0..rounds {
        let mut c = Command::new(std::env::current_exe()?);
        c.env("GRTP_BENCH_MDN_CASE", "1");
        if let Some(v) = run_case(c, "grtp") {
            g.push(v["epoch_ms"].as_f64().unwrap_or(f64::NAN));
            g_rss = g_rss.max(v["peak_rss_mb"].as_f64().unwrap_or(0.0));
        }
        let mut c = Command::new(&py);
        c.args([
            script,
            "--threads",
            &threads.to_string(),
            "--conditions",
            &CONDITIONS.to_string(),
            "--epochs",
            &EPOCHS.to_string(),
        ]);
        if let Some(v) = run_case(c, "PyTorch") {
            p.push(v["epoch_ms"].as_f64().unwrap_or(f64::NAN));
            p_rss = p_rss.max(v["peak_rss_mb"].as_f64().unwrap_or(0.0));
            torch = v["torch"].as_str().unwrap_or("?").to_string();
        }
    }
    let per_thousand = |ms: f64| ms * 1000.0 / CONDITIONS as f64;
    let rounds_of = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{x:.0}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    println!();
    println!("| MDN fit, {threads} threads | ms per epoch (median) | per-round ms | ms per 1000 conditions | peak RSS MB |");
    println!("|---|---:|---|---:|---:|");
    let mut json = json!({ "machine": machine(), "threads": threads, "conditions": CONDITIONS, "rounds": rounds });
    for (label, key, v, rss) in [
        ("grtp (tch)".to_string(), "grtp", &g, g_rss),
        (format!("PyTorch {torch}"), "pytorch", &p, p_rss),
    ] {
        if v.is_empty() {
            continue;
        }
        let ms = median(v.clone());
        println!(
            "| {label} | {ms:.1} | {} | {:.1} | {rss:.0} |",
            rounds_of(v),
            per_thousand(ms)
        );
        json[format!("{key}_epoch_ms")] = json!(ms);
        json[format!("{key}_round_ms")] = json!(v);
        json[format!("{key}_peak_rss_mb")] = json!(rss);
    }
    if let (Some(a), Some(b)) = (
        json["grtp_epoch_ms"].as_f64(),
        json["pytorch_epoch_ms"].as_f64(),
    ) {
        println!("\ngrtp is {:.2}x faster than PyTorch", b / a);
    }
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/target/bench-mdn.json");
    std::fs::write(path, serde_json::to_vec_pretty(&json)?)?;
    println!("JSON: {path}");
    Ok(())
}
