//! Twice continuously differentiable curves the gait model is built from.
//!
//! The accelerometer of a segment reads the *second* derivative of its sensor's position,
//! and that involves the angular acceleration θ̈. A curve with a jump in its second derivative
//! would put a step into the simulated specific force, which no real limb produces, so every
//! curve here is a cubic spline (C²) with analytic first and second derivatives:
//!
//! * [`PeriodicCurve`]: one gait cycle, a periodic spline through key points over phase 0…1;
//! * [`UniformSpline`]: a natural spline through values on equally spaced knots (per-stride
//!   period and amplitude), with its running integral (phase is the integral of frequency).

use nalgebra::{DMatrix, DVector};

/// A value with its first and second derivative with respect to the curve's argument.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Jet {
    pub value: f64,
    pub d1: f64,
    pub d2: f64,
}

/// A periodic cubic spline of period 1 through key points `(phase, value)`.
#[derive(Clone, Debug)]
pub struct PeriodicCurve {
    phases: Vec<f64>,
    values: Vec<f64>,
    /// Second derivative at each key point.
    second: Vec<f64>,
    mean: f64,
}

impl PeriodicCurve {
    /// Key points with strictly increasing phases in `[0, 1)`; at least three.
    pub fn new(points: &[(f64, f64)]) -> Self {
        let n = points.len();
        assert!(n >= 3, "a periodic curve needs at least three key points");
        let phases: Vec<f64> = points.iter().map(|p| p.0).collect();
        let values: Vec<f64> = points.iter().map(|p| p.1).collect();
        assert!(phases[0] >= 0.0 && phases[n - 1] < 1.0, "phases must lie in [0, 1)");
        assert!(phases.windows(2).all(|w| w[1] > w[0]), "phases must increase strictly");
        // Interval i runs from key point i to key point i+1 (the last one wraps to 1 + phases[0]).
        let h: Vec<f64> =
            (0..n).map(|i| if i + 1 < n { phases[i + 1] - phases[i] } else { 1.0 + phases[0] - phases[i] }).collect();
        let slope = |i: usize| (values[(i + 1) % n] - values[i]) / h[i];
        // The cyclic tridiagonal system for the second derivatives; n is a dozen or two, so a
        // dense solve is simplest.
        let mut a = DMatrix::<f64>::zeros(n, n);
        let mut rhs = DVector::<f64>::zeros(n);
        for i in 0..n {
            let prev = (i + n - 1) % n;
            a[(i, prev)] += h[prev];
            a[(i, i)] += 2.0 * (h[prev] + h[i]);
            a[(i, (i + 1) % n)] += h[i];
            rhs[i] = 6.0 * (slope(i) - slope(prev));
        }
        let second: Vec<f64> = a.lu().solve(&rhs).expect("periodic spline system is regular").iter().copied().collect();
        let mean = (0..n)
            .map(|i| {
                let j = (i + 1) % n;
                h[i] * (values[i] + values[j]) / 2.0 - h[i].powi(3) * (second[i] + second[j]) / 24.0
            })
            .sum();
        Self { phases, values, second, mean }
    }

    /// The mean over one period.
    pub fn mean(&self) -> f64 {
        self.mean
    }

    /// Value and derivatives (per unit phase) at `phase` (any real number; period 1).
    pub fn eval(&self, phase: f64) -> Jet {
        let n = self.phases.len();
        let mut x = phase - phase.floor();
        if x < self.phases[0] {
            x += 1.0;
        }
        // The last key point at or before x; x ≥ phases[0] here, so one exists.
        let i = self.phases.partition_point(|&p| p <= x) - 1;
        let j = (i + 1) % n;
        let x1 = if j == 0 { 1.0 + self.phases[0] } else { self.phases[j] };
        cubic_piece(self.phases[i], x1, self.values[i], self.values[j], self.second[i], self.second[j], x)
    }
}

/// The cubic piece of a spline on `[x0, x1]` in second-derivative form, at `x`.
fn cubic_piece(x0: f64, x1: f64, y0: f64, y1: f64, m0: f64, m1: f64, x: f64) -> Jet {
    let h = x1 - x0;
    let b = (x - x0) / h;
    let a = 1.0 - b;
    Jet {
        value: a * y0 + b * y1 + ((a * a * a - a) * m0 + (b * b * b - b) * m1) * h * h / 6.0,
        d1: (y1 - y0) / h - (3.0 * a * a - 1.0) / 6.0 * h * m0 + (3.0 * b * b - 1.0) / 6.0 * h * m1,
        d2: a * m0 + b * m1,
    }
}

/// A natural cubic spline through `values` at `start + k·spacing`, held at its end values'
/// linear continuation outside (callers give knots well beyond the span they use).
#[derive(Clone, Debug)]
pub struct UniformSpline {
    start: f64,
    spacing: f64,
    values: Vec<f64>,
    second: Vec<f64>,
    /// Integral from `start` to each knot.
    cumulative: Vec<f64>,
}

impl UniformSpline {
    pub fn new(start: f64, spacing: f64, values: Vec<f64>) -> Self {
        let n = values.len();
        assert!(n >= 3 && spacing > 0.0, "a uniform spline needs three knots and a positive spacing");
        // Natural end conditions (zero second derivative); Thomas algorithm on the interior.
        let mut second = vec![0.0; n];
        let m = n - 2;
        let mut diag = vec![4.0; m];
        let mut rhs: Vec<f64> =
            (1..n - 1).map(|i| 6.0 * (values[i + 1] - 2.0 * values[i] + values[i - 1]) / (spacing * spacing)).collect();
        for k in 1..m {
            let w = 1.0 / diag[k - 1];
            diag[k] -= w;
            rhs[k] -= w * rhs[k - 1];
        }
        for k in (0..m).rev() {
            let next = if k + 1 < m { second[k + 2] } else { 0.0 };
            second[k + 1] = (rhs[k] - next) / diag[k];
        }
        let mut cumulative = vec![0.0; n];
        for i in 1..n {
            cumulative[i] = cumulative[i - 1] + spacing * (values[i - 1] + values[i]) / 2.0
                - spacing.powi(3) * (second[i - 1] + second[i]) / 24.0;
        }
        Self { start, spacing, values, second, cumulative }
    }

