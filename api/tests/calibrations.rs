//! `POST /api/calibrations`: a simulated session fits to the same file `fit_session` gives,
//! with residuals per section; a bad session is a 422 listing every problem; bad settings
//! name their field. Nothing is stored either way.

mod common;

use common::*;
use optimizer::calibration::{FitOptions, Protocol, fit_session};
use optimizer::numeric::SeededRng;
use optimizer::simulate::calibrations::{SensorSpec, true_model};
use optimizer::simulate::sessions::{SessionSpec, record_session, session_csv};
use serde_json::json;

fn simulated(protocol: Protocol) -> (optimizer::calibration::Session, SessionSpec) {
    let mut rng = SeededRng::derived(3, &["test", "api_calibration"]);
    let mut model = true_model(&SensorSpec::default(), &mut rng);
    model.gyroscope.rate_correction = optimizer::calibration::RateCorrection::None;
    let spec = SessionSpec::new(protocol, 4);
    (record_session(&model, &spec), spec)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_fits_to_the_library_s_file_with_residuals_per_section() {
    let app = spawn_app().await;
    let (session, spec) = simulated(Protocol::Ferraris);
    let body = json!({"protocol": "ferraris", "session_csv": session_csv(&session), "sample_rate_hz": 200.0,
                      "session_name": "wheel.csv", "imu": "thigh", "fitted_at": "2026-12-18"});
    let (status, fitted) = app.post_json("/api/calibrations", &body).await;
    assert_eq!(status, 200, "{fitted}");
    let options = FitOptions { imu: "thigh".into(), fitted_at: "2026-12-18".into(), ..FitOptions::default() }
        .with_settings(&spec.settings());
    let mut reparsed =
        optimizer::calibration::session::parse_session_csv(session_csv(&session).as_bytes(), "wheel.csv", 200.0)
            .unwrap();
    reparsed.settings = Default::default();
    let mut expected = fit_session(&reparsed, Protocol::Ferraris, &options).unwrap().file;
    expected.provenance.fitted_by = "kftune service (POST /api/calibrations)".into();
    assert_eq!(fitted["calibration"], serde_json::to_value(&expected).unwrap());
    let sections = fitted["sections"].as_array().unwrap();
    assert_eq!(sections.len(), 9, "{fitted}");
    let x_rot = sections.iter().find(|s| s["label"] == "x_rot").unwrap();
    assert_eq!(x_rot["kind"], "rotation");
    assert!(x_rot["residuals"]["angle_error_deg"].as_f64().unwrap().abs() < 1e-6, "{x_rot}");
    assert!(fitted["residuals"]["static.gravity_norm_error_m_s2_rms"].is_number(), "{fitted}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bad_session_lists_every_problem_and_bad_settings_name_their_field() {
    let app = spawn_app().await;
    let (session, _) = simulated(Protocol::Ferraris);
    let csv = session_csv(&session).replace("\ny_a,", "\nwobble,");
    let body = json!({"protocol": "ferraris", "session_csv": csv, "sample_rate_hz": 200.0});
    let (status, error) = app.post_json("/api/calibrations", &body).await;
    assert_eq!(status, 422, "{error}");
    assert_eq!(error["error"]["code"], "invalid_session");
    let messages: Vec<&str> =
        error["error"]["problems"].as_array().unwrap().iter().filter_map(|p| p["message"].as_str()).collect();
    assert!(messages.iter().any(|m| m.contains("unknown label \"wobble\"")), "{messages:?}");
    assert!(messages.iter().any(|m| m.contains("missing pose y_a")), "{messages:?}");
    let body =
        json!({"protocol": "wheel", "session_csv": "acc_x\n", "sample_rate_hz": 200.0, "rate_correction": "spline"});
    let (status, error) = app.post_json("/api/calibrations", &body).await;
    assert_eq!(status, 422, "{error}");
    let fields: Vec<&str> =
        error["error"]["problems"].as_array().unwrap().iter().filter_map(|p| p["field"].as_str()).collect();
    assert_eq!(fields, ["protocol", "rate_correction"], "{error}");
    let (status, error) = app.post_json("/api/calibrations", &json!({"protocol": "ferraris"})).await;
    assert_eq!(status, 400, "{error}");
    let (_, trials) = app.get_json("/api/trials").await;
    assert_eq!(trials.as_array().unwrap().len(), 0, "the test service starts empty and stores nothing");
}
