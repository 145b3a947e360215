//! Tail probabilities and quantiles of the F, χ² and t distributions, from statrs.
//!
//! Upper tails are taken from the survival functions rather than as 1 − cdf, so small
//! p-values keep their relative precision. Non-finite statistics (an F with zero error
//! variance) map to the limits instead of panicking.

use statrs::distribution::{ChiSquared, ContinuousCDF, FisherSnedecor, StudentsT};

/// P(F(df1, df2) > f).
pub(crate) fn f_upper_tail(f: f64, df1: f64, df2: f64) -> f64 {
    if f.is_nan() || !(df1 > 0.0 && df2 > 0.0) {
        return f64::NAN;
    }
    if f == f64::INFINITY {
        return 0.0;
    }
    match FisherSnedecor::new(df1, df2) {
        Ok(dist) => dist.sf(f),
        Err(_) => f64::NAN,
    }
}

/// P(χ²(df) > x).
pub(crate) fn chi_square_upper_tail(x: f64, df: f64) -> f64 {
    if x.is_nan() {
        return f64::NAN;
    }
    if x == f64::INFINITY {
        return 0.0;
    }
    match ChiSquared::new(df) {
        Ok(dist) => dist.sf(x),
        Err(_) => f64::NAN,
    }
}

/// Two-sided p of a t statistic: P(|T(df)| > |t|).
pub(crate) fn t_two_sided_p(t: f64, df: f64) -> f64 {
    if t.is_nan() {
        return f64::NAN;
    }
    if t.is_infinite() {
        return 0.0;
    }
    match StudentsT::new(0.0, 1.0, df) {
        Ok(dist) => (2.0 * dist.sf(t.abs())).min(1.0),
        Err(_) => f64::NAN,
    }
}

/// The `prob` quantile of t(df) (statrs inverts the regularised incomplete beta function;
/// checked against 40-digit values to ~1e-13 below).
pub(crate) fn t_quantile(prob: f64, df: f64) -> f64 {
    match StudentsT::new(0.0, 1.0, df) {
        Ok(dist) => dist.inverse_cdf(prob),
        Err(_) => f64::NAN,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn t_quantiles_match_tables() {
        // Reference quantiles computed with mpmath at 40 digits.
        assert!((t_quantile(0.975, 9.0) - 2.262_157_162_798_205).abs() < 1e-13);
        assert!((t_quantile(0.975, 35.0) - 2.030_107_928_250_343).abs() < 1e-12);
        assert!((t_quantile(0.025, 4.0) + 2.776_445_105_197_794).abs() < 1e-13);
        assert!((t_quantile(0.975, 3.0) - 3.182_446_305_283_708).abs() < 1e-13);
        let dist = StudentsT::new(0.0, 1.0, 7.0).unwrap();
        let tail = 0.05 / 12.0;
        assert!((dist.sf(t_quantile(1.0 - tail, 7.0)) / tail - 1.0).abs() < 1e-12);
    }

    #[test]
    fn two_sided_t_p_matches_tables() {
        // At the 97.5% quantile the two-sided p is 0.05.
        assert!((t_two_sided_p(2.262_157_162_798_205, 9.0) - 0.05).abs() < 1e-15);
        assert_eq!(t_two_sided_p(f64::INFINITY, 3.0), 0.0);
    }

    #[test]
    fn upper_tails_at_the_limits() {
        assert_eq!(f_upper_tail(f64::INFINITY, 2.0, 10.0), 0.0);
        assert!(f_upper_tail(f64::NAN, 2.0, 10.0).is_nan());
        assert!((f_upper_tail(0.0, 2.0, 10.0) - 1.0).abs() < 1e-15);
        assert!((chi_square_upper_tail(5.991464547107979, 2.0) - 0.05).abs() < 1e-14);
    }
}
