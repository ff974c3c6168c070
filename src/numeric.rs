//! Small numeric helpers shared by the pipeline stages.

/// The `q` quantile (nearest rank) of `v`, which is reordered in place; None when `v`
/// is empty.
pub fn quantile(v: &mut [f64], q: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let k = ((v.len() - 1) as f64 * q.clamp(0.0, 1.0)).round() as usize;
    Some(*v.select_nth_unstable_by(k, f64::total_cmp).1)
}
