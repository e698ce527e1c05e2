//! Peak picking on the azimuth weights and the obstacle region of each peak.

use crate::config::{RegionConfig, RegionMode};

/// A detected source direction and its obstacle region.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Peak {
    /// Index of the candidate direction.
    pub direction: usize,
    /// Azimuth in the mic frame, counter-clockwise from +x, in (-180, 180].
    pub azimuth_deg: f64,
    pub weight: f64,
    /// Region bounds in degrees with left_deg <= azimuth_deg <= right_deg (clockwise and counter-clockwise
    /// side); they are not wrapped, so a region straddling 180 degrees may end above 180 or start below -180.
    pub left_deg: f64,
    pub right_deg: f64,
    /// Id of the tracker's track behind this peak, unique over the localiser's life (0: untracked, the weights'
    /// own maximum with the tracker disabled).
    pub track_id: u32,
    /// The source's own angular rate about the array, deg/s, counter-clockwise positive: the array's turns as
    /// told through `Localizer::rotate_array` are not in it (0 when untracked).
    pub azimuth_rate_deg_s: f64,
    /// Standard deviation of `azimuth_deg`, degrees (untracked: the grid's quantisation, step / sqrt(12)).
    pub azimuth_std_deg: f64,
}

/// Circular strict local maxima above `min_weight`, strongest first, at most `out.capacity()` (preallocated) or
/// `max_peaks`, whichever is smaller.
pub fn find_peaks(
    w: &[f64],
    azimuths_deg: &[f64],
    min_weight: f64,
    max_peaks: usize,
    region: &RegionConfig,
    out: &mut Vec<Peak>,
) {
    out.clear();
    let d = w.len();
    let step = 360.0 / d as f64;
    for i in 0..d {
        let (prev, next) = (w[(i + d - 1) % d], w[(i + 1) % d]);
        if w[i] > min_weight && w[i] > prev && w[i] > next {
            let (left_steps, right_steps) = match region.mode {
                RegionMode::Delta => (walk(w, i, region.delta, d - 1), walk(w, i, region.delta, 1)),
                RegionMode::Fixed => (0, 0),
            };
            let (left, right) = match region.mode {
                RegionMode::Delta => {
                    (azimuths_deg[i] - left_steps as f64 * step, azimuths_deg[i] + right_steps as f64 * step)
                }
                RegionMode::Fixed => {
                    let half = 0.5 * region.fixed_width_deg.get(&region.robot).copied().unwrap_or(0.0);
                    (azimuths_deg[i] - half, azimuths_deg[i] + half)
                }
            };
            let peak = Peak {
                direction: i,
                azimuth_deg: azimuths_deg[i],
                weight: w[i],
                left_deg: left,
                right_deg: right,
                track_id: 0,
                azimuth_rate_deg_s: 0.0,
                azimuth_std_deg: step / 12f64.sqrt(),
            };
            insert_sorted(out, peak, max_peaks);
        }
    }
}

/// Peaks of the tracker's reported tracks, strongest (by mixture weight) first. Each one's weight is the mixture
/// weight at the nearest local maximum of the weights within `search_deg` of the track (the weight at the
/// track's own direction when none is), and its region is that maximum's region (delta mode: the walk down the
/// weights; fixed mode: the robot's width) moved to be centred on the track's azimuth: the weights trail a
/// moving source, their shape does not.
pub fn track_peaks(
    tracks: impl Iterator<Item = crate::tracker::TrackState>,
    w: &[f64],
    max_peaks: usize,
    region: &RegionConfig,
    search_deg: f64,
    out: &mut Vec<Peak>,
) {
    out.clear();
    let d = w.len();
    let step = 360.0 / d as f64;
    let reach = (search_deg / step).round() as i64;
    for t in tracks {
        // Grid index of the track's azimuth: azimuth(d) = -180 + (d + 1) step.
        let centre = (((t.azimuth_deg + 180.0) / step).round() as i64 - 1).rem_euclid(d as i64);
        let mut best: Option<usize> = None;
        for o in -reach..=reach {
            let i = (centre + o).rem_euclid(d as i64) as usize;
            let (prev, next) = (w[(i + d - 1) % d], w[(i + 1) % d]);
            if w[i] > prev && w[i] > next && best.is_none_or(|b| w[i] > w[b]) {
                best = Some(i);
            }
        }
        let at = best.unwrap_or(centre as usize);
        let (left, right) = match region.mode {
            RegionMode::Delta => {
                let (l, r) = if best.is_some() {
                    (walk(w, at, region.delta, d - 1), walk(w, at, region.delta, 1))
                } else {
                    (1, 1)
                };
                (l.max(1) as f64 * step, r.max(1) as f64 * step)
            }
            RegionMode::Fixed => {
                let half = 0.5 * region.fixed_width_deg.get(&region.robot).copied().unwrap_or(0.0);
                (half, half)
            }
        };
        let peak = Peak {
            direction: centre as usize,
            azimuth_deg: t.azimuth_deg,
            weight: w[at],
            left_deg: t.azimuth_deg - left,
            right_deg: t.azimuth_deg + right,
            track_id: t.id,
            azimuth_rate_deg_s: t.rate_deg_s,
            azimuth_std_deg: t.azimuth_std_deg,
        };
        insert_sorted(out, peak, max_peaks);
    }
}

