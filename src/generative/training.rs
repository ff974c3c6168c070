//! GAN training: one task (real scenes against generated ones) or an evolution step
//! (LDM: old-generator samples + real new scenes; LTM: old-generator samples +
//! temporary-generator samples). Non-saturating BCE loss, Adam, the reference's critic
//! schedule, a checkpoint after every epoch with exact resume, and a divergence guard.

use super::bank::ConditionBank;
use super::iteration::{Diverged, GanTrainer};
use super::options::GanOptions;
use super::replay::{real_side, Replay};
use super::scenes::{GanBatchLayout, GanScenes};
use super::selection;
use super::selection_options::SelectionOptions;
use super::store::{self as genstore, GanEpoch, GeneratorCard, LoadedGenerator, RunState};
use crate::scenes::Split;
use crate::store::Task;
use crate::store::TaskRef;
use anyhow::{bail, ensure, Result};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::path::Path;
use tch::Device;

/// Trains a generator on the training split of `task` (alone, or merged with `replay`)
/// into `out`, resuming an unfinished run of the same settings there. A fresh run
/// starts from the old GAN of the generator `start` (its generator and the
/// discriminator of its published epoch) when given, else from a new initialisation.
/// The generator covers `replay`'s tasks, then `task`.
pub fn train_gan(
    task: &Task,
    replay: Option<&Replay>,
    start: Option<&LoadedGenerator>,
    out: &Path,
    opts: &GanOptions,
    device: Device,
    quiet: bool,
) -> Result<GeneratorCard> {
    opts.check()?;
    let p = &task.manifest.scene_params;
    ensure!(
        opts.generator.window == p.window() as i64
            && opts.generator.history == p.history as i64
            && opts.discriminator.history == p.history as i64,
        "task {} has windows of {} history + {} future points; the generator has {} + {}, \
         the discriminator {} history points",
        task.manifest.name,
        p.history,
        p.future,
        opts.generator.history,
        opts.generator.window - opts.generator.history,
        opts.discriminator.history
    );
    if let Some(r) = replay {
        r.old_bank.check_columns(
            opts.generator.condition_width(),
            "the old generator's condition bank",
        )?;
    }
    ensure!(
        replay.is_none() || opts.selection.is_none(),
        "checkpoint selection scores a generator on the real validation scenes of one \
         task; a merge covers earlier tasks whose scenes are gone, so it cannot be selected"
    );
    let real_val = opts
        .selection
        .map(|_| selection::validation_samples(task))
        .transpose()?;
    let scenes = GanScenes::from_task(task, Split::Train)?;
    let covers: Vec<TaskRef> = replay
        .map_or(&[][..], |r| r.old_covers)
        .iter()
        .cloned()
        .chain([TaskRef::of(task)])
        .collect();
    let evolution = match replay {
        None => "single",
        Some(r) if r.temporary.is_some() => "ltm",
        Some(_) => "ldm",
    };
    let mut t = GanTrainer::new(opts, device);
    let bank = match replay {
        None => ConditionBank::of_task(&scenes, 0, opts.bank_scenes, opts.seed),
        Some(r) => r.old_bank.merged_with(
            &ConditionBank::of_task(
                &scenes,
                r.old_covers.len() as u32,
                opts.bank_scenes,
                opts.seed,
            ),
            opts.bank_scenes,
            opts.seed,
        ),
    };
    let mut log: Vec<GanEpoch> = Vec::new();
    let mut real_reference = None;
    crate::atomic::clean(out)?;
    genstore::check_out(
        out,
        &[SELECTION_DIR, SELECTION_MDN_DIR, genstore::TEMPORARY_DIR],
    )?;
    if let Some(state) = genstore::resume_state(out, opts, &covers, evolution)? {
        genstore::load_last(
            out,
            &mut t.g_vs,
            &mut t.d_vs,
            &mut t.g_adam,
            &mut t.d_adam,
            t.average.as_mut().map(|a| &mut a.vs),
        )?;
        log = state.log;
        real_reference = state.validation_real_rmse_m;
        if !quiet {
            eprintln!("resuming {} after epoch {}", out.display(), log.len());
        }
    } else if let Some(old) = start {
        let discriminator = old.discriminator(device)?;
        t.start_from(&old.vs, &discriminator).map_err(|e| {
            anyhow::anyhow!("the old GAN's weights do not fit the new networks: {e}")
        })?;
    }
    if let (Some(sel), Some(val), None) = (&opts.selection, &real_val, real_reference) {
        let dir = out.join(SELECTION_DIR);
        let rmse = selection::real_reference(task, val, sel, opts.seed, &dir, device)?;
        if !quiet {
            eprintln!("checkpoint selection: the scoring predictor reaches {rmse:.3} m trained on real scenes");
        }
        real_reference = Some(rmse);
    }
    let real_mdn = match &opts.selection {
        Some(sel) if sel.ckld_within.is_some() => {
            if !quiet {
                eprintln!(
                    "checkpoint selection: fitting (or loading) the real scenes' MDN for CKLD"
                );
            }
            Some(selection::selection_mdn(
                task,
                sel,
                &out.join(SELECTION_MDN_DIR),
                device,
            )?)
        }
        _ => None,
    };
    let reference = match (real_val, real_reference) {
        (Some(val), Some(rmse_m)) => Some(selection::RealReference {
            val,
            rmse_m,
            mdn: real_mdn,
        }),
        _ => None,
    };
    let n = scenes.len();
    let used = if opts.max_scenes > 0 {
        opts.max_scenes.min(n)
    } else {
        n
    };
    let batches = used.div_ceil(opts.batch_size);
    while log.len() < opts.epochs {
        let epoch = log.len() + 1;
        let started = std::time::Instant::now();
        let bar = crate::progress::bar(
            batches as u64,
            "GAN epoch {prefix} [{bar:30}] {pos}/{len} {msg} ({eta})",
            quiet,
        );
        bar.set_prefix(format!("{epoch}/{}", opts.epochs));
        // Batch order, noise and replay choices depend only on (seed, epoch).
        let epoch_seed = opts.seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        let mut rng = ChaCha8Rng::seed_from_u64(epoch_seed);
        let lr = opts.learning_rate_at(epoch);
        t.set_learning_rate(lr);
        tch::manual_seed(epoch_seed as i64);
        let mut order: Vec<i64> = (0..n as i64).collect();
        order.shuffle(&mut rng);
        order.truncate(used);
        let (mut d_sum, mut g_sum, mut pr_sum, mut pf_sum) = (0.0, 0.0, 0.0, 0.0);
        let (mut d_count, mut g_count, mut seen) = (0usize, 0usize, 0usize);
        let steps_before: usize = log.iter().map(|e| e.generator_steps).sum();
        let mut spread = f64::NAN;
        for (i, ids) in order.chunks(opts.batch_size).enumerate() {
            if ids.len() < 2 {
                continue; // a merge needs an old and a new side
            }
            let real = real_side(&scenes, ids, replay, &mut rng, device);
            let layout = GanBatchLayout::new(&real.offsets, device);
            // One draw serves the discriminator step and, on generator iterations, the
            // generator step that follows it (scored by the updated discriminator).
            let g_step = i % opts.critic_steps == 0;
            let step = t
                .iterate(&real.windows, &real.conditions, &layout, g_step, steps_before + g_count)
                .map_err(|diverged| {
                    bar.finish_and_clear();
                    crate::error::failure(match diverged {
                        Diverged::Discriminator(v) => format!(
                            "GAN training diverged (discriminator loss {v} in epoch {epoch}); the last good \
                             generator is kept in {} (try a lower --learning-rate)",
                            out.display()
                        ),
                        Diverged::Generator(v) => format!(
                            "GAN training diverged (generator loss {v} in epoch {epoch}); the last good \
                             generator is kept in {}",
                            out.display()
                        ),
                    })
                })?;
            d_sum += step.d_loss;
            d_count += 1;
            pr_sum += step.p_real;
            pf_sum += step.p_fake;
            seen += 2 * (real.offsets.len() - 1);
            if let Some((g_value, fake_spread)) = step.generator {
                g_sum += g_value;
                g_count += 1;
                spread = fake_spread;
            }
            bar.set_message(format!(
                "D {:.3} G {:.3}",
                d_sum / d_count as f64,
                g_sum / g_count.max(1) as f64
            ));
            bar.inc(1);
        }
        bar.finish_and_clear();
        let seconds = started.elapsed().as_secs_f64();
        let mut e = GanEpoch {
            epoch,
            d_loss: d_sum / d_count as f64,
            g_loss: g_sum / g_count.max(1) as f64,
            p_real: pr_sum / d_count as f64,
            p_fake: pf_sum / d_count as f64,
            fake_spread: spread,
            generator_steps: g_count,
            seconds,
            scenes_per_s: seen as f64 / seconds,
            validation_rmse_m: None,
            validation_ckld: None,
            validation_seconds: 0.0,
            selected: false,
        };
        if e.p_fake < 1e-3 && e.p_real > 0.999 {
            return Err(crate::error::failure(format!(
                "GAN training collapsed in epoch {epoch}: the discriminator rejects every generated \
                 scene (p_fake {:.1e}); the last good generator is kept in {} (try a lower --learning-rate or \
                 more --critic-steps)",
                e.p_fake,
                out.display()
            )));
        }
        if e.fake_spread < 1e-3 {
            bail!(
                "GAN training collapsed in epoch {epoch}: generated windows have no spread ({:.1e}); \
                 the last good generator is kept in {}",
                e.fake_spread,
                out.display()
            );
        }
        if let (Some(sel), Some(real)) = (&opts.selection, &reference) {
            if sel.scores(epoch, opts.epochs) {
                let scoring = std::time::Instant::now();
                let published = t.published();
                let dir = out.join(SELECTION_DIR);
                let score = selection::score_epoch(
                    published,
                    &bank,
                    task,
                    real,
                    sel,
                    sel.ckld_to_beat(
                        log.iter().map(|l| (l.validation_rmse_m, l.validation_ckld)),
                        real.rmse_m,
                    ),
                    opts.seed,
                    &dir,
                    &out.join(SELECTION_MDN_DIR),
                    device,
                )?;
                e.validation_rmse_m = score.rmse_m;
                e.validation_ckld = score.ckld;
                e.validation_seconds = scoring.elapsed().as_secs_f64();
            }
        }
        let rule = opts
            .selection
            .as_ref()
            .map(|sel| (sel, real_reference.unwrap_or(f64::NAN)));
        e.selected = selects(&log, &e, rule);
        if !quiet {
            let scored = match (e.validation_rmse_m, e.validation_ckld) {
                (Some(r), ckld) => format!(
                    ", validation TSTR {r:.3} m (real {:.3} m){}{}",
                    real_reference.unwrap_or(f64::NAN),
                    ckld.map_or(String::new(), |c| format!(", CKLD {c:.1}")),
                    if e.selected { ", selected" } else { "" }
                ),
                (None, Some(c)) => format!(
                    ", validation CKLD {c:.1}, not below the best epoch's (TSTR not needed)"
                ),
                (None, None) => String::new(),
            };
            eprintln!(
                "epoch {epoch}: D {:.3} G {:.3} p(real) {:.2} p(fake) {:.2}, {:.0} scenes/s{scored}",
                e.d_loss, e.g_loss, e.p_real, e.p_fake, e.scenes_per_s
            );
        }
        let publish = e.selected;
        log.push(e);
        let state = RunState {
            options: *opts,
            covers: covers.clone(),
            evolution: evolution.to_string(),
            scene_params: task.manifest.scene_params.clone(),
            log: log.clone(),
            validation_real_rmse_m: real_reference,
        };
        let networks = genstore::Networks {
            generator: &t.g_vs,
            average: t.average.as_ref().map(|a| &a.vs),
            discriminator: &t.d_vs,
            generator_adam: &t.g_adam,
            discriminator_adam: &t.d_adam,
            publish,
        };
        genstore::save(out, &networks, &bank, &state)?;
    }
    genstore::read_card(out)
}

