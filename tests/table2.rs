//! Table II on real traffic: the constant-velocity baselines against a hand-computed
//! extrapolation, the task model clearly ahead of constant velocity on the real US-101
//! subset, and `grtp compare` writing every contender's row.

mod common;

use grtp::baseline::{self, CvParams, CvVariant};
use grtp::data::columns::{CsvOptions, Units};
use grtp::data::CoordFrame;
use grtp::experiments::compare::{self, Contender};
use grtp::ingest::{ingest, Format, ReaderOptions};
use grtp::predictor::settings::TrainOptions;
use grtp::predictor::settings::TrainSettings;
use grtp::scenes::{SceneParams, Split};
use grtp::store::Task;
use std::path::Path;
use tch::Device;

/// The three periods of the real US-101 subset as one task.
fn us101(real: &Path) -> Task {
    let files: Vec<_> = ["0750am-0805am", "0805am-0820am", "0820am-0835am"]
        .iter()
        .map(|p| {
            real.join(format!(
                "ngsim_us101_chenshimao/us101_{p}_subset_metric.csv"
            ))
        })
        .collect();
    let reader = ReaderOptions {
        format: Format::Csv,
        location: None,
        csv: Some(CsvOptions {
            columns: "id=Vehicle_ID,frame=Frame_ID,x=local_x(m),y=local_y(m)"
                .parse()
                .unwrap(),
            units: Units::M,
            rate_hz: 10.0,
            frame: CoordFrame::Road,
        }),
    };
    let (manifest, scenes) =
        ingest(&files, &reader, &SceneParams::default(), "us101", true).unwrap();
    Task { manifest, scenes }
}

/// `grtp train`'s defaults (small task model, batch 128, Adam 1e-3 halved after an
/// epoch without progress, clip 10), 20 epochs, patience 3, seed 1, every scene.
fn train_defaults() -> TrainOptions {
    TrainSettings::default().check(1).unwrap()
}

/// RMSE at 5 s of plain constant velocity on the test split, computed here from the
/// stored positions: velocity (p₁₅ − p₁₃) / 0.4 s, extrapolated 5 s from p₁₅.
fn hand_plain_cv_at_5s(task: &Task) -> f64 {
    let range = task.split_range(Split::Test);
    let n = range.len() as f64;
    let sum: f64 = range
        .map(|s| {
            let a = task.scenes.rows(s).start;
            let at = |j| {
                let (x, y) = task.scenes.position(s, a, j, 16);
                (f64::from(x), f64::from(y))
            };
            let ((x13, y13), (x15, y15), (tx, ty)) = (at(13), at(15), at(40));
            let (px, py) = (x15 + (x15 - x13) / 0.4 * 5.0, y15 + (y15 - y13) / 0.4 * 5.0);
            (px - tx).powi(2) + (py - ty).powi(2)
        })
        .sum();
    (sum / n).sqrt()
}

#[test]
fn cv_baselines_match_a_hand_computed_extrapolation_on_us101() {
    let Some(real) = common::real_data("cv_baselines_match_a_hand_computed_extrapolation_on_us101")
    else {
        return;
    };
    let task = us101(&real);
    let p = CvParams::default();
    let plain = baseline::evaluate(&task, Split::Test, CvVariant::Plain, &p).unwrap();
    let hand = hand_plain_cv_at_5s(&task);
    let got = plain.rmse_m[4];
    assert!(
        (got - hand).abs() < 1e-4 * hand,
        "plain CV {got} m, by hand {hand} m"
    );
    // The filter smooths the same history: on real traffic it must not fall far
    // behind two-point extrapolation (it is the paper's CV row).
    let kalman = baseline::evaluate(&task, Split::Test, CvVariant::Kalman, &p).unwrap();
    assert!(
        kalman.rmse_m[4] < 1.1 * got,
        "Kalman CV {} m against plain {got} m",
        kalman.rmse_m[4]
    );
}

