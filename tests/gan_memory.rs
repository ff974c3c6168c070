//! R2GAN as a memory: checkpoint selection by validation TSTR and the quality report
//! of `grtp gan eval`.

mod common;

use common::gan::{exclusive_torch, small, task};
use common::{grtp, weights};
use grtp::generative::evaluation::{FitEpochs, QualityReport};
use grtp::generative::options::{ConditionSource, GanOptions, ReplayMix};
use grtp::generative::replay::Replay;
use grtp::generative::selection_options::SelectionOptions;
use grtp::generative::store::{load_generator, LoadedGenerator};
use grtp::generative::training::train_gan;
use grtp::store::{self, Task};
use std::path::Path;
use tch::Device;

/// The error of an LDM merge of `old` with `t` under `opts`, which must fail.
fn refused_merge(t: &Task, old: &LoadedGenerator, out: &Path, opts: &GanOptions) -> String {
    let replay = Replay {
        old: &old.generator,
        old_bank: &old.bank,
        old_covers: &old.card.covers,
        temporary: None,
        mix: ReplayMix::Paper,
        conditions: ConditionSource::Current,
    };
    let err = train_gan(t, Some(&replay), None, out, opts, Device::Cpu, true).unwrap_err();
    format!("{err:#}")
}

#[test]
fn checkpoint_selection_publishes_the_best_scored_epoch_and_resumes_exactly() {
    let _torch = exclusive_torch();
    let dir = tempfile::tempdir().unwrap();
    let t = task(dir.path(), "us-dense", "dense");
    // 0 scenes: as many as the task's real training split, as `gan eval` draws.
    let all = SelectionOptions {
        every: 2,
        scenes: 0,
        epochs: 30,
        patience: 5,
        ckld_within: None,
    };
    assert_eq!(
        all.training_scenes(t.manifest.counts.train as usize),
        t.manifest.counts.train as usize
    );
    all.check().unwrap();
    let selected = GanOptions {
        selection: Some(SelectionOptions {
            every: 2,
            scenes: 96,
            epochs: 1,
            patience: 2,
            ckld_within: None,
        }),
        ..small(5)
    };
    let a = dir.path().join("a");
    let card = train_gan(&t, None, None, &a, &selected, Device::Cpu, true).unwrap();
    // Scored after epochs 2 and 4 and after the last; the best of them is published.
    assert_eq!(
        selected
            .selection
            .unwrap()
            .training_scenes(t.manifest.counts.train as usize),
        96
    );
    let scored: Vec<usize> = card
        .log
        .iter()
        .filter(|e| e.validation_rmse_m.is_some())
        .map(|e| e.epoch)
        .collect();
    assert_eq!(scored, [2, 4, 5]);
    let scores: Vec<f64> = card
        .log
        .iter()
        .filter_map(|e| e.validation_rmse_m)
        .collect();
    assert!(
        scores.iter().all(|r| r.is_finite() && *r > 0.0),
        "{scores:?}"
    );
    let best = scores.iter().copied().fold(f64::INFINITY, f64::min);
    let best_epoch = scored[scores.iter().position(|&r| r == best).unwrap()];
    assert_eq!(card.selected_epoch, best_epoch, "{scores:?}");
    let real = card.validation_real_rmse_m.unwrap();
    assert!(real.is_finite() && real > 0.0, "{real}");
    assert!(card.log.iter().all(|e| e.validation_seconds >= 0.0));
    // Scoring leaves training alone: the published generator is the one a run without
    // selection ends with after the selected epoch, and the last epoch's checkpoint is
    // that of a run without selection.
    let plain = |epochs: usize, name: &str| {
        let d = dir.path().join(name);
        train_gan(&t, None, None, &d, &small(epochs), Device::Cpu, true).unwrap();
        d
    };
    let at_best = plain(best_epoch, "at-best");
    assert_eq!(
        weights(&a.join("generator.safetensors")),
        weights(&at_best.join("generator.safetensors"))
    );
    let full = if best_epoch == 5 {
        at_best
    } else {
        plain(5, "full")
    };
    assert_eq!(
        weights(&a.join("checkpoint").join("generator.safetensors")),
        weights(&full.join("checkpoint").join("generator.safetensors"))
    );
    // Stopped after epoch 3 and extended to 5: the same scores, the best published.
    let b = dir.path().join("b");
    let three = GanOptions {
        epochs: 3,
        ..selected
    };
    train_gan(&t, None, None, &b, &three, Device::Cpu, true).unwrap();
    let resumed = train_gan(&t, None, None, &b, &selected, Device::Cpu, true).unwrap();
    let scores_of = |c: &grtp::generative::store::GeneratorCard| -> Vec<Option<f64>> {
        c.log.iter().map(|e| e.validation_rmse_m).collect()
    };
    // The three-epoch run scored its last epoch (3); the extended one keeps that score.
    let mut expected = scores_of(&card);
    expected[2] = resumed.log[2].validation_rmse_m;
    assert!(expected[2].is_some());
    assert_eq!(scores_of(&resumed), expected);
    let resumed_best = resumed
        .log
        .iter()
        .filter_map(|e| e.validation_rmse_m.map(|r| (r, e.epoch)))
        .fold((f64::INFINITY, 0), |m, x| if x.0 < m.0 { x } else { m });
    assert_eq!(resumed.selected_epoch, resumed_best.1);
    let want = if resumed_best.1 == 3 {
        plain(3, "three")
    } else {
        a.clone()
    };
    assert_eq!(
        weights(&b.join("generator.safetensors")),
        weights(&want.join("generator.safetensors"))
    );
    // A merge cannot be selected: the earlier tasks' validation scenes are gone.
    let old = load_generator(&a, Device::Cpu).unwrap();
    let err = refused_merge(&t, &old, &dir.path().join("merge"), &selected);
    assert!(err.contains("cannot be selected"), "{err}");
}

