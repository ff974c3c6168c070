//! Helpers shared by the integration tests.
#![allow(dead_code)]

pub mod gan;

use std::path::PathBuf;
use std::process::{Command, Output};

/// The real-data folder (`GRTP_REAL_DATA`, else `../shared/data/real` beside the
/// repository). `None`, with a clear SKIP line, when it is absent; in CI (`CI=true`)
/// its absence is a failure, because the data is meant to be there.
pub fn real_data(test: &str) -> Option<PathBuf> {
    let dir = std::env::var_os("GRTP_REAL_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/real"));
    if dir.join("SOURCES.md").exists() {
        return Some(dir);
    }
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!(
            "{test}: real data not found at {} (set GRTP_REAL_DATA)",
            dir.display()
        );
    }
    eprintln!(
        "SKIPPED {test}: real data not found at {} (set GRTP_REAL_DATA)",
        dir.display()
    );
    None
}

/// A task ingested from `minutes` of the us-dense simulator with `seed`, whose raw
/// files go under `dir/raw`.
pub fn simulated_us_dense(
    dir: &std::path::Path,
    minutes: f64,
    seed: u64,
    name: &str,
) -> grtp::store::Task {
    let sim = grtp::sim::simulate("us-dense", minutes, seed, &dir.join("raw"), false).unwrap();
    let reader = grtp::ingest::ReaderOptions {
        format: grtp::ingest::Format::Ngsim,
        location: None,
        csv: None,
    };
    let (manifest, scenes) = grtp::ingest::ingest(
        &sim.files,
        &reader,
        &grtp::scenes::SceneParams::default(),
        name,
        true,
    )
    .unwrap();
    grtp::store::Task { manifest, scenes }
}

/// The Python package's source folder.
pub fn python_package() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("python")
}

/// `python3` with the package importable, or None (with a SKIPPED line) when numpy,
/// safetensors or torch are missing; in CI their absence is a failure.
pub fn python(test: &str) -> Option<Command> {
    let probe = Command::new("python3")
        .args(["-c", "import numpy, safetensors, torch"])
        .output();
    if !probe.as_ref().is_ok_and(|o| o.status.success()) {
        let why = probe.map_or_else(
            |e| e.to_string(),
            |o| String::from_utf8_lossy(&o.stderr).trim().to_string(),
        );
        let message = format!(
            "{test}: python3 cannot import numpy, safetensors and torch ({why}); run the tests \
             through scripts/with-torch.sh, or pip install ./python[torch]"
        );
        if std::env::var("CI").is_ok_and(|v| v == "true") {
            panic!("{message}");
        }
        eprintln!("SKIPPED {message}");
        return None;
    }
    let mut c = Command::new("python3");
    c.env("PYTHONPATH", python_package());
    Some(c)
}

/// One row of the classic NGSIM text layout (feet).
pub const NGSIM_ROW: &str =
    "1 10 3 1118846980000 16.0 100.0 6451149.7 1873296.9 15.0 6.0 2 40.0 0.0 2 0 0 0.0 0.0";

/// `vehicles` vehicles of `frames` frames each in the classic NGSIM text layout (feet).
pub fn ngsim_rows(vehicles: usize, frames: usize) -> String {
    let mut s = String::new();
    for v in 1..=vehicles {
        for f in 1..=frames {
            s.push_str(&format!(
                "{v} {f} {frames} {} {:.3} {:.3} 0 0 15.0 6.0 2 40.0 0.0 {} 0 0 0.0 0.0\n",
                1118846978900u64 + 100 * f as u64,
                6.0 + 12.0 * (v % 5) as f64,
                4.0 * f as f64 + 30.0 * v as f64,
                1 + v % 5
            ));
        }
    }
    s
}

/// Runs the grtp binary with `args`.
pub fn grtp(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_grtp"))
        .args(args)
        .output()
        .expect("grtp binary runs")
}

/// The stdout of a `grtp` run that must succeed (its stderr in the failure message).
pub fn ok(out: Output) -> String {
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "grtp failed: {}\n{text}",
        String::from_utf8_lossy(&out.stderr)
    );
    text
}

/// Every tensor of the safetensors file `path` as (name, flat values), sorted by name.
pub fn weights(path: &std::path::Path) -> Vec<(String, Vec<f32>)> {
    let mut t: Vec<(String, Vec<f32>)> = tch::Tensor::read_safetensors(path)
        .unwrap()
        .into_iter()
        .map(|(n, t)| (n, Vec::<f32>::try_from(t.flatten(0, -1)).unwrap()))
        .collect();
    t.sort_by(|a, b| a.0.cmp(&b.0));
    t
}
