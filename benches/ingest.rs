//! Ingest benchmark: `grtp ingest` (parse + scenes + task store) of a ≥ 1 M-row NGSIM
//! text file made by the simulator, side by side in one run with `pandas.read_csv`
//! merely parsing the same file. Prints a table and writes `target/bench-ingest.json`.
//!
//! Run with `cargo bench --bench ingest` (pandas: `bash bench/setup-python.sh` first;
//! `GRTP_PYTHON` picks another interpreter). Wall time is the median of the runs;
//! peak memory is the maximum resident set of the measured process (for pandas it
//! includes the interpreter and the pandas import).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

const RUNS: usize = 5;
const MINUTES: f64 = 20.0;

/// Runs `cmd`, returning (wall seconds, peak RSS in MiB, stdout). The child is reaped
/// by `wait4` (for its resource usage), not by `Child::wait`.
#[allow(clippy::zombie_processes)]
fn measure(cmd: &mut Command) -> (f64, f64, String) {
    let start = Instant::now();
    let child = cmd
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("spawn");
    let pid = child.id() as libc::pid_t;
    let mut stdout = child.stdout.expect("stdout");
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut stdout, &mut s).ok();
        s
    });
    let mut status = 0;
    // SAFETY: plain wait4 on our own child; rusage is a zeroed POD struct.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let rc = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
    let wall = start.elapsed().as_secs_f64();
    assert!(
        rc == pid && libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0,
        "{cmd:?} failed"
    );
    (
        wall,
        usage.ru_maxrss as f64 / 1024.0,
        reader.join().unwrap_or_default(),
    )
}

fn median(mut v: Vec<f64>) -> f64 {
    grtp::numeric::quantile(&mut v, 0.5).unwrap_or(f64::NAN)
}

fn python() -> Option<PathBuf> {
    let candidates = [
        std::env::var_os("GRTP_PYTHON").map(PathBuf::from),
        Some(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python")),
        Some(PathBuf::from("python3")),
    ];
    candidates.into_iter().flatten().find(|p| {
        Command::new(p)
            .args(["-c", "import pandas"])
            .output()
            .is_ok_and(|o| o.status.success())
    })
}

fn main() {
    println!("machine: {}", grtp::cpu::Cpu::this());
    let grtp = env!("CARGO_BIN_EXE_grtp");
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/bench-ingest");
    let raw = root.join("raw");
    let file = raw.join("trajectories-us-dense.txt");
    if !file.exists() {
        let ok = Command::new(grtp)
            .args([
                "simulate",
                "-q",
                "--preset",
                "us-dense",
                "--seed",
                "1",
                "--minutes",
            ])
            .arg(MINUTES.to_string())
            .arg("--out")
            .arg(&raw)
            .status()
            .expect("grtp simulate");
        assert!(ok.success());
    }
    let rows = std::fs::read(&file)
        .expect("read")
        .iter()
        .filter(|&&b| b == b'\n')
        .count();
    let mb = std::fs::metadata(&file).expect("stat").len() as f64 / 1e6;
    assert!(rows >= 1_000_000, "benchmark file has only {rows} rows");
    println!(
        "file: {} ({rows} rows, {mb:.0} MB), {RUNS} runs each, alternating",
        file.display()
    );

    let py = python();
    let (mut g_wall, mut g_rss, mut p_parse, mut p_wall, mut p_rss) =
        (vec![], vec![], vec![], vec![], vec![]);
    for run in 0..RUNS {
        let out = root.join(format!("task-{run}"));
        std::fs::remove_dir_all(&out).ok();
        let (w, r, _) = measure(
            Command::new(grtp)
                .args(["ingest", "-q", "--format", "ngsim", "--out"])
                .arg(&out)
                .arg(&file),
        );
        g_wall.push(w);
        g_rss.push(r);
        std::fs::remove_dir_all(&out).ok();
        if let Some(py) = &py {
            let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("bench/pandas_parse.py");
            let (w, r, stdout) = measure(Command::new(py).arg(script).arg(&file));
            let v: serde_json::Value = serde_json::from_str(stdout.trim()).expect("pandas output");
            assert_eq!(v["rows"].as_u64(), Some(rows as u64), "pandas row count");
            p_parse.push(v["parse_s"].as_f64().expect("parse_s"));
            p_wall.push(w);
            p_rss.push(r);
        }
    }
    let g = median(g_wall.clone());
    let peak = |v: &[f64]| v.iter().copied().fold(0.0, f64::max);
    println!();
    println!("| measured | median s | rows/s | peak RSS MiB |");
    println!("|---|---:|---:|---:|");
    println!(
        "| grtp ingest (parse + scenes + store), whole process | {g:.3} | {:.2e} | {:.0} |",
        rows as f64 / g,
        peak(&g_rss)
    );
    let mut json = serde_json::json!({
        "machine": grtp::cpu::Cpu::this().to_string(), "file": file, "rows": rows, "runs": RUNS,
        "grtp_ingest_s": g_wall, "grtp_peak_rss_mib": peak(&g_rss),
    });
    if py.is_some() {
        let (pp, pw) = (median(p_parse.clone()), median(p_wall.clone()));
        println!(
            "| pandas.read_csv parse only (in-process timer) | {pp:.3} | {:.2e} | {:.0} |",
            rows as f64 / pp,
            peak(&p_rss)
        );
        println!(
            "| python + import pandas + read_csv, whole process | {pw:.3} | {:.2e} | {:.0} |",
            rows as f64 / pw,
            peak(&p_rss)
        );
        println!();
        println!(
            "grtp whole ingest vs pandas parse alone: {:.2}x {}",
            pp / g,
            if g < pp { "faster" } else { "slower" }
        );
        json["pandas_parse_s"] = serde_json::json!(p_parse);
        json["pandas_process_s"] = serde_json::json!(p_wall);
        json["pandas_peak_rss_mib"] = serde_json::json!(peak(&p_rss));
    } else {
        println!("\npandas not found: run `bash bench/setup-python.sh` (or set GRTP_PYTHON) for the comparison");
    }
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/bench-ingest.json");
    std::fs::write(&path, serde_json::to_vec_pretty(&json).expect("json")).expect("write json");
    println!("JSON: {}", path.display());
}
