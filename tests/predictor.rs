//! The tch task model: shapes and pooling, Adam against libtorch's own, determinism and
//! exact resume, evaluation against the constant-velocity baseline, bad input.

mod common;

use common::weights;

use grtp::optim::Adam;
use grtp::predictor::checkpoint;
use grtp::predictor::model::{Architecture, ModelConfig, Pooling, TaskModel};
use grtp::predictor::settings::TrainOptions;
use grtp::predictor::training::train;
use grtp::samples::Batch;
use grtp::store::{self, Task};
use std::path::Path;
use tch::nn::{OptimizerConfig, VarStore};
use tch::{Device, Kind, Tensor};

fn task(dir: &Path, minutes: f64) -> Task {
    common::simulated_us_dense(dir, minutes, 3, "dense")
}

fn options(epochs: usize) -> TrainOptions {
    TrainOptions {
        model: ModelConfig::preset("small").unwrap(),
        epochs,
        batch_size: 256,
        learning_rate: 1e-3,
        lr_decay: 0.5,
        clip_norm: 10.0,
        patience: 3,
        seed: 5,
        // Bookkeeping (determinism, resume) needs no more; the full split is 30 000.
        max_train_scenes: 6000,
    }
}

/// A batch of `hist` `[B, 16, 2]` and neighbours `nbrs` of scenes `owner` in grid
/// cells `cells` (as `cell · 3 + lane row`).
fn batch(hist: &Tensor, nbrs: &Tensor, owner: &[i64], cells: &[i64]) -> Batch {
    let b = hist.size()[0];
    Batch {
        hist: hist.shallow_clone(),
        fut: Tensor::zeros([b, 25, 2], (Kind::Float, Device::Cpu)),
        scale: Tensor::ones([b, 2], (Kind::Float, Device::Cpu)),
        nbrs: nbrs.shallow_clone(),
        owner: Tensor::from_slice(owner),
        cells: Tensor::from_slice(cells),
    }
}

#[test]
fn forward_shapes_pooling_and_social_grids() {
    tch::manual_seed(0);
    let variants = [
        (Architecture::Grtp, Pooling::Mean),
        (Architecture::Grtp, Pooling::Max),
        (Architecture::CsLstm, Pooling::Mean),
        (Architecture::SLstm, Pooling::Mean),
    ];
    for (architecture, pooling) in variants {
        let vs = VarStore::new(Device::Cpu);
        let model = TaskModel::new(
            &vs.root(),
            ModelConfig {
                architecture,
                pooling,
                ..ModelConfig::preset("small").unwrap()
            },
        );
        let hist = Tensor::randn([3, 16, 2], (Kind::Float, Device::Cpu));
        // Scene 0 has two neighbours, scene 1 none, scene 2 one.
        let nbrs = Tensor::randn([3, 16, 2], (Kind::Float, Device::Cpu));
        let (owner, cells) = ([0i64, 0, 2], [3 * 6, 3 * 7 + 2, 3 * 12]);
        let out = model.forward(&batch(&hist, &nbrs, &owner, &cells));
        assert_eq!(out.size(), vec![3, 25, 2]);
        // A scene's prediction does not depend on other scenes' neighbours.
        let alone = model.forward(&batch(
            &hist.narrow(0, 1, 1),
            &nbrs.narrow(0, 0, 0),
            &[],
            &[],
        ));
        let diff = (out.narrow(0, 1, 1) - alone).abs().max().double_value(&[]);
        assert!(diff < 1e-5, "{architecture:?} {pooling:?}: {diff}");
        // Neighbour order within a scene does not matter.
        let order = Tensor::from_slice(&[1i64, 0, 2]);
        let swapped = model.forward(&batch(
            &hist,
            &nbrs.index_select(0, &order),
            &owner,
            &[cells[1], cells[0], cells[2]],
        ));
        assert!((&out - swapped).abs().max().double_value(&[]) < 1e-5);
        // The grid models see where a neighbour is; the task model does not.
        let moved = model.forward(&batch(
            &hist,
            &nbrs,
            &owner,
            &[3 * 6, 3 * 7 + 2, 3 * 11 + 1],
        ));
        let moved = (&out - moved).abs().max().double_value(&[]);
        if architecture == Architecture::Grtp {
            assert!(moved < 1e-6, "{moved}");
        } else {
            assert!(moved > 1e-6, "{architecture:?} ignores the grid cell");
        }
    }
}

