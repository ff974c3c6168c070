//! How good a generator is as a memory: distribution checks of generated against real
//! scenes (speed, acceleration, lateral offset, gap to the leader), whether generated
//! futures depart from constant velocity as the history foretells, nearest-neighbour
//! coverage of real targets by generated ones, and a picture of example scenes.
//! Train-on-generated / test-on-real RMSE and CKLD(real ‖ generated) are assembled by
//! `grtp gan eval` from the predictor and divergence modules.

use crate::samples::{Normalisation, Samples};
use crate::scenes::Split;
use crate::store::Task;
use anyhow::{anyhow, ensure, Result};
use plotters::prelude::*;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;
use tch::{Kind, Tensor};

/// One quantity's distribution, real against generated.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Comparison {
    /// Quantity and unit.
    pub quantity: String,
    /// Real 5/25/50/75/95th percentiles.
    pub real: [f64; 5],
    /// Generated percentiles.
    pub generated: [f64; 5],
    /// 1-Wasserstein distance between the two empirical distributions (same unit),
    /// from 100 quantiles.
    pub wasserstein: f64,
    /// The real distribution's interquartile range, to judge the distance against.
    pub real_iqr: f64,
    /// Percentiles of the real training scenes (those the generator learned), the
    /// yardstick: their test scenes may differ (the split is by vehicle, and later
    /// vehicles meet other traffic).
    pub real_training: [f64; 5],
    /// 1-Wasserstein distance of the real training scenes from the real test scenes.
    pub real_training_wasserstein: f64,
}

/// Per-scene quantities of one split of a task, in metres and seconds.
struct Quantities {
    speed: Vec<f64>,
    acceleration: Vec<f64>,
    lateral: Vec<f64>,
    gap: Vec<f64>,
    /// Sideways range of the target over the window (max − min lateral position).
    sideways: Vec<f64>,
    /// Longitudinal speed over the history's last second minus its first (m/s).
    speed_change: Vec<f64>,
    /// Longitudinal departure at the window's end from the constant-velocity
    /// continuation of the history's last second (m).
    departure: Vec<f64>,
}

fn quantities(task: &Task, split: Split) -> Quantities {
    let p = &task.manifest.scene_params;
    let s = &task.scenes;
    let dt = 1.0 / p.rate_hz;
    let now = p.history - 1;
    let mid = p.cells / 2;
    let mut q = Quantities {
        speed: Vec::new(),
        acceleration: Vec::new(),
        lateral: Vec::new(),
        gap: Vec::new(),
        sideways: Vec::new(),
        speed_change: Vec::new(),
        departure: Vec::new(),
    };
    let second = (p.rate_hz.round() as usize).clamp(1, now);
    let future_s = p.future as f64 * dt;
    for sc in task.split_range(split) {
        let rows = s.rows(sc);
        let at = |r: usize, j: usize| {
            let (x, y) = s.position(sc, r, j, p.history);
            (x as f64, y as f64)
        };
        let t = rows.start;
        let speed = |j: usize| {
            let (a, b) = (at(t, j - 1), at(t, j));
            (b.0 - a.0).hypot(b.1 - a.1) / dt
        };
        q.speed.push(speed(now));
        q.acceleration.push((speed(now) - speed(now - 1)) / dt);
        q.lateral.push(at(t, p.window() - 1).0 - at(t, 0).0);
        let xs = (0..p.window()).map(|j| at(t, j).0);
        let (lo, hi) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
            (lo.min(x), hi.max(x))
        });
        q.sideways.push(hi - lo);
        let lengthways = |a: usize, b: usize| (at(t, b).1 - at(t, a).1) / ((b - a) as f64 * dt);
        let end_speed = lengthways(now - second, now);
        q.speed_change.push(end_speed - lengthways(0, second));
        q.departure
            .push(at(t, p.window() - 1).1 - at(t, now).1 - end_speed * future_s);
        // Nearest vehicle ahead in the own lane row at the current step.
        let gap = (rows.start + 1..rows.end)
            .filter(|&r| {
                let g = s.row_grid[r] as usize;
                g / p.cells == 1 && g % p.cells > mid
            })
            .map(|r| at(r, now).1)
            .filter(|&y| y > 0.0)
            .fold(f64::INFINITY, f64::min);
        if gap.is_finite() {
            q.gap.push(gap);
        }
    }
    q
}