/// Scratch directory of the scoring predictor inside a generator directory.
const SELECTION_DIR: &str = "selection-predictor";

/// MDN fits of CKLD selection inside a generator directory (the real one is reused
/// when a run resumes).
const SELECTION_MDN_DIR: &str = "selection-mdn";

/// Whether epoch `e` (after `log`) becomes the published generator: always without
/// selection; with it (its options and the real reference's RMSE), when it ranks
/// before every earlier scored epoch, or while no epoch has been scored yet.
fn selects(log: &[GanEpoch], e: &GanEpoch, selection: Option<(&SelectionOptions, f64)>) -> bool {
    let Some((sel, real)) = selection else {
        return true;
    };
    let rank = |l: &GanEpoch| {
        l.validation_rmse_m
            .map(|r| sel.rank(r, l.validation_ckld, real))
    };
    let mut earlier = log.iter().filter_map(rank).peekable();
    match rank(e) {
        _ if earlier.peek().is_none() => true,
        Some(r) => earlier.all(|b| r.before(&b)),
        None => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::strategy::Strategy;

    fn epoch(validation_rmse_m: Option<f64>) -> GanEpoch {
        scored(validation_rmse_m, None)
    }

    fn scored(validation_rmse_m: Option<f64>, validation_ckld: Option<f64>) -> GanEpoch {
        GanEpoch {
            epoch: 1,
            d_loss: 0.5,
            g_loss: 1.0,
            p_real: 0.5,
            p_fake: 0.5,
            fake_spread: 1.0,
            generator_steps: 1,
            seconds: 1.0,
            scenes_per_s: 1.0,
            validation_rmse_m,
            validation_ckld,
            validation_seconds: 0.0,
            selected: false,
        }
    }

    #[test]
    fn selection_publishes_unscored_epochs_until_the_first_score_then_only_the_best() {
        let log = |scores: &[Option<f64>]| scores.iter().map(|&r| epoch(r)).collect::<Vec<_>>();
        let tstr = SelectionOptions::default();
        let on = Some((&tstr, 7.0));
        // Without selection every epoch is published.
        assert!(selects(&log(&[Some(1.0)]), &epoch(Some(2.0)), None));
        assert!(selects(&log(&[]), &epoch(None), None));
        // With it: unscored epochs until the first score, then only improvements.
        assert!(selects(&log(&[None, None]), &epoch(None), on));
        assert!(selects(&log(&[None]), &epoch(Some(9.0)), on));
        assert!(!selects(&log(&[Some(3.0), None]), &epoch(None), on));
        assert!(!selects(
            &log(&[Some(3.0), Some(2.0)]),
            &epoch(Some(2.5)),
            on
        ));
        assert!(!selects(&log(&[Some(2.0)]), &epoch(Some(2.0)), on));
        assert!(selects(
            &log(&[Some(3.0), Some(2.0)]),
            &epoch(Some(1.5)),
            on
        ));
        // A failed (NaN) score ranks last.
        assert!(selects(&log(&[Some(f64::NAN)]), &epoch(Some(9.0)), on));
        assert!(!selects(&log(&[Some(9.0)]), &epoch(Some(f64::NAN)), on));
    }

    /// Replays `scores` (TSTR, CKLD) as a run's scored epochs, computing them all or
    /// lazily, and returns which epochs were published and how many TSTRs were computed.
    fn replay(sel: &SelectionOptions, scores: &[(f64, f64)], lazy: bool) -> (Vec<bool>, usize) {
        let real = 5.0;
        let (mut log, mut tstrs) = (Vec::<GanEpoch>::new(), 0);
        for &(r, c) in scores {
            let (rmse, ckld) = if lazy {
                let earlier = log.iter().map(|l| (l.validation_rmse_m, l.validation_ckld));
                let to_beat = sel.ckld_to_beat(earlier, real);
                sel.score_lazily(to_beat, real, || Ok(r), || Ok(c)).unwrap()
            } else {
                (Some(r), sel.ckld_within.map(|_| c))
            };
            tstrs += usize::from(rmse.is_some());
            let mut e = scored(rmse, ckld);
            e.selected = selects(&log, &e, Some((sel, real)));
            log.push(e);
        }
        (log.iter().map(|e| e.selected).collect(), tstrs)
    }

    proptest::proptest! {
        #![proptest_config(proptest::test_runner::Config {
            cases: 2000,
            failure_persistence: None,
            ..Default::default()
        })]
        /// Scoring only what can change the selection publishes the same epochs as
        /// computing every score, ties and failed (NaN) fits included.
        #[test]
        fn lazy_scoring_publishes_what_full_scoring_publishes(
            scores in proptest::collection::vec(
                (0u8..8, 0u8..9).prop_map(|(r, c)| {
                    (4.5 + 0.25 * r as f64, if c == 8 { f64::NAN } else { 10.0 + 5.0 * c as f64 })
                }),
                1..10,
            ),
            bar in proptest::prop_oneof![
                proptest::strategy::Just(None),
                proptest::strategy::Just(Some(0.0)),
                proptest::strategy::Just(Some(0.15)),
                proptest::strategy::Just(Some(1.0)),
            ],
        ) {
            let sel = SelectionOptions { ckld_within: bar, ..SelectionOptions::default() };
            let (full, all) = replay(&sel, &scores, false);
            let (lazy, computed) = replay(&sel, &scores, true);
            proptest::prop_assert_eq!(full, lazy);
            proptest::prop_assert!(computed <= all);
        }
    }

    #[test]
    fn lazy_scoring_skips_the_tstr_of_an_epoch_its_ckld_rules_out() {
        let sel = SelectionOptions {
            ckld_within: Some(0.15),
            ..SelectionOptions::default()
        };
        let no_tstr = || -> Result<f64> { bail!("TSTR computed") };
        // Real reference 5 m (bar 5.75 m); an earlier epoch within it at CKLD 20.
        let to_beat = sel.ckld_to_beat([(Some(5.5), Some(20.0)), (Some(7.0), Some(5.0))], 5.0);
        assert_eq!(to_beat, Some(20.0));
        let (r, c) = sel
            .score_lazily(to_beat, 5.0, no_tstr, || Ok(25.0))
            .unwrap();
        assert_eq!((r, c), (None, Some(25.0)));
        // A lower CKLD needs the TSTR (the epoch may miss the bar).
        let (r, c) = sel
            .score_lazily(to_beat, 5.0, || Ok(6.0), || Ok(15.0))
            .unwrap();
        assert_eq!((r, c), (Some(6.0), Some(15.0)));
        // Without an epoch within the bar, a TSTR past it needs no CKLD.
        let no_ckld = || -> Result<f64> { bail!("CKLD computed") };
        let (r, c) = sel.score_lazily(None, 5.0, || Ok(6.0), no_ckld).unwrap();
        assert_eq!((r, c), (Some(6.0), None));
        // Without CKLD selection nothing but the TSTR is computed.
        let tstr = SelectionOptions::default();
        assert_eq!(tstr.ckld_to_beat([(Some(5.0), Some(1.0))], 5.0), None);
        assert_eq!(
            tstr.score_lazily(None, 5.0, || Ok(4.0), no_ckld).unwrap(),
            (Some(4.0), None)
        );
    }

    #[test]
    fn ckld_selection_keeps_the_most_realistic_epoch_within_the_tstr_bar() {
        let ckld = SelectionOptions {
            ckld_within: Some(0.15),
            ..SelectionOptions::default()
        };
        // Real reference 6 m: the bar is 6.9 m.
        let on = Some((&ckld, 6.0));
        let log = |scores: &[(f64, f64)]| {
            scores
                .iter()
                .map(|&(r, c)| scored(Some(r), Some(c)))
                .collect::<Vec<_>>()
        };
        // Within the bar, lower CKLD wins even with a worse TSTR.
        assert!(selects(
            &log(&[(6.2, 50.0)]),
            &scored(Some(6.8), Some(20.0)),
            on
        ));
        assert!(!selects(
            &log(&[(6.8, 20.0)]),
            &scored(Some(6.0), Some(30.0)),
            on
        ));
        // Past the bar, CKLD does not count: any epoch within it ranks first ...
        assert!(!selects(
            &log(&[(6.8, 90.0)]),
            &scored(Some(7.0), Some(5.0)),
            on
        ));
        assert!(selects(
            &log(&[(7.5, 5.0)]),
            &scored(Some(6.9), Some(90.0)),
            on
        ));
        // ... and among those past it, lower TSTR wins.
        assert!(selects(
            &log(&[(8.0, 5.0)]),
            &scored(Some(7.5), Some(90.0)),
            on
        ));
        assert!(!selects(
            &log(&[(7.5, 90.0)]),
            &scored(Some(8.0), Some(5.0)),
            on
        ));
        // Without a CKLD bar the same log selects by TSTR.
        let tstr = SelectionOptions::default();
        assert!(!selects(
            &log(&[(6.2, 50.0)]),
            &scored(Some(6.8), Some(20.0)),
            Some((&tstr, 6.0))
        ));
    }
}
