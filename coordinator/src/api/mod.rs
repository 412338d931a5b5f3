//! The REST API (docs/architecture.md §Coordinator): `fn app(state) -> Router`, one file per
//! resource, bearer-token auth on workers and every mutating call, request size limits, JSON errors
//! with a status per kind and no internal text, `/metrics`, `/healthz` and `/api/openapi.json`.

pub mod auth;
pub mod datasets;
pub mod error;
pub mod export;
pub mod jobs;
pub mod leases;
pub mod metrics;
pub mod results;
pub mod runs;
pub mod sweeps;
pub mod workers;

pub use error::{ApiJson, AppError};

use crate::config::Timings;
use axum::Router;
use axum::extract::DefaultBodyLimit;
use sqlx::SqlitePool;
use std::sync::Arc;
use std::sync::atomic::AtomicU64;
use tokio::sync::Notify;
use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// Counters shown by `/metrics`.
#[derive(Debug, Default)]
pub struct Counters {
    pub leases_granted: AtomicU64,
    pub heartbeats: AtomicU64,
    pub completions: AtomicU64,
    pub failures: AtomicU64,
    pub conflicts: AtomicU64,
}

/// What every handler shares.
#[derive(Clone)]
pub struct AppState {
    pub pool: SqlitePool,
    pub timings: Timings,
    /// The bearer token workers and mutating calls must send.
    pub token: Arc<str>,
    /// Whether GET requests may come without a token (only when listening on loopback).
    pub open_reads: bool,
    /// The object store the workers share, shown to clients.
    pub store_url: Arc<str>,
    pub max_body_bytes: usize,
    /// Wakes waiting lease requests when work may have become runnable.
    pub work_available: Arc<Notify>,
    pub counters: Arc<Counters>,
    /// Run summaries the dashboard reuses while nothing changed.
    pub summaries: Arc<crate::summary::SummaryCache>,
}

impl AppState {
    /// State over a pool with the given timings and token; reads need the token too.
    pub fn new(pool: SqlitePool, timings: Timings, token: &str, store_url: &str) -> AppState {
        AppState {
            pool,
            timings,
            token: Arc::from(token),
            open_reads: false,
            store_url: Arc::from(store_url),
            max_body_bytes: crate::config::DEFAULT_MAX_BODY_BYTES,
            work_available: Arc::new(Notify::new()),
            counters: Arc::new(Counters::default()),
            summaries: Arc::default(),
        }
    }
}

#[derive(OpenApi)]
#[openapi(info(
    title = "NRGS coordinator",
    description = "Runs, sweeps, jobs, leases, workers and results of the NRGS orchestrator."
))]
struct ApiDoc;

/// The routes and their OpenAPI document.
fn routes() -> (Router<AppState>, utoipa::openapi::OpenApi) {
    OpenApiRouter::with_openapi(ApiDoc::openapi())
        .routes(routes!(datasets::register, datasets::list))
        .routes(routes!(datasets::scenes))
        .routes(routes!(datasets::synth))
        .routes(routes!(runs::create, runs::list))
        .routes(routes!(runs::get))
        .routes(routes!(runs::cancel))
        .routes(routes!(runs::results))
        .routes(routes!(sweeps::create))
        .routes(routes!(sweeps::grid))
        .routes(routes!(sweeps::best))
        .routes(routes!(jobs::list))
        .routes(routes!(jobs::get))
        .routes(routes!(jobs::retry))
        .routes(routes!(workers::register, workers::list))
        .routes(routes!(leases::lease))
        .routes(routes!(leases::heartbeat))
        .routes(routes!(leases::complete))
        .routes(routes!(leases::fail))
        .routes(routes!(leases::release))
        .routes(routes!(results::list))
        .routes(routes!(results::csv))
        .routes(routes!(export::csv))
        .routes(routes!(export::parquet))
        .split_for_parts()
}

/// The whole HTTP application over its state.
pub fn app(state: AppState) -> Router {
    let (api, openapi) = routes();
    let openapi = Arc::new(openapi);
    let limit = state.max_body_bytes;
    api.route(
        "/api/openapi.json",
        axum::routing::get(move || {
            let openapi = openapi.clone();
            async move { axum::Json(openapi.as_ref().clone()) }
        }),
    )
    .route("/metrics", axum::routing::get(metrics::metrics))
    .route("/healthz", axum::routing::get(metrics::healthz))
    .merge(crate::dashboard::routes())
    .fallback(error::not_found)
    .layer(axum::middleware::from_fn_with_state(
        state.clone(),
        auth::require_token,
    ))
    .layer(DefaultBodyLimit::max(limit))
    .with_state(state)
}

#[cfg(test)]
mod tests;