fn percentiles(v: &mut [f64], qs: &[f64]) -> Vec<f64> {
    v.sort_by(f64::total_cmp);
    qs.iter()
        .map(|&f| {
            if v.is_empty() {
                f64::NAN
            } else {
                v[((v.len() - 1) as f64 * f).round() as usize]
            }
        })
        .collect()
}

/// Percentiles (5 … 95) of `generated` and `real_training` against those of `real`,
/// with their 1-Wasserstein distances from `real` (from 100 quantiles each).
fn compare(
    quantity: &str,
    real: &mut [f64],
    generated: &mut [f64],
    real_training: &mut [f64],
) -> Comparison {
    let five = [0.05, 0.25, 0.5, 0.75, 0.95];
    let grid: Vec<f64> = (0..100).map(|i| (i as f64 + 0.5) / 100.0).collect();
    let real_quantiles = percentiles(real, &grid);
    let wasserstein = |other: &mut [f64]| {
        let q = percentiles(other, &grid);
        real_quantiles
            .iter()
            .zip(&q)
            .map(|(x, y)| (x - y).abs())
            .sum::<f64>()
            / 100.0
    };
    let five_of =
        |v: &mut [f64]| -> [f64; 5] { percentiles(v, &five).try_into().expect("five percentiles") };
    let real_five = five_of(real);
    Comparison {
        quantity: quantity.to_string(),
        real: real_five,
        generated: five_of(generated),
        wasserstein: wasserstein(generated),
        real_iqr: real_five[3] - real_five[1],
        real_training: five_of(real_training),
        real_training_wasserstein: wasserstein(real_training),
    }
}

/// How the future's longitudinal departure from constant velocity follows from the
/// history's change of speed, in one set of scenes: the least-squares line of one on
/// the other. Real traffic keeps much of its acceleration, so real scenes have a
/// clear slope; a generator whose futures ignore their histories has none.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct Dependence {
    /// Standard deviation of the departure at the window's end (m).
    pub departure_sd_m: f64,
    /// Standard deviation of the history's change of speed (m/s).
    pub speed_change_sd_m_per_s: f64,
    /// Slope of the departure on the change of speed (m per m/s).
    pub slope_s: f64,
    /// Share of the departure's variance the line explains.
    pub r2: f64,
}

impl Dependence {
    fn of(q: &Quantities) -> Dependence {
        let n = q.departure.len().max(1) as f64;
        let mean = |v: &[f64]| v.iter().sum::<f64>() / n;
        let (mx, my) = (mean(&q.speed_change), mean(&q.departure));
        let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
        for (x, y) in q.speed_change.iter().zip(&q.departure) {
            sxx += (x - mx) * (x - mx);
            syy += (y - my) * (y - my);
            sxy += (x - mx) * (y - my);
        }
        let sd = |ss: f64| (ss / (n - 1.0).max(1.0)).sqrt();
        Dependence {
            departure_sd_m: sd(syy),
            speed_change_sd_m_per_s: sd(sxx),
            slope_s: sxy / sxx,
            r2: sxy * sxy / (sxx * syy),
        }
    }
}

