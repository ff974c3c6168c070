//! The CKLD condition vector of a scene: the target's normalised history plus the
//! leading eigenvectors of a time-weighted Laplacian of its nearest vehicles.

use crate::samples::Samples;
use anyhow::{ensure, Result};
use nalgebra::{DMatrix, DVector, SymmetricEigen};
use serde::{Deserialize, Serialize};
use tch::Tensor;

/// How condition vectors are built (paper § "Dimension normalization").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ConditionParams {
    /// Vehicles in the Laplacian, target included (n_v).
    pub vehicles: usize,
    /// Eigenvectors kept, those of the largest eigenvalues (k).
    pub eigenvectors: usize,
    /// Time decay λ of the distance weights w_k = λ^(t_h − k) (newest step weight 1).
    pub decay: f64,
    /// Distance (normalised units) given to every pair involving an absent vehicle.
    pub absent_distance: f64,
}

impl Default for ConditionParams {
    /// The paper's n_v = 5, k = 3, λ = 0.9 and the reference's padding distance 10.
    fn default() -> Self {
        ConditionParams::DEFAULT
    }
}

impl ConditionParams {
    /// [`ConditionParams::default`], as a constant.
    pub const DEFAULT: ConditionParams = ConditionParams {
        vehicles: 5,
        eigenvectors: 3,
        decay: 0.9,
        absent_distance: 10.0,
    };
}

impl ConditionParams {
    /// Checks the values.
    pub fn validate(&self) -> Result<()> {
        ensure!(
            self.vehicles >= 1,
            "vehicles (--vehicles) must be at least 1, not {}",
            self.vehicles
        );
        ensure!(
            (1..=self.vehicles).contains(&self.eigenvectors),
            "eigenvectors (--eigenvectors) must be between 1 and vehicles ({}), not {}",
            self.vehicles,
            self.eigenvectors
        );
        ensure!(
            self.decay > 0.0 && self.decay <= 1.0,
            "decay (--decay) must be in (0, 1], not {}",
            self.decay
        );
        ensure!(
            self.absent_distance.is_finite() && self.absent_distance > 0.0,
            "the absent-vehicle distance must be positive"
        );
        Ok(())
    }

    /// Length of a condition vector for `history` points: 2·history + n_v·k.
    pub fn dims(&self, history: usize) -> usize {
        2 * history + self.vehicles * self.eigenvectors
    }
}

/// Conditions `X` `[S, 2·history + n_v·k]` and targets `Y` (flattened normalised
/// futures, `[S, 2·future]`) of every scene of `samples`.
pub fn conditions(samples: &Samples, params: &ConditionParams) -> Result<(Tensor, Tensor)> {
    params.validate()?;
    let s = samples.len() as i64;
    let hist_size = samples.hist.size();
    let history = hist_size[1] as usize;
    let hist = Vec::<f32>::try_from(samples.hist.flatten(0, -1))?;
    let nbrs = Vec::<f32>::try_from(samples.nbrs.flatten(0, -1))?;
    let per = 2 * history;
    let dims = params.dims(history);
    let mut out = vec![0f32; s as usize * dims];
    let weights: Vec<f64> = (0..history)
        .map(|k| params.decay.powi((history - 1 - k) as i32))
        .collect();
    let offsets = &samples.nbr_offsets;
    let work = |range: std::ops::Range<usize>, out: &mut [f32]| {
        for (i, sc) in range.enumerate() {
            let target = &hist[sc * per..(sc + 1) * per];
            let (a, e) = (offsets[sc] as usize, offsets[sc + 1] as usize);
            let mut vehicles: Vec<&[f32]> = vec![target];
            vehicles.extend((a..e).map(|r| &nbrs[r * per..(r + 1) * per]));
            let row = &mut out[i * dims..(i + 1) * dims];
            row[..per].copy_from_slice(target);
            let v = laplacian_eigenvectors(&vehicles, &weights, params);
            for (o, x) in row[per..].iter_mut().zip(&v) {
                *o = *x as f32;
            }
        }
    };
    // Two halves on two threads (the eigen-solves dominate).
    let half = s as usize / 2;
    let (first, second) = out.split_at_mut(half * dims);
    std::thread::scope(|scope| {
        scope.spawn(|| work(0..half, first));
        work(half..s as usize, second);
    });
    let x = Tensor::from_slice(&out).view([s, dims as i64]);
    let y = samples.fut.flatten(1, -1);
    Ok((x, y))
}

