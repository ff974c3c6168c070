//! The lifelong runner end to end through the `grtp` binary: every strategy on a
//! two-task chain, the report files, resuming after lost stages, refused configs, and
//! a chain of two real NGSIM US-101 periods.

mod common;

use common::{grtp, ok};
use serde_json::Value;
use std::path::Path;

/// Simulates `preset` for `minutes` and ingests it into `dir/tasks/name`.
fn simulated_task(dir: &Path, preset: &str, minutes: &str, name: &str) {
    let raw = dir.join("raw").join(name);
    ok(grtp(&[
        "simulate",
        "--preset",
        preset,
        "--minutes",
        minutes,
        "--seed",
        "4",
        "--out",
        raw.to_str().unwrap(),
        "-q",
    ]));
    let sim: Value =
        serde_json::from_slice(&std::fs::read(raw.join("simulation.json")).unwrap()).unwrap();
    let file = sim["files"][0].as_str().unwrap().to_string();
    let format = sim["format"].as_str().unwrap().to_string();
    let out = dir.join("tasks").join(name);
    ok(grtp(&[
        "ingest",
        "--format",
        &format,
        "--name",
        name,
        "--out",
        out.to_str().unwrap(),
        "--scene-stride",
        "2",
        "-q",
        &file,
    ]));
}

const TINY: &str = r#"
[predictor]
epochs = 2
batch_size = 64
max_train_scenes = 400

[gan]
epochs = 1
batch_size = 64
max_scenes = 256
bank_scenes = 128
critic_steps = 1
learning_rate = 2e-4
select_every = 0

[divergence]
max_fit_scenes = 600
epochs = 5
patience = 2
conditions = 64
mc_samples = 32
"#;

/// The last horizon's RMSE of an error report in `results.json`.
fn rmse_at_5s(report: &Value) -> f64 {
    report["rmse_m"]
        .as_array()
        .unwrap()
        .last()
        .unwrap()
        .as_f64()
        .unwrap()
}

fn results(run: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(run.join("results.json")).unwrap()).unwrap()
}

