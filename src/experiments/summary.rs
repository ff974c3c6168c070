//! The report's headline, computed from the error matrices and the constant-velocity
//! baseline: which strategy ends closest to joint training, how far each GRTP
//! strategy is from it on its worst task, where fine-tuning forgot most, and how much
//! better than constant velocity joint training is. `results.json` carries it as
//! fields and `report.md` opens with its sentences.

use crate::strategies::Strategy;
use serde::{Deserialize, Serialize};

/// One strategy's error matrix: `matrix[i][j]` is the RMSE at 5 s on task `j` after
/// stage `i`.
pub struct MatrixOf<'a> {
    /// Strategy name.
    pub name: &'a str,
    /// Square error matrix (m).
    pub matrix: &'a [Vec<f64>],
}

/// The non-JT strategy of lowest mean RMSE after the last task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Closest {
    /// Strategy name.
    pub strategy: String,
    /// Its mean RMSE at 5 s over the tasks after the last stage (m).
    pub mean_rmse_m: f64,
    /// JT's (m).
    pub jt_mean_rmse_m: f64,
    /// `mean_rmse_m / jt_mean_rmse_m − 1`.
    pub above_jt: f64,
}

/// A strategy's task of largest ratio to JT after the last stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorstTask {
    /// Strategy name.
    pub strategy: String,
    /// The task.
    pub task: String,
    /// The strategy's RMSE at 5 s there (m).
    pub rmse_m: f64,
    /// JT's (m).
    pub jt_rmse_m: f64,
    /// `rmse_m / jt_rmse_m − 1`.
    pub above_jt: f64,
}

/// Where FT's error on an old task exceeded JT's most (any stage after the task's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Forgetting {
    /// The old task.
    pub task: String,
    /// The task whose stage had just been learned (1-based stage `after_stage`).
    pub after: String,
    /// Stage, 1-based.
    pub after_stage: usize,
    /// FT's RMSE at 5 s on `task` then (m).
    pub rmse_m: f64,
    /// FT's RMSE on `task` just after learning it (m).
    pub learned_rmse_m: f64,
    /// JT's RMSE on `task` after the same stage (m).
    pub jt_rmse_m: f64,
    /// `rmse_m / jt_rmse_m − 1`.
    pub above_jt: f64,
}

/// JT against constant velocity on one task after the last stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CvGain {
    /// The task.
    pub task: String,
    /// JT's RMSE at 5 s (m).
    pub jt_rmse_m: f64,
    /// The constant-velocity (Kalman) baseline's RMSE at 5 s (m).
    pub cv_rmse_m: f64,
    /// `1 − jt_rmse_m / cv_rmse_m`: positive = JT is better.
    pub gain: f64,
}

/// The headline of a lifelong run (None or empty where a strategy it needs, JT
/// above all, was not run).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// The non-JT strategy closest to JT on the final mean RMSE.
    pub closest_to_jt: Option<Closest>,
    /// GRTP-D and GRTP-T (and their +R variants) on their worst task.
    pub grtp_worst_task: Vec<WorstTask>,
    /// FT's largest excess over JT on an old task.
    pub ft_forgetting: Option<Forgetting>,
    /// JT against constant velocity on every task.
    pub jt_vs_cv: Vec<CvGain>,
    /// The report's opening sentences, from the fields above.
    pub sentences: Vec<String>,
}

/// The GRTP rows, the paper's first.
const GRTP: [Strategy; 4] = [
    Strategy::GrtpD,
    Strategy::GrtpT,
    Strategy::GrtpDReal,
    Strategy::GrtpTReal,
];

/// The paper's GRTP rows (solvers trained on generated scenes only).
const PAPER_GRTP: [Strategy; 2] = [Strategy::GrtpD, Strategy::GrtpT];

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

fn percent(share: f64) -> String {
    format!("{:+.0} %", 100.0 * share)
}

