//! How an anchored generator's window is made to keep its conditions' kinematics:
//! the history bent to a lengthways acceleration, the future continuing a share of
//! it, and the whole window tilted to a mean velocity. Windows are `[T, R, 2]`
//! (steps, rows, lateral / longitudinal) in grid units, and `history` is the number
//! of history points: the current point is step `history − 1`.

use super::scenes::history_acceleration;
use tch::{Kind, Tensor};

/// Steps from the current point at each point of `window` `[T, R, 2]`, `[T]`
/// (negative in the history).
fn steps_from_current(window: &Tensor, history: i64) -> Tensor {
    let t = window.size()[0];
    Tensor::arange(t, (Kind::Float, window.device())) - (history - 1) as f64
}

/// `window` `[T, R, 2]` with `added` `[T, R]` added to its lengthways axis.
fn plus_lengthways(window: &Tensor, added: &Tensor) -> Tensor {
    window + Tensor::stack(&[added.zeros_like(), added.shallow_clone()], 2)
}

/// The lengthways acceleration `[R]` of the history of `window` `[T, R, 2]` (per
/// step², see [`history_acceleration`]).
pub fn window_acceleration(window: &Tensor, history: i64) -> Tensor {
    let lengthways = window.select(2, 1); // [T, R]
    let terms: Vec<Tensor> = history_acceleration(history as usize - 1)
        .iter()
        .map(|&(j, w)| lengthways.get(j as i64) * w)
        .collect();
    Tensor::stack(&terms, 0).sum_dim_intlist(0, false, Kind::Float)
}

/// `window` whose future also keeps the share `share` `[R, 1]` of its history's
/// lengthways acceleration: the change between the mean velocities of the history's
/// first and last thirds, over the steps between their centres, adds
/// `share · a · s² / 2` at s steps after the current point. The history is
/// unchanged, so a velocity tilt after it still sees the generator's own.
pub fn with_persistence(window: &Tensor, share: &Tensor, history: i64) -> Tensor {
    let acceleration = window_acceleration(window, history); // [R]
    let after = steps_from_current(window, history).clamp_min(0.0);
    let added = after.square().unsqueeze(1) * 0.5 * acceleration.unsqueeze(0) * share.view([1, -1]);
    plus_lengthways(window, &added)
}

/// `window` whose history is bent lengthways to the acceleration `acceleration` `[R]`
/// (per step²): `b · s² / 2` at s steps before the current point, with `b` the
/// condition's acceleration less the window's own. The current point, the velocity
/// there and the future stay as they were.
pub fn with_acceleration(window: &Tensor, acceleration: &Tensor, history: i64) -> Tensor {
    let bend = acceleration - window_acceleration(window, history);
    let before = steps_from_current(window, history).clamp_max(0.0);
    let added = before.square().unsqueeze(1) * 0.5 * bend.unsqueeze(0);
    plus_lengthways(window, &added)
}

/// `window` tilted about its current point by the constant velocity that makes its
/// mean velocity over the history `velocity` `[R, 2]` (per step). Lengthways the
/// tilt runs through the future too (speed persists, so the future keeps its speed
/// relative to the history); sideways it stops at the current point and the future
/// keeps the generator's own course, because sideways motion does not persist: real
/// autobahn targets that moved more than 1 m sideways in their history move on
/// sideways by a median 0 of their history rate, and a tilt through the future made
/// every generated one move on at exactly that rate.
pub fn with_velocity(window: &Tensor, velocity: &Tensor, history: i64) -> Tensor {
    let last = history - 1;
    let own = (window.get(last) - window.get(0)) / last as f64;
    let from_current = steps_from_current(window, history);
    let tilt = Tensor::stack(&[from_current.clamp_max(0.0), from_current], 1);
    window + tilt.unsqueeze(1) * (velocity - own).unsqueeze(0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    /// History points of the default scene window.
    const HISTORY: i64 = 16;
    #[test]
    fn persistence_continues_the_history_acceleration_by_its_share() {
        // Lengthways 0.01 · t² / 2 (acceleration 0.01 per step²) over the history, then
        // constant speed; sideways a ramp. Shares 0 and 0.5.
        let t = Tensor::arange(41, (Kind::Float, Device::Cpu));
        let hist = t.clamp_max(15.0);
        let lengthways = hist.square() * 0.005 + (&t - 15.0).clamp_min(0.0) * 0.15;
        let one = Tensor::stack(&[&t * 0.1, lengthways], 1).unsqueeze(1);
        let window = Tensor::cat(&[one.shallow_clone(), one.shallow_clone()], 1);
        let out = with_persistence(
            &window,
            &Tensor::from_slice(&[0f32, 0.5]).view([2, 1]),
            HISTORY,
        );
        let diff = Vec::<Vec<Vec<f32>>>::try_from(out - &window).unwrap();
        for (s, step) in diff.iter().enumerate() {
            let after = (s as f32 - 15.0).max(0.0);
            let [kept, half] = [&step[0], &step[1]];
            assert!(kept.iter().all(|v| v.abs() < 1e-6), "step {s}: {kept:?}");
            assert!(half[0].abs() < 1e-6, "sideways untouched: {half:?}");
            let want = 0.5 * 0.01 * after * after / 2.0;
            assert!(
                (half[1] - want).abs() < 1e-4,
                "step {s}: {} against {want}",
                half[1]
            );
        }
    }

    #[test]
    fn the_acceleration_bend_reshapes_the_history_alone() {
        // A vehicle at constant speed, bent to 0.01 half reaches per step².
        let t = Tensor::arange(41, (Kind::Float, Device::Cpu));
        let window = Tensor::stack(&[t.zeros_like(), &t * 0.2], 1).unsqueeze(1);
        let bent = with_acceleration(&window, &Tensor::from_slice(&[0.01f32]), HISTORY);
        let diff = Vec::<f32>::try_from((&bent - &window).flatten(0, -1)).unwrap();
        for s in 0..41 {
            let before = (s as f32 - 15.0).min(0.0);
            assert!(diff[2 * s].abs() < 1e-6, "step {s}: sideways moved");
            let want = 0.005 * before * before;
            assert!(
                (diff[2 * s + 1] - want).abs() < 1e-5,
                "step {s}: {}",
                diff[2 * s + 1]
            );
        }
        let measured = window_acceleration(&bent, HISTORY).double_value(&[0]);
        assert!((measured - 0.01).abs() < 1e-6, "measured {measured}");
    }

    #[test]
    fn the_velocity_tilt_runs_lengthways_through_the_window_and_sideways_up_to_now() {
        // A standing vehicle given 0.1 lanes and 0.2 half reaches per step.
        let window = Tensor::zeros([41, 1, 2], (Kind::Float, Device::Cpu));
        let tilted = with_velocity(
            &window,
            &Tensor::from_slice(&[0.1f32, 0.2]).view([1, 2]),
            HISTORY,
        );
        let xy = Vec::<f32>::try_from(tilted.flatten(0, -1)).unwrap();
        for t in 0..41 {
            let from_now = t as f32 - 15.0;
            let (x, y) = (xy[2 * t], xy[2 * t + 1]);
            assert!(
                (x - 0.1 * from_now.min(0.0)).abs() < 1e-5,
                "step {t}: x {x}"
            );
            assert!((y - 0.2 * from_now).abs() < 1e-5, "step {t}: y {y}");
        }
    }
}
