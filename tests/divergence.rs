//! CKLD: the fitted pipeline against a conditional model whose KL is known in closed
//! form, and on simulated traffic (two halves of one recording are far closer than two
//! different presets), through the `grtp divergence` command.

mod common;

use common::{grtp, ok};
use grtp::divergence::mdn::{self, FitOptions, Mdn, MdnConfig};
use grtp::divergence::{ckld_matrix, FitScenes, HALF_BLOCKS};
use grtp::scenes::Split;
use indicatif::ProgressBar;
use std::path::Path;
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

/// Linear-Gaussian task: y = W x + b + σ ε, x ~ U(−1, 1)³, y ∈ R⁴.
struct LinearGaussian {
    w: Tensor,
    b: Tensor,
    sigma: f64,
}

impl LinearGaussian {
    fn mean(&self, x: &Tensor) -> Tensor {
        x.matmul(&self.w.tr()) + &self.b
    }

    fn draw(&self, n: i64) -> (Tensor, Tensor) {
        let x = Tensor::rand([n, 3], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
        let y = self.mean(&x) + Tensor::randn([n, 4], (Kind::Float, Device::Cpu)) * self.sigma;
        (x, y)
    }

    /// Closed-form KL(self(·|x) ‖ other(·|x)) averaged over `x`.
    fn ckld(&self, other: &LinearGaussian, x: &Tensor) -> f64 {
        let (s1, s2) = (self.sigma, other.sigma);
        let shift = (self.mean(x) - other.mean(x)).square().sum_dim_intlist(
            [1i64].as_slice(),
            false,
            Kind::Double,
        );
        let per =
            4.0 * ((s2 / s1).ln() + s1 * s1 / (2.0 * s2 * s2) - 0.5) + shift / (2.0 * s2 * s2);
        per.mean(Kind::Double).double_value(&[])
    }
}

fn fitted(config: MdnConfig, data: &(Tensor, Tensor), val: &(Tensor, Tensor)) -> Mdn {
    let opts = FitOptions {
        epochs: 400,
        patience: 40,
        batch_size: 512,
        learning_rate: 3e-3,
        head_l2: 0.0,
        clip_norm: 0.0,
        seed: 4,
    };
    let (vs, log) = mdn::fit(
        config,
        &opts,
        (&data.0, &data.1),
        Some((&val.0, &val.1)),
        Device::Cpu,
        &ProgressBar::hidden(),
    )
    .expect("fit");
    eprintln!(
        "fit: {} epochs, last {:?}",
        log.len(),
        log.last().map(|l| format!("{l:?}"))
    );
    let mut copy = VarStore::new(Device::Cpu);
    let m = Mdn::new(&copy.root(), config);
    copy.copy(&vs).unwrap();
    m
}

#[test]
fn fitted_ckld_matches_the_closed_form_of_a_known_conditional_model() {
    // One thread: its tensors are small, and beside the grtp processes of the other
    // tests a second thread's every wait is a time slice (155 s against 14 s alone).
    let _torch = common::gan::exclusive_torch();
    tch::manual_seed(21);
    let a = LinearGaussian {
        w: Tensor::randn([4, 3], (Kind::Float, Device::Cpu)),
        b: Tensor::zeros([4], (Kind::Float, Device::Cpu)),
        sigma: 0.2,
    };
    let b = LinearGaussian {
        w: &a.w + Tensor::randn([4, 3], (Kind::Float, Device::Cpu)) * 0.3,
        b: Tensor::from_slice(&[0.2f32, -0.1, 0.0, 0.1]),
        sigma: 0.3,
    };
    let config = MdnConfig {
        input: 3,
        output: 4,
        hidden: 64,
        components: 5,
        min_sigma: 1e-3,
    };
    let models = [
        fitted(config, &a.draw(20000), &a.draw(4000)),
        fitted(config, &b.draw(20000), &b.draw(4000)),
    ];
    let xa = Tensor::rand([2000, 3], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
    let xb = Tensor::rand([2000, 3], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
    let (matrix, se) = ckld_matrix(
        &models,
        &[xa.shallow_clone(), xb.shallow_clone()],
        256,
        9,
        Device::Cpu,
        &ProgressBar::hidden(),
    );
    let truth_ab = a.ckld(&b, &xa);
    let truth_ba = b.ckld(&a, &xb);
    eprintln!(
        "CKLD(a‖b) {} ± {} (truth {truth_ab})",
        matrix[0][1], se[0][1]
    );
    eprintln!(
        "CKLD(b‖a) {} ± {} (truth {truth_ba})",
        matrix[1][0], se[1][0]
    );
    assert_eq!(matrix[0][0], 0.0);
    assert_eq!(matrix[1][1], 0.0);
    // The MC error is small; what remains is the MDNs' fitting error.
    for (est, se, truth) in [
        (matrix[0][1], se[0][1], truth_ab),
        (matrix[1][0], se[1][0], truth_ba),
    ] {
        assert!(se < 0.05 * truth, "standard error {se} for {truth}");
        assert!(
            (est - truth).abs() < 0.15 * truth + 3.0 * se,
            "estimate {est} vs closed form {truth}"
        );
    }
    // KL is asymmetric here (σ_b > σ_a), and the estimates keep the order.
    assert!(truth_ba > truth_ab && matrix[1][0] > matrix[0][1]);
}

/// Scenes per MDN fit in the simulated-traffic test. Fewer do not make a converged fit
/// cheaper: with 3000, fits took more epochs (two hit the 400-epoch cap) for 17 % less
/// time.
const FIT_SCENES: &str = "6000";

fn ingest(dir: &Path, file: &Path, format: &str, name: &str, window: &[&str]) {
    let out = dir.join(name);
    let mut args = vec![
        "ingest",
        "--format",
        format,
        "--name",
        name,
        "--out",
        out.to_str().unwrap(),
        "-q",
    ];
    args.extend_from_slice(window);
    args.push(file.to_str().unwrap());
    ok(grtp(&args));
}

#[test]
fn halves_of_one_recording_are_closer_than_different_presets() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    for (preset, minutes) in [("us-dense", "6"), ("autobahn", "4")] {
        let raw = d.join("raw").join(preset);
        ok(grtp(&[
            "simulate",
            "--preset",
            preset,
            "--minutes",
            minutes,
            "--seed",
            "2",
            "--out",
            raw.to_str().unwrap(),
            "-q",
        ]));
    }
    let tasks = d.join("tasks");
    ingest(
        &tasks,
        &d.join("raw/us-dense/trajectories-us-dense.txt"),
        "ngsim",
        "dense-a",
        &["--to", "3min"],
    );
    ingest(
        &tasks,
        &d.join("raw/us-dense/trajectories-us-dense.txt"),
        "ngsim",
        "dense-b",
        &["--from", "3min"],
    );
    ingest(
        &tasks,
        &d.join("raw/autobahn/01_tracks.csv"),
        "highd",
        "autobahn",
        &[],
    );
    // Each half splits its own vehicles 7:1:2 (the split ranks only vehicles seen in
    // the --from/--to span).
    for half in ["dense-a", "dense-b"] {
        let m: serde_json::Value =
            serde_json::from_slice(&std::fs::read(tasks.join(half).join("manifest.json")).unwrap())
                .unwrap();
        let c = &m["counts"];
        let (tr, va, te) = (
            c["train"].as_f64().unwrap(),
            c["val"].as_f64().unwrap(),
            c["test"].as_f64().unwrap(),
        );
        let total = tr + va + te;
        assert!(
            tr / total > 0.55 && te / total > 0.1 && va > 0.0,
            "{half}: {c}"
        );
    }
    let out = d.join("ckld");
    let run_on = |names: &[&str], extra: &[&str]| {
        let mut args = vec!["divergence", "--out", out.to_str().unwrap(), "-q"];
        for t in names {
            args.push(Box::leak(
                tasks.join(t).display().to_string().into_boxed_str(),
            ));
        }
        args.extend_from_slice(&[
            "--max-fit-scenes",
            FIT_SCENES,
            "--conditions",
            "500",
            "--mc-samples",
            "256",
        ]);
        args.extend_from_slice(extra);
        ok(grtp(&args))
    };
    let run = |extra: &[&str]| run_on(&["dense-a", "dense-b", "autobahn"], extra);
    let table = run(&[]);
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("ckld.json")).unwrap()).unwrap();
    let m = |i: usize, j: usize| report["matrix"][i][j].as_f64().unwrap();
    eprintln!("{table}");
    // Fits that stop early are converged: a 60-epoch cap left dense-b's row at half
    // resolution (19.7 against 39.2).
    let most = report["options"]["fit"]["epochs"].as_u64().unwrap();
    for t in report["tasks"].as_array().unwrap() {
        let epochs = t["fit_epochs"].as_u64().unwrap();
        eprintln!("{} fitted for {epochs} of at most {most} epochs", t["name"]);
        assert!(epochs < most, "{} did not converge", t["name"]);
    }
    for i in 0..3 {
        assert_eq!(m(i, i), 0.0);
    }
    for (i, j) in [(0, 1), (1, 0)] {
        assert!(
            m(i, j) < 0.5 * m(i, 2),
            "halves {} vs other preset {}",
            m(i, j),
            m(i, 2)
        );
        assert!(m(i, j) > 0.0);
    }
    assert!(out.join("ckld.png").metadata().unwrap().len() > 1000);
    assert!(std::fs::read_to_string(out.join("ckld.md"))
        .unwrap()
        .contains("| dense-a |"));
    // A second run reuses the three fits and gives the same numbers.
    run(&[]);
    let again: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("ckld.json")).unwrap()).unwrap();
    assert_eq!(again["matrix"], report["matrix"]);
    assert!(again["tasks"]
        .as_array()
        .unwrap()
        .iter()
        .all(|t| t["cached"] == true));
    assert_eq!(again["fit_seconds"], 0.0);
    // --floor also fits each task's two halves. Their converged CKLD resolves halves
    // of one recording far below the distance to another preset (3.9 / 5.9 against
    // 40.2 from dense-a: docs/experiments.md), as dense-a and dense-b do above; CI
    // checks the floor's bookkeeping on short fits, which is cheap.
    let table = run_on(&["dense-a"], &["--floor", "--mdn-epochs", "4"]);
    eprintln!("{table}");
    let floored: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("ckld.json")).unwrap()).unwrap();
    let floor = floored["floor"].as_array().unwrap();
    assert_eq!(floor.len(), 1);
    let f = &floor[0];
    assert_eq!(f["name"], "dense-a");
    assert_eq!(f["fit_epochs"], serde_json::json!([4, 4]));
    // Other fit settings: the task is fitted again, and the total counts both.
    assert_eq!(floored["tasks"][0]["cached"], false);
    let half_fits = f["fit_seconds"].as_f64().unwrap();
    assert!(half_fits > 0.0 && floored["fit_seconds"].as_f64().unwrap() > half_fits);
    for h in 0..2 {
        assert!(f["ckld"][h].as_f64().unwrap().is_finite(), "{f}");
        let n = f["train_conditions"][h].as_u64().unwrap();
        assert!(n > 1000, "half {h} fitted on {n} scenes");
    }
    assert!(table.contains("Floor: CKLD between MDNs fitted on the two halves"));
    assert!(std::fs::read_to_string(out.join("ckld.md"))
        .unwrap()
        .contains("| dense-a | "));
}