impl Summary {
    /// The summary of `strategies` over `tasks`, with the constant-velocity RMSE at
    /// 5 s on each task `cv_m`.
    pub fn of(tasks: &[String], strategies: &[MatrixOf], cv_m: &[f64]) -> Summary {
        let Some(jt) = strategies.iter().find(|s| s.name == Strategy::Jt.name()) else {
            return Summary::default();
        };
        let Some(jt_last) = jt.matrix.last() else {
            return Summary::default();
        };
        let final_of = |s: &MatrixOf| s.matrix.last().cloned().unwrap_or_default();
        let closest_to_jt = strategies
            .iter()
            .filter(|s| s.name != Strategy::Jt.name() && !s.matrix.is_empty())
            .map(|s| (s.name, mean(&final_of(s))))
            .filter(|(_, m)| m.is_finite())
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(name, m)| Closest {
                strategy: name.to_string(),
                mean_rmse_m: m,
                jt_mean_rmse_m: mean(jt_last),
                above_jt: m / mean(jt_last) - 1.0,
            });
        let grtp_worst_task = GRTP
            .iter()
            .filter_map(|g| strategies.iter().find(|s| s.name == g.name()))
            .filter_map(|s| {
                let last = final_of(s);
                (0..tasks.len().min(last.len()))
                    .map(|j| (j, last[j] / jt_last[j] - 1.0))
                    .max_by(|a, b| a.1.total_cmp(&b.1))
                    .map(|(j, above)| WorstTask {
                        strategy: s.name.to_string(),
                        task: tasks[j].clone(),
                        rmse_m: last[j],
                        jt_rmse_m: jt_last[j],
                        above_jt: above,
                    })
            })
            .collect();
        let ft_forgetting = strategies
            .iter()
            .find(|s| s.name == Strategy::Ft.name())
            .and_then(|ft| forgetting(tasks, ft.matrix, jt.matrix));
        let jt_vs_cv = tasks
            .iter()
            .zip(jt_last.iter().zip(cv_m))
            .map(|(task, (&jt, &cv))| CvGain {
                task: task.clone(),
                jt_rmse_m: jt,
                cv_rmse_m: cv,
                gain: 1.0 - jt / cv,
            })
            .collect();
        let mut summary = Summary {
            closest_to_jt,
            grtp_worst_task,
            ft_forgetting,
            jt_vs_cv,
            sentences: Vec::new(),
        };
        summary.sentences = summary.sentences();
        summary
    }

    fn sentences(&self) -> Vec<String> {
        let mut out = Vec::new();
        if let Some(c) = &self.closest_to_jt {
            out.push(format!(
                "{} ends closest to joint training: {:.2} m mean RMSE at 5 s after the last \
                 task against JT's {:.2} m ({}).",
                c.strategy,
                c.mean_rmse_m,
                c.jt_mean_rmse_m,
                percent(c.above_jt)
            ));
        }
        let paper: Vec<String> = self
            .grtp_worst_task
            .iter()
            .filter(|w| PAPER_GRTP.iter().any(|g| g.name() == w.strategy))
            .map(|w| {
                format!(
                    "{} is {} from JT on its worst task ({}: {:.2} against {:.2} m)",
                    w.strategy,
                    percent(w.above_jt),
                    w.task,
                    w.rmse_m,
                    w.jt_rmse_m
                )
            })
            .collect();
        if !paper.is_empty() {
            out.push(format!("{}.", paper.join("; ")));
        }
        if let Some(f) = &self.ft_forgetting {
            out.push(format!(
                "FT forgot most on {} after learning {} (stage {}): {:.2} m against {:.2} m \
                 just after learning it and JT's {:.2} m there ({} over JT).",
                f.task,
                f.after,
                f.after_stage,
                f.rmse_m,
                f.learned_rmse_m,
                f.jt_rmse_m,
                percent(f.above_jt)
            ));
        }
        if let Some(worst) = self
            .jt_vs_cv
            .iter()
            .min_by(|a, b| a.gain.total_cmp(&b.gain))
        {
            out.push(format!(
                "JT beats constant velocity by {:.0}–{:.0} % at 5 s across the tasks \
                 (least on {}: {:.2} against {:.2} m).",
                100.0 * worst.gain,
                100.0
                    * self
                        .jt_vs_cv
                        .iter()
                        .map(|g| g.gain)
                        .fold(f64::NEG_INFINITY, f64::max),
                worst.task,
                worst.jt_rmse_m,
                worst.cv_rmse_m
            ));
        }
        out
    }
}