/// Every check of generated against real scenes that needs no model.
#[derive(Debug, Clone, Serialize)]
pub struct SceneChecks {
    /// Distribution checks of the generated training scenes against the real test
    /// scenes, with the real training scenes beside them.
    pub distributions: Vec<Comparison>,
    /// Share of scenes whose target moves sideways by more than half a lane within its
    /// window (the lane-change proxy of generated scenes): real test scenes, then
    /// generated training scenes. Rare manoeuvres are what a generator most easily
    /// drops.
    pub sideways_shares: [f64; 2],
    /// [`Dependence`] in the real test, generated training and real training scenes.
    pub dependence: [Dependence; 3],
}

/// [`SceneChecks`] of the training scenes of `generated` against the test scenes of
/// `real`.
pub fn scene_checks(real: &Task, generated: &Task) -> SceneChecks {
    let mut r = quantities(real, Split::Test);
    let mut g = quantities(generated, Split::Train);
    let mut t = quantities(real, Split::Train);
    let share = |q: &Quantities, task: &Task| {
        let half_lane = 0.5 * task.manifest.scene_params.lane_width_m;
        q.sideways.iter().filter(|&&r| r > half_lane).count() as f64
            / q.sideways.len().max(1) as f64
    };
    let sideways_shares = [share(&r, real), share(&g, generated)];
    let dependence = [Dependence::of(&r), Dependence::of(&g), Dependence::of(&t)];
    let distributions = vec![
        compare(
            "target speed (m/s)",
            &mut r.speed,
            &mut g.speed,
            &mut t.speed,
        ),
        compare(
            "target acceleration (m/s²)",
            &mut r.acceleration,
            &mut g.acceleration,
            &mut t.acceleration,
        ),
        compare(
            "target lateral offset over 8 s (m)",
            &mut r.lateral,
            &mut g.lateral,
            &mut t.lateral,
        ),
        compare("gap to the leader (m)", &mut r.gap, &mut g.gap, &mut t.gap),
    ];
    SceneChecks {
        distributions,
        sideways_shares,
        dependence,
    }
}

/// Nearest-neighbour coverage and density (Naeem et al. 2020) of real points by
/// generated ones.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct Coverage {
    /// Share of real points with a generated point inside their ball (the distance to
    /// their k-th nearest real neighbour): low when the generator drops regions.
    pub coverage: f64,
    /// Mean number of real balls a generated point lies in, over k: about 1 when the
    /// two match, above 1 when generated points crowd where real ones are dense.
    pub density: f64,
}

/// Euclidean distances `[A, B]` between the rows of `a` `[A, D]` and `b` `[B, D]`.
fn distances(a: &Tensor, b: &Tensor) -> Tensor {
    (a.square().sum_dim_intlist(1, true, Kind::Float)
        + b.square().sum_dim_intlist(1, true, Kind::Float).tr()
        - a.matmul(&b.tr()) * 2.0)
        .clamp_min(0.0)
        .sqrt()
}

/// Real points `[N, D]`, each with its ball: the distance to its k-th nearest real
/// neighbour (N > k). Built once, it scores any number of generated sets.
pub struct RealBalls {
    centres: Tensor,
    /// `[1, N]`.
    radius: Tensor,
    k: i64,
}

impl RealBalls {
    /// The balls of `real` `[N, D]` with the k-th nearest neighbour.
    pub fn new(real: &Tensor, k: i64) -> RealBalls {
        // The nearest "neighbour" of a real point is itself, at distance 0.
        let (nearest, _) = distances(real, real).topk(k + 1, 1, false, true);
        RealBalls {
            centres: real.shallow_clone(),
            radius: nearest.select(1, k).unsqueeze(0),
            k,
        }
    }

    /// [`Coverage`] of these real points by `generated` `[M, D]`.
    pub fn coverage(&self, generated: &Tensor) -> Coverage {
        let inside = distances(generated, &self.centres).le_tensor(&self.radius); // [M, N]
        let m = generated.size()[0] as f64;
        Coverage {
            coverage: inside
                .any_dim(0, false)
                .to_kind(Kind::Float)
                .mean(Kind::Float)
                .double_value(&[]),
            density: inside
                .to_kind(Kind::Float)
                .sum(Kind::Float)
                .double_value(&[])
                / (self.k as f64 * m),
        }
    }
}