#[test]
fn fit_halves_split_each_split_into_alternate_blocks_of_time() {
    let dir = tempfile::tempdir().unwrap();
    let task = common::gan::task(dir.path(), "us-dense", "dense");
    for split in [Split::Train, Split::Val, Split::Test] {
        let n = task.split_range(split).len();
        let all = FitScenes::All.scene_ids(&task, split);
        assert_eq!(all, (0..n as i64).collect::<Vec<_>>());
        let (a, b) = (
            FitScenes::FirstHalf.scene_ids(&task, split),
            FitScenes::SecondHalf.scene_ids(&task, split),
        );
        assert!(n >= 2 * HALF_BLOCKS, "{split:?}: only {n} scenes");
        assert!(
            a.len().abs_diff(b.len()) <= HALF_BLOCKS,
            "{} against {}",
            a.len(),
            b.len()
        );
        let mut both: Vec<i64> = a.iter().chain(&b).copied().collect();
        both.sort_unstable();
        assert_eq!(both, all, "{split:?}: the halves must partition the split");
        // In time order the scenes run in blocks of a twentieth, alternating halves.
        let start = task.split_range(split).start;
        let time = |i: i64| task.scenes.time_s[start + i as usize];
        let mut order = all.clone();
        order.sort_by(|&x, &y| time(x).total_cmp(&time(y)));
        let in_first: Vec<bool> = order.iter().map(|i| a.binary_search(i).is_ok()).collect();
        let switches = in_first.windows(2).filter(|w| w[0] != w[1]).count();
        assert_eq!(switches, 2 * HALF_BLOCKS - 1, "{split:?}");
        assert!(in_first[0] && !in_first[n - 1]);
    }
}

#[test]
fn bad_settings_and_duplicate_tasks_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let raw = d.join("raw");
    ok(grtp(&[
        "simulate",
        "--preset",
        "us-dense",
        "--minutes",
        "2",
        "--seed",
        "1",
        "--out",
        raw.to_str().unwrap(),
        "-q",
    ]));
    ingest(
        d,
        &raw.join("trajectories-us-dense.txt"),
        "ngsim",
        "one",
        &[],
    );
    let task = d.join("one").display().to_string();
    let out = d.join("ckld").display().to_string();
    for (extra, message) in [
        (
            vec![task.as_str(), task.as_str()],
            "two tasks are named 'one'",
        ),
        (vec![task.as_str(), "--eigenvectors", "7"], "--eigenvectors"),
        (vec![task.as_str(), "--min-sigma", "0"], "--min-sigma"),
        (vec!["/nonexistent/task"], "/nonexistent/task"),
    ] {
        let mut args = vec!["divergence", "--out", out.as_str(), "-q"];
        args.extend(extra);
        let o = grtp(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(err.contains(message), "{err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}