/// Keep `out` sorted by weight, descending, and no longer than `max` (and its capacity, so it never grows).
pub(crate) fn insert_sorted(out: &mut Vec<Peak>, p: Peak, max: usize) {
    let max = max.min(out.capacity());
    let pos = out.iter().position(|q| q.weight < p.weight).unwrap_or(out.len());
    if pos >= max {
        return;
    }
    if out.len() == max {
        out.pop();
    }
    out.insert(pos, p);
}

/// Steps taken from peak `i` in direction `dir` (1 = increasing index, D-1 = decreasing): advance while the next
/// weight is still decreasing and not below delta times the peak weight.
pub(crate) fn walk(w: &[f64], i: usize, delta: f64, dir: usize) -> usize {
    let d = w.len();
    let floor = delta * w[i];
    let mut cur = i;
    let mut steps = 0;
    // Half the circle at most, so the two sides of a lone peak cannot overlap.
    while steps < d / 2 {
        let next = (cur + dir) % d;
        if w[next] >= w[cur] || w[next] < floor {
            break;
        }
        cur = next;
        steps += 1;
    }
    steps
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::candidate_azimuths_deg;

    fn weights_with(peaks: &[(usize, f64)]) -> Vec<f64> {
        let mut w = vec![0.005; 72];
        for &(c, h) in peaks {
            for (o, f) in [(-2i64, 0.3), (-1, 0.6), (0, 1.0), (1, 0.7), (2, 0.4), (3, 0.2)] {
                let i = (c as i64 + o).rem_euclid(72) as usize;
                w[i] += h * f;
            }
        }
        w
    }

    #[test]
    fn peaks_sorted_with_delta_regions() {
        let az = candidate_azimuths_deg(72);
        let w = weights_with(&[(10, 0.2), (40, 0.3), (71, 0.1)]);
        let region = RegionConfig { delta: 0.5, ..RegionConfig::default() };
        let mut out = Vec::with_capacity(5);
        find_peaks(&w, &az, 0.04, 5, &region, &mut out);
        assert_eq!(out.iter().map(|p| p.direction).collect::<Vec<_>>(), vec![40, 10, 71]);
        let p = out[0];
        assert_eq!(p.azimuth_deg, az[40]);
        // Left: 0.6 of the peak is >= 0.5, 0.3 is below: one step. Right: 0.7 kept, 0.4 below 0.5: one step.
        assert!((p.left_deg - (az[40] - 5.0)).abs() < 1e-12);
        assert!((p.right_deg - (az[40] + 5.0)).abs() < 1e-12);
        // The peak at index 71 (180 deg) spans the wrap: its right side ends above 180.
        assert!(out[2].right_deg > 180.0);
        // delta = 0: walk until the weights stop falling (4 steps right onto the floor, 3 left).
        let region = RegionConfig { delta: 0.0, ..RegionConfig::default() };
        find_peaks(&w, &az, 0.04, 1, &region, &mut out);
        assert_eq!(out.len(), 1);
        assert!((out[0].right_deg - out[0].azimuth_deg - 20.0).abs() < 1e-12);
        assert!((out[0].azimuth_deg - out[0].left_deg - 15.0).abs() < 1e-12);
    }

    #[test]
    fn fixed_widths_threshold_and_flat_curves() {
        let az = candidate_azimuths_deg(72);
        let w = weights_with(&[(30, 0.2)]);
        let mut out = Vec::with_capacity(5);
        for (robot, width) in [("spark_t", 10.0), ("manipulator", 20.0)] {
            let region = RegionConfig { mode: RegionMode::Fixed, robot: robot.into(), ..RegionConfig::default() };
            find_peaks(&w, &az, 0.04, 5, &region, &mut out);
            assert_eq!(out.len(), 1);
            assert!((out[0].right_deg - out[0].left_deg - width).abs() < 1e-12);
        }
        // Uniform weights have no strict maximum; a peak below the threshold is ignored.
        find_peaks(&vec![1.0 / 72.0; 72], &az, 0.04, 5, &RegionConfig::default(), &mut out);
        assert!(out.is_empty());
        find_peaks(&weights_with(&[(30, 0.03)]), &az, 0.04, 5, &RegionConfig::default(), &mut out);
        assert!(out.is_empty());
    }
}
