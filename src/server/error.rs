//! API errors: `{"error": {"code": "...", "message": "..."}}` with a stable code.
//!
//! Every error answer of the service has this body, including the ones axum makes itself
//! (extractor rejections, 405, timeouts): [`envelope`] rewrites any error response that is
//! not already JSON.

use axum::body::Body;
use axum::extract::Request;
use axum::http::{header, HeaderValue, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use serde_json::json;

/// Every error code the service answers with (the OpenAPI document lists them): each
/// variant has its one status and its one stable text, matched with no wildcard, so a new
/// code forces a decision.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Code {
    /// no or an unknown API key
    Unauthorized,
    /// no such route, scan, job or view (or it belongs to another key)
    NotFound,
    /// an id that is not a UUID
    InvalidId,
    /// an unknown `format`
    UnknownFormat,
    /// an upload over `max_upload_bytes`
    UploadTooLarge,
    /// a file declaring more than `max_points` points
    TooManyPoints,
    /// too many uploads at once (server or tenant)
    TooManyUploads,
    /// the tenant's scans waiting for preparation are at `tenant_max_preparing`
    TooManyScansPreparing,
    /// the tenant's queued and running jobs are at `tenant_max_queued_jobs`
    TooManyJobs,
    /// the tenant's stored bytes are at `tenant_max_stored_bytes`
    QuotaExceeded,
    /// the server's disk is full
    InsufficientStorage,
    /// an upload without a body
    EmptyUpload,
    /// the client broke the upload off
    UploadInterrupted,
    /// the scan is still preparing or failed
    ScanNotReady,
    /// a job on the scan is queued or running
    ScanBusy,
    /// not multipart/form-data, or a broken one
    InvalidMultipart,
    /// a job request over the body limit
    PayloadTooLarge,
    /// an unknown multipart field
    UnknownField,
    /// a required multipart field is missing
    MissingField,
    /// params that are not JSON, unknown, or out of their range
    InvalidParams,
    /// params estimated to need more memory or time than the server's limits
    OverBudget,
    /// an unknown class name in `classes`
    UnknownClass,
    /// a prompt that is not a usable mask of view 0
    InvalidPrompt,
    /// a `callback_url` the server does not allow
    CallbackNotAllowed,
    /// an empty or over-long Idempotency-Key
    InvalidIdempotencyKey,
    /// an Idempotency-Key already used for another request
    IdempotencyKeyReused,
    /// an unknown job status in a filter
    InvalidStatus,
    /// a cancel of a job that already ended
    JobFinished,
    /// results of a job that has not succeeded
    JobNotDone,
    /// A download's Range lies outside the file.
    RangeNotSatisfiable,
    /// a request axum refused (query string, headers)
    InvalidRequest,
    /// a method the route does not take
    MethodNotAllowed,
    /// a request over `request_timeout_secs`
    RequestTimeout,
    /// a body type the route does not take
    UnsupportedMediaType,
    /// a limit axum or tower applied
    TooManyRequests,
    /// a server fault (its cause is logged, not answered)
    Internal,
}

