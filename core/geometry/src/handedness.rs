//! Left/right swaps of an upstream estimator: for a few frames it labels the left hand right and
//! the right hand left, so each hand's track jumps to the other's place and back. Not a paper
//! equation: an output-stage step of this project (the sampler's `--unswap`).

use crate::Vec3;

/// How far a wrist moves between two frames, typically (m): brisk motion and the estimator's
/// noise together.
pub const STEP_M: f64 = 0.03;
/// A step costs (step / [`STEP_M`])², at most this (a 15 cm jump): one wild detection must not
/// outweigh the rest.
pub const STEP_CAP: f64 = 25.0;
/// What a change between the labels as given and crossed costs, in the steps' units.
pub const SWITCH: f64 = 10.0;
/// What each frame with crossed labels costs: the estimator labels most frames right.
pub const CROSSED: f64 = 2.0;

/// Per frame, whether the two hands' labels are crossed, from the detected wrists
/// `wrists[t][h]` (hand h at frame t, `None` where undetected).
///
/// A two-state path over the clip (labels as given, or crossed), found exactly by dynamic
/// programming (Viterbi): it minimises the hands' steps between consecutive frames, each
/// min((step / [`STEP_M`])², [`STEP_CAP`]) for a hand seen on both frames under the path's
/// labels, plus [`SWITCH`] per change of state and [`CROSSED`] per crossed frame. A swap shows as
/// both hands jumping to each other's place and back; hands that work close together cost
/// about the same either way, and [`CROSSED`] keeps their labels.
pub fn swapped(wrists: &[[Option<Vec3>; 2]]) -> Vec<bool> {
    let n = wrists.len();
    if n == 0 {
        return Vec::new();
    }
    let hand = |t: usize, crossed: usize, h: usize| wrists[t][h ^ crossed];
    let step = |t: usize, from: usize, to: usize| -> f64 {
        (0..2)
            .filter_map(|h| Some((hand(t - 1, from, h)?, hand(t, to, h)?)))
            .map(|(a, b)| ((b - a).norm() / STEP_M).powi(2).min(STEP_CAP))
            .sum()
    };
    let mut cost = [0.0, CROSSED];
    let mut back = vec![[0usize; 2]; n];
    for (t, came_from) in back.iter_mut().enumerate().skip(1) {
        let mut next = [0.0; 2];
        for to in 0..2 {
            let via = |from: usize| {
                cost[from] + step(t, from, to) + if from == to { 0.0 } else { SWITCH }
            };
            let from = usize::from(via(1) < via(0));
            came_from[to] = from;
            next[to] = via(from) + if to == 1 { CROSSED } else { 0.0 };
        }
        cost = next;
    }
    let mut state = usize::from(cost[1] < cost[0]);
    let mut out = vec![false; n];
    for t in (0..n).rev() {
        out[t] = state == 1;
        state = back[t][state];
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(x: f64) -> Option<Vec3> {
        Some(Vec3::new(x, 0.0, 0.5))
    }

    #[test]
    fn a_few_swapped_frames_are_found_and_nothing_else() {
        // Left near x = 0, right near x = 0.3, both drifting 5 mm a frame; frames 10..14 swap
        // both labels, frames 20..22 see the right hand alone under the left label.
        let left = |t: usize| 0.005 * t as f64;
        let right = |t: usize| 0.3 + 0.005 * t as f64;
        let wrists: Vec<[Option<Vec3>; 2]> = (0..30)
            .map(|t| match t {
                10..14 => [at(right(t)), at(left(t))],
                20..22 => [at(right(t)), None],
                _ => [at(left(t)), at(right(t))],
            })
            .collect();
        let s = swapped(&wrists);
        for (t, &sw) in s.iter().enumerate() {
            assert_eq!(
                sw,
                (10..14).contains(&t) || (20..22).contains(&t),
                "frame {t}"
            );
        }
    }

    #[test]
    fn hands_that_cross_or_jump_alone_keep_their_labels() {
        // The hands cross slowly (1 cm a frame each): never a swap.
        let crossing: Vec<[Option<Vec3>; 2]> = (0..40)
            .map(|t| [at(0.01 * t as f64), at(0.4 - 0.01 * t as f64)])
            .collect();
        assert!(swapped(&crossing).iter().all(|&s| !s));
        // One hand re-locks 12 cm away (a depth jump) while the other stays: not a swap.
        let jump: Vec<[Option<Vec3>; 2]> = (0..20)
            .map(|t| [at(if t < 10 { 0.0 } else { 0.12 }), at(0.2)])
            .collect();
        assert!(swapped(&jump).iter().all(|&s| !s));
        assert!(swapped(&[]).is_empty());
    }
}
