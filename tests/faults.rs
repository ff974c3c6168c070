//! Fault injection: `grtp train`, `grtp gan train` and `grtp lifelong` are aborted at
//! every commit point of a small run (`GRTP_FAULT_AT_WRITE=N`: each rename, exchange
//! and removal of a replaced version) and resumed: one run killed at each point in
//! turn, and fresh runs killed at a share of the points, each then resumed to the end.
//! The resumed runs must end with the uninterrupted run's weights and numbers, bit for
//! bit, and leave no temporary file or directory behind.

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

/// Removes `out` if it exists.
fn remove(out: &Path) {
    if out.exists() {
        std::fs::remove_dir_all(out).unwrap();
    }
}

/// Asserts that `out` holds the `reference` outputs and that nothing under `work` is a
/// temporary; `when` says after what.
fn ends_as(work: &Path, out: &Path, reference: &BTreeMap<String, String>, when: &str) {
    let left = temporaries(work);
    assert!(left.is_empty(), "{when}: left {left:?}");
    let got = fingerprint(out);
    if &got != reference {
        let differ: Vec<&String> = reference
            .keys()
            .chain(got.keys())
            .filter(|k| reference.get(*k) != got.get(*k))
            .collect();
        panic!("{when} the run differs in {differ:?}");
    }
}

/// The commit points a run's stderr names, each as "(step path)": every one with
/// `GRTP_FAULT_AT_WRITE=0`, the one it aborted at otherwise.
fn commit_points(stderr: &str) -> Vec<String> {
    stderr
        .lines()
        .filter(|l| l.starts_with(FAULT_ENV) && l.contains("commit point"))
        .filter_map(|l| l.find(" (").map(|i| l[i + 1..].to_string()))
        .collect()
}

/// Runs `args` (writing into `out`, inside `work`) uninterrupted, listing its commit
/// points; then again from nothing, killed at each of those points in turn: every run
/// resumes what the one before left and is aborted at the next point it reaches, until
/// one finishes. Each point is killed once, in the uninterrupted run's order, and the
/// last run must end with the uninterrupted run's outputs and no temporary anywhere.
/// A run started again on finished outputs must pass no commit point. Returns the
/// number of kill points.
fn killed_at_every_commit_point_in_turn(work: &Path, out: &Path, args: &[String]) -> usize {
    remove(out);
    let listed = run(args, Some(0));
    check(&listed, "the uninterrupted run");
    let points = commit_points(&String::from_utf8_lossy(&listed.stderr));
    assert!(
        !points.is_empty(),
        "the uninterrupted run listed no commit point"
    );
    let reference = fingerprint(out);
    let again = run(args, Some(0));
    check(&again, "the run started again on finished outputs");
    let rewritten = commit_points(&String::from_utf8_lossy(&again.stderr));
    assert!(rewritten.is_empty(), "a finished run rewrote {rewritten:?}");
    assert_eq!(fingerprint(out), reference);
    remove(out);
    let mut killed = Vec::new();
    // A run resumed after a kill just before publishing publishes that path again,
    // after republishing what only that publication would have made unnecessary (the
    // bookkeeping of work since the last checkpoint); one killed after publishing,
    // with the old version still to remove, has nothing left to do there. So each run
    // is aborted at its second point, its first after a removal, and one more point
    // along after a run that reached the same point again having published nothing
    // new (a repeat, not counted).
    let published = |out: &Path| {
        if !out.exists() {
            return BTreeMap::new();
        }
        let mut f = fingerprint(out);
        f.retain(|path, _| !path.contains(".grtp-tmp"));
        f
    };
    let (mut at, mut before, mut last) = (1, BTreeMap::new(), None);
    let mut finished = false;
    for _ in 0..4 * points.len() + 4 {
        let aborted = run(args, Some(at));
        if aborted.status.success() {
            finished = true;
            break;
        }
        let stderr = String::from_utf8_lossy(&aborted.stderr);
        assert!(
            stderr.contains(&format!("{FAULT_ENV}={at}: aborting")),
            "after {} kills: the run failed otherwise: {stderr}",
            killed.len()
        );
        let point = commit_points(&stderr).pop().unwrap();
        let now = published(out);
        if now == before && last.as_ref() == Some(&point) {
            at += 1;
        } else {
            at = if point.starts_with("(publish") { 2 } else { 1 };
            killed.push(point.clone());
        }
        (before, last) = (now, Some(point));
    }
    assert!(finished, "no run finished after {} kills", killed.len());
    if let Some(i) = (0..points.len()).find(|&i| killed.get(i) != Some(&points[i])) {
        panic!(
            "kill {} was at {:?} instead of commit point {}, {}",
            i + 1,
            killed.get(i),
            i + 1,
            points[i]
        );
    }
    assert_eq!(killed.len(), points.len());
    ends_as(
        work,
        out,
        &reference,
        &format!("after {} kills", killed.len()),
    );
    killed.len()
}