/// The eigenvectors of the `k` largest eigenvalues of the Laplacian of the `n_v`
/// vehicles nearest to the target (`vehicles[0]`; each is an interleaved normalised
/// history), flattened vehicle-major (`n_v × k`).
///
/// Vehicles are ranked by squared distance of their flattened histories to the
/// target's (ties by grid order), so the target is first. Eigenvectors are made
/// deterministic: within every group of (numerically) equal eigenvalues the basis is
/// the Gram–Schmidt orthonormalisation of the projections of the unit vectors e₁, e₂, …
/// onto the eigenspace, which fixes both sign and rotation independently of the solver.
pub fn laplacian_eigenvectors(
    vehicles: &[&[f32]],
    weights: &[f64],
    params: &ConditionParams,
) -> Vec<f64> {
    let n = params.vehicles;
    let steps = weights.len();
    let target = vehicles[0];
    let mut ranked: Vec<(f64, usize)> = vehicles
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let d: f64 = v
                .iter()
                .zip(target)
                .map(|(a, b)| (*a as f64 - *b as f64).powi(2))
                .sum();
            (if i == 0 { -1.0 } else { d }, i)
        })
        .collect();
    ranked.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    ranked.truncate(n);
    let present = ranked.len();
    let total_weight: f64 = weights.iter().sum();
    let mut adjacency = DMatrix::<f64>::from_element(n, n, (-params.absent_distance).exp());
    for i in 0..present {
        for j in 0..present {
            let (a, b) = (vehicles[ranked[i].1], vehicles[ranked[j].1]);
            let d: f64 = (0..steps)
                .map(|k| {
                    let dx = (a[2 * k] - b[2 * k]) as f64;
                    let dy = (a[2 * k + 1] - b[2 * k + 1]) as f64;
                    weights[k] * (dx * dx + dy * dy).sqrt()
                })
                .sum::<f64>()
                / total_weight;
            adjacency[(i, j)] = (-d).exp();
        }
    }
    let degree = DMatrix::from_diagonal(&DVector::from_iterator(
        n,
        adjacency.row_iter().map(|r| r.sum()),
    ));
    let laplacian = degree - adjacency;
    let basis = canonical_eigenvectors(laplacian);
    let mut out = Vec::with_capacity(n * params.eigenvectors);
    for i in 0..n {
        for v in basis.iter().take(params.eigenvectors) {
            out.push(v[i]);
        }
    }
    out
}

/// Orthonormal eigenvectors of a symmetric matrix in descending eigenvalue order, with
/// a basis for each eigenspace that does not depend on the solver (see
/// [`laplacian_eigenvectors`]).
fn canonical_eigenvectors(m: DMatrix<f64>) -> Vec<DVector<f64>> {
    let n = m.nrows();
    let scale = m.abs().max().max(1.0);
    let eig = SymmetricEigen::new(m);
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let tolerance = 1e-9 * scale;
    let mut basis: Vec<DVector<f64>> = Vec::with_capacity(n);
    let mut start = 0;
    while start < n {
        let mut end = start + 1;
        while end < n && eig.eigenvalues[order[end - 1]] - eig.eigenvalues[order[end]] <= tolerance
        {
            end += 1;
        }
        let span: Vec<DVector<f64>> = order[start..end]
            .iter()
            .map(|&c| eig.eigenvectors.column(c).into_owned())
            .collect();
        let mut group: Vec<DVector<f64>> = Vec::with_capacity(span.len());
        for unit in 0..n {
            if group.len() == span.len() {
                break;
            }
            // Projection of e_unit onto the eigenspace, minus what the group has.
            let mut v = DVector::<f64>::zeros(n);
            for u in &span {
                v += u * u[unit];
            }
            for g in &group {
                let c = g.dot(&v);
                v -= g * c;
            }
            let norm = v.norm();
            if norm > 1e-6 {
                group.push(v / norm);
            }
        }
        basis.extend(group);
        start = end;
    }
    basis
}

