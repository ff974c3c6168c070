//! Baseline predictors evaluated on task stores with the shared [`crate::metrics`].

mod cv;

pub use cv::{kalman_weights, predict, CvParams, CvVariant, PLAIN_WINDOW_S};

use crate::metrics::{ErrorReport, HorizonErrors};
use crate::scenes::{SceneSet, Split};
use crate::store::Task;
use anyhow::{bail, Result};
use std::ops::Range;

/// Scenes per work chunk. Chunks are fixed, and their sums merged in chunk order, so
/// the result does not depend on the number of threads.
const CHUNK: usize = 4096;

/// Most worker threads used by [`evaluate`].
const MAX_THREADS: usize = 2;

/// Evaluates constant-velocity `variant` on the target vehicle of every scene of
/// `split`: extrapolates its history (Kalman: with `params`), and compares with the
/// recorded future. Errors when the split has no scene.
pub fn evaluate(
    task: &Task,
    split: Split,
    variant: CvVariant,
    params: &CvParams,
) -> Result<ErrorReport> {
    let range = task.split_range(split);
    if range.is_empty() {
        bail!("task {} has no {} scenes", task.manifest.name, split.name());
    }
    let sp = &task.manifest.scene_params;
    let filter = cv::Extrapolator::new(variant, 1.0 / sp.rate_hz, params);
    let chunks: Vec<Range<usize>> = range
        .clone()
        .step_by(CHUNK)
        .map(|a| a..(a + CHUNK).min(range.end))
        .collect();
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .clamp(1, MAX_THREADS)
        .min(chunks.len());
    let window = Window {
        scenes: &task.scenes,
        history: sp.history,
        future: sp.future,
        filter: &filter,
    };
    let mut parts: Vec<Option<Result<HorizonErrors>>> = (0..chunks.len()).map(|_| None).collect();
    std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads)
            .map(|t| {
                let (chunks, window) = (&chunks, &window);
                scope.spawn(move || {
                    (t..chunks.len())
                        .step_by(threads)
                        .map(|c| (c, window.errors(chunks[c].clone())))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        for w in workers {
            // A worker only panics on a bug; re-raise it here.
            let done = w.join().unwrap_or_else(|e| std::panic::resume_unwind(e));
            for (c, r) in done {
                parts[c] = Some(r);
            }
        }
    });
    let mut total = HorizonErrors::new(sp.future);
    for part in parts.into_iter().flatten() {
        total.merge(&part?)?;
    }
    Ok(total.report(sp.rate_hz))
}

/// What a worker needs to evaluate scenes.
struct Window<'a> {
    scenes: &'a SceneSet,
    history: usize,
    future: usize,
    filter: &'a cv::Extrapolator,
}

impl Window<'_> {
    /// Errors of the filter on the targets of `scenes`, reusing buffers across scenes.
    fn errors(&self, scenes: Range<usize>) -> Result<HorizonErrors> {
        let mut errors = HorizonErrors::new(self.future);
        let mut hist = Vec::with_capacity(self.history);
        let mut truth = Vec::with_capacity(2 * self.future);
        let mut pred = Vec::with_capacity(2 * self.future);
        for s in scenes {
            let target = self.scenes.rows(s).start;
            let at = |j| self.scenes.position(s, target, j, self.history);
            hist.clear();
            hist.extend((0..self.history).map(at));
            truth.clear();
            for j in self.history..self.history + self.future {
                let (x, y) = at(j);
                truth.extend([x, y]);
            }
            pred.clear();
            self.filter.predict_into(&hist, self.future, &mut pred);
            errors.add(&pred, &truth)?;
        }
        Ok(errors)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ingest::{ingest, Format, ReaderOptions};
    use crate::scenes::SceneParams;
    use crate::store::Counts;

    /// A one-minute us-dense simulation, ingested once for all tests.
    fn simulated_task() -> &'static Task {
        static TASK: std::sync::OnceLock<Task> = std::sync::OnceLock::new();
        TASK.get_or_init(|| {
            let dir = tempfile::tempdir().unwrap();
            let sim = crate::sim::simulate("us-dense", 1.0, 1, dir.path(), false).unwrap();
            let reader = ReaderOptions {
                format: Format::Ngsim,
                location: None,
                csv: None,
            };
            let (manifest, scenes) =
                ingest(&sim.files, &reader, &SceneParams::default(), "t", true).unwrap();
            Task { manifest, scenes }
        })
    }

    #[test]
    fn cv_errors_on_a_simulated_task_are_plausible() {
        let task = simulated_task();
        let r = evaluate(task, Split::Test, CvVariant::Kalman, &CvParams::default()).unwrap();
        eprintln!("{}", r.markdown_table());
        assert_eq!(r.scenes, task.manifest.counts.test);
        assert_eq!(r.horizons_s, vec![1.0, 2.0, 3.0, 4.0, 5.0]);
        assert!(r.rmse_m.windows(2).all(|w| w[1] > w[0]), "{:?}", r.rmse_m);
        assert!(r.rmse_m[0] > 0.05 && r.rmse_m[4] < 30.0, "{:?}", r.rmse_m);
        assert!(r.ade_m > 0.0 && r.ade_m < r.fde_m);
        // Deterministic, and the same as the public single-scene predictor.
        assert_eq!(
            evaluate(task, Split::Test, CvVariant::Kalman, &CvParams::default()).unwrap(),
            r
        );
        let s = task.split_range(Split::Test).start;
        let hist: Vec<(f32, f32)> = (0..16)
            .map(|j| task.scenes.position(s, task.scenes.rows(s).start, j, 16))
            .collect();
        let mut one = HorizonErrors::new(25);
        let pred: Vec<f32> = predict(&hist, 25, 0.2, CvVariant::Kalman, &CvParams::default())
            .into_iter()
            .flat_map(|(x, y)| [x, y])
            .collect();
        let truth: Vec<f32> = (16..41)
            .flat_map(|j| {
                let (x, y) = task.scenes.position(s, task.scenes.rows(s).start, j, 16);
                [x, y]
            })
            .collect();
        one.add(&pred, &truth).unwrap();
        let mut task1 = task.clone();
        task1.manifest.counts = Counts {
            train: s as u64,
            val: 0,
            test: 1,
        };
        task1.scenes.scene_offsets.truncate(s + 2);
        assert_eq!(
            evaluate(&task1, Split::Test, CvVariant::Kalman, &CvParams::default()).unwrap(),
            one.report(5.0)
        );
    }

    #[test]
    fn an_empty_split_is_an_error_naming_task_and_split() {
        let mut task = simulated_task().clone();
        task.manifest.name = "empty-val".into();
        task.manifest.counts.train += task.manifest.counts.val;
        task.manifest.counts.val = 0;
        let e = evaluate(&task, Split::Val, CvVariant::Plain, &CvParams::default()).unwrap_err();
        assert_eq!(e.to_string(), "task empty-val has no val scenes");
    }
}