impl Code {
    /// The stable text of the code.
    pub fn as_str(self) -> &'static str {
        match self {
            Code::Unauthorized => "unauthorized",
            Code::NotFound => "not_found",
            Code::InvalidId => "invalid_id",
            Code::UnknownFormat => "unknown_format",
            Code::UploadTooLarge => "upload_too_large",
            Code::TooManyPoints => "too_many_points",
            Code::TooManyUploads => "too_many_uploads",
            Code::TooManyScansPreparing => "too_many_scans_preparing",
            Code::TooManyJobs => "too_many_jobs",
            Code::QuotaExceeded => "quota_exceeded",
            Code::InsufficientStorage => "insufficient_storage",
            Code::EmptyUpload => "empty_upload",
            Code::UploadInterrupted => "upload_interrupted",
            Code::ScanNotReady => "scan_not_ready",
            Code::ScanBusy => "scan_busy",
            Code::InvalidMultipart => "invalid_multipart",
            Code::PayloadTooLarge => "payload_too_large",
            Code::UnknownField => "unknown_field",
            Code::MissingField => "missing_field",
            Code::InvalidParams => "invalid_params",
            Code::OverBudget => "over_budget",
            Code::UnknownClass => "unknown_class",
            Code::InvalidPrompt => "invalid_prompt",
            Code::CallbackNotAllowed => "callback_not_allowed",
            Code::InvalidIdempotencyKey => "invalid_idempotency_key",
            Code::IdempotencyKeyReused => "idempotency_key_reused",
            Code::InvalidStatus => "invalid_status",
            Code::JobFinished => "job_finished",
            Code::JobNotDone => "job_not_done",
            Code::RangeNotSatisfiable => "range_not_satisfiable",
            Code::InvalidRequest => "invalid_request",
            Code::MethodNotAllowed => "method_not_allowed",
            Code::RequestTimeout => "request_timeout",
            Code::UnsupportedMediaType => "unsupported_media_type",
            Code::TooManyRequests => "too_many_requests",
            Code::Internal => "internal",
        }
    }
    /// The HTTP status of the code.
    pub fn status(self) -> StatusCode {
        match self {
            Code::Unauthorized => StatusCode::UNAUTHORIZED,
            Code::NotFound => StatusCode::NOT_FOUND,
            Code::InvalidId => StatusCode::BAD_REQUEST,
            Code::UnknownFormat => StatusCode::BAD_REQUEST,
            Code::UploadTooLarge => StatusCode::PAYLOAD_TOO_LARGE,
            Code::TooManyPoints => StatusCode::PAYLOAD_TOO_LARGE,
            Code::TooManyUploads => StatusCode::TOO_MANY_REQUESTS,
            Code::TooManyScansPreparing => StatusCode::TOO_MANY_REQUESTS,
            Code::TooManyJobs => StatusCode::TOO_MANY_REQUESTS,
            Code::QuotaExceeded => StatusCode::INSUFFICIENT_STORAGE,
            Code::InsufficientStorage => StatusCode::INSUFFICIENT_STORAGE,
            Code::EmptyUpload => StatusCode::BAD_REQUEST,
            Code::UploadInterrupted => StatusCode::BAD_REQUEST,
            Code::ScanNotReady => StatusCode::CONFLICT,
            Code::ScanBusy => StatusCode::CONFLICT,
            Code::InvalidMultipart => StatusCode::BAD_REQUEST,
            Code::PayloadTooLarge => StatusCode::PAYLOAD_TOO_LARGE,
            Code::UnknownField => StatusCode::BAD_REQUEST,
            Code::MissingField => StatusCode::BAD_REQUEST,
            Code::InvalidParams => StatusCode::BAD_REQUEST,
            Code::OverBudget => StatusCode::BAD_REQUEST,
            Code::UnknownClass => StatusCode::BAD_REQUEST,
            Code::InvalidPrompt => StatusCode::BAD_REQUEST,
            Code::CallbackNotAllowed => StatusCode::BAD_REQUEST,
            Code::InvalidIdempotencyKey => StatusCode::BAD_REQUEST,
            Code::IdempotencyKeyReused => StatusCode::UNPROCESSABLE_ENTITY,
            Code::InvalidStatus => StatusCode::BAD_REQUEST,
            Code::JobFinished => StatusCode::CONFLICT,
            Code::JobNotDone => StatusCode::CONFLICT,
            Code::RangeNotSatisfiable => StatusCode::RANGE_NOT_SATISFIABLE,
            Code::InvalidRequest => StatusCode::BAD_REQUEST,
            Code::MethodNotAllowed => StatusCode::METHOD_NOT_ALLOWED,
            Code::RequestTimeout => StatusCode::REQUEST_TIMEOUT,
            Code::UnsupportedMediaType => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            Code::TooManyRequests => StatusCode::TOO_MANY_REQUESTS,
            Code::Internal => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }
}

/// An error answered to a client.
#[derive(Debug)]
pub struct ApiError {
    /// What went wrong, as a stable code (its status follows from it).
    pub code: Code,
    /// For a person.
    pub message: String,
    /// `Retry-After` seconds, for 429 / 503 / 507.
    pub retry_after: Option<u64>,
    /// Answered before the request body was read: say `Connection: close`, so that a
    /// keep-alive client opens a new connection instead of finding this one cut.
    pub close: bool,
}

