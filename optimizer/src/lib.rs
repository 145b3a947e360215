//! kftune's computational core.
//!
//! Everything that turns a recorded walking trial into tuned Kalman-filter parameters,
//! validation metrics and statistics lives here, with no knowledge of HTTP or SQL. Data
//! flows one way through the modules:
//!
//! [`trial`] (model, import, validation) → [`calibration`] (raw counts → physical units) →
//! [`inputs`] (accelerometer angle, integrated gyro angle, reliability, joint model) →
//! [`filters`] (Local, Matricial, Markovian, baselines) → [`metrics`] → [`ga`] (tuning) →
//! [`study`] (the paper's protocol, Table 1) → [`stats`] (repeated-measures ANOVA).
//!
//! [`simulate`] produces physically faithful synthetic trials in the on-disk form that
//! [`trial::import`] reads; [`numeric`] holds the small numerical tools (spline, RNG) the
//! others share.

// Comparisons written `!(a > b)` are deliberate: they are true for NaN as well.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
// The kernels and matrix code index several arrays with one loop variable on purpose.
#![allow(clippy::needless_range_loop)]

pub mod calibration;
pub mod filters;
pub mod ga;
pub mod inputs;
pub mod metrics;
pub mod numeric;
pub mod protocol;
pub mod simulate;
pub mod stats;
pub mod study;
pub mod trial;

/// Standard gravity, used only to convert accelerations given in g to m/s².
/// The reliability test uses its own configurable `g` (SPEC §5), 9.81 by default.
pub const STANDARD_GRAVITY: f64 = 9.80665;
