//! The worker loop (docs/architecture.md §Worker): register, long-poll for a lease, run the job's
//! stage on a rayon pool of `threads` threads (off the async executor), heartbeat every lease/3 on
//! its own task with the stage's progress, stop within a heartbeat when the job is cancelled
//! or the lease is lost, complete with the manifest and metrics, or report the failure and
//! whether a retry can help. On shutdown it stops the running stage and releases its lease.

use crate::client::{ClientError, CoordinatorClient};
use crate::stages::dispatch::{self, JobOutput, SUPPORTED_STAGES};
use crate::stages::{Progress, StageContext, StageError};
use nrgs_schemas::api::{
    Completion, Failure, Heartbeat, HeartbeatAction, Lease, RegisterWorker, Release,
};
use nrgs_store::Store;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::watch;

/// How a worker runs.
#[derive(Debug, Clone)]
pub struct RunnerConfig {
    pub coordinator: String,
    /// The object store; `None` uses the one the coordinator names at registration.
    pub store: Option<String>,
    pub token: String,
    pub threads: usize,
    pub name: String,
    /// How long one lease request waits on the coordinator.
    pub poll_wait_ms: u64,
    /// Delay between tries while the coordinator cannot be reached.
    pub retry_ms: u64,
    /// How long to keep retrying a completion while the coordinator is unreachable.
    pub completion_retry_ms: u64,
    /// Stop after this many jobs (tests); `None` runs until shutdown.
    pub max_jobs: Option<u64>,
    /// Exit (successfully) once no job could be leased for this long: a batch job or a Slurm
    /// array task ends when the work is done.
    pub exit_when_idle: Option<Duration>,
}

impl RunnerConfig {
    /// A config with the default timings.
    pub fn new(coordinator: &str, store: &str, token: &str, threads: usize) -> RunnerConfig {
        RunnerConfig {
            coordinator: coordinator.to_string(),
            store: Some(store.to_string()),
            token: token.to_string(),
            threads,
            name: format!("worker-{}", std::process::id()),
            poll_wait_ms: 10_000,
            retry_ms: 500,
            completion_retry_ms: 120_000,
            max_jobs: None,
            exit_when_idle: None,
        }
    }
}

/// What happened to one leased job.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum JobEnd {
    Completed,
    Failed,
    /// Cancelled by the coordinator, or the lease was lost: nothing reported.
    Dropped,
    /// Given back on shutdown.
    Released,
}

/// Counts of what the worker did.
#[derive(Debug, Default)]
pub struct RunnerStats {
    pub completed: AtomicU64,
    pub failed: AtomicU64,
    pub dropped: AtomicU64,
}

/// Runs the worker until `shutdown` turns true (or `max_jobs` are done).
pub async fn run_worker(
    config: RunnerConfig,
    mut shutdown: watch::Receiver<bool>,
) -> anyhow::Result<Arc<RunnerStats>> {
    let client = CoordinatorClient::new(&config.coordinator, &config.token)?;
    let pool = Arc::new(
        rayon::ThreadPoolBuilder::new()
            .num_threads(config.threads.max(1))
            .thread_name(|index| format!("nrgs-compute-{index}"))
            .build()?,
    );
    let registration = RegisterWorker {
        name: config.name.clone(),
        threads: config.threads as u32,
        stages: SUPPORTED_STAGES.to_vec(),
    };
    let worker = loop {
        match client.register(&registration).await {
            Ok(worker) => break worker,
            Err(error) if error.is_retryable() => {
                tracing::warn!(%error, "registering; retrying");
                if wait_or_shutdown(&mut shutdown, config.retry_ms).await {
                    return Ok(Arc::new(RunnerStats::default()));
                }
            }
            Err(error) => return Err(error.into()),
        }
    };
    let store_url = store_to_use(config.store.as_deref(), &worker.store)?;
    let store = Store::open(&store_url)?;
    tracing::info!(worker = %worker.id, threads = config.threads, store = %store_url, "registered");
    let stats = Arc::new(RunnerStats::default());
    let mut jobs_done = 0u64;
    let mut last_work = Instant::now();
    while !*shutdown.borrow() {
        if config.max_jobs.is_some_and(|max| jobs_done >= max) {
            break;
        }
        if let Some(idle) = config.exit_when_idle
            && last_work.elapsed() >= idle
        {
            tracing::info!(
                idle_seconds = last_work.elapsed().as_secs_f64(),
                jobs = jobs_done,
                "no work to lease for --exit-when-idle; exiting"
            );
            break;
        }
        let lease = tokio::select! {
            lease = client.lease(&worker.id, poll_wait_ms(&config, last_work)) => lease,
            _ = shutdown.changed() => break,
        };
        let lease = match lease {
            Ok(Some(lease)) => lease,
            Ok(None) => continue,
            Err(error) => {
                tracing::warn!(%error, "asking for a lease");
                if !error.is_retryable() {
                    return Err(error.into());
                }
                if wait_or_shutdown(&mut shutdown, config.retry_ms).await {
                    break;
                }
                continue;
            }
        };
        let end = run_lease(&config, &client, &store, &pool, lease, shutdown.clone()).await;
        last_work = Instant::now();
        let counter = match end {
            JobEnd::Completed => &stats.completed,
            JobEnd::Failed => &stats.failed,
            JobEnd::Dropped | JobEnd::Released => &stats.dropped,
        };
        counter.fetch_add(1, Ordering::Relaxed);
        jobs_done += 1;
    }
    // Leaving is a courtesy to the coordinator's lists: a worker that cannot reach it still
    // exits cleanly, and a lease it held expires.
    match client.deregister(&worker.id).await {
        Ok(_) => tracing::info!(worker = %worker.id, "deregistered"),
        Err(error) => tracing::warn!(%error, worker = %worker.id, "deregistering"),
    }
    tracing::info!("worker stopped");
    Ok(stats)
}

