//! The OpenAPI 3.1 document at `GET /api/openapi.json`.
//!
//! Paths and the service's own types come from utoipa derives (`#[utoipa::path]` on each
//! handler, `ToSchema` on the records). The optimizer's result types cannot derive
//! `ToSchema` — the optimizer crate knows nothing of HTTP — so their schemas are written
//! here by hand, field by field as they serialise, and the result endpoints' responses are
//! pointed at them. A test checks every path of the router appears in the document.

use std::sync::OnceLock;

use axum::Json;
use serde_json::{Value, json};
use utoipa::OpenApi;

use super::{calibrations, health, parameters, studies, trials};
use crate::error::{ErrorBody, ErrorDetail};
use crate::events::StudyEvent;
use crate::store::{GaRunRecord, Progress, RunStatus, StudyRecord, StudyState, TrialRecord};

#[derive(OpenApi)]
#[openapi(
    info(
        title = "kftune",
        description = "Tune and benchmark Kalman filters for sagittal-plane segment angles from IMUs: trials in, \
            studies run as durable jobs, results and statistics out. Errors: one JSON shape, \
            {\"error\": {\"code\", \"message\", \"problems\"}}. Access: loopback needs no credentials; \
            otherwise every request but /healthz needs `Authorization: Bearer <token>`. Without a token, requests \
            naming a foreign `Host` and writes from another `Origin` are refused (403). Every response has \
            an `x-request-id` header; a 500 body carries that id instead of the error's details.",
    ),
    paths(
        health::healthz,
        document,
        trials::create, trials::list, trials::get_one, trials::delete,
        studies::create, studies::list, studies::get_one, studies::delete, studies::events, studies::cancel, studies::runs,
        studies::result, studies::parameters, studies::results, studies::evaluations, studies::statistics,
        studies::convergence, studies::traces,
        parameters::list,
        calibrations::create,
    ),
    components(schemas(
        ErrorBody, ErrorDetail, TrialRecord, StudyRecord, StudyState, Progress, GaRunRecord, RunStatus, StudyEvent,
        studies::CreateStudyRequest, studies::StudyCreated, crate::service::traces::TraceResponse, crate::service::traces::SegmentTrace,
        parameters::TunedParameters, health::Health,
        calibrations::CalibrationRequest, calibrations::CalibrationFitted,
    )),
    modifiers(&BearerToken),
    tags(
        (name = "trials", description = "Submit, list, get and delete trials"),
        (name = "studies", description = "Start, follow and cancel studies"),
        (name = "results", description = "The parts of a completed study's result (the CLI's JSON)"),
        (name = "parameters", description = "Tuned parameters across studies"),
        (name = "health", description = "Liveness"),
        (name = "calibrations", description = "Fit a calibration file from a calibration session (nothing stored)"),
    ),
)]
struct ApiDoc;

struct BearerToken;

impl utoipa::Modify for BearerToken {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
        if let Some(components) = openapi.components.as_mut() {
            components.add_security_scheme(
                "bearer",
                SecurityScheme::Http(HttpBuilder::new().scheme(HttpAuthScheme::Bearer).build()),
            );
        }
    }
}

fn reference(name: &str) -> Value {
    json!({"$ref": format!("#/components/schemas/{name}")})
}

fn array_of(name: &str) -> Value {
    json!({"type": "array", "items": reference(name)})
}

fn object(properties: Value, required: &[&str], description: &str) -> Value {
    json!({"type": "object", "description": description, "properties": properties, "required": required})
}

