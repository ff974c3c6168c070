//! Continual-learning metrics over an error matrix `E[i][j]`: the RMSE (m) on task `j`
//! after stage `i` (every task is evaluated after every stage). Errors, not accuracies:
//! lower is better, and each sign is stated on its field.

use serde::{Deserialize, Serialize};

/// The summary metrics of one strategy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChainMetrics {
    /// Mean RMSE over all tasks after the last stage (m).
    pub final_rmse_m: f64,
    /// Backward transfer: mean over tasks j before the last of `E[T][j]` − `E[j][j]` (m);
    /// positive = the error on old tasks grew (forgetting), negative = it shrank.
    pub bwt_m: Option<f64>,
    /// Forgetting: mean over tasks j before the last of `E[T][j]` − min over stages
    /// j..T−1 of `E[i][j]` (m); positive = worse than its best before the last stage.
    pub forgetting_m: Option<f64>,
    /// Forward transfer: mean over tasks j after the first of `b[j]` − `E[j−1][j]`, with b
    /// the untrained model's error (m); positive = earlier tasks help on j before it is
    /// seen.
    pub fwt_m: Option<f64>,
    /// Intransigence: mean over tasks j of `E[j][j]` − `E_JT[j][j]` (m); positive = the
    /// strategy learns each new task worse than joint training does.
    pub intransigence_m: Option<f64>,
}

fn mean(v: impl Iterator<Item = f64>) -> Option<f64> {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    (n > 0).then(|| s / n as f64)
}

impl ChainMetrics {
    /// Metrics of the square error matrix `e`, with the untrained model's errors
    /// `untrained` and the joint-training matrix `jt` when there is one.
    pub fn of(e: &[Vec<f64>], untrained: &[f64], jt: Option<&[Vec<f64>]>) -> ChainMetrics {
        let t = e.len();
        let last = &e[t - 1];
        let old = 0..t.saturating_sub(1);
        ChainMetrics {
            final_rmse_m: mean(last.iter().copied()).unwrap_or(f64::NAN),
            bwt_m: mean(old.clone().map(|j| last[j] - e[j][j])),
            forgetting_m: mean(old.map(|j| {
                let best = (j..t - 1).map(|i| e[i][j]).fold(f64::INFINITY, f64::min);
                last[j] - best
            })),
            fwt_m: mean((1..t).map(|j| untrained[j] - e[j - 1][j])),
            intransigence_m: jt
                .map(|jt| mean((0..t).map(|j| e[j][j] - jt[j][j])).unwrap_or(f64::NAN)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn signs_and_values() {
        // Task 1 learned to 1.0, forgotten to 3.0 by the end; task 2 learned to 2.0
        // then 1.5; task 3 learned to 1.0.
        let e = vec![
            vec![1.0, 4.0, 5.0],
            vec![2.0, 2.0, 4.0],
            vec![3.0, 1.5, 1.0],
        ];
        let untrained = [6.0, 6.0, 6.0];
        let jt = vec![
            vec![1.0, 0.0, 0.0],
            vec![0.0, 1.0, 0.0],
            vec![0.0, 0.0, 0.5],
        ];
        let m = ChainMetrics::of(&e, &untrained, Some(&jt));
        assert_eq!(m.final_rmse_m, 5.5 / 3.0);
        // BWT: ((3 − 1) + (1.5 − 2)) / 2 = 0.75 (net forgetting).
        assert_eq!(m.bwt_m, Some(0.75));
        // Forgetting: task 1: 3 − min(1, 2) = 2; task 2: 1.5 − 2 = −0.5.
        assert_eq!(m.forgetting_m, Some(0.75));
        // FWT: ((6 − 4) + (6 − 4)) / 2.
        assert_eq!(m.fwt_m, Some(2.0));
        // Intransigence: ((1 − 1) + (2 − 1) + (1 − 0.5)) / 3.
        assert_eq!(m.intransigence_m, Some(0.5));
    }

    #[test]
    fn one_task_has_no_transfer() {
        let m = ChainMetrics::of(&[vec![2.0]], &[5.0], None);
        assert_eq!(m.final_rmse_m, 2.0);
        assert_eq!(
            (m.bwt_m, m.forgetting_m, m.fwt_m, m.intransigence_m),
            (None, None, None, None)
        );
    }
}
