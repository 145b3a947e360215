//! `POST /api/calibrations`: fit a calibration file from an uploaded session (SPEC §15) and
//! return it with its residuals per section. Nothing is stored: the file is the response,
//! to be saved with a trial or kept by the caller.
//!
//! The request is JSON: the protocol, the session CSV as text (the columns `kftune
//! calibrate` reads) and its sample rate, plus the optional settings of a session
//! manifest. A bad session is a 422 listing every problem, as `kftune calibrate` prints them.
//! The fit itself is [`crate::service::calibrations`].

use std::collections::BTreeMap;

use axum::Json;
use axum::extract::State;
use optimizer::calibration::{CalibrationFile, SectionResidual};
use serde::{Deserialize, Serialize};

use crate::error::ApiError;
use crate::server::AppState;
use crate::service::calibrations;

/// A session to fit.
#[derive(Clone, Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CalibrationRequest {
    /// `ferraris`, `turntable`, `multipose` or `temperature`.
    pub protocol: String,
    /// The session CSV: `acc_x..z`, `gyr_x..z` in counts, optional `temperature_c` and `part`.
    pub session_csv: String,
    pub sample_rate_hz: f64,
    /// A name for the provenance (e.g. the file name) [default: `upload.csv`].
    #[serde(default)]
    pub session_name: Option<String>,
    /// The IMU's name in the file [default: `imu`].
    #[serde(default)]
    pub imu: Option<String>,
    /// The file's protocol group label [default: the protocol].
    #[serde(default)]
    pub group: Option<String>,
    /// Stated angle of each `*_rot` rotation, degrees, signed as the gyro reads it [default: −360].
    #[serde(default)]
    pub rotation_angle_deg: Option<f64>,
    /// [default: 9.81]
    #[serde(default)]
    pub gravity_m_s2: Option<f64>,
    /// [default: 25]
    #[serde(default)]
    pub reference_temperature_c: Option<f64>,
    /// [default: 32767]
    #[serde(default)]
    pub full_scale_counts: Option<f64>,
    /// Turntable correction: `table` (default) or `polynomial`.
    #[serde(default)]
    pub rate_correction: Option<String>,
    /// Odd degree of the polynomial correction [default: 3].
    #[serde(default)]
    pub polynomial_degree: Option<usize>,
    /// The provenance's `fitted_at` [default: empty].
    #[serde(default)]
    pub fitted_at: Option<String>,
}

/// The fitted file and how well it fits each section.
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct CalibrationFitted {
    /// The calibration file (docs/calibration-format.md), ready to save as JSON.
    #[schema(value_type = Object)]
    pub calibration: CalibrationFile,
    /// Per section: label, kind (`static`, `rotation`, `stage`, `motion`), sample range and
    /// residuals in the units their names state.
    #[schema(value_type = Vec<Object>)]
    pub sections: Vec<SectionResidual>,
    /// Summary residuals (RMS per kind and residual).
    pub residuals: BTreeMap<String, f64>,
}

/// Fit a calibration from a session.
#[utoipa::path(post, path = "/api/calibrations", tag = "calibrations",
    request_body = CalibrationRequest,
    responses(
        (status = 200, description = "The fitted calibration file and its residuals", body = CalibrationFitted),
        (status = 400, description = "Not JSON, or not this shape", body = crate::error::ErrorBody),
        (status = 413, description = "Larger than the body limit", body = crate::error::ErrorBody),
        (status = 422, description = "A bad session or setting (`invalid_session`): every problem, each naming where (file, row, column or field)", body = crate::error::ErrorBody),
    ))]
pub async fn create(
    State(_state): State<AppState>,
    request: Result<Json<CalibrationRequest>, axum::extract::rejection::JsonRejection>,
) -> Result<Json<CalibrationFitted>, ApiError> {
    let Json(request) = request.map_err(|e| ApiError::BadRequest(e.body_text()))?;
    Ok(Json(calibrations::fit(request).await?))
}
