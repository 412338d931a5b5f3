//! The REST API (docs/architecture.md §Coordinator): its routes and OpenAPI document, merged
//! with the dashboard's by [`crate::app::app`]; one file per resource, bearer-token auth on workers and every mutating call, request size limits, JSON errors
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

use crate::state::AppState;
use axum::Router;
use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

#[derive(OpenApi)]
#[openapi(
    info(
        title = "NRGS coordinator",
        description = "Runs, sweeps, jobs, leases, workers and results of the NRGS orchestrator. \
            Every call needs `Authorization: Bearer <token>`, except GETs when the coordinator \
            listens on loopback."
    ),
    modifiers(&BearerAuth),
    security(("bearer" = []))
)]
struct ApiDoc;

/// Declares the bearer-token scheme the document's `security` names.
struct BearerAuth;

impl utoipa::Modify for BearerAuth {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
        openapi
            .components
            .get_or_insert_with(Default::default)
            .add_security_scheme(
                "bearer",
                SecurityScheme::Http(HttpBuilder::new().scheme(HttpAuthScheme::Bearer).build()),
            );
    }
}

/// The API's routes and their OpenAPI document.
pub fn routes() -> (Router<AppState>, utoipa::openapi::OpenApi) {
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

#[cfg(test)]
mod tests;

#[cfg(test)]
mod hostile_tests;
