//! Helpers shared by the integration tests.
#![allow(dead_code)]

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

/// Runs the grtp binary with `args`.
pub fn grtp(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_grtp"))
        .args(args)
        .output()
        .expect("grtp binary runs")
}