#[test]
fn ckld_selection_keeps_the_most_realistic_epoch_within_the_tstr_bar() {
    let _torch = exclusive_torch();
    let dir = tempfile::tempdir().unwrap();
    let t = task(dir.path(), "us-dense", "dense");
    // A bar so wide that every epoch passes it: the choice is by CKLD alone (the
    // fallback to TSTR is a unit test of the ranking).
    let ckld = GanOptions {
        selection: Some(SelectionOptions {
            every: 1,
            scenes: 96,
            epochs: 1,
            patience: 2,
            ckld_within: Some(10.0),
        }),
        ..small(2)
    };
    let a = dir.path().join("a");
    let card = train_gan(&t, None, None, &a, &ckld, Device::Cpu, true).unwrap();
    let scores: Vec<(usize, Option<f64>, f64)> = card
        .log
        .iter()
        .map(|e| {
            (
                e.epoch,
                e.validation_rmse_m,
                e.validation_ckld.expect("every scored epoch has a CKLD"),
            )
        })
        .collect();
    assert!(
        scores
            .iter()
            .all(|s| s.2.is_finite() && s.1.is_none_or(f64::is_finite)),
        "{scores:?}"
    );
    // Each epoch's generated scenes get their own MDN fit (a cached fit of an earlier
    // draw would repeat its CKLD).
    assert_ne!(scores[0].2, scores[1].2, "{scores:?}");
    let real = card.validation_real_rmse_m.unwrap();
    assert!(
        scores.iter().all(|s| s.1.is_none_or(|r| r <= 11.0 * real)),
        "{scores:?} {real}"
    );
    // The first epoch needs its TSTR; the second only when its CKLD is the lower.
    assert!(scores[0].1.is_some(), "{scores:?}");
    assert_eq!(
        scores[1].1.is_some(),
        scores[1].2 < scores[0].2,
        "{scores:?}"
    );
    let lowest = scores.iter().min_by(|x, y| x.2.total_cmp(&y.2)).unwrap();
    assert_eq!(card.selected_epoch, lowest.0, "{scores:?}");
    // The real scenes' MDN is fitted once and kept for a resumed run.
    let real_fit = a.join("selection-mdn").join("dense.safetensors");
    assert!(real_fit.exists(), "{}", real_fit.display());
    // The MDN fits leave training alone.
    let plain = dir.path().join("plain");
    train_gan(&t, None, None, &plain, &small(2), Device::Cpu, true).unwrap();
    assert_eq!(
        weights(&a.join("checkpoint").join("generator.safetensors")),
        weights(&plain.join("checkpoint").join("generator.safetensors"))
    );
    // A negative bar is refused.
    let bad = SelectionOptions {
        every: 1,
        scenes: 96,
        epochs: 1,
        patience: 2,
        ckld_within: Some(-0.1),
    };
    let err = format!("{:#}", bad.check().unwrap_err());
    assert!(err.contains("select_ckld_within"), "{err}");
}

