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

/// Leaky ReLU with negative slope `slope` (the reference's networks use 0.1). tch
/// exposes libtorch's `leaky_relu` only with its default slope 0.01, and
/// `x.maximum(x · slope)` costs about 15 times as much with its backward; `prelu` with
/// a constant weight is the same function as one kernel.
pub fn leaky_relu(x: &tch::Tensor, slope: f64) -> tch::Tensor {
    x.prelu(&tch::Tensor::full([1], slope, (x.kind(), x.device())))
}
