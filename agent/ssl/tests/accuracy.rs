//! Localisation accuracy on signals generated here: plane waves with exact fractional delays, a reverberant
//! shoebox room (image sources), real speech from AF_DATA when present (generated speech-like signals otherwise).
//! Every test prints the DP-RTF tracker's figures next to SRP-PHAT's on the same frames.

mod support;

use af_ssl::FrameStatus;
use af_ssl::geometry::angle_diff_deg;
use af_ssl::synth::{self, add_sensor_noise, moving_plane_wave, plane_wave};
use support::*;

/// Sensor noise 30 dB below the (unit RMS) speech at the array.
const SENSOR: f64 = 0.03;
const LEAD_S: f64 = 0.3;

struct Score {
    /// Active frames considered.
    frames: usize,
    /// Fraction of them with a peak.
    detected: f64,
    /// Fraction with the strongest peak within the tolerance.
    within: f64,
    /// Mean absolute error of the strongest peak over frames with a peak.
    mean_err: f64,
}

fn score(errors: &[Option<f64>], tol: f64) -> Score {
    let n = errors.len().max(1) as f64;
    let found: Vec<f64> = errors.iter().flatten().copied().collect();
    Score {
        frames: errors.len(),
        detected: found.len() as f64 / n,
        within: found.iter().filter(|e| **e <= tol).count() as f64 / n,
        mean_err: mean(&found),
    }
}

/// Frames from `from_s` on in which the source is active.
fn eval_frames(times: &[f64], active: &[bool], from_s: f64) -> Vec<usize> {
    (0..times.len()).filter(|&i| active[i] && times[i] >= from_s).collect()
}

/// First frame time at which the dry source is active.
fn onset(times: &[f64], active: &[bool]) -> f64 {
    times.iter().zip(active).find(|(_, a)| **a).map(|(t, _)| *t).unwrap_or(f64::INFINITY)
}

#[test]
fn static_source_any_azimuth_within_5_degrees_after_half_a_second() {
    let g = kinect();
    // Off-grid and on-grid directions all around, including the +-180 wrap.
    let azimuths = [-172.5, -121.0, -63.0, -5.0, 28.0, 90.0, 141.0, 180.0];
    let (mut all_within, mut srp_within) = (Vec::new(), Vec::new());
    for (i, &az) in azimuths.iter().enumerate() {
        let (src, kind) = speech(1.7, i);
        let dry = delayed(&src, LEAD_S);
        let mut x = plane_wave(&g, az, &dry, FS, C);
        add_sensor_noise(&mut x, SENSOR, 11 + i as u64);
        let out = run_dprtf(&g, &x);
        let times: Vec<f64> = out.iter().map(|o| o.time_s).collect();
        let active = active_mask(&dry, &times, 0);
        let frames = eval_frames(&times, &active, onset(&times, &active) + 0.5);
        let errs: Vec<Option<f64>> = frames.iter().map(|&f| top_error(&out[f].peaks, az)).collect();
        let s = score(&errs, 5.0);
        let srp = run_srp(&g, &x, 1);
        let srp_errs: Vec<Option<f64>> = frames.iter().map(|&f| srp[f].1.first().map(|a| angle_diff_deg(*a, az))).collect();
        let ss = score(&srp_errs, 5.0);
        println!(
            "static az {az:7.1} ({kind}): dp-rtf {} frames, detected {:.1}%, within 5 deg {:.1}%, mean err {:.2} | srp-phat within 5 deg {:.1}%, mean err {:.2}",
            s.frames,
            100.0 * s.detected,
            100.0 * s.within,
            s.mean_err,
            100.0 * ss.within,
            ss.mean_err
        );
        assert!(s.frames > 40, "too few active frames ({})", s.frames);
        assert!(s.within >= 0.95, "az {az}: only {:.1}% of frames within 5 deg", 100.0 * s.within);
        all_within.push(s.within);
        srp_within.push(ss.within);
    }
    println!(
        "static summary: dp-rtf within 5 deg {:.1}% | srp-phat {:.1}%",
        100.0 * mean(&all_within),
        100.0 * mean(&srp_within)
    );
}

