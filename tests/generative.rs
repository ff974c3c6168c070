//! R2GAN: exact resume, sampling into a task store that the predictor reads, LDM and
//! LTM evolution with the condition bank, and refusals of bad settings.

mod common;

use common::gan::{exclusive_torch, small, task};
use common::{grtp, weights};
use grtp::generative::evolve::{evolve, Evolution, Merge};
use grtp::generative::generator::{GeneratorConfig, GeneratorOutput};
use grtp::generative::options::{CheckedGan, ConditionSource, GanOptions, MergeStart, ReplayMix};
use grtp::generative::replay::Replay;
use grtp::generative::sample::{sample_task, DrawnSplits, SampleConditions};
use grtp::generative::scenes::{GanScenes, CONDITION_WIDTH};
use grtp::generative::store::load_generator;
use grtp::generative::training::train_gan;
use grtp::scenes::Split;
use grtp::store::TaskRef;
use grtp::store::{self, Task};
use std::path::{Path, PathBuf};
use tch::Device;

#[test]
fn a_resumed_run_ends_with_the_same_generator() {
    let _torch = exclusive_torch();
    let dir = tempfile::tempdir().unwrap();
    let t = task(dir.path(), "us-dense", "dense");
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let card = train_gan(&t, None, None, &a, &small(2), Device::Cpu, true).unwrap();
    assert_eq!(card.epochs, 2);
    assert_eq!(card.evolution, "single");
    assert!(card
        .log
        .iter()
        .all(|e| e.d_loss.is_finite() && e.g_loss.is_finite()));
    // One epoch, then "killed"; the second run continues from the checkpoint.
    train_gan(&t, None, None, &b, &small(1), Device::Cpu, true).unwrap();
    let resumed = train_gan(&t, None, None, &b, &small(2), Device::Cpu, true).unwrap();
    assert_eq!(resumed.epochs, 2);
    assert_eq!(
        weights(&a.join("generator.safetensors")),
        weights(&b.join("generator.safetensors"))
    );
    // With another weight average and a learning rate that decays in the second epoch
    // a run resumes exactly too.
    let matching = GanOptions {
        ema_decay: 0.9,
        lr_decay_start: 0.25,
        ..small(2)
    };
    let (c, e) = (dir.path().join("c"), dir.path().join("e"));
    train_gan(&t, None, None, &c, &matching, Device::Cpu, true).unwrap();
    assert_ne!(
        weights(&a.join("generator.safetensors")),
        weights(&c.join("generator.safetensors"))
    );
    let first = GanOptions {
        epochs: 1,
        ..matching
    };
    train_gan(&t, None, None, &e, &first, Device::Cpu, true).unwrap();
    train_gan(&t, None, None, &e, &matching, Device::Cpu, true).unwrap();
    assert_eq!(
        weights(&c.join("generator.safetensors")),
        weights(&e.join("generator.safetensors"))
    );
    // With a weight average, the published generator is the average, not the trained
    // weights of the checkpoint.
    assert_ne!(
        weights(&c.join("generator.safetensors")),
        weights(&c.join("checkpoint").join("generator.safetensors"))
    );
    assert_eq!(
        weights(&c.join("generator.safetensors")),
        weights(&c.join("checkpoint").join("generator-average.safetensors"))
    );
    // Another task's run refuses to continue in the same directory.
    let other = task(dir.path(), "autobahn", "auto");
    let err = train_gan(&other, None, None, &b, &small(3), Device::Cpu, true).unwrap_err();
    assert!(
        format!("{err:#}").contains("other tasks or settings"),
        "{err:#}"
    );
}

/// Two simulated tasks in `d` and a one-epoch generator of the first in `d/g1`.
fn first_generator(d: &Path) -> (Task, Task, PathBuf) {
    let first = task(d, "us-dense", "dense");
    let second = task(d, "autobahn", "auto");
    let g1 = d.join("g1");
    train_gan(&first, None, None, &g1, &small(1), Device::Cpu, true).unwrap();
    (first, second, g1)
}