/// How long the next lease request waits: the configured long poll, cut to what is left of
/// `--exit-when-idle` so that an idle worker exits on time.
fn poll_wait_ms(config: &RunnerConfig, last_work: Instant) -> u64 {
    match config.exit_when_idle {
        Some(idle) => {
            let left = idle.saturating_sub(last_work.elapsed()).as_millis() as u64;
            config.poll_wait_ms.min(left.max(1))
        }
        None => config.poll_wait_ms,
    }
}

/// The store a worker uses: its own `--store` when that is the coordinator's (compared as
/// [`Store::shareable_url`]s), the coordinator's when it has none; a different one is an error
/// naming both, since its artifacts would be invisible to every other worker.
pub fn store_to_use(mine: Option<&str>, coordinators: &str) -> anyhow::Result<String> {
    let Some(mine) = mine else {
        return Ok(coordinators.to_string());
    };
    let ours = Store::shareable_url(mine)?;
    let theirs = Store::shareable_url(coordinators)?;
    if ours != theirs {
        anyhow::bail!(
            "this worker's --store {mine} ({ours}) is not the coordinator's store {theirs}: \
             its artifacts would be invisible to the coordinator and the other workers; \
             start it with --store {theirs}, or without --store to use the coordinator's"
        );
    }
    Ok(theirs)
}

/// Sleeps `ms`; true when shutdown was asked for meanwhile.
async fn wait_or_shutdown(shutdown: &mut watch::Receiver<bool>, ms: u64) -> bool {
    tokio::select! {
        _ = tokio::time::sleep(Duration::from_millis(ms)) => *shutdown.borrow(),
        _ = shutdown.changed() => true,
    }
}

/// Why the heartbeat task stopped the stage.
const STOP_NONE: u64 = 0;
const STOP_CANCELLED: u64 = 1;
const STOP_LOST: u64 = 2;

/// Runs one leased job to its end.
pub async fn run_lease(
    config: &RunnerConfig,
    client: &CoordinatorClient,
    store: &Store,
    pool: &Arc<rayon::ThreadPool>,
    lease: Lease,
    mut shutdown: watch::Receiver<bool>,
) -> JobEnd {
    let job_id = lease.job.job_id.clone();
    tracing::info!(job = %job_id, stage = %lease.job.stage, scene = %lease.job.scene, attempt = lease.attempt, "leased");
    let cancelled = Arc::new(AtomicBool::new(false));
    let latest: Arc<Mutex<Option<Progress>>> = Arc::new(Mutex::new(None));
    let sink = latest.clone();
    let ctx = StageContext {
        store: store.clone(),
        progress: Arc::new(move |progress: &Progress| {
            if let Ok(mut slot) = sink.lock() {
                *slot = Some(progress.clone());
            }
        }),
        cancelled: cancelled.clone(),
        producing_job: Some(job_id.clone()),
    };
    let stop_reason = Arc::new(AtomicU64::new(STOP_NONE));
    let heartbeats = tokio::spawn(heartbeat_loop(
        client.clone(),
        job_id.clone(),
        lease.lease_token.clone(),
        Duration::from_millis(lease.heartbeat_ms.max(1)),
        latest,
        cancelled.clone(),
        stop_reason.clone(),
    ));
    let spec = lease.job.clone();
    let compute = pool.clone();
    let handle = tokio::runtime::Handle::current();
    let stage = tokio::task::spawn_blocking(move || {
        compute.install(|| handle.block_on(dispatch::run_job(&ctx, &spec)))
    });
    tokio::pin!(stage);
    let mut shutting_down = false;
    let result: Result<JobOutput, StageError> = loop {
        tokio::select! {
            joined = &mut stage => break joined.unwrap_or_else(|e| Err(StageError::internal(format!("the stage panicked: {e}")))),
            _ = shutdown.changed(), if !shutting_down => {
                tracing::info!(job = %job_id, "shutdown: stopping the stage and releasing its lease");
                shutting_down = true;
                cancelled.store(true, Ordering::Relaxed);
            }
        }
    };
    heartbeats.abort();
    let token = lease.lease_token.clone();
    if shutting_down {
        let _ = client
            .release(&job_id, &Release { lease_token: token })
            .await;
        return JobEnd::Released;
    }
    match stop_reason.load(Ordering::Relaxed) {
        STOP_CANCELLED => {
            tracing::info!(job = %job_id, "cancelled by the coordinator");
            return JobEnd::Dropped;
        }
        STOP_LOST => {
            tracing::warn!(job = %job_id, "lease lost; dropping the work");
            return JobEnd::Dropped;
        }
        _ => {}
    }
    match result {
        Ok(output) => {
            let completion = Completion {
                lease_token: token,
                manifest_key: output.manifest.location.manifest_key(),
                metrics: output.metrics,
            };
            let started = Instant::now();
            loop {
                match client.complete(&job_id, &completion).await {
                    Ok(()) => {
                        tracing::info!(job = %job_id, "completed");
                        return JobEnd::Completed;
                    }
                    Err(error)
                        if error.is_retryable()
                            && started.elapsed().as_millis()
                                < u128::from(config.completion_retry_ms) =>
                    {
                        tracing::warn!(job = %job_id, %error, "completing; retrying");
                        tokio::time::sleep(Duration::from_millis(config.retry_ms)).await;
                    }
                    Err(error) => {
                        tracing::warn!(job = %job_id, %error, "completion refused");
                        return JobEnd::Dropped;
                    }
                }
            }
        }
        Err(StageError::Cancelled) => JobEnd::Dropped,
        Err(error) => {
            let failure = failure_report(&error, token);
            tracing::warn!(job = %job_id, error = %failure.error, retryable = failure.retryable, "stage failed");
            match client.fail(&job_id, &failure).await {
                Ok(()) => JobEnd::Failed,
                Err(error) => {
                    tracing::warn!(job = %job_id, %error, "reporting the failure");
                    JobEnd::Dropped
                }
            }
        }
    }
}

