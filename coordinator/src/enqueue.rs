//! Putting planned jobs into the database, shared by the scheduler (a run's jobs) and the
//! synth endpoint (a dataset's): a job whose cache key exists is reused (a cancelled one
//! revived, its priority raised), a new one starts `succeeded` when its artifact is already
//! committed, `queued` when its dependencies are done, `blocked` otherwise.

use crate::db::{DbError, Tx, jobs, results, runs};
use crate::scheduler::ScheduleError;
use nrgs_schemas::JobState;
use nrgs_schemas::api::JobSpec;
use nrgs_schemas::plan;

/// What `ensure_job` needs to know about a job.
pub struct JobNeed<'a> {
    pub spec: JobSpec,
    pub depth: i64,
    pub depends_on: &'a [&'a str],
}

/// What every job inserted by one request shares.
pub struct EnqueueContext<'a> {
    /// The run the jobs are linked to; none for a dataset's synth jobs.
    pub run_id: Option<&'a str>,
    pub priority: i64,
    pub max_attempts: i64,
    pub now: i64,
}

/// Returns the job of the spec's cache key, creating it (or reviving a cancelled one), and
/// links it to the run; whether it was inserted comes second.
pub async fn ensure_job_inserted(
    tx: &mut Tx<'_>,
    context: &EnqueueContext<'_>,
    need: JobNeed<'_>,
) -> Result<(String, bool), ScheduleError> {
    let cache_key = need.spec.output.cache_key.as_str().to_string();
    let (id, inserted) = match jobs::find_by_cache_key(tx, &cache_key).await? {
        Some((id, state)) => {
            if state == JobState::Cancelled {
                jobs::revive_cancelled(tx, &id, context.now).await?;
            }
            jobs::raise_priority(tx, &id, context.priority).await?;
            (id, false)
        }
        None => {
            let id = plan::job_id(need.spec.stage, &need.spec.output.cache_key);
            let mut spec = need.spec.clone();
            spec.job_id = id.clone();
            let committed = results::artifact_manifest(tx, &cache_key).await?;
            let mut all_deps_done = true;
            for dependency in need.depends_on {
                all_deps_done &=
                    jobs::state_in_tx(tx, dependency).await? == Some(JobState::Succeeded);
            }
            let state = match (&committed, all_deps_done) {
                (Some(_), _) => JobState::Succeeded,
                (None, true) => JobState::Queued,
                (None, false) => JobState::Blocked,
            };
            let spec_json = serde_json::to_string(&spec).map_err(DbError::Json)?;
            let inserted = jobs::insert_if_absent(
                tx,
                &jobs::NewJob {
                    id: &id,
                    cache_key: &cache_key,
                    stage: spec.stage,
                    depth: need.depth,
                    dataset: spec.dataset.as_str(),
                    scene: spec.scene.as_str(),
                    spec_json: &spec_json,
                    state,
                    priority: context.priority,
                    max_attempts: context.max_attempts,
                    manifest_key: committed.as_deref(),
                    now_ms: context.now,
                },
            )
            .await?;
            for dependency in need.depends_on {
                jobs::insert_dependency(tx, &id, dependency).await?;
            }
            (id, inserted)
        }
    };
    if let Some(run_id) = context.run_id {
        runs::link_job(tx, run_id, &id).await?;
    }
    Ok((id, inserted))
}

/// [`ensure_job_inserted`] without the flag.
pub async fn ensure_job(
    tx: &mut Tx<'_>,
    context: &EnqueueContext<'_>,
    need: JobNeed<'_>,
) -> Result<String, ScheduleError> {
    Ok(ensure_job_inserted(tx, context, need).await?.0)
}