#[test]
fn gan_eval_reports_every_repeat_with_mean_and_spread() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let t = task(d, "us-dense", "dense");
    let gen = d.join("gen");
    {
        let _torch = exclusive_torch();
        train_gan(&t, None, None, &gen, &small(1), Device::Cpu, true).unwrap();
    }
    let task_dir = d.join("task");
    let (mut m, s) = (t.manifest, t.scenes);
    store::write_task(&task_dir, &mut m, &s, false).unwrap();
    let out = d.join("eval");
    let cache = d.join("mdn-cache");
    let (gen_arg, task_arg, out_arg, cache_arg) = (
        gen.display().to_string(),
        task_dir.display().to_string(),
        out.display().to_string(),
        cache.display().to_string(),
    );
    let eval = |extra: &[&str]| {
        let mut args = vec![
            "-q", "gan", "eval", "--gen", &gen_arg, "--task", &task_arg, "--out", &out_arg,
        ];
        args.extend_from_slice(extra);
        grtp(&args)
    };
    let run = eval(&[
        "--n",
        "400",
        "--epochs",
        "1",
        "--patience",
        "1",
        "--mdn-epochs",
        "2",
        "--max-fit-scenes",
        "200",
        "--conditions",
        "128",
        "--mc-samples",
        "64",
        "--repeats",
        "2",
        "--mdn-cache",
        &cache_arg,
        "--floor",
    ]);
    let stderr = String::from_utf8_lossy(&run.stderr).to_string();
    let text = common::ok(run);
    assert!(text.contains("sd of 2 repeats"), "{text}");
    let json = std::fs::read(out.join("quality.json")).unwrap();
    let report: QualityReport = serde_json::from_slice(&json).unwrap();
    let q: serde_json::Value = serde_json::from_slice(&json).unwrap();
    // Two epochs cannot trigger early stopping: both fits ran them all, and say so.
    assert_eq!(
        report.mdn_fit_epochs,
        FitEpochs {
            real: 2,
            generated: 2,
            most: 2
        }
    );
    assert_eq!(report.repeats.len(), 2);
    assert_eq!(
        report.markdown(),
        std::fs::read_to_string(out.join("quality.md")).unwrap()
    );
    assert!(
        text.contains("MDN fit epochs, real / generated (of at most 2"),
        "{text}"
    );
    assert!(
        stderr.contains("used all 2 epochs without converging")
            && stderr.contains("dense (half 2)")
            && stderr.contains("(raise --mdn-epochs)"),
        "{stderr}"
    );
    // --floor: the CKLD between MDNs of the real task's two halves, in both files.
    let floor = &q["ckld_floor"];
    assert_eq!(floor["name"], "dense");
    for h in 0..2 {
        assert!(floor["ckld"][h].as_f64().unwrap().is_finite(), "{floor}");
        assert!(floor["train_conditions"][h].as_u64().unwrap() > 0);
    }
    assert!(
        text.contains("floor: CKLD between halves of the real task"),
        "{text}"
    );
    assert_eq!(q["noise_scale"], 1.0);
    // The fits went to the shared cache folder, not OUT/mdn.
    let cached = std::fs::read_dir(&cache).unwrap().count();
    assert_eq!(
        cached, 8,
        "real, generated and the real halves' MDNs, weights and card each"
    );
    assert!(!out.join("mdn").exists());
    let repeats = q["repeats"].as_array().unwrap();
    assert_eq!(repeats.len(), 2);
    let field = |r: &serde_json::Value, k: &str| r[k].as_f64().unwrap();
    for k in ["rmse_5s_train_on_generated_m", "rmse_5s_train_on_real_m"] {
        let (a, b) = (field(&repeats[0], k), field(&repeats[1], k));
        assert!(a.is_finite() && b.is_finite() && a > 0.0 && b > 0.0, "{k}");
        // The report's value is the mean of the repeats, with their spread.
        assert!((field(&q, k) - (a + b) / 2.0).abs() < 1e-9, "{k}");
        let sd = field(&q, &k.replace("_m", "_sd_m"));
        assert!((sd - (a - b).abs() / 2f64.sqrt()).abs() < 1e-9, "{k}: {sd}");
    }
    assert_eq!(repeats[1]["seed"], 2);
    // Cross scores (trained on one side, tested on the other): the mean of the repeats.
    for k in [
        "rmse_5s_train_and_test_on_generated_m",
        "rmse_5s_train_on_real_test_on_generated_m",
    ] {
        let value = field(&q, k);
        let mean = repeats.iter().map(|r| field(r, k)).sum::<f64>() / 2.0;
        assert!(
            value.is_finite() && value > 0.0 && (value - mean).abs() < 1e-9,
            "{k}"
        );
    }
    assert!(field(&q, "rmse_5s_constant_velocity_m") > 0.0);
    // Per-axis errors at the last step (5 s) make up that step's RMSE.
    for (report, axes) in [
        (
            "rmse_5s_train_on_generated_m",
            "final_per_axis_train_on_generated",
        ),
        ("rmse_5s_train_on_real_m", "final_per_axis_train_on_real"),
    ] {
        for r in repeats {
            let rmse = &r[axes]["rmse_m"];
            let (lateral, longitudinal) = (rmse[0].as_f64().unwrap(), rmse[1].as_f64().unwrap());
            let total = field(r, report);
            assert!(
                (lateral.hypot(longitudinal) - total).abs() < 1e-6 * total,
                "{axes}"
            );
            assert!(r[axes]["mean_m"][1].as_f64().unwrap().abs() <= longitudinal + 1e-9);
        }
    }
    assert!(text.contains("mean longitudinal error"), "{text}");
    assert!(out.join("repeat-2").join("generated").is_dir());
    assert!(out.join("scenes.png").is_file() && out.join("quality.md").is_file());
    assert!(q["ckld_real_to_generated"].as_f64().unwrap().is_finite());
    for k in ["sideways_share_real", "sideways_share_generated"] {
        assert!((0.0..=1.0).contains(&q[k].as_f64().unwrap()), "{k}");
    }
    for k in [
        "coverage_of_real_target_histories",
        "coverage_of_real_target_windows",
        "coverage_of_real_target_histories_by_real_training",
        "coverage_of_real_target_windows_by_real_training",
    ] {
        assert!(
            (0.0..=1.0).contains(&q[k]["coverage"].as_f64().unwrap()),
            "{k}"
        );
        assert!(q[k]["density"].as_f64().unwrap() >= 0.0, "{k}");
    }
    // Every distribution check has the real training scenes beside it, in order.
    let checks = q["distributions"].as_array().unwrap();
    assert_eq!(checks.len(), 4);
    for c in checks {
        let train: Vec<f64> = c["real_training"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert!(train.windows(2).all(|w| w[0] <= w[1]), "{c}");
        assert!(
            c["real_training_wasserstein"].as_f64().unwrap() >= 0.0,
            "{c}"
        );
    }
    // The history foretells the real futures' departure from constant velocity
    // (us-dense's stop-and-go waves: a vehicle speeding up keeps speeding up).
    let follows = &q["future_follows_history"];
    for k in ["real_test", "generated", "real_training"] {
        let r2 = follows[k]["r2"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&r2), "{k}: {r2}");
        assert!(follows[k]["departure_sd_m"].as_f64().unwrap() >= 0.0, "{k}");
    }
    for k in ["real_test", "real_training"] {
        assert!(follows[k]["slope_s"].as_f64().unwrap() > 0.0, "{follows}");
    }
    assert!(text.contains("change of speed"), "{text}");
    // us-dense has lane changes: some real test targets move sideways by half a lane.
    assert!(q["sideways_share_real"].as_f64().unwrap() > 0.0);
    // --repeats 0 is refused.
    let o = eval(&["--repeats", "0"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("repeats (--repeats) must be at least 1"));
    // So is a negative noise scale.
    let o = eval(&["--noise-scale=-0.5"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--noise-scale must be"));
}
