//! The HTTP API: one module per resource ([`scans`], [`jobs`]) and the service's own routes
//! ([`ops`]: health, readiness, metrics, the OpenAPI document), merged here into one router
//! with the authentication, limits, timeouts, request ids and tracing every route shares.
//! Every route is in openapi/openapi.yaml; a test compares the two.

mod jobs;
mod ops;
mod page;
mod scans;

pub(super) use jobs::job_json;

use std::sync::Arc;
use std::time::Duration;

use axum::extract::{DefaultBodyLimit, Request, State};
use axum::http::{header, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::Router;
use serde::Deserialize;

use super::error::{ApiError, Code};
use super::{sha256_hex, AppState};

/// The OpenAPI document, embedded.
pub const OPENAPI_YAML: &str = include_str!("../../../openapi/openapi.yaml");

/// Most bytes of an upload read and discarded after it was refused mid-body, so that the
/// client reads the refusal; beyond this the connection is closed.
pub(super) const DRAIN_LIMIT: u64 = 64 << 20;

/// Largest multipart body of POST /v1/jobs (a view-0 mask PNG and parameters).
pub(super) const JOB_BODY_LIMIT: usize = 64 << 20;

/// The owner of a request: an API key id, or "" when the service has no keys.
#[derive(Clone)]
pub(super) struct Owner(pub(super) String);

/// How a route is served: its body limit and timeout.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Group {
    /// Uploads and downloads: stream for as long as they need, no body limit, API-key auth.
    Streaming,
    /// The rest of /v1: request timeout, the job body limit, API-key auth.
    Api,
    /// Health, metrics, the OpenAPI document: request timeout, no auth.
    Open,
    /// The web page and its files: request timeout, no auth (they hold no data; the page
    /// asks for a key when the API wants one).
    Page,
}

/// One route: the single source of both the router and the OpenAPI drift test.
struct Route {
    group: Group,
    // Read by the OpenAPI drift test; the router gets the method through `handler`.
    #[cfg_attr(not(test), allow(dead_code))]
    method: &'static str,
    path: &'static str,
    handler: axum::routing::MethodRouter<Arc<AppState>>,
}

fn route<H, T>(group: Group, method: &'static str, path: &'static str, handler: H) -> Route
where
    H: axum::handler::Handler<T, Arc<AppState>>,
    T: 'static,
{
    let m: axum::http::Method = method.to_uppercase().parse().expect("an HTTP method");
    let filter = axum::routing::MethodFilter::try_from(m).expect("a routable method");
    Route { group, method, path, handler: axum::routing::on(filter, handler) }
}

/// Every route the service serves (the OpenAPI document must list exactly these).
fn routes() -> Vec<Route> {
    use Group::*;
    vec![
        route(Streaming, "post", "/v1/scans", scans::upload_scan),
        route(Streaming, "get", "/v1/scans", scans::list_scans),
        route(Streaming, "get", "/v1/jobs/{id}/result.ply", |s, o, p, h| jobs::result_file(s, o, p, h, "ply")),
        route(Streaming, "get", "/v1/jobs/{id}/result.las", |s, o, p, h| jobs::result_file(s, o, p, h, "las")),
        route(Streaming, "get", "/v1/jobs/{id}/result.laz", |s, o, p, h| jobs::result_file(s, o, p, h, "laz")),
        route(Streaming, "get", "/v1/jobs/{id}/inventory.ifc", |s, o, p, h| jobs::result_file(s, o, p, h, "ifc")),
        route(Streaming, "get", "/v1/jobs/{id}/inventory.geojson", |s, o, p, h| jobs::result_file(s, o, p, h, "geojson")),
        route(Streaming, "get", "/v1/jobs/{id}/preview.bin", |s, o, p, h| jobs::result_file(s, o, p, h, "preview")),
        route(Api, "get", "/v1/scans/{id}", scans::get_scan),
        route(Api, "delete", "/v1/scans/{id}", scans::delete_scan),
        route(Api, "get", "/v1/scans/{id}/views", scans::scan_views),
        route(Api, "get", "/v1/scans/{id}/views/{k}/image.png", |s, o, p| scans::view_file(s, o, p, "png")),
        route(Api, "get", "/v1/scans/{id}/views/{k}/index.npy", |s, o, p| scans::view_file(s, o, p, "npy")),
        route(Api, "get", "/v1/scans/{id}/views/{k}/fill", scans::view_fill),
        route(Api, "post", "/v1/jobs", jobs::create_job),
        route(Api, "get", "/v1/jobs", jobs::list_jobs),
        route(Api, "get", "/v1/jobs/{id}", jobs::get_job),
        route(Api, "post", "/v1/jobs/{id}/cancel", jobs::cancel_job),
        route(Api, "get", "/v1/jobs/{id}/views/{k}/mask.png", jobs::job_mask),
        route(Api, "get", "/v1/jobs/{id}/summary", jobs::job_summary),
        route(Api, "get", "/v1/jobs/{id}/inventory", jobs::job_summary),
        route(Open, "get", "/healthz", ops::healthz),
        route(Open, "get", "/readyz", ops::readyz),
        route(Open, "get", "/metrics", ops::metrics),
        route(Open, "get", "/openapi.json", ops::openapi),
        route(Page, "get", "/", page::index),
        route(Page, "get", "/assets/{file}", page::asset),
    ]
}

