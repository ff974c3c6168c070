//! Helpers shared by the benchmarks (each benchmark uses some of them).
#![allow(dead_code)]

use grtp::ingest::{ingest, Format, ReaderOptions};
use grtp::scenes::SceneParams;
use grtp::store::Task;
use std::process::Command;

/// The integer in environment variable `name`, or `default`.
pub fn env_or(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|t| t.parse().ok())
        .unwrap_or(default)
}

/// A task of `minutes` of simulated us-dense traffic, ingested through the NGSIM
/// reader (the simulated files live in `dir`).
pub fn us_dense_task(minutes: f64, dir: &std::path::Path) -> anyhow::Result<Task> {
    let sim = grtp::sim::simulate("us-dense", minutes, 1, dir, false)?;
    let reader = ReaderOptions {
        format: Format::Ngsim,
        location: None,
        csv: None,
    };
    let (manifest, scenes) = ingest(&sim.files, &reader, &SceneParams::default(), "bench", true)?;
    Ok(Task { manifest, scenes })
}

/// The machine (CPU model, threads, vector extensions), for a benchmark's first line
/// and its JSON.
pub fn machine() -> String {
    grtp::cpu::Cpu::this().to_string()
}

/// Peak resident memory of this process so far, in MB.
pub fn peak_rss_mb() -> f64 {
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: getrusage writes into the struct it is given.
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut usage) };
    usage.ru_maxrss as f64 / 1024.0
}

/// The median of `v` (NaN when empty).
pub fn median(mut v: Vec<f64>) -> f64 {
    grtp::numeric::quantile(&mut v, 0.5).unwrap_or(f64::NAN)
}

/// Runs one benchmark case in a child process and reads the JSON line it prints last;
/// None (with the reason printed) when it cannot start, fails or prints no JSON.
pub fn run_case(mut cmd: Command, name: &str) -> Option<serde_json::Value> {
    let out = match cmd.output() {
        Ok(o) => o,
        Err(e) => {
            println!("{name}: could not start ({e})");
            return None;
        }
    };
    let last = |b: &[u8]| {
        String::from_utf8_lossy(b)
            .lines()
            .last()
            .unwrap_or("")
            .to_string()
    };
    if !out.status.success() {
        println!("{name} failed: {}", last(&out.stderr));
        return None;
    }
    serde_json::from_str(&last(&out.stdout)).ok()
}
