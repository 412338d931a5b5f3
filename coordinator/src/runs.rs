//! A run as the API, the dashboard, the summary and the report show it: its state (derived
//! from its jobs' states) and its job counts per stage. The one place that folds job states
//! into a run's, so every view agrees.

use crate::db::Pool;
use crate::db::{self, DbError};
use nrgs_schemas::api::{JobCounts, RunInfo, StageCounts};
use nrgs_schemas::{JobState, RunState, Stage};

/// Adds `count` jobs in `state` to the counts.
pub fn add_count(counts: &mut JobCounts, state: JobState, count: u64) {
    match state {
        JobState::Blocked => counts.blocked += count,
        JobState::Queued => counts.queued += count,
        JobState::Leased => counts.leased += count,
        JobState::Succeeded => counts.succeeded += count,
        JobState::Failed => counts.failed += count,
        JobState::Cancelled => counts.cancelled += count,
    }
}

/// A run's info by id; `None` for an unknown run.
pub async fn run_info_by_id(pool: &Pool, id: &str) -> Result<Option<RunInfo>, DbError> {
    match db::runs::get(pool, id).await? {
        Some(run) => Ok(Some(run_info(pool, run).await?)),
        None => Ok(None),
    }
}

/// A run's info: its state and job counts per stage.
pub async fn run_info(pool: &Pool, run: db::runs::RunRow) -> Result<RunInfo, DbError> {
    let mut total = JobCounts::default();
    let mut stages: Vec<StageCounts> = Stage::ALL
        .iter()
        .map(|&stage| StageCounts {
            stage,
            jobs: JobCounts::default(),
        })
        .collect();
    for (stage, job_state, count) in db::jobs::counts_for_run(pool, &run.id).await? {
        add_count(&mut total, job_state, count as u64);
        if let Some(entry) = stages.iter_mut().find(|s| s.stage == stage) {
            add_count(&mut entry.jobs, job_state, count as u64);
        }
    }
    stages.retain(|s| s.jobs.total() > 0);
    let run_state = if run.state == RunState::Cancelled {
        RunState::Cancelled
    } else if !total.is_finished() {
        RunState::Active
    } else if total.failed > 0 || total.cancelled > 0 {
        RunState::Failed
    } else {
        RunState::Succeeded
    };
    let trials = db::runs::trials(pool, &run.id)
        .await?
        .into_iter()
        .map(|t| t.name)
        .collect();
    let protocol = db::datasets::protocol(pool, &run.dataset)
        .await?
        .unwrap_or_default();
    Ok(RunInfo {
        scenes: db::runs::scenes(pool, &run.id).await?,
        protocol,
        id: run.id,
        dataset: run.dataset,
        state: run_state,
        created_at_ms: run.created_at_ms,
        trials,
        jobs: total,
        stages,
        request: serde_json::from_str(&run.request_json).map_err(DbError::Json)?,
    })
}