/// Schemas of the optimizer's serde types, as they serialise.
fn optimizer_schemas() -> Vec<(&'static str, Value)> {
    let num = json!({"type": "number"});
    let int = json!({"type": "integer", "minimum": 0});
    let string = json!({"type": "string"});
    let filter = json!({"type": "string", "enum": ["local", "matricial", "markovian", "complementary", "complementary-pi", "soft", "local-rts", "matricial-rts"]});
    vec![
        (
            "Problem",
            object(
                json!({"file": string, "field": string, "column": string,
                       "rows": {"type": "array", "items": int, "description": "1-based rows, header = row 1 (first few)"},
                       "more_rows": int, "message": string}),
                &["file", "message"],
                "One problem found in a trial, as `kftune validate --json` lists it",
            ),
        ),
        (
            "ConfigProblem",
            object(
                json!({"field": string, "message": string}),
                &["field", "message"],
                "A problem with a study request, naming the field",
            ),
        ),
        (
            "StudyConfig",
            object(
                json!({
                    "filters": {"type": "array", "items": filter},
                    "calibrations": {"type": "array", "items": string, "description": "empty: all of the trial's"},
                    "seed": {"type": "integer", "minimum": 0},
                    "ga": {"type": "object", "description": "population, generations, tournament_size, crossover_probability, crossover_eta, mutation_probability, mutation_eta, elites, target, stagnation_generations, stagnation_tolerance, time_limit_s"},
                    "protocol": {"type": "object", "description": "trim_s, start_count, start_spacing_s, window_s, min_window_s"},
                    "initialisation": {"type": "string", "enum": ["cold", "warm"]},
                    "conventions": {"type": "object", "description": "unreliable (skip|zero), p0 {p_theta, p_b}, initial_angle, gravity, gating, integration"},
                    "bounds": {"type": "object", "description": "GA bounds per parameter"},
                    "tune_p_theta": {"type": "boolean"},
                    "statistics": {"type": "object", "description": "calibration_factor (by_group|all_levels), filters"},
                    "objective": {"type": "string", "enum": ["window", "pooled"], "description": "window: one GA run per optimisation window (the paper's); pooled: one per filter × calibration over every window"},
                    "restarts": {"type": "integer", "minimum": 1, "maximum": 64, "description": "GA runs per unit of work from derived seeds, the best kept"}
                }),
                &[],
                "Everything that defines a study besides its trials; every field optional (defaults as `kftune tune`)",
            ),
        ),
        (
            "ParameterSet",
            object(
                json!({"trial": string, "filter": filter, "calibration": string, "start": int,
                       "training_rmse_deg": num,
                       "values": {"type": "object", "description": "FilterParams: {filter, segments: [...], sigma2_e, zeta, p_theta} as the filter has them"},
                       "at_bounds": {"type": "array", "items": string, "description": "values on a bound that binds (the bound, not the data, decided them)"},
                       "insensitive_at_bounds": {"type": "array", "items": string, "description": "values on a bound the cost does not depend on"},
                       "stop": {"type": "string", "enum": ["generations", "target", "stagnation", "time", "cancelled"]},
                       "generations": int, "evaluations": int,
                       "restart": int, "kept": {"type": "boolean", "description": "the restart kept (best training fitness of its unit)"}}),
                &["trial", "filter", "calibration", "start", "training_rmse_deg", "values"],
                "One tuned parameter set (one GA run)",
            ),
        ),
        (
            "ResultRow",
            object(
                json!({"filter": {"type": "string", "description": "a filter or a baseline (gyro-only, accel-only, vqf)"},
                       "calibration": string, "segment": {"type": "string", "description": "a segment or `mean`"},
                       "rmse_deg_mean": num, "rmse_deg_sd": num, "me_deg_mean": num, "accel_fraction_mean": num, "n": int}),
                &["filter", "calibration", "segment", "rmse_deg_mean", "rmse_deg_sd", "me_deg_mean"],
                "Validation metrics aggregated over one method × calibration × segment",
            ),
        ),
        (
            "EvaluationRecord",
            object(
                json!({"trial": string, "filter": filter, "calibration": string, "opt_start": int, "val_start": int,
                       "segment": string, "rmse_deg": num, "me_deg": num, "accel_fraction": num}),
                &["filter", "calibration", "opt_start", "val_start", "segment", "rmse_deg", "me_deg", "accel_fraction"],
                "One validation of one parameter set on one segment",
            ),
        ),
        (
            "BaselineRecord",
            object(
                json!({"trial": string, "baseline": {"type": "string", "enum": ["gyro-only", "accel-only", "vqf"]},
                       "calibration": string, "val_start": int, "segment": string, "rmse_deg": num, "me_deg": num}),
                &["baseline", "calibration", "val_start", "segment", "rmse_deg", "me_deg"],
                "A baseline on one validation window and segment",
            ),
        ),
        (
            "Table1",
            object(
                json!({"columns": {"type": "array", "items": {"type": "object", "properties": {"method": string, "calibration": string, "group": string}}},
                       "rows": {"type": "array", "items": {"type": "object", "properties": {"label": string,
                           "cells": {"type": "array", "items": {"type": "object", "properties": {"mean": num, "sd": num}}}}}}}),
                &["columns", "rows"],
                "Table 1: rows = segments, mean, accel use; columns = method × calibration",
            ),
        ),
        (
            "StudyStatistics",
            object(
                json!({"subjects": {"type": "string", "enum": ["combinations", "trials"]},
                       "calibration_factor": {"type": "string", "enum": ["by_group", "all_levels"]},
                       "factors": {"type": "array", "items": string}, "filters": {"type": "array", "items": filter},
                       "anova": {"type": ["object", "null"], "description": "RmAnova: effects (F, df, p, partial η²), sphericity (Mauchly W, χ², p, GG/HF ε), marginal means with 95% CI, Bonferroni pairwise comparisons, notes"},
                       "unavailable": {"type": ["string", "null"]}, "notes": {"type": "array", "items": string}}),
                &["subjects", "factors", "filters", "notes"],
                "The repeated-measures ANOVA of the validation RMSEs (SPEC §8.2–8.3)",
            ),
        ),
        (
            "ConvergenceRecord",
            object(
                json!({"trial": string, "filter": filter, "calibration": string, "start": int,
                       "history": {"type": "array", "items": {"type": "object", "properties": {
                           "generation": int, "best_cost": {"type": ["number", "null"]}, "mean_cost": {"type": ["number", "null"]}, "evaluations": int}}}}),
                &["filter", "calibration", "start", "history"],
                "Best and mean cost per generation of one GA run",
            ),
        ),
        (
            "StudyResult",
            object(
                json!({"format_version": int, "config": reference("StudyConfig"),
                       "trials": {"type": "array", "items": {"type": "object", "description": "name, samples, sample_rate_hz, duration_s, segments, joints, calibrations, layout"}},
                       "parameters": array_of("ParameterSet"), "results": array_of("ResultRow"),
                       "evaluations": array_of("EvaluationRecord"), "baselines": array_of("BaselineRecord"),
                       "table1": reference("Table1"), "convergence": array_of("ConvergenceRecord"),
                       "statistics": reference("StudyStatistics"),
                       "verdict": {"type": "object", "description": "bootstrap_unit (window|trial), replicates, confidence; rows: filter, calibration, training_rmse_deg, validation_rmse_deg, gap_deg, ci_low_deg, ci_high_deg, restarts, restart_training_spread_deg, restart_validation_spread_deg; differences: kind (filter|calibration), within, a, b, difference_deg, ci_low_deg, ci_high_deg, resolved"},
                       "notes": {"type": "array", "items": string}}),
                &[
                    "format_version",
                    "config",
                    "trials",
                    "parameters",
                    "results",
                    "evaluations",
                    "baselines",
                    "table1",
                    "convergence",
                    "statistics",
                    "notes",
                ],
                "The whole result: the document `kftune tune --json` writes (SPEC §13)",
            ),
        ),
    ]
}