#[cfg(test)]
mod tests {
    use super::*;

    fn straight(lateral: f32, start: f32, speed: f32) -> Vec<f32> {
        (0..16)
            .flat_map(|k| [lateral, start + speed * k as f32])
            .collect()
    }

    #[test]
    fn eigenvectors_are_orthonormal_and_deterministic() {
        let p = ConditionParams::default();
        let w: Vec<f64> = (0..16).map(|k| 0.9f64.powi(15 - k)).collect();
        let a = straight(0.0, -1.0, 0.06);
        let b = straight(0.4, -0.5, 0.05);
        let c = straight(-0.4, 0.2, 0.07);
        for vehicles in [
            vec![&a[..]],
            vec![&a[..], &b[..]],
            vec![&a[..], &b[..], &c[..]],
        ] {
            let v = laplacian_eigenvectors(&vehicles, &w, &p);
            assert_eq!(v.len(), 15);
            // Columns orthonormal.
            for i in 0..3 {
                for j in 0..3 {
                    let dot: f64 = (0..5).map(|r| v[r * 3 + i] * v[r * 3 + j]).sum();
                    let expect = if i == j { 1.0 } else { 0.0 };
                    assert!((dot - expect).abs() < 1e-9, "{dot} for ({i},{j})");
                }
            }
            // Same input, same numbers; a relabelled copy of the matrix (rows permuted
            // by the solver's internal order) cannot change them.
            assert_eq!(v, laplacian_eigenvectors(&vehicles, &w, &p));
        }
    }

    #[test]
    fn degenerate_eigenspaces_get_a_fixed_basis() {
        // Only the target: every off-diagonal weight equals e^-10, so the Laplacian is
        // e^-10 (5I − 11ᵀ) with a four-fold eigenvalue.
        let p = ConditionParams::default();
        let w: Vec<f64> = (0..16).map(|k| 0.9f64.powi(15 - k)).collect();
        let a = straight(0.0, -1.0, 0.06);
        let v = laplacian_eigenvectors(&[&a[..]], &w, &p);
        // First vector: projection of e1 onto 1⊥, normalised: (4, −1, −1, −1, −1)/√20.
        let first: Vec<f64> = (0..5).map(|r| v[r * 3]).collect();
        let expect = [4.0, -1.0, -1.0, -1.0, -1.0].map(|x| x / 20f64.sqrt());
        for (a, b) in first.iter().zip(expect) {
            assert!((a - b).abs() < 1e-9, "{first:?}");
        }
    }

    #[test]
    fn nearest_vehicles_are_kept() {
        let p = ConditionParams {
            vehicles: 2,
            eigenvectors: 1,
            ..ConditionParams::default()
        };
        let w: Vec<f64> = (0..16).map(|k| 0.9f64.powi(15 - k)).collect();
        let a = straight(0.0, 0.0, 0.05);
        let near = straight(0.1, 0.0, 0.05);
        let far = straight(1.0, 0.0, 0.05);
        // The far vehicle is dropped whatever its grid position.
        let v1 = laplacian_eigenvectors(&[&a[..], &far[..], &near[..]], &w, &p);
        let v2 = laplacian_eigenvectors(&[&a[..], &near[..]], &w, &p);
        assert_eq!(v1, v2);
    }
}