#[test]
fn adam_matches_libtorch() {
    let run = |ours: bool| {
        tch::manual_seed(3);
        let vs = VarStore::new(Device::Cpu);
        let lin = tch::nn::linear(vs.root() / "l", 4, 3, Default::default());
        let x = Tensor::randn([16, 4], (Kind::Float, Device::Cpu));
        let mut adam = Adam::new(&vs, 0.01);
        let mut opt = tch::nn::Adam::default().build(&vs, 0.01).unwrap();
        for _ in 0..20 {
            let loss = tch::nn::Module::forward(&lin, &x)
                .square()
                .mean(Kind::Float);
            if ours {
                adam.zero_grad();
                loss.backward();
                adam.step();
            } else {
                opt.backward_step(&loss);
            }
        }
        Vec::<f32>::try_from(lin.ws.flatten(0, -1)).unwrap()
    };
    let (a, b) = (run(true), run(false));
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() < 1e-5, "{x} vs {y}");
    }
}

#[test]
fn training_is_deterministic_and_resumes_exactly() {
    tch::set_num_threads(1);
    let d = tempfile::tempdir().unwrap();
    let t = task(d.path(), 1.5);
    // Two epochs in one go, and one epoch + a resumed second: identical results.
    let (a, b) = (d.path().join("a"), d.path().join("b"));
    let card = train(std::slice::from_ref(&t), &a, &options(2), Device::Cpu, true).unwrap();
    train(std::slice::from_ref(&t), &b, &options(1), Device::Cpu, true).unwrap();
    train(std::slice::from_ref(&t), &b, &options(2), Device::Cpu, true).unwrap();
    assert_eq!(
        weights(&a.join("last.safetensors")),
        weights(&b.join("last.safetensors"))
    );
    let (la, lb) = (
        checkpoint::read_card(&a).unwrap().log,
        checkpoint::read_card(&b).unwrap().log,
    );
    assert_eq!(
        la.iter().map(|l| l.val_rmse_m).collect::<Vec<_>>(),
        lb.iter().map(|l| l.val_rmse_m).collect::<Vec<_>>()
    );
    assert_eq!(card.log.len(), 2);
    assert!(card.log[1].train_loss < card.log[0].train_loss * 1.1);
    // Other settings in the same directory are refused.
    let other = TrainOptions {
        learning_rate: 5e-4,
        ..options(3)
    };
    let err = format!(
        "{:#}",
        train(std::slice::from_ref(&t), &a, &other, Device::Cpu, true).unwrap_err()
    );
    assert!(err.contains("other settings"), "{err}");
    // Evaluation through the binary. Two epochs on 1.5 simulated minutes are too few to
    // beat constant velocity (the closing numbers come from full runs), but a broken
    // model (e.g. predicting the current position) is far off: 5 s RMSE within 2x CV.
    let tdir = d.path().join("task");
    let mut m = t.manifest.clone();
    store::write_task(&tdir, &mut m, &t.scenes, false).unwrap();
    let json = |args: &[&str]| -> serde_json::Value {
        let out = common::grtp(args);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let model = json(&[
        "evaluate",
        "--json",
        "--device",
        "cpu",
        "--model",
        a.to_str().unwrap(),
        "--task",
        tdir.to_str().unwrap(),
    ]);
    let cv = json(&["baseline", "cv", "--json", "--task", tdir.to_str().unwrap()]);
    assert_eq!(
        model["horizons_s"],
        serde_json::json!([1.0, 2.0, 3.0, 4.0, 5.0])
    );
    let at5 = |v: &serde_json::Value| v["rmse_m"][4].as_f64().unwrap();
    assert!(
        at5(&model) < 2.0 * at5(&cv),
        "model {} vs CV {}",
        at5(&model),
        at5(&cv)
    );
    assert!(model["rmse_m"][0].as_f64().unwrap() < model["rmse_m"][4].as_f64().unwrap());
    let bf16 = json(&[
        "evaluate",
        "--json",
        "--device",
        "cpu",
        "--precision",
        "bf16",
        "--model",
        a.to_str().unwrap(),
        "--task",
        tdir.to_str().unwrap(),
    ]);
    // bfloat16 inference stays within 5 % of f32 at every horizon (on a CPU without
    // native bf16 it falls back to f32).
    for h in 0..5 {
        let at = |v: &serde_json::Value| v["rmse_m"][h].as_f64().unwrap();
        assert!(
            (at(&bf16) / at(&model) - 1.0).abs() < 0.05,
            "horizon {h}: bf16 {} vs f32 {}",
            at(&bf16),
            at(&model)
        );
    }
    // Predictions file.
    let pred = d.path().join("pred.safetensors");
    let out = common::grtp(&[
        "predict",
        "--device",
        "cpu",
        "--model",
        a.to_str().unwrap(),
        "--task",
        tdir.to_str().unwrap(),
        "--out",
        pred.to_str().unwrap(),
    ]);
    assert!(out.status.success());
    let p = Tensor::read_safetensors(&pred).unwrap();
    let shape = |n: &str| p.iter().find(|(k, _)| k == n).unwrap().1.size();
    assert_eq!(shape("pred"), vec![t.manifest.counts.test as i64, 25, 2]);
    assert_eq!(shape("pred"), shape("truth"));
    // A figure of four scenes, with its JSON beside it.
    let png = d.path().join("scenes.png");
    let out = common::grtp(&[
        "plot",
        "--device",
        "cpu",
        "--scenes",
        "4",
        "--model",
        a.to_str().unwrap(),
        "--task",
        tdir.to_str().unwrap(),
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(&std::fs::read(&png).unwrap()[..4], b"\x89PNG");
    let drawn: serde_json::Value =
        serde_json::from_slice(&std::fs::read(png.with_extension("json")).unwrap()).unwrap();
    assert_eq!(drawn.as_array().unwrap().len(), 4);
    assert!(drawn[0]["model_fde_m"].as_f64().unwrap() >= 0.0);
}

#[test]
fn bad_models_and_devices_are_clear_errors() {
    let d = tempfile::tempdir().unwrap();
    let t = task(d.path(), 1.0);
    let tdir = d.path().join("task");
    let mut m = t.manifest.clone();
    store::write_task(&tdir, &mut m, &t.scenes, false).unwrap();
    let run = |args: &[&str]| {
        let out = common::grtp(args);
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
        err
    };
    let task_arg = tdir.to_str().unwrap();
    let err = run(&[
        "evaluate",
        "--model",
        d.path().join("none").to_str().unwrap(),
        "--task",
        task_arg,
    ]);
    assert!(
        err.contains("model.json") && err.contains("grtp train"),
        "{err}"
    );
    // A truncated weight file.
    let mdir = d.path().join("model");
    train(
        std::slice::from_ref(&t),
        &mdir,
        &TrainOptions {
            batch_size: 1024,
            ..options(1)
        },
        Device::Cpu,
        true,
    )
    .unwrap();
    let wf = mdir.join(checkpoint::MODEL_FILE);
    let bytes = std::fs::read(&wf).unwrap();
    std::fs::write(&wf, &bytes[..bytes.len() / 2]).unwrap();
    let err = run(&[
        "evaluate",
        "--device",
        "cpu",
        "--model",
        mdir.to_str().unwrap(),
        "--task",
        task_arg,
    ]);
    assert!(
        err.contains("model.safetensors") && err.contains("truncated"),
        "{err}"
    );
    // A model card of another configuration than the weights.
    std::fs::write(&wf, &bytes).unwrap();
    let card_path = mdir.join(checkpoint::CARD_FILE);
    let card = std::fs::read_to_string(&card_path).unwrap();
    std::fs::write(
        &card_path,
        card.replacen("\"encoder\": 64", "\"encoder\": 96", 1),
    )
    .unwrap();
    let err = run(&[
        "evaluate",
        "--device",
        "cpu",
        "--model",
        mdir.to_str().unwrap(),
        "--task",
        task_arg,
    ]);
    assert!(err.contains("another model config"), "{err}");
    std::fs::write(&card_path, card).unwrap();
    if !tch::Cuda::is_available() {
        let err = run(&[
            "evaluate",
            "--device",
            "cuda",
            "--model",
            mdir.to_str().unwrap(),
            "--task",
            task_arg,
        ]);
        assert!(err.contains("no CUDA GPU"), "{err}");
    }
    // A task without test scenes.
    let empty = d.path().join("empty");
    let mut m = t.manifest.clone();
    let mut s = t.scenes.clone();
    let keep = (m.counts.train + m.counts.val) as usize;
    s.scene_offsets.truncate(keep + 1);
    s.scene_step.truncate(keep);
    s.scene_forward.truncate(2 * keep);
    s.split.truncate(keep);
    s.time_s.truncate(keep);
    s.lane_changes.truncate(keep);
    let rows = *s.scene_offsets.last().unwrap() as usize;
    s.row_track.truncate(rows);
    s.row_grid.truncate(rows);
    m.counts.test = 0;
    store::write_task(&empty, &mut m, &s, false).unwrap();
    let err = run(&["baseline", "cv", "--task", empty.to_str().unwrap()]);
    assert!(err.contains("no test scenes"), "{err}");
    let err = run(&[
        "evaluate",
        "--device",
        "cpu",
        "--model",
        mdir.to_str().unwrap(),
        "--task",
        empty.to_str().unwrap(),
    ]);
    assert!(err.contains("no test scenes"), "{err}");
}