impl ApiError {
    /// An error with `code` and `message`.
    pub fn new(code: Code, message: impl Into<String>) -> ApiError {
        ApiError { code, message: message.into(), retry_after: None, close: false }
    }
    /// 404 for `what`.
    pub fn not_found(what: &str) -> ApiError {
        ApiError::new(Code::NotFound, format!("no such {what}"))
    }
    /// An error worth retrying after `secs` (429 and the like).
    pub fn busy(code: Code, message: impl Into<String>, secs: u64) -> ApiError {
        ApiError::new(code, message).retry_after(secs)
    }
    /// The same error with `Retry-After: secs`.
    pub fn retry_after(self, secs: u64) -> ApiError {
        ApiError { retry_after: Some(secs), ..self }
    }
    /// 507: the server's disk is full.
    pub fn storage_full() -> ApiError {
        ApiError::new(Code::InsufficientStorage, "the server's disk is full; retry later").retry_after(60)
    }
    /// 500; the detail goes to the log, not to the client.
    pub fn internal(e: impl std::fmt::Display) -> ApiError {
        tracing::error!(error = %e, "internal error");
        ApiError::new(Code::Internal, "internal error; see the server log")
    }
    /// A file-system error: 507 when the disk is full, else 500.
    pub fn io(e: std::io::Error) -> ApiError {
        if super::task::is_storage_full(&e) {
            ApiError::storage_full()
        } else {
            ApiError::internal(e)
        }
    }
    /// The same error, answered with `Connection: close`.
    pub fn closing(self) -> ApiError {
        ApiError { close: true, ..self }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let mut r = (self.code.status(), axum::Json(json!({"error": {"code": self.code.as_str(), "message": self.message}}))).into_response();
        if let Some(s) = self.retry_after {
            r.headers_mut().insert(header::RETRY_AFTER, HeaderValue::from(s));
        }
        if self.close {
            r.headers_mut().insert(header::CONNECTION, HeaderValue::from_static("close"));
        }
        r
    }
}

impl From<sqlx::Error> for ApiError {
    fn from(e: sqlx::Error) -> Self {
        if crate::store::is_full(&e) {
            return ApiError::storage_full();
        }
        ApiError::internal(format!("database: {e}"))
    }
}

/// Result of a handler.
pub type ApiResult<T> = Result<T, ApiError>;

/// The code of an error status that axum or tower answered by itself.
fn code_of(status: StatusCode) -> Code {
    match status {
        StatusCode::UNAUTHORIZED => Code::Unauthorized,
        StatusCode::NOT_FOUND => Code::NotFound,
        StatusCode::METHOD_NOT_ALLOWED => Code::MethodNotAllowed,
        StatusCode::REQUEST_TIMEOUT => Code::RequestTimeout,
        StatusCode::PAYLOAD_TOO_LARGE => Code::PayloadTooLarge,
        StatusCode::UNSUPPORTED_MEDIA_TYPE => Code::UnsupportedMediaType,
        StatusCode::TOO_MANY_REQUESTS => Code::TooManyRequests,
        s if s.is_server_error() => Code::Internal,
        _ => Code::InvalidRequest,
    }
}

/// Middleware: an error response whose body is not JSON (axum's own rejections are plain
/// text, a 405 or 408 has no body) becomes the JSON envelope, its text the message.
pub async fn envelope(req: Request, next: Next) -> Response {
    let r = next.run(req).await;
    let status = r.status();
    let is_json = r.headers().get(header::CONTENT_TYPE).and_then(|v| v.to_str().ok()).is_some_and(|v| v.starts_with("application/json"));
    if !(status.is_client_error() || status.is_server_error()) || is_json {
        return r;
    }
    let (mut parts, body) = r.into_parts();
    let text = axum::body::to_bytes(body, 4096).await.map(|b| String::from_utf8_lossy(&b).trim().to_string()).unwrap_or_default();
    let message = if text.is_empty() || status.is_server_error() { status.canonical_reason().unwrap_or("error").to_string() } else { text };
    let body = json!({"error": {"code": code_of(status).as_str(), "message": message}}).to_string();
    parts.headers.insert(header::CONTENT_TYPE, HeaderValue::from_static("application/json"));
    parts.headers.remove(header::CONTENT_LENGTH);
    Response::from_parts(parts, Body::from(body))
}
