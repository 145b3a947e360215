//! The OpenAPI 3.1 document at `GET /api/openapi.json`.
//!
//! Paths and every schema come from utoipa derives: `#[utoipa::path]` on each handler,
//! `IntoParams` on the query types (declared `in: query`), `ToSchema` on the service's records
//! and on the optimizer's serde types (its `openapi` feature, which this crate enables). The
//! result endpoints serve stored JSON; their schemas are the `*Part` types below, made of the
//! same optimizer types. Tests check every path of the router appears in the document and
//! that an independent validator accepts it.

use std::sync::OnceLock;

use axum::Json;
use serde_json::{Value, json};
use utoipa::OpenApi;

use super::{calibrations, health, parameters, studies, trials};
use crate::error::{ErrorBody, ErrorDetail};
use crate::events::StudyEvent;
use crate::store::{GaRunRecord, Progress, RunStatus, StudyRecord, StudyState, TrialRecord};
use optimizer::stats::RmAnova;
use optimizer::study::result::ConvergenceRecord;
use optimizer::study::statistics::StudyStatistics;
use optimizer::study::table::Table1;
use optimizer::study::{
    BaselineRecord, ConfigProblem, EvaluationRecord, ParameterSet, ResultRow, StudyConfig, StudyResult,
};
use optimizer::trial::problems::Problem;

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
        studies::create, studies::list, studies::get_one, studies::update, studies::delete, studies::events, studies::cancel, studies::runs,
        studies::result, studies::parameters, studies::results, studies::evaluations, studies::statistics,
        studies::convergence, studies::traces,
        parameters::list,
        calibrations::create,
    ),
    components(schemas(
        ErrorBody, ErrorDetail, TrialRecord, StudyRecord, StudyState, Progress, GaRunRecord, RunStatus, StudyEvent,
        studies::CreateStudyRequest, studies::UpdateStudyRequest, crate::service::studies::RunProgress, studies::StudyCreated, crate::service::traces::TraceResponse, crate::service::traces::SegmentTrace,
        parameters::TunedParameters, health::Health,
        calibrations::CalibrationRequest, calibrations::CalibrationFitted,
        StudyResult, StudyConfig, ParameterSet, ResultRow, EvaluationRecord, BaselineRecord, Table1, ConvergenceRecord,
        StudyStatistics, RmAnova, Problem, ConfigProblem,
        studies::Format, studies::ResultsTable, studies::TraceWindow, optimizer::filters::FilterKind,
        StudyEventMessage, ParametersPart, ResultsPart, EvaluationsPart, StatisticsPart, ConvergencePart,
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

/// One server-sent event of `GET /api/studies/{id}/events`.
#[allow(dead_code)]
#[derive(utoipa::ToSchema)]
pub(crate) struct StudyEventMessage {
    /// `progress`, then one of `completed`, `failed`, `cancelled`.
    pub event: String,
    /// A `StudyEvent` (study_id, state, progress, error) as JSON.
    #[schema(content_media_type = "application/json")]
    pub data: String,
    /// The event's id (`Last-Event-ID` on reconnection).
    pub id: Option<String>,
}

/// serde's `deny_unknown_fields` gives a schema `additionalProperties: false`; flattened into
/// another (`allOf`), it would forbid the outer struct's own fields. Lift it from every
/// schema an `allOf` refers to.
fn allow_flattened_fields(doc: &mut Value) {
    fn referenced_in_all_of(v: &Value, out: &mut Vec<String>) {
        match v {
            Value::Object(map) => {
                if let Some(Value::Array(parts)) = map.get("allOf") {
                    for part in parts {
                        if let Some(r) = part.get("$ref").and_then(Value::as_str) {
                            out.push(r.trim_start_matches("#/components/schemas/").to_string());
                        }
                    }
                }
                map.values().for_each(|v| referenced_in_all_of(v, out));
            }
            Value::Array(items) => items.iter().for_each(|v| referenced_in_all_of(v, out)),
            _ => {}
        }
    }
    let mut names = Vec::new();
    referenced_in_all_of(doc, &mut names);
    for name in names {
        if let Some(schema) = doc["components"]["schemas"].get_mut(&name).and_then(Value::as_object_mut) {
            schema.remove("additionalProperties");
        }
    }
}

/// The body of `GET /api/studies/{id}/parameters`.
// Schema only: the handler serves the stored JSON of this shape without building one.
#[allow(dead_code)]
#[derive(utoipa::ToSchema)]
pub(crate) struct ParametersPart {
    pub parameters: Vec<ParameterSet>,
}

/// The JSON body of `GET /api/studies/{id}/results`.
// Schema only: the handler serves the stored JSON of this shape without building one.
#[allow(dead_code)]
#[derive(utoipa::ToSchema)]
pub(crate) struct ResultsPart {
    pub results: Vec<ResultRow>,
    pub table1: Table1,
}

/// The body of `GET /api/studies/{id}/evaluations`.
// Schema only: the handler serves the stored JSON of this shape without building one.
#[allow(dead_code)]
#[derive(utoipa::ToSchema)]
pub(crate) struct EvaluationsPart {
    pub evaluations: Vec<EvaluationRecord>,
    pub baselines: Vec<BaselineRecord>,
}

/// The body of `GET /api/studies/{id}/statistics`.
// Schema only: the handler serves the stored JSON of this shape without building one.
#[allow(dead_code)]
#[derive(utoipa::ToSchema)]
pub(crate) struct StatisticsPart {
    pub statistics: StudyStatistics,
}

/// The body of `GET /api/studies/{id}/convergence`.
// Schema only: the handler serves the stored JSON of this shape without building one.
#[allow(dead_code)]
#[derive(utoipa::ToSchema)]
pub(crate) struct ConvergencePart {
    pub convergence: Vec<ConvergenceRecord>,
}

/// The document as JSON (built once).
pub fn openapi_json() -> &'static Value {
    static DOC: OnceLock<Value> = OnceLock::new();
    DOC.get_or_init(|| {
        let mut doc = serde_json::to_value(ApiDoc::openapi()).expect("the OpenAPI document serialises");
        allow_flattened_fields(&mut doc);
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
