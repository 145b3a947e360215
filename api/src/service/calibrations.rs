//! Calibrations: fit a calibration file from an uploaded session (SPEC §15); nothing is
//! stored. The checks name the request's fields; the session's own problems name its rows.

use optimizer::calibration::session::{SessionSettings, parse_session_csv};
use optimizer::calibration::{FitOptions, Protocol, RateForm, fit_session};
use optimizer::trial::{Problem, Problems};

use crate::error::ApiError;
use crate::routes::calibrations::{CalibrationFitted, CalibrationRequest};

/// Fit the session of `request`. The fit is CPU work (a multipose session runs a
/// least-squares solver), so it runs off the async runtime.
pub(crate) async fn fit(request: CalibrationRequest) -> Result<CalibrationFitted, ApiError> {
    tokio::task::spawn_blocking(move || fit_request(&request))
        .await
        .map_err(|e| ApiError::Internal(format!("the fit did not finish: {e}")))?
}

/// Everything a request asks for, checked; each problem names its field of the request.
fn options(r: &CalibrationRequest) -> Result<(Protocol, FitOptions), Vec<Problem>> {
    let mut problems = Problems::new();
    let protocol = Protocol::parse(&r.protocol);
    if protocol.is_none() {
        problems.field(
            "request",
            "protocol",
            format!("expected ferraris, turntable, multipose or temperature, found {:?}", r.protocol),
        );
    }
    let rate_form = match r.rate_correction.as_deref() {
        None | Some("table") => RateForm::Table,
        Some("polynomial") => RateForm::OddPolynomial { degree: r.polynomial_degree.unwrap_or(3) },
        Some(other) => {
            problems.field("request", "rate_correction", format!("expected table or polynomial, found {other:?}"));
            RateForm::Table
        }
    };
    if !problems.is_empty() {
        return Err(problems.into_vec());
    }
    let settings = SessionSettings {
        imu: r.imu.clone(),
        rotation_angle_deg: r.rotation_angle_deg,
        gravity_m_s2: r.gravity_m_s2,
        reference_temperature_c: r.reference_temperature_c,
        full_scale_counts: r.full_scale_counts,
    };
    let options = FitOptions {
        group: r.group.clone(),
        rate_form,
        fitted_by: "kftune service (POST /api/calibrations)".into(),
        fitted_at: r.fitted_at.clone().unwrap_or_default(),
        ..FitOptions::default()
    }
    .with_settings(&settings);
    Ok((protocol.expect("checked"), options))
}

/// Parse, check and fit one request: the service function behind the handler.
fn fit_request(r: &CalibrationRequest) -> Result<CalibrationFitted, ApiError> {
    let (protocol, options) = options(r).map_err(ApiError::invalid_session)?;
    let name = r.session_name.clone().unwrap_or_else(|| "upload.csv".into());
    let session =
        parse_session_csv(r.session_csv.as_bytes(), &name, r.sample_rate_hz).map_err(ApiError::invalid_session)?;
    let fit = fit_session(&session, protocol, &options).map_err(ApiError::invalid_session)?;
    let residuals =
        fit.file.provenance.residuals.iter().filter(|(k, _)| !k.contains('@')).map(|(k, v)| (k.clone(), *v)).collect();
    Ok(CalibrationFitted { calibration: fit.file, sections: fit.sections, residuals })
}
