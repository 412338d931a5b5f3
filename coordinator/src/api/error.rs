//! The API's one error type: a status per kind, a JSON body, and no internal text (database
//! errors are logged, the client sees "internal error").

use crate::db::DbError;
use crate::scheduler::ScheduleError;
use crate::state::AppState;
use axum::extract::rejection::JsonRejection;
use axum::extract::{FromRequest, FromRequestParts, Request};
use axum::http::StatusCode;
use axum::http::request::Parts;
use axum::response::{IntoResponse, Response};
use nrgs_schemas::api::ErrorBody;
use serde::de::DeserializeOwned;

/// An API error.
#[derive(Debug, thiserror::Error)]
pub enum AppError {
    #[error("{0}")]
    BadRequest(String),
    #[error("{0}")]
    Unauthorized(String),
    #[error("{0}")]
    NotFound(String),
    #[error("{0}")]
    Conflict(String),
    #[error("the request body is larger than the limit of {0} bytes (--max-body-bytes)")]
    TooLarge(usize),
    /// A service the coordinator needs (the object store) did not answer; retry later.
    #[error("{0}")]
    Unavailable(String),
    /// The detail goes to the log, never to the client.
    #[error("internal error")]
    Internal(String),
}

impl AppError {
    fn status_and_word(&self) -> (StatusCode, &'static str) {
        match self {
            AppError::BadRequest(_) => (StatusCode::BAD_REQUEST, "bad_request"),
            AppError::Unauthorized(_) => (StatusCode::UNAUTHORIZED, "unauthorized"),
            AppError::NotFound(_) => (StatusCode::NOT_FOUND, "not_found"),
            AppError::Conflict(_) => (StatusCode::CONFLICT, "conflict"),
            AppError::TooLarge(_) => (StatusCode::PAYLOAD_TOO_LARGE, "too_large"),
            AppError::Unavailable(_) => (StatusCode::SERVICE_UNAVAILABLE, "unavailable"),
            AppError::Internal(_) => (StatusCode::INTERNAL_SERVER_ERROR, "internal"),
        }
    }
}

impl IntoResponse for AppError {
    fn into_response(self) -> Response {
        if let AppError::Internal(detail) = &self {
            tracing::error!(%detail, "internal error");
        }
        let (status, word) = self.status_and_word();
        // A message may quote the request (serde's do): never send megabytes back.
        let message = self.to_string();
        let body = ErrorBody {
            error: word.to_string(),
            message: nrgs_schemas::limits::clip(&message, nrgs_schemas::limits::MAX_MESSAGE_BYTES)
                .into_owned(),
        };
        (status, axum::Json(body)).into_response()
    }
}

impl From<DbError> for AppError {
    fn from(error: DbError) -> Self {
        match error {
            DbError::Conflict(message) => AppError::Conflict(message),
            DbError::NotFound(message) => AppError::NotFound(message),
            DbError::Invalid(message) => AppError::BadRequest(message),
            DbError::Sqlx(error) => error.into(),
            DbError::Sqlite(error) if crate::db::writer::is_busy(&error) => {
                tracing::warn!(%error, "the database is busy");
                AppError::Unavailable("the coordinator's database is busy; retry".into())
            }
            other => AppError::Internal(other.to_string()),
        }
    }
}

impl From<sqlx::Error> for AppError {
    fn from(error: sqlx::Error) -> Self {
        if crate::db::is_unavailable(&error) {
            tracing::warn!(%error, "the database is unavailable");
            AppError::Unavailable("the coordinator's database is unavailable; retry".into())
        } else {
            AppError::Internal(error.to_string())
        }
    }
}

impl From<ScheduleError> for AppError {
    fn from(error: ScheduleError) -> Self {
        match error {
            ScheduleError::Invalid(message) => AppError::BadRequest(message),
            ScheduleError::UnknownDataset(_) => AppError::NotFound(error.to_string()),
            ScheduleError::Conflict(message) => AppError::Conflict(message),
            ScheduleError::Unavailable(message) => AppError::Unavailable(message),
            ScheduleError::Db(error) => error.into(),
        }
    }
}

/// A JSON body whose rejections are [`AppError`]s: malformed JSON, unknown fields and invalid
/// names become 400 with serde's message; a body over the limit becomes 413.
pub struct ApiJson<T>(pub T);

impl<T: DeserializeOwned> FromRequest<AppState> for ApiJson<T> {
    type Rejection = AppError;

    async fn from_request(request: Request, state: &AppState) -> Result<Self, AppError> {
        match axum::Json::<T>::from_request(request, state).await {
            Ok(axum::Json(value)) => Ok(ApiJson(value)),
            Err(rejection) => Err(json_rejection(rejection, state.max_body_bytes)),
        }
    }
}

fn json_rejection(rejection: JsonRejection, max_body_bytes: usize) -> AppError {
    if rejection.status() == StatusCode::PAYLOAD_TOO_LARGE {
        return AppError::TooLarge(max_body_bytes);
    }
    match rejection {
        JsonRejection::MissingJsonContentType(_) => {
            AppError::BadRequest("expected a body with content-type application/json".into())
        }
        // serde's text as it is: it quotes the user's input, whose case matters.
        other => AppError::BadRequest(other.body_text()),
    }
}

/// A query string whose rejections are [`AppError`]s (400 with serde's message, as JSON),
/// not axum's plain-text answer.
pub struct ApiQuery<T>(pub T);

impl<T: DeserializeOwned, S: Send + Sync> FromRequestParts<S> for ApiQuery<T> {
    type Rejection = AppError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, AppError> {
        match axum::extract::Query::<T>::from_request_parts(parts, state).await {
            Ok(axum::extract::Query(value)) => Ok(ApiQuery(value)),
            Err(rejection) => Err(AppError::BadRequest(rejection.body_text())),
        }
    }
}

/// Path parameters whose rejections (bad percent-encoding, invalid UTF-8) are [`AppError`]s.
pub struct ApiPath<T>(pub T);

impl<T: DeserializeOwned + Send, S: Send + Sync> FromRequestParts<S> for ApiPath<T> {
    type Rejection = AppError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, AppError> {
        match axum::extract::Path::<T>::from_request_parts(parts, state).await {
            Ok(axum::extract::Path(value)) => Ok(ApiPath(value)),
            Err(rejection) => Err(AppError::BadRequest(rejection.body_text())),
        }
    }
}

/// The fallback: an unknown route.
pub async fn not_found() -> AppError {
    AppError::NotFound("no such route".into())
}
