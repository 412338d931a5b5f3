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

pub use error::{ApiJson, ApiPath, ApiQuery, AppError};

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

/// The document of a coordinator that serves GETs without a token (it listens on loopback):
/// a GET's security is "none, or the bearer token".
pub fn open_reads_in_document(openapi: &mut utoipa::openapi::OpenApi) {
    use utoipa::openapi::security::SecurityRequirement;
    for item in openapi.paths.paths.values_mut() {
        if let Some(get) = item.get.as_mut() {
            get.security = Some(vec![
                SecurityRequirement::default(),
                SecurityRequirement::new("bearer", Vec::<String>::new()),
            ]);
        }
    }
}

/// The answers every operation can give besides its own, declared on each so the document
/// is complete: 401 (the token), 400 (a malformed query, path or body, before the handler
/// runs), 413 (a body over the limit), 404 (an unknown id in the path); and an operation id
/// of the method and path, unique where the handlers' names are not.
fn declare_common_answers(openapi: &mut utoipa::openapi::OpenApi) {
    use utoipa::openapi::{ContentBuilder, Ref, ResponseBuilder};
    let error = |description: &str| {
        ResponseBuilder::new()
            .description(description)
            .content(
                "application/json",
                ContentBuilder::new()
                    .schema(Some(Ref::from_schema_name("ErrorBody")))
                    .build(),
            )
            .build()
    };
    for (path, item) in openapi.paths.paths.iter_mut() {
        let has_path_parameter = path.contains('{');
        let operations = [
            ("get", item.get.as_mut()),
            ("post", item.post.as_mut()),
            ("put", item.put.as_mut()),
            ("delete", item.delete.as_mut()),
        ];
        for (method, operation) in operations {
            let Some(operation) = operation else { continue };
            let words: Vec<&str> = path
                .trim_start_matches("/api/")
                .split(['/', '.'])
                .map(|w| w.trim_matches(['{', '}']))
                .filter(|w| !w.is_empty())
                .collect();
            operation.operation_id = Some(format!("{method}_{}", words.join("_")));
            let has_parameters = operation.parameters.as_ref().is_some_and(|p| !p.is_empty());
            let has_body = operation.request_body.is_some();
            let responses = &mut operation.responses.responses;
            let mut add = |status: &str, description: &str| {
                responses
                    .entry(status.to_string())
                    .or_insert_with(|| error(description).into());
            };
            add("401", "The bearer token is missing or wrong.");
            if has_parameters || has_body {
                add(
                    "400",
                    "A malformed query, path or body; the message says what.",
                );
            }
            if has_body {
                add("413", "The body is over the limit (--max-body-bytes).");
            }
            if has_path_parameter {
                add("404", "No such resource.");
            }
        }
    }
}

/// The API's routes and their OpenAPI document.
pub fn routes() -> (Router<AppState>, utoipa::openapi::OpenApi) {
    let (router, mut openapi) = OpenApiRouter::with_openapi(ApiDoc::openapi())
        .routes(routes!(datasets::register, datasets::list))
        .routes(routes!(datasets::scenes))
        .routes(routes!(datasets::synth))
        .routes(routes!(runs::create, runs::list))
        .routes(routes!(runs::get))
        .routes(routes!(runs::cancel))
        .routes(routes!(runs::retry_failed))
        .routes(routes!(runs::results))
        .routes(routes!(sweeps::create))
        .routes(routes!(sweeps::grid))
        .routes(routes!(sweeps::best))
        .routes(routes!(jobs::list))
        .routes(routes!(jobs::get))
        .routes(routes!(jobs::retry))
        .routes(routes!(jobs::training))
        .routes(routes!(workers::register, workers::list))
        .routes(routes!(workers::deregister))
        .routes(routes!(leases::lease))
        .routes(routes!(leases::heartbeat))
        .routes(routes!(leases::complete))
        .routes(routes!(leases::fail))
        .routes(routes!(leases::release))
        .routes(routes!(results::list))
        .routes(routes!(results::csv))
        .routes(routes!(export::csv))
        .routes(routes!(export::parquet))
        .routes(routes!(export::jobs_csv))
        .routes(routes!(export::report))
        .split_for_parts();
    declare_common_answers(&mut openapi);
    (router, openapi)
}

#[cfg(test)]
mod tests;

#[cfg(test)]
mod hostile_tests;

#[cfg(test)]
mod auth_matrix_tests;