#[test]
fn samples_form_a_task_the_predictor_reads_and_evolution_covers_both_tasks() {
    let _torch = exclusive_torch();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (first, second, g1) = first_generator(d);
    let old = load_generator(&g1, Device::Cpu).unwrap();
    assert_eq!(old.bank.tasks(), 1);

    // Sampling: a valid task store in metres, readable by every task command.
    let draw = |splits| {
        sample_task(
            &old,
            SampleConditions::Bank,
            300,
            splits,
            "gen",
            3,
            Device::Cpu,
        )
        .unwrap()
    };
    let (mut m, s) = draw(DrawnSplits::All);
    assert_eq!(m.counts.train + m.counts.val + m.counts.test, 300);
    let out = d.join("gen-task");
    store::write_task(&out, &mut m, &s, false).unwrap();
    let generated = store::read_task(&out).unwrap();
    let (m2, s2) = draw(DrawnSplits::All);
    // Compared before any JSON round trip (which may change a float's last bit).
    assert_eq!(m2.summary, m.summary, "same seed, same samples");
    assert_eq!(s2.track_xy, s.track_xy, "same seed, same samples");
    // A draw without its test share generates the other scenes as the whole draw does:
    // the same configurations and noise (the generator runs on other batches, so a
    // coordinate may differ in its last bit).
    let (ml, sl) = draw(DrawnSplits::Learning);
    assert_eq!(
        (ml.counts.train, ml.counts.val, ml.counts.test),
        (m.counts.train, m.counts.val, 0)
    );
    // Per training or validation scene: split, grid cells, vehicle ids and points.
    type Drawn = (u8, Vec<u8>, Vec<i64>, Vec<f32>);
    let learning_scenes = |set: &grtp::scenes::SceneSet| -> Vec<Drawn> {
        (0..set.len())
            .filter(|&i| set.split[i] != Split::Test as u8)
            .map(|i| {
                let rows = set.rows(i);
                let tracks: Vec<usize> = rows.clone().map(|r| set.row_track[r] as usize).collect();
                let xy = tracks
                    .iter()
                    .flat_map(|&t| {
                        let (a, b) = (
                            set.track_offsets[t] as usize,
                            set.track_offsets[t + 1] as usize,
                        );
                        set.track_xy[2 * a..2 * b].to_vec()
                    })
                    .collect();
                let vehicles = tracks.iter().map(|&t| set.track_vehicle_id[t]).collect();
                (set.split[i], set.row_grid[rows].to_vec(), vehicles, xy)
            })
            .collect()
    };
    let (whole, learning) = (learning_scenes(&s), learning_scenes(&sl));
    assert_eq!(whole.len(), learning.len());
    for (w, l) in whole.iter().zip(&learning) {
        assert_eq!(
            (w.0, &w.1, &w.2),
            (l.0, &l.1, &l.2),
            "the same scene configurations"
        );
        let off =
            w.3.iter()
                .zip(&l.3)
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max);
        assert!(off < 1e-3, "a scene {off} m off the whole draw's");
    }
    let samples = grtp::samples::Samples::from_tasks(
        &[&generated],
        grtp::scenes::Split::Train,
        grtp::samples::Normalisation::Metric,
    )
    .unwrap();
    assert_eq!(samples.len() as u64, generated.manifest.counts.train);
    // Scaled by real extents: windows span metres, not the generator's [−1, 1].
    let p95 = generated.manifest.summary.speed_mps.p95;
    assert!(p95 > 0.5, "generated speeds look unscaled: p95 {p95}");

    // LDM (real new scenes) and LTM (temporary generator) both cover the two tasks.
    for (name, temporary) in [("ldm", false), ("ltm", true)] {
        // LTM runs anchored on an old generator of normalised output.
        let opts = GanOptions {
            generator: GeneratorConfig {
                output: if temporary {
                    GeneratorOutput::Anchored
                } else {
                    GeneratorOutput::Displacements
                },
                ..GeneratorConfig::default()
            },
            ..small(1)
        };
        let tmp_dir = d.join(format!("tmp-{name}"));
        let temp = temporary.then(|| {
            train_gan(&second, None, None, &tmp_dir, &opts, Device::Cpu, true).unwrap();
            load_generator(&tmp_dir, Device::Cpu).unwrap()
        });
        for (mix, conditions) in [
            (ReplayMix::Paper, ConditionSource::Current),
            (ReplayMix::Balanced, ConditionSource::Bank),
        ] {
            let replay = Replay {
                old: &old.generator,
                old_bank: &old.bank,
                old_covers: &old.card.covers,
                temporary: temp.as_ref().map(|t| &t.generator),
                mix,
                conditions,
            };
            assert_eq!(replay.old_share(), 0.5);
            let dir = d.join(format!("{name}-{mix:?}"));
            let card =
                train_gan(&second, Some(&replay), None, &dir, &opts, Device::Cpu, true).unwrap();
            assert_eq!(card.evolution, name);
            assert_eq!(card.covers.len(), 2);
            let merged = load_generator(&dir, Device::Cpu).unwrap();
            assert_eq!(merged.bank.tasks(), 2);
            let per_task: Vec<usize> = (0..2)
                .map(|t| {
                    (0..merged.bank.len())
                        .filter(|&e| merged.bank.task_of(e) == t)
                        .count()
                })
                .collect();
            assert_eq!(
                per_task[0], per_task[1],
                "bank is task-balanced: {per_task:?}"
            );
        }
    }
    // Balanced replay gives the old generator (k − 1)/k after k tasks.
    let replay = Replay {
        old: &old.generator,
        old_bank: &old.bank,
        old_covers: &[
            old.card.covers[0].clone(),
            TaskRef::of(&first),
            TaskRef::of(&second),
        ],
        temporary: None,
        mix: ReplayMix::Balanced,
        conditions: ConditionSource::Current,
    };
    assert_eq!(replay.old_share(), 0.75);
}

