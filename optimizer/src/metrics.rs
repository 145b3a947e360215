//! Metrics of one evaluation (SPEC §7): per segment RMSE and mean absolute error (ME)
//! against the reference, and the fraction of steps whose update used the accelerometer.
//!
//! Samples where the reference has a gap (an occluded marker, NaN) are not scored: RMSE and
//! ME are over the samples that have a reference, and each score says what fraction of the
//! window that was ([`SegmentScore::scored_fraction`]).

use serde::{Deserialize, Serialize};

/// One segment's scores over a window.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct SegmentScore {
    /// √(mean (θ̂ − θ_ref)²), degrees.
    pub rmse_deg: f64,
    /// mean |θ̂ − θ_ref|, degrees.
    pub me_deg: f64,
    /// Fraction of scored steps whose update used this segment's accelerometer.
    pub accel_fraction: f64,
    /// Fraction of the window's samples that have a reference and so are in RMSE and ME
    /// (1 without reference gaps, and then left out of JSON).
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub scored_fraction: f64,
}

pub(crate) fn one() -> f64 {
    1.0
}

pub(crate) fn is_one(x: &f64) -> bool {
    *x == 1.0
}

/// The scores of one evaluation (one filter, one window, one parameter vector).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Evaluation {
    pub segments: Vec<SegmentScore>,
    /// Mean over segments of the RMSE: the GA's fitness.
    pub mean_rmse_deg: f64,
    /// The filter's accelerometer use: for per-segment filters (Local, complementary) the
    /// mean over segments, for the cooperative filters the fraction of steps with any
    /// accelerometer row in the update.
    pub accel_fraction: f64,
}

impl Evaluation {
    pub fn from_segments(segments: Vec<SegmentScore>, accel_fraction: f64) -> Self {
        let mean_rmse_deg = segments.iter().map(|s| s.rmse_deg).sum::<f64>() / segments.len() as f64;
        Self { segments, mean_rmse_deg, accel_fraction }
    }
}

/// Root-mean-square difference of two equally long series.
pub fn rmse(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "rmse needs equally long series");
    (a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>() / a.len() as f64).sqrt()
}

/// Mean absolute difference of two equally long series.
pub fn mean_abs_error(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "mean_abs_error needs equally long series");
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum::<f64>() / a.len() as f64
}