#[test]
fn every_strategy_runs_the_chain_and_a_rerun_repeats_lost_stages_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    simulated_task(d, "us-dense", "2", "dense");
    simulated_task(d, "autobahn", "3", "autobahn");
    let config = d.join("chain.toml");
    std::fs::write(
        &config,
        format!(
            "seed = 7\n\n[[task]]\nname = \"dense\"\nstore = \"tasks/dense\"\n\n\
             [[task]]\nname = \"autobahn\"\nstore = \"tasks/autobahn\"\n{TINY}"
        ),
    )
    .unwrap();
    let run = d.join("run");
    let run_s = run.to_str().unwrap();
    let cfg_s = config.to_str().unwrap();
    // One thread, where two runs agree bit for bit.
    let run_chain = || {
        ok(grtp(&[
            "-q",
            "lifelong",
            "--config",
            cfg_s,
            "--out",
            run_s,
            "--device",
            "cpu",
            "--threads",
            "1",
        ]))
    };
    let table = run_chain();
    assert!(table.contains("| GRTP-D |"), "{table}");

    let first = results(&run);
    let names = [
        "JT", "FM", "FT", "GRTP-D", "GRTP-T", "GRTP-D+R", "GRTP-T+R", "ER", "EWC", "DER++", "MIR",
        "A-GEM",
    ];
    let untrained: Vec<f64> = first["untrained"]
        .as_array()
        .unwrap()
        .iter()
        .map(rmse_at_5s)
        .collect();
    for name in names {
        let row = &first["final_rmse"][name];
        for task in ["dense", "autobahn"] {
            let v = row[task].as_f64().unwrap_or(f64::NAN);
            assert!(v.is_finite() && v > 0.0, "{name} on {task}: {v}");
        }
    }
    let strategy = |name: &str| {
        first["strategies"]
            .as_array()
            .unwrap()
            .iter()
            .find(|s| s["name"] == name)
            .unwrap_or_else(|| panic!("{name} missing"))
            .clone()
    };
    let matrix = |name: &str| -> Vec<Vec<f64>> {
        serde_json::from_value(strategy(name)["error_matrix_m"].clone()).unwrap()
    };
    // FM never trains again; every strategy but the paper's GRTP rows starts with the
    // one shared fit of the first task.
    assert_eq!(matrix("FM")[0], matrix("FM")[1]);
    for name in names.iter().filter(|n| !["GRTP-D", "GRTP-T"].contains(n)) {
        assert_eq!(matrix(name)[0], matrix("JT")[0], "{name}");
    }
    assert!(run.join("first-task-model/model.safetensors").exists());
    // Training on the first task beats the untrained model there.
    assert!(
        matrix("FT")[0][0] < untrained[0],
        "{:?} vs {untrained:?}",
        matrix("FT")
    );
    // Memory: replay buffers within the generator's budget, JT keeps all its data.
    let budget = first["memory_budget_bytes"].as_u64().unwrap();
    for name in ["ER", "DER++", "MIR", "A-GEM"] {
        let m = strategy(name)["memory_bytes"].as_u64().unwrap();
        assert!(m > 0 && m <= budget, "{name}: {m} bytes, budget {budget}");
    }
    // The budget is the GRTP memory: after the first task, its generator, condition bank
    // and the discriminator that merges continue.
    let grtp_first: serde_json::Value = serde_json::from_slice(
        &std::fs::read(run.join("strategies/GRTP-D/stage-1/result.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(grtp_first["outcome"]["memory_bytes"].as_u64(), Some(budget));
    assert!(strategy("JT")["memory_bytes"].as_u64().unwrap() > budget);
    assert_eq!(strategy("FT")["memory_bytes"].as_u64(), Some(0));
    assert!(strategy("EWC")["memory_bytes"].as_u64().unwrap() > 0);
    let bwt = strategy("FT")["metrics"]["bwt_m"].as_f64().unwrap();
    assert_eq!(bwt, matrix("FT")[1][0] - matrix("FT")[0][0]);

    // The report's summary is computed from the error matrices and the CV baseline.
    let summary = &first["summary"];
    let cv: Vec<f64> = first["cv"]
        .as_array()
        .unwrap()
        .iter()
        .map(rmse_at_5s)
        .collect();
    let jt = matrix("JT");
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (closest, closest_mean) = names[1..]
        .iter()
        .map(|n| (*n, mean(matrix(n).last().unwrap())))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap();
    assert_eq!(summary["closest_to_jt"]["strategy"], closest);
    assert_eq!(summary["closest_to_jt"]["mean_rmse_m"], closest_mean);
    assert_eq!(summary["closest_to_jt"]["jt_mean_rmse_m"], mean(&jt[1]));
    let ft = matrix("FT");
    let forgot = &summary["ft_forgetting"];
    assert_eq!(
        (&forgot["task"], &forgot["after"], &forgot["after_stage"]),
        (
            &Value::from("dense"),
            &Value::from("autobahn"),
            &Value::from(2)
        )
    );
    assert_eq!(forgot["rmse_m"], ft[1][0]);
    assert_eq!(forgot["learned_rmse_m"], ft[0][0]);
    assert_eq!(forgot["above_jt"], ft[1][0] / jt[1][0] - 1.0);
    let worst = summary["grtp_worst_task"].as_array().unwrap();
    assert_eq!(worst.len(), 4, "{worst:?}");
    for w in worst {
        let g = matrix(w["strategy"].as_str().unwrap());
        let ratios: Vec<f64> = (0..2).map(|j| g[1][j] / jt[1][j] - 1.0).collect();
        // Ties go to the later task, as `max_by` does.
        let j = if ratios[1] >= ratios[0] { 1 } else { 0 };
        assert_eq!(w["task"], ["dense", "autobahn"][j], "{w}");
        assert_eq!(w["above_jt"], ratios[j], "{w}");
    }
    for (j, g) in summary["jt_vs_cv"].as_array().unwrap().iter().enumerate() {
        assert_eq!(g["cv_rmse_m"], cv[j]);
        assert_eq!(g["gain"], 1.0 - jt[1][j] / cv[j]);
    }
    let sentences = summary["sentences"].as_array().unwrap();
    assert_eq!(sentences.len(), 4, "{sentences:?}");
    assert!(
        sentences[0].as_str().unwrap().starts_with(closest),
        "{sentences:?}"
    );

    // The Python package reads the same matrices and one record per (strategy, stage,
    // task, horizon).
    if let Some(mut py) = common::python("every_strategy_runs_the_chain (Python results)") {
        let script = "import json, sys, grtp_tasks\n\
                      r = grtp_tasks.read_results(sys.argv[1])\n\
                      print(json.dumps({'matrices': {s: r.error_matrix(s).tolist() for s in r.strategies}, \
                      'records': len(r.records()), 'ft_bwt': r.metrics('FT')['bwt_m'], \
                      'summary': r.summary, 'cv': [r.cv_rmse[t] for t in r.tasks]}))";
        let out = py.args(["-c", script, run_s]).output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let read: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        for name in names {
            assert_eq!(
                read["matrices"][name],
                strategy(name)["error_matrix_m"],
                "{name}"
            );
        }
        assert_eq!(read["records"], names.len() * 2 * 2 * 5);
        assert_eq!(read["ft_bwt"], strategy("FT")["metrics"]["bwt_m"]);
        assert_eq!(read["summary"], first["summary"]);
        assert_eq!(read["cv"], serde_json::json!(cv));
    }

    for file in [
        "report.md",
        "rmse_through_chain.png",
        "ckld/ckld.json",
        "ckld/ckld.png",
        "examples/GRTP-D-on-dense.png",
        "examples/GRTP-D-on-dense.json",
    ] {
        assert!(run.join(file).exists(), "{file} missing");
    }
    let report = std::fs::read_to_string(run.join("report.md")).unwrap();
    for part in ["Table I", "Table III", "BWT", "| DER++ |", "| *CV* |", "**"] {
        assert!(report.contains(part), "report lacks {part}");
    }
    // The report opens with the summary's sentences, then Table III.
    let opening = summary["sentences"][0].as_str().unwrap();
    let at = |p: &str| report.find(p).unwrap_or_else(|| panic!("report lacks {p}"));
    assert!(at(opening) < at("## Table III") && at("## Table III") < at("## Table I:"));

    let same_as_first = |again: &serde_json::Value| {
        assert_eq!(again["final_rmse"], first["final_rmse"]);
        for (a, b) in again["strategies"]
            .as_array()
            .unwrap()
            .iter()
            .zip(first["strategies"].as_array().unwrap())
        {
            assert_eq!(a["error_matrix_m"], b["error_matrix_m"], "{}", a["name"]);
            assert_eq!(a["memory_bytes"], b["memory_bytes"], "{}", a["name"]);
        }
        assert_eq!(again["ckld"]["matrix"], first["ckld"]["matrix"]);
    };
    // Lose one whole stage and one stage result: the re-run redoes them and ends with
    // the same numbers.
    std::fs::remove_dir_all(run.join("strategies/A-GEM/stage-2")).unwrap();
    std::fs::remove_file(run.join("strategies/EWC/stage-2/result.json")).unwrap();
    std::fs::remove_file(run.join("results.json")).unwrap();
    run_chain();
    same_as_first(&results(&run));

    // Two jobs at once (two processes of one thread each).
    let in_jobs = |out: &Path| {
        grtp(&[
            "-q",
            "lifelong",
            "--config",
            cfg_s,
            "--out",
            out.to_str().unwrap(),
            "--device",
            "cpu",
            "--threads",
            "2",
            "--jobs",
            "2",
        ])
    };
    // A job that fails stops the run with its error, and the same command resumes to
    // the numbers of the run in one process.
    // GRTP-T's LTM merges (`gan/ltm`, here a file) are in the child job, GRTP-D's LDM
    // ones in this process's, after the first task's generator.
    let failing = d.join("run-failing");
    std::fs::create_dir_all(failing.join("gan")).unwrap();
    std::fs::write(failing.join("gan/ltm"), b"not a directory").unwrap();
    let o = in_jobs(&failing);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(
        err.contains("the job running ") && err.contains("GRTP-T+R"),
        "{err}"
    );
    // The job's own error, relayed.
    assert!(err.contains("error: GRTP-T stage 2 (autobahn)"), "{err}");
    assert!(!failing.join("results.json").exists());
    std::fs::remove_file(failing.join("gan/ltm")).unwrap();
    ok(in_jobs(&failing));
    same_as_first(&results(&failing));

    // The same as separate jobs: `--only` redoes one strategy's lost stages, and the
    // report waits for every job.
    std::fs::remove_dir_all(run.join("strategies/MIR/stage-2")).unwrap();
    std::fs::remove_file(run.join("strategies/DERpp/stage-2/result.json")).unwrap();
    std::fs::remove_dir_all(run.join("ckld")).unwrap();
    std::fs::remove_file(run.join("results.json")).unwrap();
    let job = |extra: &[&str]| {
        let mut args = vec!["-q", "lifelong", "--config", cfg_s, "--out", run_s];
        args.extend_from_slice(&["--threads", "1"]);
        args.extend_from_slice(extra);
        grtp(&args)
    };
    let told = ok(job(&["--only", "MIR"]));
    assert!(told.contains("--report-only"), "{told}");
    assert!(!run.join("results.json").exists());
    let refused = job(&["--report-only"]);
    let err = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(2), "{err}");
    assert!(
        err.contains("DER++ stage 2 (autobahn)") && err.contains("--only DER++"),
        "{err}"
    );
    ok(job(&["--only", "DER++"]));
    let table = ok(job(&["--report-only"]));
    assert!(table.contains("| MIR |"), "{table}");
    same_as_first(&results(&run));
    for (only, message) in [
        ("XYZ", "unknown strategy 'XYZ'"),
        ("MIR,MIR", "--only names MIR twice"),
    ] {
        let o = job(&["--only", only]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(err.contains(message), "{err}");
    }

    // The merge guard: the chain keeps a merge only when the solver that learned its
    // scenes of the merged task alone, and then GRTP-D/T's solver that also learned the
    // bank's share of the first task, are at most `merge_max_cv_ratio` (1.2) times the
    // Kalman CV on that task's validation scenes.
    let verdict = |run: &Path, evolution: &str| -> Value {
        let path = run.join(format!("gan/{evolution}/stage-2/guard.json"));
        serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap()
    };
    // What a model's card says of each task it learned.
    let data = |model: &Path, field: &str| -> Vec<String> {
        let card: Value =
            serde_json::from_slice(&std::fs::read(model.join("model.json")).unwrap()).unwrap();
        card["data"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| t[field].as_str().unwrap().to_string())
            .collect()
    };
    let learned = |model: &Path| data(model, "name");
    // The model a model's training started from.
    let started_from = |model: &Path| -> Value {
        let card: Value =
            serde_json::from_slice(&std::fs::read(model.join("model.json")).unwrap()).unwrap();
        card["started_from"].clone()
    };
    let drawn = |model: &Path| data(model, "tensors_blake3");
    let outcome = |run: &Path, row: &str| -> Value {
        let path = run.join(format!("strategies/{row}/stage-2/result.json"));
        let r: Value = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
        r["outcome"].clone()
    };
    for (evolution, row) in [("ldm", "GRTP-D"), ("ltm", "GRTP-T")] {
        let v = verdict(&run, evolution);
        let (current, every_task, bar) = (
            v["current_solver_rmse_m"].as_f64().unwrap(),
            v["continued_solver_rmse_m"].as_f64(),
            1.2 * v["cv_rmse_m"].as_f64().unwrap(),
        );
        assert_eq!(v["task"], "autobahn");
        // The second solver is judged only when the first passes.
        assert_eq!(every_task.is_some(), current <= bar, "{v}");
        assert_eq!(v["kept"], every_task.is_some_and(|e| e <= bar), "{v}");
        assert_eq!(v["solver_scenes"], "every-task", "{v}");
        let judged = run.join(format!("gan/{evolution}/stage-2/solver-stage-2/model"));
        assert_eq!(learned(&judged), ["autobahn-replay"]);
        // The row's stage-2 solver, of the merge or (not kept) of the first generator,
        // continued from its stage-1 solver.
        let model = outcome(&run, row)["model"].as_str().unwrap().to_string();
        assert_eq!(
            started_from(Path::new(&model)),
            run.join("gan/single/dense/solver-stage-1-continued/model")
                .display()
                .to_string(),
            "{row}"
        );
        let memory = outcome(&run, row)["memory"].as_str().unwrap().to_string();
        assert_eq!(
            memory.contains("was not kept"),
            !v["kept"].as_bool().unwrap(),
            "{memory}"
        );
    }
    // With a bar no solver meets, no merge is kept: GRTP-D's second solver learns the
    // first task's generator, whose first solver is the same as without the guard.
    let strict = d.join("strict.toml");
    std::fs::write(
        &strict,
        format!(
            "{}\n[baselines]\nmerge_max_cv_ratio = 0.01\n",
            std::fs::read_to_string(&config).unwrap()
        ),
    )
    .unwrap();
    let run2 = d.join("run-strict");
    ok(grtp(&[
        "-q",
        "lifelong",
        "--config",
        strict.to_str().unwrap(),
        "--out",
        run2.to_str().unwrap(),
        "--only",
        "GRTP-D",
        "--threads",
        "1",
    ]));
    let v = verdict(&run2, "ldm");
    assert_eq!(v["kept"], false, "{v}");
    assert_eq!(
        v["current_solver_rmse_m"],
        verdict(&run, "ldm")["current_solver_rmse_m"]
    );
    let o = outcome(&run2, "GRTP-D");
    assert!(
        o["memory"]
            .as_str()
            .unwrap()
            .contains("the merge of autobahn was not kept"),
        "{o}"
    );
    let solver = run2.join("gan/single/dense/solver-stage-2-continued/model");
    assert_eq!(Path::new(o["model"].as_str().unwrap()), solver);
    // The stage-2 solver learned scenes for the current task's configurations and as
    // many for the first task's from the generator's bank (`solver_scenes`); the
    // former are drawn where the guard's solver of that generator would find them.
    assert_eq!(learned(&solver).len(), 2);
    // It continued from the stage-1 solver of the generator kept then, which started
    // afresh.
    let first = run2.join("gan/single/dense/solver-stage-1-continued/model");
    assert_eq!(started_from(&solver), first.display().to_string());
    assert_eq!(started_from(&first), Value::Null);
    let share = run2.join("gan/single/dense/solver-stage-2/replay/manifest.json");
    let share: Value = serde_json::from_slice(&std::fs::read(share).unwrap()).unwrap();
    assert_eq!(drawn(&solver)[0], share["tensors_blake3"].as_str().unwrap());
    assert!(!solver.parent().unwrap().join("replay").exists());
    let stage1 = |run: &Path| -> Value {
        let path = run.join("strategies/GRTP-D/stage-1/result.json");
        let r: Value = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
        r["errors"].clone()
    };
    assert_eq!(stage1(&run2), stage1(&run));

    // Another config in the same run directory is refused.
    std::fs::write(
        &config,
        std::fs::read_to_string(&config)
            .unwrap()
            .replace("seed = 7", "seed = 8"),
    )
    .unwrap();
    let out = grtp(&["-q", "lifelong", "--config", cfg_s, "--out", run_s]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("another config"));
}

#[test]
fn bad_chain_configs_exit_2_naming_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cases = [
        (
            "strategies = [\"JT\", \"XYZ\"]\n[[task]]\nname = \"a\"\nstore = \"a\"\n",
            "XYZ",
        ),
        ("seed = 1\n", "task"),
        (
            "[[task]]\nname = \"a\"\nstore = \"x\"\n[[task]]\nname = \"a\"\nstore = \"y\"\n",
            "appears twice",
        ),
        ("[[task]]\nname = \"a\"\n", "give `store`"),
        (
            "[[task]]\nname = \"a\"\nfiles = [\"f.txt\"]\n",
            "need `format`",
        ),
        (
            "[[task]]\nname = \"a\"\nstore = \"a\"\n[predictor]\nepoch = 3\n",
            "epoch",
        ),
        (
            "[[task]]\nname = \"a\"\nstore = \"missing-store\"\n",
            "missing-store",
        ),
        ("[[task]\nname = ", "chain.toml"),
    ];
    for (i, (text, expected)) in cases.iter().enumerate() {
        let config = d.join(format!("case{i}")).join("chain.toml");
        std::fs::create_dir_all(config.parent().unwrap()).unwrap();
        std::fs::write(&config, text).unwrap();
        let run = d.join(format!("run{i}"));
        let out = grtp(&[
            "-q",
            "lifelong",
            "--config",
            config.to_str().unwrap(),
            "--out",
            run.to_str().unwrap(),
        ]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "case {i}: {err}");
        assert!(
            err.contains(expected),
            "case {i}: expected '{expected}' in: {err}"
        );
        assert!(!err.contains("panicked"), "case {i}: {err}");
    }
}

#[test]
fn a_chain_of_two_real_us101_periods_learns_and_reports() {
    let Some(real) = common::real_data("a_chain_of_two_real_us101_periods_learns_and_reports")
    else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    for period in ["0750am-0805am", "0805am-0820am"] {
        let file = real.join(format!(
            "ngsim_us101_chenshimao/us101_{period}_subset_metric.csv"
        ));
        let out = d.join(period);
        ok(grtp(&[
            "ingest",
            "--format",
            "csv",
            "--columns",
            "id=Vehicle_ID,frame=Frame_ID,x=local_x(m),y=local_y(m)",
            "--units",
            "m",
            "--rate",
            "10",
            "--name",
            period,
            "--out",
            out.to_str().unwrap(),
            "-q",
            file.to_str().unwrap(),
        ]));
    }
    let config = d.join("chain.toml");
    std::fs::write(
        &config,
        format!(
            "strategies = [\"JT\", \"FT\", \"ER\", \"EWC\"]\n\n\
             [[task]]\nname = \"us101-0750\"\nstore = \"0750am-0805am\"\n\n\
             [[task]]\nname = \"us101-0805\"\nstore = \"0805am-0820am\"\n{TINY}"
        ),
    )
    .unwrap();
    let run = d.join("run");
    ok(grtp(&[
        "-q",
        "lifelong",
        "--config",
        config.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "--device",
        "cpu",
    ]));
    let r = results(&run);
    let untrained = r["untrained"][1]["rmse_m"][4].as_f64().unwrap();
    for s in r["strategies"].as_array().unwrap() {
        let e: Vec<Vec<f64>> = serde_json::from_value(s["error_matrix_m"].clone()).unwrap();
        // After learning the second period, its error is below the untrained model's
        // (metres, real test scenes).
        assert!(
            e[1][1] < untrained,
            "{}: {e:?} vs untrained {untrained}",
            s["name"]
        );
        assert!(e.iter().flatten().all(|v| v.is_finite() && *v > 0.0));
    }
    let ckld: Vec<Vec<f64>> = serde_json::from_value(r["ckld"]["matrix"].clone()).unwrap();
    assert!(ckld[0][1].is_finite() && ckld[1][0].is_finite());
}

#[test]
fn the_demo_simulates_and_ingests_its_five_tasks_once() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let out_s = out.to_str().unwrap();
    ok(grtp(&[
        "-q",
        "demo",
        "--out",
        out_s,
        "--minutes",
        "1",
        "--tasks-only",
    ]));
    let summary: Value =
        serde_json::from_slice(&std::fs::read(out.join("demo.json")).unwrap()).unwrap();
    let tasks = summary["tasks"].as_array().unwrap();
    let names: Vec<&str> = tasks.iter().map(|t| t["task"].as_str().unwrap()).collect();
    assert_eq!(
        names,
        [
            "us-dense",
            "us-congested",
            "autobahn",
            "urban-merge",
            "us-dense-later"
        ]
    );
    for t in tasks {
        assert!(t["train"].as_u64().unwrap() > 0, "{t}");
    }
    // The fifth task is the first site in another period: same preset, other seed.
    assert_eq!(tasks[4]["preset"], "us-dense");
    assert_ne!(tasks[4]["seed"], tasks[0]["seed"]);
    // The urban merge is recorded four times as long as the others.
    let simulated_s = |task: &str| {
        let sim: Value = serde_json::from_slice(
            &std::fs::read(out.join("raw").join(task).join("simulation.json")).unwrap(),
        )
        .unwrap();
        sim["simulated_s"].as_f64().unwrap()
    };
    assert_eq!(simulated_s("autobahn"), 60.0);
    assert_eq!(simulated_s("urban-merge"), 240.0);
    // A second run with the same settings keeps the tasks.
    let manifest = out.join("tasks/autobahn/manifest.json");
    let before = std::fs::metadata(&manifest).unwrap().modified().unwrap();
    ok(grtp(&[
        "-q",
        "demo",
        "--out",
        out_s,
        "--minutes",
        "1",
        "--tasks-only",
    ]));
    assert_eq!(
        std::fs::metadata(&manifest).unwrap().modified().unwrap(),
        before
    );
}