#[test]
fn two_sources_60_or_more_degrees_apart_are_both_found() {
    let g = kinect();
    for (case, (a, b)) in [(20.0, 80.0), (-150.0, 150.0), (-90.0, 45.0)].into_iter().enumerate() {
        let (s1, kind) = speech(3.0, 2 * case);
        let (s2, _) = speech(3.0, 2 * case + 1);
        let mut x = plane_wave(&g, a, &delayed(&s1, LEAD_S), FS, C);
        let y = plane_wave(&g, b, &delayed(&s2, LEAD_S), FS, C);
        synth::mix_into(&mut x, &y, 1.0, 0);
        add_sensor_noise(&mut x, SENSOR, 21 + case as u64);
        let out = run_dprtf(&g, &x);
        let srp = run_srp(&g, &x, 2);
        // Both talkers have been active for a second by then; score every later frame.
        let from = LEAD_S + 1.3;
        let frames: Vec<usize> = (0..out.len()).filter(|&f| out[f].time_s >= from).collect();
        let both = |near: &dyn Fn(f64) -> Option<f64>| (near(a).is_some_and(|e| e <= 10.0), near(b).is_some_and(|e| e <= 10.0));
        let mut hit = [0usize; 3];
        let mut srp_hit = [0usize; 3];
        for &f in &frames {
            let (ha, hb) = both(&|t| nearest_error(&out[f].peaks, t));
            hit[0] += ha as usize;
            hit[1] += hb as usize;
            hit[2] += (ha && hb) as usize;
            let pk = &srp[f].1;
            let (ha, hb) = both(&|t| pk.iter().map(|p| angle_diff_deg(*p, t)).min_by(|x, y| x.total_cmp(y)));
            srp_hit[0] += ha as usize;
            srp_hit[1] += hb as usize;
            srp_hit[2] += (ha && hb) as usize;
        }
        let n = frames.len() as f64;
        // Time-averaged weights: both sources must stand out as the two strongest peaks.
        let mut avg = vec![0.0; 72];
        for &f in &frames {
            avg.iter_mut().zip(&out[f].weights).for_each(|(s, w)| *s += w / n);
        }
        let az = azimuths();
        let mut peaks: Vec<(f64, f64)> =
            (0..72).filter(|&i| avg[i] > avg[(i + 71) % 72] && avg[i] >= avg[(i + 1) % 72]).map(|i| (avg[i], az[i])).collect();
        peaks.sort_by(|x, y| y.0.total_cmp(&x.0));
        println!(
            "two sources {a} / {b} ({kind}): dp-rtf per-frame within 10 deg: first {:.1}%, second {:.1}%, both {:.1}%; mean-weight peaks {:?} | srp-phat top-2: first {:.1}%, second {:.1}%, both {:.1}%",
            100.0 * hit[0] as f64 / n,
            100.0 * hit[1] as f64 / n,
            100.0 * hit[2] as f64 / n,
            &peaks[..peaks.len().min(3)].iter().map(|p| p.1).collect::<Vec<_>>(),
            100.0 * srp_hit[0] as f64 / n,
            100.0 * srp_hit[1] as f64 / n,
            100.0 * srp_hit[2] as f64 / n,
        );
        assert!(peaks.len() >= 2);
        let top2 = [peaks[0].1, peaks[1].1];
        for t in [a, b] {
            assert!(top2.iter().any(|p| angle_diff_deg(*p, t) <= 5.0), "source at {t} not among mean-weight peaks {top2:?}");
        }
        assert!(hit[2] as f64 / n >= 0.5, "both sources in only {:.1}% of frames", 100.0 * hit[2] as f64 / n);
    }
}