/// Coverage of the real test scenes of `real` by the training scenes of each task of
/// `by`, normalised per scene (as the reference predictor sees them), with k = 5: of the target
/// histories (the predictor's input) and of the target's whole window. At most
/// `max_scenes` of each side take part (a seeded sample); the real side is prepared
/// once for all of `by`.
pub fn target_coverage(
    real: &Task,
    by: &[&Task],
    max_scenes: usize,
    seed: u64,
) -> Result<Vec<[Coverage; 2]>> {
    let points = |task: &Task, split: Split, salt: u64| -> Result<(Tensor, Tensor)> {
        let s = Samples::from_tasks(&[task], split, Normalisation::Scene)?;
        let mut ids: Vec<i64> = (0..s.len() as i64).collect();
        ids.shuffle(&mut ChaCha8Rng::seed_from_u64(seed ^ salt));
        ids.truncate(max_scenes);
        let ids = Tensor::from_slice(&ids);
        let hist = s.hist.index_select(0, &ids).flatten(1, -1);
        let window = Tensor::cat(
            &[
                hist.shallow_clone(),
                s.fut.index_select(0, &ids).flatten(1, -1),
            ],
            1,
        );
        Ok((hist, window))
    };
    let (real_hist, real_window) = points(real, Split::Test, 1)?;
    ensure!(
        real_hist.size()[0] > 5,
        "coverage needs more than 5 real test scenes"
    );
    let (hist_balls, window_balls) = (
        RealBalls::new(&real_hist, 5),
        RealBalls::new(&real_window, 5),
    );
    by.iter()
        .map(|task| {
            let (hist, window) = points(task, Split::Train, 2)?;
            ensure!(
                hist.size()[0] > 0,
                "coverage needs a training scene of {}",
                task.manifest.name
            );
            Ok([hist_balls.coverage(&hist), window_balls.coverage(&window)])
        })
        .collect()
}

