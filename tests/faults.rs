//! Fault injection: `grtp train`, `grtp gan train` and `grtp lifelong` are aborted at
//! every commit point of a small run in turn (`GRTP_FAULT_AT_WRITE=N`: each rename,
//! exchange and removal of a replaced version), then resumed; every resumed run must
//! end with the uninterrupted run's weights and numbers, bit for bit, and leave no
//! temporary file or directory behind.

mod common;

use grtp::atomic::FAULT_ENV;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// What a run's outputs hold, without wall times and cache provenance: every safetensors file's tensors
/// (name, dtype, shape, bytes, in name order) and every JSON file without timing
/// fields, by relative path. Markdown and PNG files carry wall times or are drawn
/// from the JSON; only their presence is compared.
fn fingerprint(root: &Path) -> BTreeMap<String, String> {
    fn strip(v: &mut Value) {
        match v {
            Value::Object(m) => {
                // Wall times, and whether a fit came from the cache (run history).
                m.retain(|k, _| !(k.contains("seconds") || k.ends_with("_per_s") || k == "cached"));
                m.values_mut().for_each(strip);
            }
            Value::Array(a) => a.iter_mut().for_each(strip),
            _ => {}
        }
    }
    fn walk(dir: &Path, root: &Path, out: &mut BTreeMap<String, String>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let path = e.unwrap().path();
            let rel = path.strip_prefix(root).unwrap().display().to_string();
            if path.is_dir() {
                walk(&path, root, out);
                continue;
            }
            let bytes = std::fs::read(&path).unwrap();
            let value = match path.extension().and_then(|e| e.to_str()) {
                Some("safetensors") => {
                    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
                    let mut names: Vec<String> = st.names().into_iter().map(String::from).collect();
                    names.sort();
                    names
                        .iter()
                        .map(|n| {
                            let t = st.tensor(n).unwrap();
                            format!(
                                "{n} {:?} {:?} {}",
                                t.dtype(),
                                t.shape(),
                                grtp::store::blake3_hex(t.data())
                            )
                        })
                        .collect::<Vec<_>>()
                        .join("; ")
                }
                Some("json") => {
                    let mut v: Value = serde_json::from_slice(&bytes).unwrap();
                    strip(&mut v);
                    v.to_string()
                }
                _ => String::from("present"),
            };
            out.insert(rel, value);
        }
    }
    let mut out = BTreeMap::new();
    walk(root, root, &mut out);
    out
}

/// Every temporary under `dir` (what a killed run would leave behind).
fn temporaries(dir: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let path = e.unwrap().path();
        if path.to_string_lossy().contains(".grtp-tmp") {
            found.push(path.clone());
        }
        if path.is_dir() {
            found.extend(temporaries(&path));
        }
    }
    found
}

fn run(args: &[String], fault: Option<usize>) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_grtp"));
    c.args(args);
    match fault {
        Some(n) => c.env(FAULT_ENV, n.to_string()),
        None => c.env_remove(FAULT_ENV),
    };
    c.output().expect("grtp runs")
}

fn check(out: &Output, what: &str) {
    assert!(
        out.status.success(),
        "{what} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Which kill points a test checks: those N = 1, 2, … with (N − 1) mod `of` = `index`.
/// A long run's points are shared by several tests, which the test harness runs side
/// by side on the cores its one-thread runs leave idle.
#[derive(Clone, Copy)]
struct Share {
    index: usize,
    of: usize,
}

const ALL: Share = Share { index: 0, of: 1 };

/// Runs `args` (writing into `out`, inside `work`) uninterrupted, then aborted at each
/// commit point N of `share` and resumed, until a run passes no N-th point. Returns the
/// number of kill points checked.
fn every_kill_point_resumes_exactly(
    work: &Path,
    out: &Path,
    args: &[String],
    share: Share,
) -> usize {
    let reset = || {
        if out.exists() {
            std::fs::remove_dir_all(out).unwrap();
        }
    };
    reset();
    check(&run(args, None), "the uninterrupted run");
    let reference = fingerprint(out);
    assert!(!reference.is_empty());
    for (checked, n) in (1 + share.index..).step_by(share.of).enumerate() {
        assert!(n < 1000, "more than 1000 commit points");
        reset();
        let aborted = run(args, Some(n));
        let stderr = String::from_utf8_lossy(&aborted.stderr);
        if aborted.status.success() {
            assert!(
                !stderr.contains("aborting at this commit point"),
                "{stderr}"
            );
            assert_eq!(
                fingerprint(out),
                reference,
                "run with {n} unused as a kill point"
            );
            return checked;
        }
        assert!(
            stderr.contains(&format!("{FAULT_ENV}={n}: aborting")),
            "kill point {n}: the run failed otherwise: {stderr}"
        );
        check(
            &run(args, None),
            &format!("the run resumed after kill point {n}"),
        );
        let left = temporaries(work);
        assert!(left.is_empty(), "kill point {n} left {left:?}");
        let got = fingerprint(out);
        if got != reference {
            let differ: Vec<&String> = reference
                .keys()
                .chain(got.keys())
                .filter(|k| reference.get(*k) != got.get(*k))
                .collect();
            panic!("after kill point {n} the resumed run differs in {differ:?}");
        }
    }
    unreachable!()
}

fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|s| s.to_string()).collect()
}