/// Build the router from [`routes`].
pub fn router(state: Arc<AppState>) -> Router {
    let timeout = Duration::from_secs(state.config.request_timeout_secs);
    let timed = |r: Router<Arc<AppState>>| r.layer(tower_http::timeout::TimeoutLayer::with_status_code(StatusCode::REQUEST_TIMEOUT, timeout));
    let (mut streaming, mut api, mut open) = (Router::new(), Router::new(), Router::new());
    let api_here = state.config.role.serves_api();
    for r in routes() {
        // A worker process serves only the open routes (probes and metrics).
        if !api_here && r.group != Group::Open {
            continue;
        }
        let g = match r.group {
            Group::Streaming => &mut streaming,
            Group::Api => &mut api,
            Group::Open | Group::Page => &mut open,
        };
        // Two methods on one path merge into one method router.
        *g = std::mem::take(g).route(r.path, r.handler);
    }
    // Uploads and downloads stream for as long as they need; everything else has a timeout.
    let streaming = streaming.layer(DefaultBodyLimit::disable());
    let api = timed(api.layer(DefaultBodyLimit::max(JOB_BODY_LIMIT + DRAIN_LIMIT as usize)));
    let v1 = streaming.merge(api).layer(axum::middleware::from_fn_with_state(state.clone(), auth));
    v1.merge(timed(open))
        .fallback(move || async move {
            if api_here {
                ApiError::not_found("route")
            } else {
                ApiError::new(Code::NotFound, "this process is a worker (role worker): the API is served by the api processes")
            }
        })
        .method_not_allowed_fallback(|| async { ApiError::new(Code::MethodNotAllowed, "this route does not take that method") })
        .layer(axum::middleware::from_fn(super::error::envelope))
        .layer(tower_http::request_id::PropagateRequestIdLayer::x_request_id())
        .layer(tower_http::trace::TraceLayer::new_for_http().make_span_with(request_span as fn(&Request) -> tracing::Span))
        .layer(tower_http::request_id::SetRequestIdLayer::x_request_id(tower_http::request_id::MakeRequestUuid))
        .with_state(state)
}

/// The tracing span of a request: method, path and the `x-request-id` that
/// [`router`]'s layers set (the client's, or a new UUID) and answer back, so that a 5xx cause
/// logged inside the handler names its request.
fn request_span(req: &Request) -> tracing::Span {
    let id = req.headers().get("x-request-id").and_then(|v| v.to_str().ok()).unwrap_or("");
    tracing::info_span!("request", method = %req.method(), uri = %req.uri().path(), request_id = %id)
}

async fn auth(State(st): State<Arc<AppState>>, mut req: Request, next: Next) -> Response {
    let owner = if st.keys.is_empty() {
        String::new()
    } else {
        let key = req.headers().get(header::AUTHORIZATION).and_then(|v| v.to_str().ok()).and_then(|v| v.strip_prefix("Bearer ")).map(str::trim);
        match key.and_then(|k| st.keys.get(&sha256_hex(k.as_bytes()))) {
            Some(id) => id.clone(),
            None => {
                let msg = if key.is_none() { "missing Authorization: Bearer KEY" } else { "unknown API key" };
                return ApiError::new(Code::Unauthorized, msg).into_response();
            }
        }
    };
    req.extensions_mut().insert(Owner(owner));
    next.run(req).await
}

#[derive(Deserialize)]
pub(super) struct Page {
    pub(super) limit: Option<i64>,
    pub(super) offset: Option<i64>,
    pub(super) status: Option<String>,
    pub(super) scan_id: Option<String>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::Value;

    #[test]
    fn the_openapi_document_lists_exactly_the_routes_the_router_serves() {
        let doc: Value = serde_yaml_ng::from_str(OPENAPI_YAML).unwrap();
        assert_eq!(doc["openapi"].as_str(), Some("3.1.0"));
        let mut in_doc: Vec<(String, String)> = Vec::new();
        for (path, item) in doc["paths"].as_object().unwrap() {
            for method in item.as_object().unwrap().keys() {
                if ["get", "post", "put", "delete", "patch"].contains(&method.as_str()) {
                    in_doc.push((method.clone(), path.clone()));
                }
            }
        }
        in_doc.sort();
        // The router is built from routes(): the same list, in both directions.
        let mut in_code: Vec<(String, String)> = routes().iter().map(|r| (r.method.to_string(), r.path.to_string())).collect();
        in_code.sort();
        assert_eq!(in_doc, in_code);
    }

    #[test]
    fn the_openapi_document_names_every_failure_code_of_scans_and_jobs() {
        // The error code's description lists the stable codes; a failed scan's or job's code
        // is a FailureCode.
        let doc: Value = serde_yaml_ng::from_str(OPENAPI_YAML).unwrap();
        fn find(v: &Value) -> Option<String> {
            match v {
                Value::String(s) if s.contains("stable:") => Some(s.clone()),
                Value::Object(m) => m.values().find_map(find),
                Value::Array(a) => a.iter().find_map(find),
                _ => None,
            }
        }
        let text = find(&doc).expect("the error code's description");
        let listed = &text[text.find("stable:").unwrap()..];
        let codes: Vec<&str> = listed.split(|c: char| !(c.is_ascii_lowercase() || c == '_')).filter(|w| w.contains('_') || w.len() > 3).collect();
        for code in super::super::task::FailureCode::ALL {
            assert!(codes.contains(&code.as_str()), "{} is not listed in the OpenAPI document's error codes", code.as_str());
        }
    }
}
