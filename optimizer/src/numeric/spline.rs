//! Not-a-knot cubic-spline interpolation, the rule Matlab's `spline` uses and the paper
//! applied to resample 1 kHz potentiometer and 100 Hz optical data to the IMU clock.
//!
//! Not-a-knot (third derivative continuous at the second and the second-to-last knot)
//! reproduces any cubic polynomial exactly, which is what the tests check.

/// A cubic spline through `(x, y)` with strictly increasing `x`, evaluated by [`CubicSpline::eval`].
#[derive(Clone, Debug)]
pub struct CubicSpline {
    x: Vec<f64>,
    y: Vec<f64>,
    /// First derivative at each knot; together with `y` it fixes each cubic piece.
    slope: Vec<f64>,
}

impl CubicSpline {
    /// Fit the spline. `x` must be strictly increasing and finite, with `x.len() == y.len() >= 2`
    /// (callers validate this and report problems; here it is a precondition).
    /// Two points give a line and three a parabola, as in Matlab.
    pub fn new(x: &[f64], y: &[f64]) -> Self {
        assert_eq!(x.len(), y.len(), "spline needs as many x as y");
        assert!(x.len() >= 2, "spline needs at least two points");
        let n = x.len();
        let h: Vec<f64> = x.windows(2).map(|w| w[1] - w[0]).collect();
        let d: Vec<f64> = (0..n - 1).map(|i| (y[i + 1] - y[i]) / h[i]).collect();
        let slope = match n {
            2 => vec![d[0], d[0]],
            3 => {
                // The parabola through three points, its slopes at the knots.
                let c2 = (d[1] - d[0]) / (x[2] - x[0]);
                let s0 = d[0] - c2 * h[0];
                vec![s0, s0 + 2.0 * c2 * h[0], s0 + 2.0 * c2 * (x[2] - x[0])]
            }
            _ => not_a_knot_slopes(&h, &d),
        };
        Self { x: x.to_vec(), y: y.to_vec(), slope }
    }

    /// The first and last knot.
    pub fn domain(&self) -> (f64, f64) {
        (self.x[0], self.x[self.x.len() - 1])
    }

    /// The spline at `t`; outside the knots the end pieces are extended.
    pub fn eval(&self, t: f64) -> f64 {
        let i = match self.x.partition_point(|&xi| xi <= t) {
            0 => 0,
            p => (p - 1).min(self.x.len() - 2),
        };
        self.eval_piece(i, t)
    }

    /// The spline at each of `ts`, which must be non-decreasing (one pass over the knots).
    pub fn eval_sorted(&self, ts: &[f64]) -> Vec<f64> {
        let last = self.x.len() - 2;
        let mut i = 0;
        ts.iter()
            .map(|&t| {
                while i < last && self.x[i + 1] <= t {
                    i += 1;
                }
                self.eval_piece(i, t)
            })
            .collect()
    }

    fn eval_piece(&self, i: usize, t: f64) -> f64 {
        // Cubic Hermite form on [x_i, x_{i+1}].
        let h = self.x[i + 1] - self.x[i];
        let u = (t - self.x[i]) / h;
        let (y0, y1) = (self.y[i], self.y[i + 1]);
        let (m0, m1) = (self.slope[i] * h, self.slope[i + 1] * h);
        let u2 = u * u;
        let u3 = u2 * u;
        (2.0 * u3 - 3.0 * u2 + 1.0) * y0 + (u3 - 2.0 * u2 + u) * m0 + (-2.0 * u3 + 3.0 * u2) * y1 + (u3 - u2) * m1
    }
}