/// A task of one simulated minute of `preset`, a scene every 8 steps, in `d/tasks`.
fn small_task(d: &Path, preset: &str, name: &str) -> PathBuf {
    let sim = grtp::sim::simulate(preset, 1.0, 4, &d.join("raw").join(name), false).unwrap();
    let reader = grtp::ingest::ReaderOptions {
        format: if sim.format == "highd" {
            grtp::ingest::Format::Highd
        } else {
            grtp::ingest::Format::Ngsim
        },
        location: None,
        csv: None,
    };
    let params = grtp::scenes::SceneParams {
        scene_stride: 8,
        ..grtp::scenes::SceneParams::default()
    };
    let (mut m, s) = grtp::ingest::ingest(&sim.files[..1], &reader, &params, name, true).unwrap();
    let dir = d.join("tasks").join(name);
    grtp::store::write_task(&dir, &mut m, &s, false).unwrap();
    dir
}

#[test]
fn train_resumes_exactly_from_every_kill_point() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let task = small_task(d, "us-dense", "dense");
    let out = d.join("model");
    let args = strings(&[
        "-q",
        "train",
        "--task",
        task.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--epochs",
        "3",
        "--max-train-scenes",
        "300",
        "--batch-size",
        "64",
        "--threads",
        "1",
    ]);
    let points = every_kill_point_resumes_exactly(d, &out, &args, ALL);
    assert!(points >= 3, "{points} kill points");
    eprintln!("train: {points} kill points, each resumed exactly");
}

#[test]
fn gan_train_resumes_exactly_from_every_kill_point() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let task = small_task(d, "us-dense", "dense");
    let out = d.join("gen");
    let args = strings(&[
        "-q",
        "gan",
        "train",
        "--task",
        task.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--epochs",
        "3",
        "--max-scenes",
        "64",
        "--batch-size",
        "32",
        "--bank-scenes",
        "64",
        "--select-every",
        "2",
        "--select-scenes",
        "200",
        "--select-epochs",
        "1",
        "--select-ckld-within",
        "off",
        "--threads",
        "1",
    ]);
    let points = every_kill_point_resumes_exactly(d, &out, &args, ALL);
    assert!(points >= 3, "{points} kill points");
    eprintln!("gan train: {points} kill points, each resumed exactly");
}

/// The lifelong run's kill points in `share` (the run has 40; three tests share them,
/// about 50 s each on one core, where one test took 145 s), in `jobs` jobs of one
/// thread each (with two, both processes abort at their N-th commit point).
fn lifelong_resumes_exactly(share: Share, jobs: usize) {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    small_task(d, "us-dense", "dense");
    small_task(d, "autobahn", "autobahn");
    let config = d.join("chain.toml");
    std::fs::write(
        &config,
        "seed = 3\nstrategies = [\"FT\", \"ER\", \"GRTP-T\"]\n\n\
         [[task]]\nname = \"dense\"\nstore = \"tasks/dense\"\n\n\
         [[task]]\nname = \"autobahn\"\nstore = \"tasks/autobahn\"\n\n\
         [predictor]\nepochs = 1\nbatch_size = 64\nmax_train_scenes = 200\n\n\
         [gan]\nepochs = 1\nbatch_size = 32\nmax_scenes = 64\nbank_scenes = 64\ncritic_steps = 1\n\
         select_every = 0\n\n\
         [divergence]\nmax_fit_scenes = 300\nepochs = 2\npatience = 1\nconditions = 32\nmc_samples = 16\n",
    )
    .unwrap();
    let out = d.join("run");
    let args = strings(&[
        "-q",
        "lifelong",
        "--config",
        config.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--threads",
        &jobs.to_string(),
        "--jobs",
        &jobs.to_string(),
    ]);
    let points = every_kill_point_resumes_exactly(d, &out, &args, share);
    assert!(points >= 4, "{points} kill points");
    eprintln!(
        "lifelong in {jobs} job(s): {points} kill points (number {} of every {}), each resumed exactly",
        share.index + 1,
        share.of
    );
}

#[test]
fn lifelong_resumes_exactly_from_kill_points_1_4_7_and_on() {
    lifelong_resumes_exactly(Share { index: 0, of: 3 }, 1);
}

#[test]
fn lifelong_resumes_exactly_from_kill_points_2_5_8_and_on() {
    lifelong_resumes_exactly(Share { index: 1, of: 3 }, 1);
}

#[test]
fn lifelong_resumes_exactly_from_kill_points_3_6_9_and_on() {
    lifelong_resumes_exactly(Share { index: 2, of: 3 }, 1);
}

#[test]
fn lifelong_in_two_jobs_resumes_exactly_from_kill_points_1_5_9_and_on() {
    lifelong_resumes_exactly(Share { index: 0, of: 4 }, 2);
}