/// Runs `args` (writing into `out`, inside `work`) uninterrupted, then from nothing
/// aborted at commit point N = 1, 1 + `every`, 1 + 2·`every`, … and resumed each time,
/// until a run passes no N-th point: each resumed run must end with the uninterrupted
/// run's outputs. Returns the number of kill points checked. Slower per point than
/// [`killed_at_every_commit_point_in_turn`], but each resumed run goes on to the end;
/// and the one scheme for two jobs, whose processes count their points apart.
fn kill_points_resume_exactly(work: &Path, out: &Path, args: &[String], every: usize) -> usize {
    remove(out);
    check(&run(args, None), "the uninterrupted run");
    let reference = fingerprint(out);
    assert!(!reference.is_empty());
    for (checked, n) in (1..).step_by(every).enumerate() {
        assert!(n < 1000, "more than 1000 commit points");
        remove(out);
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
        ends_as(work, out, &reference, &format!("after kill point {n}"));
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
    let points = killed_at_every_commit_point_in_turn(d, &out, &args);
    assert!(points >= 3, "{points} kill points");
    // A resumed run that goes on to the end, from every third point.
    let fresh = kill_points_resume_exactly(d, &out, &args, 3);
    assert!(fresh >= 2, "{fresh} kill points");
    eprintln!("train: {points} kill points in turn, and {fresh} resumed to the end");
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
    let points = killed_at_every_commit_point_in_turn(d, &out, &args);
    assert!(points >= 3, "{points} kill points");
    // A resumed run that goes on to the end, from every third point.
    let fresh = kill_points_resume_exactly(d, &out, &args, 3);
    assert!(fresh >= 2, "{fresh} kill points");
    eprintln!("gan train: {points} kill points in turn, and {fresh} resumed to the end");
}

/// A small chain (FT, ER and GRTP-T over two tasks, CKLD included) in `jobs` jobs of
/// one thread each, written to `run/` in a fresh directory; returns the directory,
/// the output and the arguments.
fn small_chain(jobs: usize) -> (tempfile::TempDir, PathBuf, Vec<String>) {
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
    (dir, out, args)
}

#[test]
fn lifelong_resumes_exactly_from_every_kill_point() {
    let (dir, out, args) = small_chain(1);
    let points = killed_at_every_commit_point_in_turn(dir.path(), &out, &args);
    assert!(points >= 30, "{points} kill points");
    eprintln!("lifelong: {points} kill points, each resumed exactly");
}

/// In two jobs both processes abort at their N-th commit point, and the run resumed
/// after that must finish as the uninterrupted one (every fourth N).
#[test]
fn lifelong_in_two_jobs_resumes_exactly_from_kill_points_1_5_9_and_on() {
    let (dir, out, args) = small_chain(2);
    let points = kill_points_resume_exactly(dir.path(), &out, &args, 4);
    assert!(points >= 4, "{points} kill points");
    eprintln!("lifelong in 2 jobs: {points} kill points (every fourth), each resumed exactly");
}
