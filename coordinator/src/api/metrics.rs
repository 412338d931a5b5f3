//! `/metrics` (Prometheus text format) and `/healthz`.

use super::AppError;
use crate::db;
use crate::state::AppState;
use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;
use std::fmt::Write;
use std::sync::atomic::Ordering;

/// Job counts by stage and state, and the lease protocol's counters.
pub async fn metrics(State(state): State<AppState>) -> Result<impl IntoResponse, AppError> {
    let mut out = String::new();
    out.push_str("# HELP nrgs_jobs Jobs by stage and state.\n# TYPE nrgs_jobs gauge\n");
    for (stage, job_state, count) in db::jobs::counts_all(&state.pool).await? {
        let _ = writeln!(
            out,
            "nrgs_jobs{{stage=\"{stage}\",state=\"{job_state}\"}} {count}"
        );
    }
    let workers = db::workers::list(&state.pool)
        .await?
        .iter()
        .filter(|w| w.left_at_ms.is_none())
        .count();
    let _ = writeln!(
        out,
        "# HELP nrgs_workers Registered workers (those that deregistered not counted).\n# TYPE nrgs_workers gauge\nnrgs_workers {workers}"
    );
    let counters = &state.counters;
    for (name, help, value) in [
        (
            "nrgs_leases_granted_total",
            "Leases granted.",
            &counters.leases_granted,
        ),
        (
            "nrgs_heartbeats_total",
            "Heartbeats received.",
            &counters.heartbeats,
        ),
        (
            "nrgs_completions_total",
            "Jobs completed.",
            &counters.completions,
        ),
        (
            "nrgs_failures_total",
            "Failed attempts reported.",
            &counters.failures,
        ),
        (
            "nrgs_lease_conflicts_total",
            "Calls refused with 409 (stale lease).",
            &counters.conflicts,
        ),
    ] {
        let _ = writeln!(
            out,
            "# HELP {name} {help}\n# TYPE {name} counter\n{name} {}",
            value.load(Ordering::Relaxed)
        );
    }
    Ok(([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], out))
}

/// `ok` once the database answers.
pub async fn healthz(State(state): State<AppState>) -> Result<&'static str, AppError> {
    db::datasets::list(&state.pool).await?;
    Ok("ok")
}