/// Draws `count` real test scenes (top row) above `count` generated scenes (bottom
/// row): every vehicle's whole window, target blue, others grey, history solid and
/// the current point marked.
pub fn draw_examples(real: &Task, generated: &Task, count: usize, out: &Path) -> Result<()> {
    crate::report::register_font();
    let count = count.clamp(1, 6);
    let err = |e: &dyn std::fmt::Display| anyhow!("cannot draw {}: {e}", out.display());
    crate::atomic::write_via(out, |tmp| {
        let root = BitMapBackend::new(tmp, (300 * count as u32, 760)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let rows = root.split_evenly((2, count));
        for (k, panel) in rows.iter().enumerate() {
            // The generated task's name repeats the real one's, so its row says only
            // "generated" (a longer caption runs over the next panel).
            let (task, split, label) = if k < count {
                (real, Split::Test, format!("real {}", real.manifest.name))
            } else {
                (generated, Split::Train, "generated".to_string())
            };
            let range = task.split_range(split);
            if range.is_empty() {
                continue;
            }
            let i = k % count;
            let sc = range.start + i * range.len() / count;
            let p = &task.manifest.scene_params;
            let s = &task.scenes;
            let paths: Vec<Vec<(f64, f64)>> = s
                .rows(sc)
                .map(|r| {
                    (0..p.window())
                        .map(|j| {
                            let (x, y) = s.position(sc, r, j, p.history);
                            (x as f64, y as f64)
                        })
                        .collect()
                })
                .collect();
            let (mut x0, mut x1, mut y0, mut y1) = (-6f64, 6f64, -20f64, 20f64);
            for &(x, y) in paths.iter().flatten() {
                (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
            }
            let mut chart = ChartBuilder::on(panel)
                .caption(
                    format!("{label} #{sc} ({} veh.)", paths.len()),
                    ("sans-serif", 14),
                )
                .margin(6)
                .x_label_area_size(34)
                .y_label_area_size(50)
                .build_cartesian_2d(x0 - 1.0..x1 + 1.0, y0 - 2.0..y1 + 2.0)
                .map_err(|e| err(&e))?;
            chart
                .configure_mesh()
                .x_desc("lateral (m)")
                .y_desc("longitudinal (m)")
                .x_label_formatter(&|v| format!("{v:.0}"))
                .y_label_formatter(&|v| format!("{v:.0}"))
                .label_style(("sans-serif", 11))
                .draw()
                .map_err(|e| err(&e))?;
            for (v, path) in paths.iter().enumerate() {
                let colour = if v == 0 {
                    BLUE
                } else {
                    RGBColor(120, 120, 120)
                };
                chart
                    .draw_series(LineSeries::new(
                        path[..p.history].to_vec(),
                        ShapeStyle::from(&colour).stroke_width(3),
                    ))
                    .map_err(|e| err(&e))?;
                chart
                    .draw_series(LineSeries::new(
                        path[p.history - 1..].to_vec(),
                        ShapeStyle::from(&colour.mix(0.45)).stroke_width(2),
                    ))
                    .map_err(|e| err(&e))?;
                chart
                    .draw_series(std::iter::once(Circle::new(
                        path[p.history - 1],
                        3,
                        colour.filled(),
                    )))
                    .map_err(|e| err(&e))?;
            }
        }
        root.present()
            .map_err(|e| anyhow!("cannot write {}: {e}", tmp.display()))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn dependence_is_the_least_squares_line() {
        let speed_change = vec![0.0, 1.0, 2.0, 3.0];
        let line = Quantities {
            departure: speed_change.iter().map(|x| 2.0 * x + 1.0).collect(),
            speed_change: speed_change.clone(),
            speed: Vec::new(),
            acceleration: Vec::new(),
            lateral: Vec::new(),
            gap: Vec::new(),
            sideways: Vec::new(),
        };
        let d = Dependence::of(&line);
        assert!((d.slope_s - 2.0).abs() < 1e-12 && (d.r2 - 1.0).abs() < 1e-12);
        assert!((d.speed_change_sd_m_per_s - (5.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert!((d.departure_sd_m - 2.0 * (5.0f64 / 3.0).sqrt()).abs() < 1e-12);
        // A departure unrelated to the change of speed: no slope, R² 0.
        let flat = Quantities {
            departure: vec![1.0, -1.0, -1.0, 1.0],
            ..line
        };
        let d = Dependence::of(&flat);
        assert!(d.slope_s.abs() < 1e-12 && d.r2 < 1e-12);
    }

    #[test]
    fn coverage_is_full_for_a_copy_and_small_for_a_collapse() {
        tch::manual_seed(5);
        let real = Tensor::randn([400, 8], (Kind::Float, Device::Cpu));
        // A slightly jittered copy covers nearly everything, at density about 1.
        let copy = &real + Tensor::randn([400, 8], (Kind::Float, Device::Cpu)) * 0.01;
        let balls = RealBalls::new(&real, 5);
        let c = balls.coverage(&copy);
        assert!(c.coverage > 0.95, "{c:?}");
        assert!((c.density - 1.0).abs() < 0.25, "{c:?}");
        // Every generated point at one real point: few balls are reached, and that
        // crowd sits in the same few balls.
        let collapsed = real.narrow(0, 0, 1).repeat([400, 1]);
        let c = balls.coverage(&collapsed);
        assert!(c.coverage < 0.05, "{c:?}");
        // Far from everything: nothing covered.
        let far = Tensor::full([50, 8], 100.0, (Kind::Float, Device::Cpu));
        let c = balls.coverage(&far);
        assert_eq!(c.coverage, 0.0);
        assert_eq!(c.density, 0.0);
    }
}