/// Point the result endpoints' JSON responses at the hand-written schemas.
fn result_responses() -> Vec<(&'static str, Value)> {
    let wrap = |pairs: &[(&str, Value)]| {
        let props: serde_json::Map<String, Value> = pairs.iter().map(|(k, v)| (k.to_string(), v.clone())).collect();
        json!({"type": "object", "properties": props, "required": pairs.iter().map(|(k, _)| *k).collect::<Vec<_>>()})
    };
    vec![
        ("/api/studies/{id}/result", reference("StudyResult")),
        ("/api/studies/{id}/parameters", wrap(&[("parameters", array_of("ParameterSet"))])),
        ("/api/studies/{id}/results", wrap(&[("results", array_of("ResultRow")), ("table1", reference("Table1"))])),
        (
            "/api/studies/{id}/evaluations",
            wrap(&[("evaluations", array_of("EvaluationRecord")), ("baselines", array_of("BaselineRecord"))]),
        ),
        ("/api/studies/{id}/statistics", wrap(&[("statistics", reference("StudyStatistics"))])),
        ("/api/studies/{id}/convergence", wrap(&[("convergence", array_of("ConvergenceRecord"))])),
    ]
}

/// The document as JSON (built once).
pub fn openapi_json() -> &'static Value {
    static DOC: OnceLock<Value> = OnceLock::new();
    DOC.get_or_init(|| {
        let mut doc = serde_json::to_value(ApiDoc::openapi()).expect("the OpenAPI document serialises");
        let schemas = &mut doc["components"]["schemas"];
        for (name, schema) in optimizer_schemas() {
            schemas[name] = schema;
        }
        for (path, schema) in result_responses() {
            doc["paths"][path]["get"]["responses"]["200"]["content"]["application/json"]["schema"] = schema;
        }
        // 422 bodies carry problems of these kinds.
        doc["components"]["schemas"]["ErrorDetail"]["properties"]["problems"]["items"] =
            json!({"oneOf": [reference("Problem"), reference("ConfigProblem")]});
        doc["components"]["schemas"]["CreateStudyRequest"]["properties"]["config"] =
            json!({"oneOf": [reference("StudyConfig"), {"type": "null"}]});
        doc["paths"]["/api/studies"]["post"]["requestBody"]["content"]["application/json"]["example"] =
            studies::example_request();
        doc["security"] = json!([{}, {"bearer": []}]);
        // Handler names repeat across modules (`trials::create`, `studies::create`); operation
        // ids must be unique, so each is prefixed with its tag.
        if let Some(paths) = doc["paths"].as_object_mut() {
            for operation in paths.values_mut().filter_map(Value::as_object_mut).flat_map(|p| p.values_mut()) {
                let tag = operation["tags"][0].as_str().unwrap_or("api").to_string();
                if let Some(id) = operation["operationId"].as_str() {
                    operation["operationId"] = Value::String(format!("{tag}_{id}"));
                }
            }
        }
        doc
    })
}

/// This document.
#[utoipa::path(get, path = "/api/openapi.json", tag = "health",
    responses((status = 200, description = "The OpenAPI 3.1 document", body = Object)))]
pub async fn document() -> Json<Value> {
    Json(openapi_json().clone())
}