#[test]
fn the_task_model_clearly_beats_constant_velocity_on_us101() {
    let Some(real) = common::real_data("the_task_model_clearly_beats_constant_velocity_on_us101")
    else {
        return;
    };
    tch::set_num_threads(2);
    let task = us101(&real);
    let dir = tempfile::tempdir().unwrap();
    let opts = TrainOptions {
        epochs: 3,
        patience: 3,
        seed: 1,
        ..train_defaults()
    };
    let contenders = [
        Contender::CvPlain,
        Contender::CvKalman,
        Contender::GrtpSmall,
    ];
    let table = compare::run(
        std::slice::from_ref(&task),
        &contenders,
        &opts,
        dir.path(),
        Device::Cpu,
        true,
    )
    .unwrap();
    let at5 = |c: Contender| {
        table
            .entries
            .iter()
            .find(|e| e.contender == c)
            .map(|e| e.test.rmse_m[4])
            .unwrap()
    };
    let (model, plain) = (at5(Contender::GrtpSmall), at5(Contender::CvPlain));
    let best_cv = table.best_cv_m("us101").unwrap();
    eprintln!("{}", table.markdown());
    // Measured (docs/experiments.md): these three epochs reach 7.31 m at 5 s against
    // 7.90 m for plain CV (−7.5 %) and 7.64 m for the Kalman CV (−4.3 %); the old
    // per-scene loss reached 8.78 m, worse than either. The bars keep about half of
    // those gaps as headroom.
    const MARGIN_PLAIN: f64 = 0.04;
    const MARGIN_BEST: f64 = 0.01;
    assert!(
        model < (1.0 - MARGIN_PLAIN) * plain,
        "task model {model:.3} m at 5 s against plain CV {plain:.3} m"
    );
    assert!(
        model < (1.0 - MARGIN_BEST) * best_cv,
        "task model {model:.3} m at 5 s against the best CV {best_cv:.3} m"
    );
}

#[test]
fn compare_writes_a_row_for_every_contender_and_task() {
    let dir = tempfile::tempdir().unwrap();
    let task = common::simulated_us_dense(dir.path(), 1.0, 2, "dense");
    let opts = TrainOptions {
        epochs: 1,
        batch_size: 256,
        patience: 1,
        seed: 3,
        max_train_scenes: 600,
        ..train_defaults()
    };
    let out = dir.path().join("cmp");
    let run = || {
        compare::run(
            std::slice::from_ref(&task),
            &Contender::ALL,
            &opts,
            &out,
            Device::Cpu,
            true,
        )
        .unwrap()
    };
    let table = run();
    assert_eq!(table.entries.len(), Contender::ALL.len());
    for (e, c) in table.entries.iter().zip(Contender::ALL) {
        assert_eq!(e.contender, c);
        assert_eq!(e.test.scenes, task.manifest.counts.test);
        assert_eq!(e.test.rmse_m.len(), 5);
        assert!(e.test.rmse_m.iter().all(|r| r.is_finite() && *r > 0.0));
        assert_eq!(e.epochs.is_some(), c.cv().is_none());
    }
    // The CV rows are the baseline's own numbers.
    let kalman =
        baseline::evaluate(&task, Split::Test, CvVariant::Kalman, &CvParams::default()).unwrap();
    assert_eq!(table.entries[1].test, kalman);
    let files = compare::write(&table, &out).unwrap();
    assert_eq!(files.len(), 3);
    let md = std::fs::read_to_string(out.join("table2.md")).unwrap();
    for c in Contender::ALL {
        assert!(md.contains(&format!("| {} |", c.name())), "{md}");
    }
    let back: compare::Table2 =
        serde_json::from_slice(&std::fs::read(out.join("table2.json")).unwrap()).unwrap();
    assert_eq!(back, table);
    // A second run reuses the finished models: the same table.
    assert_eq!(run(), table);
}