#[test]
fn reverberant_room_rt60_half_a_second_mean_error_within_10_degrees() {
    let g = kinect();
    let room = Room { size: [7.0, 6.0, 3.0], rt60: 0.5 };
    let centre = [3.2, 2.7, 1.2];
    let (mut dp_all, mut srp_all) = (Vec::new(), Vec::new());
    for (case, (az, dist)) in [(60.0, 2.0), (-135.0, 1.5), (170.0, 2.5)].into_iter().enumerate() {
        let (src, kind) = speech(3.0, 3 + case);
        let dry = delayed(&src, LEAD_S);
        let mut x = reverberant(&room, &g, centre, az, dist, &dry);
        // Sensor noise relative to the reverberant signal level at the array.
        let level = synth::rms(&x[0]);
        add_sensor_noise(&mut x, SENSOR * level, 31 + case as u64);
        let out = run_dprtf(&g, &x);
        let srp = run_srp(&g, &x, 1);
        let times: Vec<f64> = out.iter().map(|o| o.time_s).collect();
        // The direct path arrives dist / c after emission.
        let active = active_mask(&dry, &times, (dist / C * FS) as usize);
        let frames = eval_frames(&times, &active, onset(&times, &active) + 0.5);
        let errs: Vec<Option<f64>> = frames.iter().map(|&f| top_error(&out[f].peaks, az)).collect();
        let s = score(&errs, 10.0);
        let srp_errs: Vec<Option<f64>> = frames.iter().map(|&f| srp[f].1.first().map(|a| angle_diff_deg(*a, az))).collect();
        let ss = score(&srp_errs, 10.0);
        println!(
            "RT60 0.5 s, az {az}, {dist} m ({kind}): dp-rtf {} speech frames, detected {:.1}%, mean abs err {:.2} deg, within 10 deg {:.1}% | srp-phat mean abs err {:.2} deg, within 10 deg {:.1}%",
            s.frames,
            100.0 * s.detected,
            s.mean_err,
            100.0 * s.within,
            ss.mean_err,
            100.0 * ss.within
        );
        assert!(s.frames > 100);
        assert!(s.mean_err <= 10.0, "mean abs error {:.2} deg", s.mean_err);
        assert!(s.detected >= 0.7, "peak in only {:.1}% of speech frames", 100.0 * s.detected);
        dp_all.push(s.mean_err);
        srp_all.push(ss.mean_err);
    }
    println!("reverberant summary: dp-rtf mean abs err {:.2} deg | srp-phat {:.2} deg", mean(&dp_all), mean(&srp_all));
}

#[test]
fn moving_source_at_30_degrees_per_second_is_tracked() {
    let g = kinect();
    let (src, kind) = speech(3.5, 5);
    let dry = delayed(&src, LEAD_S);
    let traj = |t: f64| -60.0 + 30.0 * (t - LEAD_S).max(0.0);
    let mut x = moving_plane_wave(&g, traj, &dry, FS, C);
    add_sensor_noise(&mut x, SENSOR, 41);
    let out = run_dprtf(&g, &x);
    let srp = run_srp(&g, &x, 1);
    let times: Vec<f64> = out.iter().map(|o| o.time_s).collect();
    let active = active_mask(&dry, &times, 0);
    let frames = eval_frames(&times, &active, onset(&times, &active) + 0.5);
    let errs: Vec<Option<f64>> = frames.iter().map(|&f| nearest_error(&out[f].peaks, traj(times[f]))).collect();
    let s = score(&errs, 10.0);
    let srp_errs: Vec<Option<f64>> =
        frames.iter().map(|&f| srp[f].1.first().map(|a| angle_diff_deg(*a, traj(times[f])))).collect();
    let ss = score(&srp_errs, 10.0);
    println!(
        "moving 30 deg/s ({kind}): dp-rtf {} frames, detected {:.1}%, within 10 deg {:.1}%, mean err {:.2} | srp-phat within 10 deg {:.1}%, mean err {:.2}",
        s.frames,
        100.0 * s.detected,
        100.0 * s.within,
        s.mean_err,
        100.0 * ss.within,
        ss.mean_err
    );
    assert!(s.frames > 100);
    assert!(s.within >= 0.8, "tracked within 10 deg in only {:.1}% of frames", 100.0 * s.within);
    assert!(s.mean_err <= 6.0, "mean tracking error {:.2} deg", s.mean_err);
}

#[test]
fn noise_only_gives_no_peak_in_95_percent_of_frames() {
    let g = kinect();
    let mut x = synth::diffuse_noise(&g, 5.0, FS, C, 24, 51);
    add_sensor_noise(&mut x, 0.3, 52);
    let out = run_dprtf(&g, &x);
    let after_warmup: Vec<_> = out.iter().filter(|o| o.status != FrameStatus::WarmUp).collect();
    let with_peak = after_warmup.iter().filter(|o| !o.peaks.is_empty()).count();
    let quiet = 1.0 - with_peak as f64 / after_warmup.len() as f64;
    let updated = after_warmup.iter().filter(|o| o.status == FrameStatus::Updated).count();
    println!(
        "noise only: {} frames, no peak in {:.1}%, weights updated in {:.1}% (srp-phat has no detection threshold: it always reports a maximum)",
        after_warmup.len(),
        100.0 * quiet,
        100.0 * updated as f64 / after_warmup.len() as f64
    );
    assert!(quiet >= 0.95, "peaks in {:.1}% of noise-only frames", 100.0 * (1.0 - quiet));
}
