//! IMU calibration files and the conversion of raw counts to physical units (SPEC §4).
//!
//! Per IMU, linear sensor models with a linear temperature model:
//!
//! * accelerometer: `a = M_a(T) · (u_a − b_a(T))`
//! * gyroscope: `ω = r( M_g(T) · (u_g − b_g(T) − G · a) )`
//! * `b(T) = b₀ + b₁ (T − T₀)`, `M(T) = M₀ + M₁ (T − T₀)`
//!
//! `u` are raw counts, `a` is in m/s², `ω` in deg/s, `G` (g-sensitivity) in counts per m/s²,
//! and `r` is the per-axis velocity-dependent gyroscope correction of the complex protocol.
//! [`file`] is the versioned JSON schema (documented field by field in
//! `docs/calibration-format.md`), [`convert`] the pure conversion and its inverse (which the
//! simulator uses to make raw counts from true physical signals).
//!
//! Fitting from calibration sessions (SPEC §15): [`session`] reads a session and finds its
//! sections, [`fit`] checks it against a protocol and writes the file; one module per
//! protocol — [`ferraris`], [`turntable`], [`multipose`] (on [`least_squares`]) and
//! [`temperature`]; [`crate::simulate::sessions`] records simulated sessions from true sensor
//! models.

pub mod convert;
pub mod ferraris;
pub mod file;
pub mod fit;
pub mod least_squares;
pub mod multipose;
pub mod session;
pub mod temperature;
pub mod turntable;

pub use convert::{convert_trial, physical_signals};
pub use file::{
    CALIBRATION_FORMAT_VERSION, CalibrationFile, CalibrationUnits, GyroscopeModel, ImuCalibration, LinearSensorModel,
    Provenance, RateCorrection,
};
pub use fit::{Fit, FitOptions, Protocol, RateForm, SectionResidual, fit_session, with_temperature_terms};
pub use session::{Session, read_session};