/// FT's (stage, old task) of largest ratio to JT's error there.
fn forgetting(tasks: &[String], ft: &[Vec<f64>], jt: &[Vec<f64>]) -> Option<Forgetting> {
    let n = ft.len().min(jt.len()).min(tasks.len());
    (1..n)
        .flat_map(|i| (0..i).map(move |j| (i, j)))
        .map(|(i, j)| (i, j, ft[i][j] / jt[i][j] - 1.0))
        .filter(|c| c.2.is_finite())
        .max_by(|a, b| a.2.total_cmp(&b.2))
        .map(|(i, j, above)| Forgetting {
            task: tasks[j].clone(),
            after: tasks[i].clone(),
            after_stage: i + 1,
            rmse_m: ft[i][j],
            learned_rmse_m: ft[j][j],
            jt_rmse_m: jt[i][j],
            above_jt: above,
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names() -> Vec<String> {
        ["a", "b", "c"].map(String::from).to_vec()
    }

    #[test]
    fn fields_come_from_the_matrices() {
        let jt = vec![
            vec![2.0, 9.0, 9.0],
            vec![2.0, 3.0, 9.0],
            vec![2.0, 3.0, 4.0],
        ];
        // FT: task a goes 2.0 → 5.0 after b (2.5× JT), back to 3.0 after c.
        let ft = vec![
            vec![2.0, 9.0, 9.0],
            vec![5.0, 3.0, 9.0],
            vec![3.0, 4.5, 4.0],
        ];
        let grtp_t = vec![
            vec![2.5, 9.0, 9.0],
            vec![2.5, 3.5, 9.0],
            vec![2.2, 3.6, 4.4],
        ];
        let s = Summary::of(
            &names(),
            &[
                MatrixOf {
                    name: "JT",
                    matrix: &jt,
                },
                MatrixOf {
                    name: "FT",
                    matrix: &ft,
                },
                MatrixOf {
                    name: "GRTP-T",
                    matrix: &grtp_t,
                },
            ],
            &[2.5, 6.0, 4.0],
        );
        let c = s.closest_to_jt.as_ref().unwrap();
        // GRTP-T's mean (10.2 / 3) is below FT's (11.5 / 3).
        assert_eq!(c.strategy, "GRTP-T");
        assert!((c.mean_rmse_m - 10.2 / 3.0).abs() < 1e-12);
        assert!((c.above_jt - (10.2 / 9.0 - 1.0)).abs() < 1e-12);
        // GRTP-T's worst ratio is task b: 3.6 / 3.0.
        let w = &s.grtp_worst_task[0];
        assert_eq!((w.strategy.as_str(), w.task.as_str()), ("GRTP-T", "b"));
        assert!((w.above_jt - 0.2).abs() < 1e-12);
        let f = s.ft_forgetting.as_ref().unwrap();
        assert_eq!(
            (f.task.as_str(), f.after.as_str(), f.after_stage),
            ("a", "b", 2)
        );
        assert_eq!((f.rmse_m, f.learned_rmse_m, f.jt_rmse_m), (5.0, 2.0, 2.0));
        assert!((f.above_jt - 1.5).abs() < 1e-12);
        let gains: Vec<f64> = s.jt_vs_cv.iter().map(|g| g.gain).collect();
        assert_eq!(gains, vec![1.0 - 2.0 / 2.5, 0.5, 0.0]);
        assert_eq!(s.sentences.len(), 4);
        assert!(
            s.sentences[0].starts_with("GRTP-T ends closest"),
            "{:?}",
            s.sentences
        );
        assert!(s.sentences[1].contains("+20 %"), "{:?}", s.sentences);
        assert!(
            s.sentences[2].contains("on a after learning b"),
            "{:?}",
            s.sentences
        );
        assert!(s.sentences[3].contains("least on c"), "{:?}", s.sentences);
    }

    #[test]
    fn without_jt_there_is_no_summary() {
        let ft = vec![vec![1.0]];
        let s = Summary::of(
            &names()[..1],
            &[MatrixOf {
                name: "FT",
                matrix: &ft,
            }],
            &[2.0],
        );
        assert_eq!(s, Summary::default());
    }
}
