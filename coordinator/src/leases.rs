//! Leases (docs/architecture.md §Coordinator): atomic claim with a fresh random token, heartbeats
//! that extend the lease and carry progress (answering "cancel" for a cancelled job), completion
//! and failure under the token, and the reaper that requeues expired leases with a backoff.

use crate::config::Timings;
use crate::db::Pool;
use crate::db::cycle::{self, Claim};
use crate::db::{DbError, events, jobs, now_ms};
use nrgs_schemas::JobState;
use nrgs_schemas::api::{
    Completion, Failure, Heartbeat, HeartbeatAction, HeartbeatResponse, JobSpec, Lease, Release,
};
use nrgs_schemas::limits::{MAX_MESSAGE_BYTES, clip};
use rand::RngCore;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::Notify;

/// A fresh 256-bit lease token, hex.
pub fn new_lease_token() -> String {
    let mut bytes = [0u8; 32];
    rand::rng().fill_bytes(&mut bytes);
    hex::encode(bytes)
}

/// Bytes of a heartbeat's progress message kept.
const MAX_PROGRESS_MESSAGE_BYTES: usize = 1_024;

fn backoff(timings: &Timings) -> (i64, i64) {
    (
        timings.backoff_base_ms as i64,
        timings.backoff_max_ms as i64,
    )
}

/// Claims the best runnable job of the stages the worker runs, or `None` when there is none.
pub async fn claim(
    pool: &Pool,
    timings: &Timings,
    worker_id: &str,
) -> Result<Option<Lease>, DbError> {
    let now = now_ms();
    let token = new_lease_token();
    let expires = now + timings.lease_ms as i64;
    // One transaction: the worker is seen, then the claim (a write lock taken once per try).
    match cycle::claim(pool, worker_id, &token, now, expires).await? {
        Claim::UnknownWorker => Err(DbError::NotFound(format!(
            "worker {worker_id:?} is not registered (unknown, or it deregistered)"
        ))),
        Claim::Nothing => Ok(None),
        Claim::Leased {
            attempt, spec_json, ..
        } => Ok(Some(Lease {
            job: serde_json::from_str::<JobSpec>(&spec_json)?,
            lease_token: token,
            attempt: attempt as u32,
            lease_ms: timings.lease_ms,
            heartbeat_ms: timings.heartbeat_ms(),
        })),
    }
}

/// Claims a job, waiting up to `wait` (capped by `max_wait_ms`) for one to become runnable;
/// wakes early when `notify` fires.
pub async fn claim_waiting(
    pool: &Pool,
    timings: &Timings,
    notify: &Arc<Notify>,
    worker_id: &str,
    wait: Duration,
) -> Result<Option<Lease>, DbError> {
    let deadline = Instant::now() + wait.min(Duration::from_millis(timings.max_wait_ms));
    loop {
        let notified = notify.notified();
        if let Some(lease) = claim(pool, timings, worker_id).await? {
            return Ok(Some(lease));
        }
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Ok(None);
        }
        let nap = left.min(Duration::from_millis(timings.poll_ms.max(1)));
        let _ = tokio::time::timeout(nap, notified).await;
    }
}

/// Extends the lease and records progress; answers `Cancel` for a cancelled job; a stale
/// token is a [`DbError::Conflict`].
pub async fn heartbeat(
    pool: &Pool,
    timings: &Timings,
    job_id: &str,
    beat: &Heartbeat,
) -> Result<HeartbeatResponse, DbError> {
    let now = now_ms();
    let expires = now + timings.lease_ms as i64;
    if beat.done > beat.total {
        return Err(DbError::Invalid(format!(
            "heartbeat of job {job_id:?}: done ({}) must not exceed total ({})",
            beat.done, beat.total
        )));
    }
    if beat.total > i64::MAX as u64 {
        return Err(DbError::Invalid(format!(
            "heartbeat of job {job_id:?}: total {} is past {}",
            beat.total,
            i64::MAX
        )));
    }
    let message = clip(&beat.message, MAX_PROGRESS_MESSAGE_BYTES);
    let progress = (beat.done as i64, beat.total as i64, message.as_ref());
    if let Some(expires) =
        cycle::heartbeat(pool, job_id, &beat.lease_token, expires, progress, now).await?
    {
        return Ok(HeartbeatResponse {
            action: HeartbeatAction::Continue,
            lease_expires_at_ms: expires,
        });
    }
    match jobs::state_and_token(pool, job_id).await? {
        None => Err(DbError::NotFound(format!("job {job_id:?}"))),
        Some((state, Some(token))) if state == JobState::Cancelled && token == beat.lease_token => {
            Ok(HeartbeatResponse {
                action: HeartbeatAction::Cancel,
                lease_expires_at_ms: now,
            })
        }
        Some((state, _)) => Err(stale(job_id, state)),
    }
}

fn stale(job_id: &str, state: JobState) -> DbError {
    DbError::Conflict(format!(
        "job {job_id:?} is {state} and not leased under this token: the lease was lost"
    ))
}