/// Squared distance between the weights of two safetensors files of one layout.
fn weight_distance(a: &Path, b: &Path) -> f64 {
    let (a, b) = (weights(a), weights(b));
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(&b)
        .flat_map(|((na, wa), (nb, wb))| {
            assert_eq!(na, nb);
            wa.iter().zip(wb).map(|(x, y)| f64::from(x - y).powi(2))
        })
        .sum()
}

#[test]
fn a_merge_that_continues_the_old_gan_starts_from_its_generator_and_discriminator() {
    let _torch = exclusive_torch();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (_, second, g1) = first_generator(d);
    let old = load_generator(&g1, Device::Cpu).unwrap();
    // Another seed than the old run's, so that fresh networks start elsewhere.
    let stage = |merge_start| CheckedGan {
        gan: GanOptions {
            seed: 7,
            ..small(1)
        },
        mix: ReplayMix::Paper,
        conditions: ConditionSource::Current,
        merge_start,
        merge_epochs: 1,
    };
    let merge = |old| Merge {
        old,
        evolution: Evolution::Ldm,
        temporary: None,
    };
    let moved = |start: MergeStart| {
        let out = d.join(format!("{start:?}"));
        evolve(
            &second,
            Some(merge(&old)),
            &out,
            &stage(start),
            Device::Cpu,
            true,
        )
        .unwrap();
        let between = |file: &str| weight_distance(&out.join(file), &g1.join(file));
        // The published generators, and the discriminators of the last checkpoints.
        (
            between("generator.safetensors"),
            between("checkpoint/discriminator.safetensors"),
        )
    };
    let (g_old, d_old) = moved(MergeStart::Old);
    let (g_scratch, d_scratch) = moved(MergeStart::Scratch);
    // A few Adam steps move the continued networks far less than a fresh start is away.
    assert!(
        g_old < 0.05 * g_scratch,
        "generator: {g_old} vs {g_scratch}"
    );
    assert!(
        d_old < 0.05 * d_scratch,
        "discriminator: {d_old} vs {d_scratch}"
    );

    // Without the old discriminator the merge is refused, saying what to do.
    std::fs::remove_file(g1.join("discriminator.safetensors")).unwrap();
    let old = load_generator(&g1, Device::Cpu).unwrap();
    let out = d.join("refused");
    let err = evolve(
        &second,
        Some(merge(&old)),
        &out,
        &stage(MergeStart::Old),
        Device::Cpu,
        true,
    )
    .unwrap_err();
    let msg = format!("{err:#}");
    assert!(
        msg.contains("discriminator.safetensors") && msg.contains("--merge-start scratch"),
        "{msg}"
    );
}