/// Slopes of the not-a-knot spline (n >= 4) from the interval widths `h` and divided
/// differences `d`, by solving its tridiagonal system with the Thomas algorithm.
fn not_a_knot_slopes(h: &[f64], d: &[f64]) -> Vec<f64> {
    let n = h.len() + 1;
    let (mut sub, mut diag, mut sup, mut rhs) = (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    // First row: third derivative continuous at x_1.
    let x31 = h[0] + h[1];
    diag[0] = h[1];
    sup[0] = x31;
    rhs[0] = ((h[0] + 2.0 * x31) * h[1] * d[0] + h[0] * h[0] * d[1]) / x31;
    // Interior rows: second derivative continuous.
    for i in 1..n - 1 {
        sub[i] = h[i];
        diag[i] = 2.0 * (h[i - 1] + h[i]);
        sup[i] = h[i - 1];
        rhs[i] = 3.0 * (h[i] * d[i - 1] + h[i - 1] * d[i]);
    }
    // Last row: third derivative continuous at x_{n-2}.
    let xn = h[n - 3] + h[n - 2];
    sub[n - 1] = xn;
    diag[n - 1] = h[n - 3];
    rhs[n - 1] = (h[n - 2] * h[n - 2] * d[n - 3] + (2.0 * xn + h[n - 2]) * h[n - 3] * d[n - 2]) / xn;
    // Thomas algorithm.
    for i in 1..n {
        let w = sub[i] / diag[i - 1];
        diag[i] -= w * sup[i - 1];
        rhs[i] -= w * rhs[i - 1];
    }
    let mut s = vec![0.0; n];
    s[n - 1] = rhs[n - 1] / diag[n - 1];
    for i in (0..n - 1).rev() {
        s[i] = (rhs[i] - sup[i] * s[i + 1]) / diag[i];
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cubic(t: f64) -> f64 {
        0.3 * t * t * t - 1.7 * t * t + 0.25 * t - 4.0
    }

    #[test]
    fn reproduces_a_cubic_on_an_irregular_grid() {
        let x: Vec<f64> = (0..40).map(|i| i as f64 * 0.1 + 0.013 * ((i * 7 % 5) as f64)).collect();
        let y: Vec<f64> = x.iter().map(|&t| cubic(t)).collect();
        let s = CubicSpline::new(&x, &y);
        for k in 0..500 {
            let t = x[0] + (x[39] - x[0]) * k as f64 / 499.0;
            assert!((s.eval(t) - cubic(t)).abs() < 1e-9, "t={t}");
        }
        let ts: Vec<f64> = (0..100).map(|k| 0.05 + k as f64 * 0.038).collect();
        for (t, v) in ts.iter().zip(s.eval_sorted(&ts)) {
            assert!((v - cubic(*t)).abs() < 1e-9);
        }
    }

    #[test]
    fn passes_through_the_knots() {
        let x: Vec<f64> = (0..10).map(|i| i as f64).collect();
        let y: Vec<f64> = x.iter().map(|t| (t * 1.3).sin()).collect();
        let s = CubicSpline::new(&x, &y);
        for (xi, yi) in x.iter().zip(&y) {
            assert_eq!(s.eval(*xi), *yi);
        }
    }

    #[test]
    fn small_cases_are_line_and_parabola() {
        let s = CubicSpline::new(&[0.0, 2.0], &[1.0, 5.0]);
        assert!((s.eval(0.5) - 2.0).abs() < 1e-15);
        let p = |t: f64| 2.0 * t * t - t + 3.0;
        let s = CubicSpline::new(&[0.0, 1.0, 3.0], &[p(0.0), p(1.0), p(3.0)]);
        for t in [0.2, 1.5, 2.9] {
            assert!((s.eval(t) - p(t)).abs() < 1e-12);
        }
    }

    #[test]
    fn downsampling_a_smooth_signal_is_accurate() {
        // 1 kHz samples of a 1 Hz sine, read at 50 Hz: the error of a cubic spline is ~h^4.
        let x: Vec<f64> = (0..2001).map(|i| i as f64 * 1e-3).collect();
        let y: Vec<f64> = x.iter().map(|t| (std::f64::consts::TAU * t).sin()).collect();
        let s = CubicSpline::new(&x, &y);
        let ts: Vec<f64> = (0..100).map(|k| k as f64 * 0.02 + 0.0037).collect();
        for (t, v) in ts.iter().zip(s.eval_sorted(&ts)) {
            assert!((v - (std::f64::consts::TAU * t).sin()).abs() < 1e-10);
        }
    }
}
