//! Trajectory windows: K consecutive frames of one episode, the unit APFT's
//! temporal loss compares step to step.

use crate::frames::FrameSet;

/// First sample of every window of `k` consecutive ticks of one episode in
/// `frames` (samples are in dataset order, which is tick order per episode).
pub fn consecutive_windows(frames: &FrameSet, k: usize) -> Vec<i64> {
    if k == 0 {
        return Vec::new();
    }
    let o = &frames.origin;
    (0..o.len().saturating_sub(k - 1))
        .filter(|&i| (1..k).all(|j| o[i + j].0 == o[i].0 && o[i + j].1 == o[i].1 + j as u32))
        .map(|i| i as i64)
        .collect()
}

/// Sample indices of the windows starting at `starts`, window after window.
pub fn window_indices(starts: &[i64], k: usize) -> Vec<i64> {
    starts.iter().flat_map(|&s| (0..k as i64).map(move |j| s + j)).collect()
}