#[test]
fn bad_gan_settings_are_refused_with_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let t = task(d, "us-dense", "dense");
    let task_dir = d.join("task");
    let (mut m, s) = (t.manifest, t.scenes);
    store::write_task(&task_dir, &mut m, &s, false).unwrap();
    let task_arg = task_dir.display().to_string();
    let out = d.join("gen").display().to_string();
    let train = |extra: &[&'static str]| {
        let mut args = vec!["gan", "train", "--task", &task_arg, "--out", &out];
        args.extend_from_slice(extra);
        args
    };
    for (args, message) in [
        (train(&["--evolution", "ltm"]), "need --merge-with"),
        (
            train(&[
                "--lr",
                "inf",
                "--max-scenes",
                "64",
                "--batch-size",
                "32",
                "--epochs",
                "2",
            ]),
            "learning_rate (--learning-rate) must be a finite number > 0",
        ),
        // Deleted experiments are unknown flags now.
        (train(&["--feature-matching=-1"]), "--feature-matching"),
        (
            train(&["--residual-discriminator"]),
            "--residual-discriminator",
        ),
        (
            train(&["--merge-epochs", "0"]),
            "merge_epochs (--merge-epochs) must be at least 1, not 0",
        ),
        (
            train(&["--ema-decay", "1"]),
            "ema_decay (--ema-decay) must be in [0, 1)",
        ),
        (
            train(&[
                "--generator-output",
                "positions",
                "--kinematics",
                "velocity",
            ]),
            "needs generator_output (--generator-output) anchored",
        ),
        (
            train(&[
                "--generator-output",
                "positions",
                "--kinematics",
                "none",
                "--generator-start",
                "kinematics",
            ]),
            "generator_start (--generator-start) kinematics needs generator_output",
        ),
        (
            train(&["--lr-decay-start", "1.5"]),
            "lr_decay_start (--lr-decay-start)",
        ),
        (
            train(&["--select-every", "2", "--select-scenes", "10"]),
            "select_scenes (--select-scenes)",
        ),
        (
            train(&["--select-every", "2", "--select-patience", "0"]),
            "select_patience (--select-patience) must be at least 1",
        ),
        (
            train(&["--select-every", "0", "--select-ckld-within", "0.15"]),
            "turn selection on with select_every (--select-every)",
        ),
        (
            train(&["--select-every", "2", "--select-ckld-within=-1"]),
            "select_ckld_within (--select-ckld-within)",
        ),
        (
            vec![
                "gan",
                "sample",
                "--gen",
                "/nonexistent/gen",
                "--n",
                "5",
                "--out",
                &out,
            ],
            "no generator card",
        ),
        (
            vec!["gan", "train", "--task", "/nonexistent/task", "--out", &out],
            "/nonexistent/task",
        ),
    ] {
        let o = grtp(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(message), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}

/// Each scene's target's velocity and acceleration conditions, from conditions and row
/// offsets.
fn target_motion((conditions, offsets): &(tch::Tensor, Vec<i64>)) -> Vec<[f32; 3]> {
    let w = CONDITION_WIDTH as usize;
    let c = Vec::<f32>::try_from(conditions.flatten(0, -1)).unwrap();
    offsets[..offsets.len() - 1]
        .iter()
        .map(|&r| [2, 3, 4].map(|k| c[w * r as usize + k]))
        .collect()
}

/// The largest (lateral, longitudinal) distance, in grid units, of a neighbour's
/// current point from the centre of its grid cell, over the training scenes of `t`.
fn largest_anchor_offsets(t: &Task) -> [f64; 2] {
    let p = &t.manifest.scene_params;
    let s = GanScenes::from_task(t, grtp::scenes::Split::Train).unwrap();
    let current = s.windows.select(1, p.history as i64 - 1);
    let w = Vec::<f32>::try_from(current.flatten(0, -1)).unwrap();
    let c = Vec::<f32>::try_from(s.conditions.flatten(0, -1)).unwrap();
    let extent = Vec::<f32>::try_from(s.scale.flatten(0, -1)).unwrap();
    let unit = [p.lane_width_m, p.reach_m()];
    let mut largest = [0f64; 2];
    let mut neighbours = 0;
    for k in 0..s.len() {
        let (target, end) = (s.offsets[k] as usize, s.offsets[k + 1] as usize);
        for r in target + 1..end {
            for a in 0..2 {
                let metres = (w[2 * r + a] - w[2 * target + a]) * extent[2 * k + a];
                let cell = c[CONDITION_WIDTH as usize * r + a];
                let off = (metres as f64 / unit[a] - cell as f64).abs();
                largest[a] = largest[a].max(off);
            }
            neighbours += 1;
        }
    }
    assert!(
        neighbours > 50,
        "{}: only {neighbours} neighbours",
        t.manifest.name
    );
    largest
}

/// The anchored generator places every vehicle's current point within
/// `ANCHOR_RESIDUAL` of its grid cell's centre: real scenes of both road kinds (lanes
/// known, lane changes) sit there too, and so do sampled anchored scenes in metres.
/// With velocity and acceleration conditions, every sampled target's mean velocity and
/// acceleration over its history (in metres, as written) are one bank entry's.
#[test]
fn real_and_anchored_scenes_sit_on_their_grid_anchors() {
    use grtp::generative::generator::ANCHOR_RESIDUAL;
    let _torch = exclusive_torch();
    let dir = tempfile::tempdir().unwrap();
    for preset in ["us-dense", "autobahn"] {
        let t = task(dir.path(), preset, preset);
        let p = &t.manifest.scene_params;
        let largest = largest_anchor_offsets(&t);
        for a in 0..2 {
            assert!(
                largest[a] <= ANCHOR_RESIDUAL[a],
                "{preset}, axis {a}: a neighbour {} grid units off its cell",
                largest[a]
            );
        }
        // Half a cell: the rounding to cells.
        assert!(largest[1] <= 0.5 * p.cell_m / p.reach_m() + 1e-4);
        if preset == "us-dense" {
            let opts = GanOptions {
                generator: GeneratorConfig {
                    output: GeneratorOutput::Anchored,
                    velocity_condition: true,
                    acceleration_condition: true,
                    ..GeneratorConfig::default()
                },
                ..small(1)
            };
            let g = dir.path().join("anchored");
            train_gan(&t, None, None, &g, &opts, Device::Cpu, true).unwrap();
            let gen = load_generator(&g, Device::Cpu).unwrap();
            let (manifest, scenes) = sample_task(
                &gen,
                SampleConditions::Bank,
                200,
                DrawnSplits::All,
                "gen",
                1,
                Device::Cpu,
            )
            .unwrap();
            let sampled = Task { manifest, scenes };
            let offsets = largest_anchor_offsets(&sampled);
            for a in 0..2 {
                // The stored grid cell is the rounded condition, exactly the anchor.
                assert!(
                    offsets[a] <= ANCHOR_RESIDUAL[a] + 1e-3,
                    "sampled, axis {a}: {} grid units off the cell",
                    offsets[a]
                );
            }
            let bank = target_motion(
                &gen.bank
                    .conditions_of(&(0..gen.bank.len()).collect::<Vec<_>>()),
            );
            let largest = bank.iter().map(|b| b[2].abs()).fold(0f32, f32::max);
            assert!(largest > 1e-4, "bank accelerations all ≤ {largest}");
            let s = GanScenes::from_task(&sampled, Split::Train).unwrap();
            let drawn = target_motion(&(s.conditions, s.offsets));
            for v in &drawn {
                // Velocities to 1e-4, accelerations to 0.1 % of the bank's largest.
                let nearest = bank
                    .iter()
                    .map(|b| {
                        let speed = (b[0] - v[0]).abs().max((b[1] - v[1]).abs()) / 1e-4;
                        speed.max((b[2] - v[2]).abs() / (1e-3 * largest))
                    })
                    .fold(f32::INFINITY, f32::min);
                assert!(
                    nearest < 1.0,
                    "target motion {v:?} is off the bank's ({nearest} tolerances)"
                );
            }
            assert!(drawn.len() > 100, "{} sampled training scenes", drawn.len());
        }
    }
}