/// The failure a worker reports for a stage's error. The message may quote a multi-megabyte
/// input; the coordinator keeps at most `MAX_MESSAGE_BYTES` of it, so only that much travels
/// (and is logged): a body past the coordinator's limit would be refused with 413 and the job
/// would end as "lease expired", its cause lost.
fn failure_report(error: &StageError, lease_token: String) -> Failure {
    let message = error.to_string();
    let message = nrgs_schemas::limits::clip(&message, nrgs_schemas::limits::MAX_MESSAGE_BYTES);
    Failure {
        lease_token,
        error: message.into_owned(),
        retryable: error.is_retryable(),
    }
}

/// Heartbeats every `interval` with the latest progress; sets `cancelled` when the
/// coordinator says cancel (or refuses the token), recording why in `stop_reason`.
async fn heartbeat_loop(
    client: CoordinatorClient,
    job_id: String,
    lease_token: String,
    interval: Duration,
    latest: Arc<Mutex<Option<Progress>>>,
    cancelled: Arc<AtomicBool>,
    stop_reason: Arc<AtomicU64>,
) {
    let mut ticker = tokio::time::interval(interval);
    ticker.tick().await;
    loop {
        ticker.tick().await;
        let progress = latest.lock().ok().and_then(|slot| slot.clone());
        let beat = Heartbeat {
            lease_token: lease_token.clone(),
            done: progress.as_ref().map_or(0, |p| p.done),
            total: progress.as_ref().map_or(0, |p| p.total),
            message: progress.map(|p| p.message).unwrap_or_default(),
        };
        match client.heartbeat(&job_id, &beat).await {
            Ok(answer) if answer.action == HeartbeatAction::Cancel => {
                stop_reason.store(STOP_CANCELLED, Ordering::Relaxed);
                cancelled.store(true, Ordering::Relaxed);
                return;
            }
            Ok(_) => {}
            Err(ClientError::Conflict(message)) => {
                tracing::warn!(job = %job_id, %message, "heartbeat refused");
                stop_reason.store(STOP_LOST, Ordering::Relaxed);
                cancelled.store(true, Ordering::Relaxed);
                return;
            }
            Err(error) => tracing::warn!(job = %job_id, %error, "heartbeat failed; retrying"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A stage error quoting a 10 MB input is reported clipped, in a body far under the
    /// coordinator's 64 KiB limit for `/fail`, and keeps its start and its kind.
    #[test]
    fn a_failure_quoting_a_huge_input_is_reported_clipped() {
        let huge = "x".repeat(10 << 20);
        let error = StageError::bad_input(format!("label/frame_00001.json: category {huge:?}"));
        let failure = failure_report(&error, "token".into());
        assert!(
            failure.error.len() <= nrgs_schemas::limits::MAX_MESSAGE_BYTES,
            "{} bytes",
            failure.error.len()
        );
        assert!(
            failure.error.contains("label/frame_00001.json"),
            "{}",
            &failure.error[..80]
        );
        assert!(!failure.retryable);
        let body = serde_json::to_vec(&failure).unwrap();
        assert!(
            body.len() < 64 * 1024,
            "a /fail body of {} bytes",
            body.len()
        );
        // A short message travels whole.
        let failure = failure_report(&StageError::bad_input("no PLY".to_string()), "t".into());
        assert!(failure.error.ends_with("no PLY"), "{}", failure.error);
    }
}