    /// The piece holding `x` and the position in it (clamped to the knot range).
    fn locate(&self, x: f64) -> (usize, f64) {
        let n = self.values.len();
        let u = ((x - self.start) / self.spacing).clamp(0.0, (n - 1) as f64);
        let i = (u.floor() as usize).min(n - 2);
        (i, self.start + i as f64 * self.spacing)
    }

    pub fn eval(&self, x: f64) -> Jet {
        let (i, x0) = self.locate(x);
        let s = &self;
        cubic_piece(x0, x0 + s.spacing, s.values[i], s.values[i + 1], s.second[i], s.second[i + 1], x)
    }

    /// ∫ from the first knot to `x`.
    pub fn integral(&self, x: f64) -> f64 {
        let (i, x0) = self.locate(x);
        let h = self.spacing;
        let b = (x - x0) / h;
        let a1 = 1.0 - b;
        let (y0, y1, m0, m1) = (self.values[i], self.values[i + 1], self.second[i], self.second[i + 1]);
        self.cumulative[i]
            + h * (y0 * (b - b * b / 2.0)
                + y1 * b * b / 2.0
                + h * h / 6.0
                    * (m0 * (-a1.powi(4) / 4.0 + a1 * a1 / 2.0 - 0.25) + m1 * (b.powi(4) / 4.0 - b * b / 2.0)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn periodic_curve_interpolates_is_smooth_across_the_wrap_and_has_the_right_mean() {
        let pts: Vec<(f64, f64)> = (0..12).map(|k| (k as f64 / 12.0 + 0.01, (k as f64 * 0.7).sin() * 10.0)).collect();
        let c = PeriodicCurve::new(&pts);
        for (p, v) in &pts {
            assert!((c.eval(*p).value - v).abs() < 1e-9);
            assert!((c.eval(*p + 3.0).value - v).abs() < 1e-9);
        }
        // Continuity of value, slope and curvature at key points (including the wrap).
        let tiny = 1e-11;
        for x in [0.01, 1.0 / 12.0 + 0.01, 11.0 / 12.0 + 0.01] {
            let (l, r) = (c.eval(x - tiny), c.eval(x + tiny));
            assert!((l.value - r.value).abs() < 1e-8 && (l.d1 - r.d1).abs() < 1e-6 && (l.d2 - r.d2).abs() < 1e-4);
        }
        // The derivatives are those of the value.
        let eps = 1e-6;
        for x in [0.0, 0.005, 0.0105, 0.5, 0.93, 0.999] {
            let (l, r, j) = (c.eval(x - eps), c.eval(x + eps), c.eval(x));
            assert!(((r.value - l.value) / (2.0 * eps) - j.d1).abs() < 1e-6 * (1.0 + j.d1.abs()));
            assert!(((r.d1 - l.d1) / (2.0 * eps) - j.d2).abs() < 1e-4 * (1.0 + j.d2.abs()));
        }
        let n = 100_000;
        let mean = (0..n).map(|k| c.eval(k as f64 / n as f64).value).sum::<f64>() / n as f64;
        assert!((mean - c.mean()).abs() < 1e-6);
    }

    #[test]
    fn a_sine_sampled_densely_is_reproduced() {
        let pts: Vec<(f64, f64)> =
            (0..40).map(|k| (k as f64 / 40.0, (std::f64::consts::TAU * k as f64 / 40.0).sin())).collect();
        let c = PeriodicCurve::new(&pts);
        let j = c.eval(0.123);
        let w = std::f64::consts::TAU;
        assert!((j.value - (w * 0.123).sin()).abs() < 1e-5);
        assert!((j.d1 - w * (w * 0.123).cos()).abs() < 1e-3);
        assert!((j.d2 + w * w * (w * 0.123).sin()).abs() < 0.1);
    }

    #[test]
    fn uniform_spline_integral_matches_quadrature_and_derivatives_match_differences() {
        let s = UniformSpline::new(-1.0, 0.5, vec![1.0, 1.2, 0.9, 1.1, 1.0, 0.95, 1.05]);
        for (k, v) in [1.0, 1.2, 0.9, 1.1].iter().enumerate() {
            assert!((s.eval(-1.0 + 0.5 * k as f64).value - v).abs() < 1e-12);
        }
        let x = 1.37;
        let n = 20_000;
        let h = (x + 1.0) / n as f64;
        let quad: f64 = (0..n).map(|k| s.eval(-1.0 + (k as f64 + 0.5) * h).value * h).sum();
        assert!((quad - s.integral(x)).abs() < 1e-8, "{quad} vs {}", s.integral(x));
        let eps = 1e-6;
        let j = s.eval(0.3);
        assert!(((s.eval(0.3 + eps).value - s.eval(0.3 - eps).value) / (2.0 * eps) - j.d1).abs() < 1e-6);
        assert!(((s.eval(0.3 + eps).d1 - s.eval(0.3 - eps).d1) / (2.0 * eps) - j.d2).abs() < 1e-4);
    }
}
