//! The service layer: what each request does, behind the HTTP handlers. A handler in
//! [`crate::routes`] parses its request, calls one function here and renders the answer;
//! the functions here speak in the service's records and [`crate::error::ApiError`], and
//! know nothing of HTTP bodies, headers or status codes beyond the error they return.
//!
//! One module per resource: [`trials`], [`studies`], [`calibrations`], [`health`], [`parameters`] (tuned
//! parameters across studies), [`results`] (the parts of
//! a stored result, parsed once per completed study by [`result_cache`]) and [`traces`] (per-sample filter runs recomputed for plots).

pub(crate) mod calibrations;
pub(crate) mod health;
pub(crate) mod parameters;
pub(crate) mod result_cache;
pub(crate) mod results;
pub(crate) mod studies;
pub(crate) mod traces;
pub(crate) mod trials;

/// Lists come a page at a time; the store reads only the page (and counts the whole list).
pub(crate) use crate::store::{Page, Paged};
