//! Gaps in a stream (SPEC §3, real exports): empty or NaN cells where an optical marker was
//! occluded or a joint sensor dropped out.
//!
//! A reference gap stays a gap on the IMU clock (NaN): those samples are not scored, and
//! every metric says what fraction it scored. A short joint-sensor gap is interpolated by the
//! same not-a-knot spline that resamples the stream; a long one is a problem. Both are
//! reported as repairs, with the rows they cover.

use crate::numeric::CubicSpline;

/// Runs of NaN in `y` as (first index, last index), inclusive.
pub(crate) fn gap_runs(y: &[f64]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut start = None;
    for (i, v) in y.iter().enumerate() {
        match (v.is_nan(), start) {
            (true, None) => start = Some(i),
            (false, Some(s)) => {
                out.push((s, i - 1));
                start = None;
            }
            _ => {}
        }
    }
    if let Some(s) = start {
        out.push((s, y.len() - 1));
    }
    out
}

/// Resample `(x, y)` (x strictly increasing, `y` NaN in gaps, at least two finite values) to
/// the non-decreasing `targets`, each clamped to `x`'s range, by a spline through the finite
/// samples. With `keep_gaps`, a target inside or next to a gap (an interval of `x` with a
/// NaN end) is NaN; otherwise gaps are interpolated.
pub(crate) fn resample(x: &[f64], y: &[f64], targets: &[f64], keep_gaps: bool) -> Vec<f64> {
    let (first, last) = (x[0], x[x.len() - 1]);
    let clamped: Vec<f64> = targets.iter().map(|&t| t.clamp(first, last)).collect();
    let has_gaps = y.iter().any(|v| v.is_nan());
    if !has_gaps {
        return CubicSpline::new(x, y).eval_sorted(&clamped);
    }
    if !keep_gaps {
        let (fx, fy): (Vec<f64>, Vec<f64>) =
            x.iter().zip(y).filter(|(_, v)| !v.is_nan()).map(|(a, b)| (*a, *b)).unzip();
        return CubicSpline::new(&fx, &fy).eval_sorted(&clamped);
    }
    // Kept gaps: each stretch between gaps gets its own spline, so that a long gap does not
    // bend the curve next to it; a target inside or next to a gap is NaN.
    let mut out = vec![f64::NAN; clamped.len()];
    let mut start = 0;
    while start < y.len() {
        if y[start].is_nan() {
            start += 1;
            continue;
        }
        let end = (start..y.len()).find(|&k| y[k].is_nan()).unwrap_or(y.len());
        let (lo, hi) = (x[start], x[end - 1]);
        let from = clamped.partition_point(|&t| t < lo);
        let to = clamped.partition_point(|&t| t <= hi);
        if from < to {
            if end - start >= 2 {
                let piece = CubicSpline::new(&x[start..end], &y[start..end]).eval_sorted(&clamped[from..to]);
                out[from..to].copy_from_slice(&piece);
            } else {
                out[from..to].fill(y[start]); // one sample between gaps: only exact hits
            }
        }
        start = end;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_are_found() {
        let n = f64::NAN;
        assert_eq!(gap_runs(&[n, 1.0, n, n, 2.0, n]), vec![(0, 0), (2, 3), (5, 5)]);
        assert!(gap_runs(&[1.0, 2.0]).is_empty());
    }

    #[test]
    fn a_cubic_is_interpolated_exactly_across_a_gap() {
        let f = |t: f64| 0.5 * t * t * t - t + 2.0;
        let x: Vec<f64> = (0..40).map(|k| k as f64 * 0.1).collect();
        let mut y: Vec<f64> = x.iter().map(|&t| f(t)).collect();
        for v in &mut y[10..14] {
            *v = f64::NAN;
        }
        let targets: Vec<f64> = (0..78).map(|k| k as f64 * 0.05).collect();
        let out = resample(&x, &y, &targets, false);
        for (t, v) in targets.iter().zip(&out) {
            assert!((v - f(*t)).abs() < 1e-9, "{t}: {v} vs {}", f(*t));
        }
        // Kept gaps: NaN from the last sample before the gap to the first after it.
        let kept = resample(&x, &y, &targets, true);
        for (t, v) in targets.iter().zip(&kept) {
            if (t - 0.9).abs() < 1e-6 || (t - 1.4).abs() < 1e-6 {
                continue; // on the boundary sample: depends on the last bit of the time stamps
            }
            let inside = *t > 0.9 && *t < 1.4;
            assert_eq!(v.is_nan(), inside, "t = {t}");
            if !inside {
                assert!((v - f(*t)).abs() < 1e-9);
            }
        }
    }
}