async fn conflict_or_missing(pool: &Pool, job_id: &str) -> DbError {
    match jobs::state_and_token(pool, job_id).await {
        Ok(Some((state, _))) => stale(job_id, state),
        Ok(None) => DbError::NotFound(format!("job {job_id:?}")),
        Err(error) => error.into(),
    }
}

/// `leased → succeeded`: records the artifact (the cache entry) and the metric rows, and
/// queues the dependents whose inputs are now all there. One transaction.
pub async fn complete(pool: &Pool, job_id: &str, completion: &Completion) -> Result<(), DbError> {
    if !cycle::complete(pool, job_id, completion, now_ms()).await? {
        return Err(conflict_or_missing(pool, job_id).await);
    }
    Ok(())
}

/// A failed attempt: retryable ones are requeued after a backoff while attempts are left;
/// others (bad input) fail at once, with everything downstream. Returns the new state.
pub async fn fail(
    pool: &Pool,
    timings: &Timings,
    job_id: &str,
    failure: &Failure,
) -> Result<JobState, DbError> {
    let now = now_ms();
    let error = clip(&failure.error, MAX_MESSAGE_BYTES);
    let mut tx = crate::db::begin_write(pool).await?;
    let Some(state) = jobs::mark_attempt_failed(
        &mut tx,
        job_id,
        &failure.lease_token,
        &error,
        failure.retryable,
        backoff(timings),
        now,
    )
    .await?
    else {
        tx.rollback().await?;
        return Err(conflict_or_missing(pool, job_id).await);
    };
    if state == JobState::Failed {
        jobs::fail_downstream(&mut tx, job_id, now).await?;
    }
    events::insert(
        &mut tx,
        &events::NewEvent {
            kind: if state == JobState::Failed {
                "failed"
            } else {
                "requeued"
            },
            job_id: Some(job_id),
            message: &error,
            ..Default::default()
        },
        now,
    )
    .await?;
    tx.commit().await?;
    Ok(state)
}

/// `leased → queued` without counting an attempt.
pub async fn release(pool: &Pool, job_id: &str, release: &Release) -> Result<(), DbError> {
    let now = now_ms();
    let mut tx = crate::db::begin_write(pool).await?;
    if jobs::release(&mut tx, job_id, &release.lease_token, now).await? == 0 {
        tx.rollback().await?;
        return Err(conflict_or_missing(pool, job_id).await);
    }
    events::insert(
        &mut tx,
        &events::NewEvent {
            kind: "released",
            job_id: Some(job_id),
            ..Default::default()
        },
        now,
    )
    .await?;
    tx.commit().await?;
    Ok(())
}

/// The PostgreSQL advisory lock key of the reaper ("nrgsreap" in ASCII).
const REAPER_LOCK: i64 = 0x6e72_6773_7265_6170;

/// Requeues (or fails, after `max_attempts`) every expired lease; returns how many.
pub async fn reap(pool: &Pool, timings: &Timings) -> Result<usize, DbError> {
    let now = now_ms();
    let mut tx = crate::db::begin_write(pool).await?;
    // Several coordinators on one PostgreSQL database: one reaps at a time, the others skip
    // the round (a transaction-scoped advisory lock, released at commit). SQLite has one.
    if crate::db::Backend::of(pool) == crate::db::Backend::Postgres {
        let locked: bool = sqlx::query_scalar("SELECT pg_try_advisory_xact_lock($1)")
            .bind(REAPER_LOCK)
            .fetch_one(&mut **tx)
            .await?;
        if !locked {
            tx.rollback().await?;
            return Ok(0);
        }
    }
    let reaped = jobs::reap_expired(&mut tx, backoff(timings), now).await?;
    for (job_id, state) in &reaped {
        if *state == JobState::Failed {
            jobs::fail_downstream(&mut tx, job_id, now).await?;
        }
        events::insert(
            &mut tx,
            &events::NewEvent {
                kind: "lease_expired",
                job_id: Some(job_id),
                message: state.as_str(),
                ..Default::default()
            },
            now,
        )
        .await?;
    }
    tx.commit().await?;
    Ok(reaped.len())
}

/// Runs [`reap`] every `reaper_interval_ms` until the task is aborted; wakes waiting lease
/// requests when it requeued something.
pub fn spawn_reaper(
    pool: Pool,
    timings: Timings,
    wakeups: crate::wakeups::Wakeups,
) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let mut ticker =
            tokio::time::interval(Duration::from_millis(timings.reaper_interval_ms.max(1)));
        loop {
            ticker.tick().await;
            match reap(&pool, &timings).await {
                Ok(0) => {}
                Ok(count) => {
                    tracing::info!(count, "requeued expired leases");
                    wakeups.wake();
                }
                Err(error) => tracing::warn!(%error, "lease reaper failed"),
            }
        }
    })
}

#[cfg(test)]
#[path = "leases_tests.rs"]
mod tests;
