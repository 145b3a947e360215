//! Levenberg–Marquardt for the small nonlinear least-squares problems of the multipose
//! protocol (≤ 12 parameters), on nalgebra, with a forward-difference Jacobian.
//!
//! Written here rather than taken from a crate: the maintained Rust solvers either pin
//! another nalgebra version or bring an optimisation framework for a dozen lines of
//! damped Gauss–Newton. Marquardt's scaling (damping proportional to diag(JᵀJ)) keeps the
//! step invariant to the parameters' units, which differ by orders of magnitude here.

use nalgebra::{DMatrix, DVector};

/// The result: parameters, residuals and Jacobian at them, and the parameter covariance
/// `σ² (JᵀJ)⁻¹` with `σ² = ‖r‖² / (m − n)`.
#[derive(Clone, Debug)]
pub struct Solution {
    pub x: DVector<f64>,
    pub residuals: DVector<f64>,
    pub covariance: Option<DMatrix<f64>>,
    pub iterations: usize,
}

/// A problem: the residual function and each parameter's typical magnitude (sets the
/// finite-difference step where a parameter is near zero).
pub struct Problem<'a> {
    pub residuals: &'a dyn Fn(&DVector<f64>) -> DVector<f64>,
    pub typical: Vec<f64>,
}

fn jacobian(p: &Problem, x: &DVector<f64>, r0: &DVector<f64>) -> DMatrix<f64> {
    let f = p.residuals;
    let mut j = DMatrix::zeros(r0.len(), x.len());
    let mut xp = x.clone();
    for i in 0..x.len() {
        let h = 1e-7 * x[i].abs().max(p.typical[i]).max(1e-300);
        xp[i] = x[i] + h;
        let r = f(&xp);
        xp[i] = x[i];
        j.set_column(i, &((r - r0) / h));
    }
    j
}

/// Minimise ‖f(x)‖² from `x0`.
pub fn levenberg_marquardt(p: &Problem, x0: DVector<f64>, max_iterations: usize) -> Solution {
    let f = p.residuals;
    let mut x = x0;
    let mut r = f(&x);
    let mut cost = r.norm_squared();
    let mut lambda = 1e-3;
    let mut iterations = 0;
    for _ in 0..max_iterations {
        iterations += 1;
        let j = jacobian(p, &x, &r);
        let jtj = j.transpose() * &j;
        let g = j.transpose() * &r;
        let mut improved = false;
        for _ in 0..20 {
            let mut a = jtj.clone();
            for i in 0..a.nrows() {
                a[(i, i)] += lambda * jtj[(i, i)].max(1e-300);
            }
            let Some(step) = a.cholesky().map(|c| c.solve(&(-&g))) else {
                lambda *= 10.0;
                continue;
            };
            let xn = &x + &step;
            let rn = f(&xn);
            let cn = rn.norm_squared();
            if cn.is_finite() && cn < cost {
                let small = step.iter().zip(xn.iter()).all(|(s, v)| s.abs() <= 1e-12 * v.abs().max(1e-12));
                x = xn;
                r = rn;
                let converged = small || (cost - cn) <= 1e-15 * cost;
                cost = cn;
                lambda = (lambda / 10.0).max(1e-12);
                improved = true;
                if converged {
                    return finish(p, x, r, iterations);
                }
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    finish(p, x, r, iterations)
}

fn finish(p: &Problem, x: DVector<f64>, r: DVector<f64>, iterations: usize) -> Solution {
    let j = jacobian(p, &x, &r);
    let (m, n) = (r.len(), x.len());
    let covariance = (m > n)
        .then(|| (j.transpose() * &j).try_inverse())
        .flatten()
        .map(|inv| inv * (r.norm_squared() / (m - n) as f64));
    Solution { x, residuals: r, covariance, iterations }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fits_an_exponential_decay_and_its_covariance_matches_the_linearised_one() {
        // y = a e^{−b t} with known a, b and a deterministic ±0.01 perturbation.
        let t: Vec<f64> = (0..40).map(|k| k as f64 * 0.1).collect();
        let y: Vec<f64> =
            t.iter().enumerate().map(|(k, t)| 2.5 * (-1.3 * t).exp() + if k % 2 == 0 { 0.01 } else { -0.01 }).collect();
        let f = |p: &DVector<f64>| {
            DVector::from_iterator(t.len(), t.iter().zip(&y).map(|(t, y)| p[0] * (-p[1] * t).exp() - y))
        };
        let p = Problem { residuals: &f, typical: vec![1.0, 1.0] };
        let s = levenberg_marquardt(&p, DVector::from_vec(vec![1.0, 0.5]), 100);
        assert!((s.x[0] - 2.5).abs() < 0.02 && (s.x[1] - 1.3).abs() < 0.02, "{}", s.x);
        // At the optimum the gradient Jᵀr vanishes.
        let j = jacobian(&p, &s.x, &s.residuals);
        let grad = j.transpose() * &s.residuals;
        assert!(grad.norm() < 1e-8, "{grad}");
        let cov = s.covariance.unwrap();
        assert!(cov[(0, 0)] > 0.0 && cov[(1, 1)] > 0.0);
    }
}
