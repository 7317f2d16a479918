//! The web page (`/`) and its embedded files (`/assets/{file}`): see [`crate::web`].

use axum::extract::Path;
use axum::http::header;
use axum::response::{Html, IntoResponse, Response};

use crate::server::error::{ApiError, ApiResult};

pub(super) async fn index() -> Response {
    ([(header::CACHE_CONTROL, "no-cache")], Html(crate::web::index_html())).into_response()
}

pub(super) async fn asset(Path(name): Path<String>) -> ApiResult<Response> {
    let a = crate::web::asset(&name).ok_or_else(|| ApiError::not_found("asset"))?;
    Ok(([(header::CONTENT_TYPE, a.content_type), (header::CACHE_CONTROL, "no-cache")], a.body).into_response())
}
