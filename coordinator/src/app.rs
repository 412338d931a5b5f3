//! The whole HTTP application: the API's routes and OpenAPI document, `/metrics`, `/healthz`
//! and the dashboard's pages behind one auth layer and one body limit, over an [`AppState`].

use crate::api;
use crate::state::AppState;
use axum::Router;
use axum::extract::DefaultBodyLimit;
use std::sync::Arc;

/// The whole HTTP application over its state.
pub fn app(state: AppState) -> Router {
    let (api, mut openapi) = crate::api::routes();
    if state.open_reads {
        api::open_reads_in_document(&mut openapi);
    }
    let openapi = Arc::new(openapi);
    let limit = state.max_body_bytes;
    api.route(
        "/api/openapi.json",
        axum::routing::get(move || {
            let openapi = openapi.clone();
            async move { axum::Json(openapi.as_ref().clone()) }
        }),
    )
    .route("/metrics", axum::routing::get(api::metrics::metrics))
    .route("/healthz", axum::routing::get(api::metrics::healthz))
    .merge(crate::dashboard::routes())
    .fallback(api::error::not_found)
    .layer(axum::middleware::from_fn_with_state(
        state.clone(),
        api::auth::require_token,
    ))
    .layer(DefaultBodyLimit::max(limit))
    .with_state(state)
}
