//! End to end: a real coordinator and real `nrgs-worker run` processes on 127.0.0.1, over a
//! store in a temporary folder (and over S3 when `NRGS_TEST_S3_URL` is set), running the
//! ingest and lift of small scenes and every stage of small synthetic ones: every job succeeds
//! once; a worker killed with SIGKILL in the middle of a lift or of a regularize loses its
//! lease to the other worker and its late completion is refused, and the regularize's run ends
//! with the results of a fault-free one; a coordinator killed mid-run resumes without running
//! a finished job again; a sweep gives the same results with two workers as with one;
//! cancelling a run stops a worker's running lift at its next heartbeat.
//! Over PostgreSQL (`NRGS_TEST_POSTGRES_URL`), two coordinators share a database and survive
//! the kill of one.

use anyhow::{Context, Result};
use nrgs_schemas::api::{JobInfo, ResultRow, RunCreated, RunInfo, WorkerInfo};
use nrgs_schemas::artifact::{ArtifactKind, ArtifactLocation};
use nrgs_schemas::synth::{SynthParams, SynthPreset};
use nrgs_schemas::{DatasetName, JobState, RunState, SceneName};
use nrgs_store::Store;
use nrgs_store::artifact::read_manifest;
use nrgs_tests::scene::{SceneSize, write_scene};
use nrgs_tests::{
    Api, Process, TestTimings, start_coordinator, start_worker_with, wait_for, wait_until,
};
use nrgs_worker::stages::synth::{run_synth, scene_name};
use std::collections::BTreeSet;
use std::path::PathBuf;
use std::time::Duration;

const DATASET: &str = "synth";

/// What a cluster's dataset holds.
enum Scenes {
    /// Scenes of the test layout (`nrgs_tests::scene`): no labels, so ingest and lift only.
    Plain(usize, SceneSize),
    /// Scenes of the synthetic generator, with labels and text embeddings: every stage runs.
    Synth(Box<SynthParams>),
}

impl Scenes {
    /// Writes the scenes into the store; returns their names.
    async fn write(&self, store: &Store, dataset: &DatasetName) -> Result<Vec<String>> {
        match self {
            Scenes::Plain(count, size) => {
                let names: Vec<String> = (0..*count).map(|i| format!("scene_{i:02}")).collect();
                for name in &names {
                    write_scene(store, dataset, &SceneName::new(name.clone())?, *size).await?;
                }
                Ok(names)
            }
            Scenes::Synth(params) => {
                run_synth(store, dataset, params, |_, _, _| {})
                    .await
                    .map_err(|e| anyhow::anyhow!("synth: {e}"))?;
                Ok((0..params.num_scenes)
                    .map(|i| scene_name(i).to_string())
                    .collect())
            }
        }
    }
}

/// `num_scenes` scenes of the synthetic `tiny` preset cut down to what a debug build runs
/// through every stage in seconds: 3 000 Gaussians, 3 objects, 6 training and 2 test views
/// at 96×72 (512-d features, default noise, seed 0).
fn synth_scenes(num_scenes: u32) -> Scenes {
    Scenes::Synth(Box::new(SynthParams {
        preset: SynthPreset::Tiny,
        num_scenes,
        num_gaussians: Some(3_000),
        num_train_views: Some(6),
        num_test_views: Some(2),
        width: Some(96),
        height: Some(72),
        num_objects: Some(3),
        ..SynthParams::default()
    }))
}

struct Cluster {
    dir: tempfile::TempDir,
    store_url: String,
    database: PathBuf,
    coordinator: Process,
    api: Api,
    workers: Vec<Process>,
    /// Environment of every worker it starts.
    worker_env: Vec<(String, String)>,
}

impl Cluster {
    /// Writes the scenes, starts a coordinator and `num_workers` workers, and registers the
    /// dataset.
    async fn start(
        store_url: Option<String>,
        scenes: &Scenes,
        num_workers: usize,
        lease_ms: u64,
    ) -> Result<Cluster> {
        Self::start_with(
            store_url,
            scenes,
            num_workers,
            TestTimings::lease(lease_ms),
            &[],
        )
        .await
    }

    /// [`Cluster::start`] with the coordinator's timings given.
    async fn start_with(
        store_url: Option<String>,
        scenes: &Scenes,
        num_workers: usize,
        timings: TestTimings,
        worker_env: &[(String, String)],
    ) -> Result<Cluster> {
        Self::start_on(None, store_url, scenes, num_workers, timings, worker_env).await
    }

    /// [`Cluster::start_with`] on the database `database` names (a PostgreSQL URL, say), or
    /// on a SQLite file in the cluster's folder.
    async fn start_on(
        database: Option<&str>,
        store_url: Option<String>,
        scenes: &Scenes,
        num_workers: usize,
        timings: TestTimings,
        worker_env: &[(String, String)],
    ) -> Result<Cluster> {
        let dir = tempfile::tempdir()?;
        let store_url =
            store_url.unwrap_or_else(|| dir.path().join("store").to_string_lossy().into_owned());
        let store = Store::open(&store_url)?;
        let names = scenes.write(&store, &DatasetName::new(DATASET)?).await?;
        let database = database.map_or_else(|| dir.path().join("nrgs.db"), PathBuf::from);
        let (coordinator, url) = start_coordinator(
            &database,
            &store_url,
            "127.0.0.1:0",
            timings,
            &dir.path().join("coordinator.log"),
        )?;
        let api = Api::new(&url);
        let (status, text) = api
            .post(
                "/api/datasets",
                &serde_json::json!({"name": DATASET, "scenes": names}),
            )
            .await?;
        anyhow::ensure!(status == 200, "registering the dataset: {status} {text}");
        let mut cluster = Cluster {
            dir,
            store_url,
            database,
            coordinator,
            api,
            workers: Vec::new(),
            worker_env: worker_env.to_vec(),
        };
        for index in 0..num_workers {
            cluster.add_worker(&format!("w{index}"))?;
        }
        Ok(cluster)
    }

    fn add_worker(&mut self, name: &str) -> Result<()> {
        let log = self.dir.path().join(format!("{name}.log"));
        let worker = start_worker_with(
            &self.api.base_url,
            &self.store_url,
            name,
            &log,
            &self.worker_env,
        )?;
        self.workers.push(worker);
        Ok(())
    }

    async fn submit(&self, request: &serde_json::Value) -> Result<RunCreated> {
        let (status, text) = self.api.post("/api/runs", request).await?;
        anyhow::ensure!(status == 200, "submitting: {status} {text}");
        Ok(serde_json::from_str(&text)?)
    }

    async fn submit_lift_run(&self) -> Result<RunCreated> {
        self.submit(&serde_json::json!({
            "dataset": DATASET,
            "baseline": false,
            "ingest": {"rows_per_shard": 4096},
            "lift": {"feature_dim": 4, "precision": "f32", "rows_per_shard": 4096},
        }))
        .await
    }

    /// Every result row of a run ([`results_from`] its coordinator).
    async fn results(&self, run_id: &str) -> Result<Vec<ResultRow>> {
        results_from(&self.api, run_id).await
    }

    async fn run(&self, id: &str) -> Result<RunInfo> {
        self.api.get(&format!("/api/runs/{id}")).await
    }

    async fn jobs(&self, run_id: &str) -> Result<Vec<JobInfo>> {
        self.api.get(&format!("/api/jobs?run={run_id}")).await
    }

    /// The run's jobs, each of them succeeded, leased once and completed once (all of the
    /// run's jobs are there).
    async fn jobs_each_run_once(&self, run: &RunCreated) -> Result<Vec<JobInfo>> {
        let jobs = self.jobs(&run.run_id).await?;
        assert_eq!(jobs.len() as u64, run.num_jobs);
        for job in &jobs {
            assert_eq!(job.state, JobState::Succeeded, "{job:?}");
            assert_eq!(job.num_leases, 1, "{} ran more than once: {job:?}", job.id);
            assert_eq!(job.num_completions, 1, "{job:?}");
        }
        Ok(jobs)
    }

    async fn wait_for_success(&self, run_id: &str, timeout: Duration) -> Result<()> {
        wait_until("the run to succeed", timeout, || async {
            let run = self.run(run_id).await?;
            anyhow::ensure!(
                run.state != RunState::Failed,
                "the run failed: {:?}",
                run.jobs
            );
            Ok(run.state == RunState::Succeeded)
        })
        .await
        .map_err(|e| anyhow::anyhow!("{e}\n{}", self.logs()))
    }

    /// The logs of every process, for failure messages.
    fn logs(&self) -> String {
        let mut out = String::new();
        for entry in std::fs::read_dir(self.dir.path())
            .into_iter()
            .flatten()
            .flatten()
        {
            if entry.path().extension().is_some_and(|e| e == "log") {
                let text = std::fs::read_to_string(entry.path()).unwrap_or_default();
                let tail: Vec<&str> = text.lines().rev().take(15).collect();
                out.push_str(&format!("--- {}\n", entry.path().display()));
                out.extend(tail.into_iter().rev().map(|l| format!("{l}\n")));
            }
        }
        out
    }
}

/// Every result row of a run as one coordinator serves it, sorted by trial, scene, frame,
/// query and metric, less the wall-clock timings (`*_seconds`), which no two runs share.
async fn results_from(api: &Api, run_id: &str) -> Result<Vec<ResultRow>> {
    let rows: Vec<ResultRow> = api
        .get(&format!("/api/runs/{run_id}/results?limit=100000"))
        .await?;
    let mut rows: Vec<ResultRow> = rows
        .into_iter()
        .filter(|row| !row.metric.ends_with("_seconds"))
        .collect();
    // In an order of their own, not the coordinator's (which follows the job ids).
    rows.sort_by(|a, b| {
        (&a.trial, &a.scene, &a.frame, &a.query, &a.metric)
            .cmp(&(&b.trial, &b.scene, &b.frame, &b.query, &b.metric))
    });
    Ok(rows)
}

/// Every job succeeded exactly once, each lift was leased once.
async fn assert_every_job_ran_once(
    cluster: &Cluster,
    run_id: &str,
    num_scenes: usize,
) -> Result<()> {
    let jobs = cluster.jobs(run_id).await?;
    assert_eq!(jobs.len(), 2 * num_scenes);
    for job in &jobs {
        assert_eq!(job.state, JobState::Succeeded, "{job:?}");
        assert_eq!(job.num_completions, 1, "{job:?}");
        assert_eq!(job.num_leases, 1, "{} ran more than once", job.id);
        let key = job.manifest_key.as_deref().unwrap();
        assert!(key.ends_with("/manifest.json"));
    }
    let store = Store::open(&cluster.store_url)?;
    for job in jobs.iter().filter(|j| j.stage.as_str() == "lift") {
        let manifest_key = job.manifest_key.clone().unwrap();
        assert!(
            store.head(&manifest_key).await?.is_some(),
            "{manifest_key} missing"
        );
    }
    Ok(())
}

async fn two_workers_run_every_scene(store_url: Option<String>) -> Result<()> {
    let cluster = Cluster::start(store_url, &Scenes::Plain(3, SceneSize::SMALL), 2, 3_000).await?;
    let run = cluster.submit_lift_run().await?;
    assert_eq!(run.num_jobs, 6);
    cluster
        .wait_for_success(&run.run_id, Duration::from_secs(60))
        .await?;
    assert_every_job_ran_once(&cluster, &run.run_id, 3).await?;
    let again = cluster.submit_lift_run().await?;
    assert!(!again.created, "the same run again is the same run");
    let workers: Vec<WorkerInfo> = cluster.api.get("/api/workers").await?;
    assert_eq!(workers.len(), 2);
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_workers_run_ingest_and_lift_of_every_scene_once() -> Result<()> {
    two_workers_run_every_scene(None).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_workers_on_an_s3_store() -> Result<()> {
    let Ok(base) = std::env::var("NRGS_TEST_S3_URL") else {
        eprintln!("NRGS_TEST_S3_URL is not set: skipping the S3 variant");
        return Ok(());
    };
    let unique = format!(
        "{}/orchestration-{}",
        base.trim_end_matches('/'),
        std::process::id()
    );
    two_workers_run_every_scene(Some(unique)).await
}

/// Workers get the store from the coordinator: a worker started in another folder without
/// `--store` runs the whole run on the coordinator's store (it writes no store of its own) and,
/// with `--exit-when-idle`, exits 0 by itself once the run is done; a worker with another store
/// is refused at once with both stores named.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_without_a_store_uses_the_coordinators_and_exits_when_idle() -> Result<()> {
    let cluster = Cluster::start(None, &Scenes::Plain(2, SceneSize::SMALL), 0, 3_000).await?;
    let elsewhere = tempfile::tempdir()?;
    let log = cluster.dir.path().join("idle.log");
    let worker = |extra: &[&str]| {
        let mut command = std::process::Command::new(nrgs_tests::binary("nrgs-worker"));
        command
            .current_dir(elsewhere.path())
            .env_remove("NRGS_STORE")
            .env("NRGS_TOKEN", nrgs_tests::TEST_TOKEN)
            .env("RUST_LOG", "info")
            .args([
                "--threads",
                "1",
                "run",
                "--coordinator",
                &cluster.api.base_url,
            ])
            .args(["--poll-wait-ms", "300", "--retry-ms", "50"])
            .args(extra);
        command
    };
    let started = std::time::Instant::now();
    let mut idle = worker(&["--name", "idle", "--exit-when-idle", "3"])
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(&log)?)
        .spawn()?;
    let run = cluster.submit_lift_run().await?;
    cluster
        .wait_for_success(&run.run_id, Duration::from_secs(60))
        .await?;
    let done = started.elapsed();
    assert_every_job_ran_once(&cluster, &run.run_id, 2).await?;
    let status = loop {
        if let Some(status) = idle.try_wait()? {
            break status;
        }
        anyhow::ensure!(
            started.elapsed() < done + Duration::from_secs(30),
            "the idle worker did not exit:\n{}",
            std::fs::read_to_string(&log)?
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    let exited = started.elapsed();
    nrgs_tests::figure!(
        "timeline: run done at {:.1} s, idle worker exited at {:.1} s ({status})",
        done.as_secs_f64(),
        exited.as_secs_f64()
    );
    assert!(status.success(), "{}", std::fs::read_to_string(&log)?);
    // It deregistered as it exited: listed with the time it left.
    let workers: Vec<WorkerInfo> = cluster.api.get("/api/workers").await?;
    let listed = workers
        .iter()
        .find(|w| w.name == "idle")
        .expect("the idle worker is listed");
    assert!(
        listed.left_at_ms.is_some(),
        "the idle worker did not deregister: {listed:?}\n{}",
        std::fs::read_to_string(&log)?
    );
    assert!(
        !elsewhere.path().join("nrgs-data").exists(),
        "the worker made a store of its own in its working directory"
    );
    let other = tempfile::tempdir()?;
    let other_store = other.path().join("store");
    let refused =
        worker(&["--name", "stray", "--store", other_store.to_str().unwrap()]).output()?;
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success(), "a worker with another store ran");
    let coordinators = Store::shareable_url(&cluster.store_url)?;
    assert!(
        stderr.contains(&coordinators) && stderr.contains(other_store.to_str().unwrap()),
        "the refusal names both stores: {stderr}"
    );
    Ok(())
}

impl Cluster {
    /// Waits for the run's job of `stage` to be leased with some progress reported; returns it
    /// as the REST job list showed it.
    async fn wait_for_progress(&self, run_id: &str, stage: &str) -> Result<JobInfo> {
        let path = format!("/api/jobs?run={run_id}&stage={stage}");
        wait_for(
            &format!("the {stage} to report progress"),
            Duration::from_secs(120),
            || async {
                let jobs: Vec<JobInfo> = self.api.get(&path).await?;
                Ok(jobs
                    .into_iter()
                    .find(|job| job.state == JobState::Leased && job.progress_done >= 1))
            },
        )
        .await
        .map_err(|e| anyhow::anyhow!("{e}\n{}", self.logs()))
    }

    /// SIGKILLs the worker holding `job`'s lease; returns the lease token it held, read from
    /// the database before the kill (and checked to be that worker's).
    async fn kill_holder(&mut self, job: &JobInfo) -> Result<String> {
        let workers: Vec<WorkerInfo> = self.api.get("/api/workers").await?;
        let holder = workers
            .iter()
            .find(|w| Some(&w.id) == job.worker_id.as_ref())
            .context("the job's worker is registered")?;
        let index = self
            .workers
            .iter()
            .position(|p| p.name == holder.name)
            .context("the job's worker is one of ours")?;
        let pool =
            sqlx::SqlitePool::connect(&format!("sqlite://{}?mode=ro", self.database.display()))
                .await?;
        let (token, worker_id): (String, String) =
            sqlx::query_as("SELECT lease_token, worker_id FROM jobs WHERE id = ?")
                .bind(&job.id)
                .fetch_one(&pool)
                .await?;
        pool.close().await;
        anyhow::ensure!(worker_id == holder.id, "{} changed hands already", job.id);
        self.workers[index].kill();
        Ok(token)
    }
}

/// Where a job commits its artifact.
fn output_location(job: &JobInfo) -> Result<ArtifactLocation> {
    Ok(ArtifactLocation {
        dataset: DatasetName::new(job.dataset.clone())?,
        scene: SceneName::new(job.scene.clone())?,
        kind: ArtifactKind::of_stage(job.stage),
        cache_key: job
            .cache_key
            .clone()
            .try_into()
            .map_err(anyhow::Error::msg)?,
    })
}

/// The attempts of an artifact that have written anything.
async fn attempts(store: &Store, location: &ArtifactLocation) -> Result<BTreeSet<String>> {
    let prefix = format!("{}/attempts/", location.prefix());
    Ok(store
        .list(&prefix)
        .await?
        .iter()
        .filter_map(|object| {
            let key = object.location.as_ref().strip_prefix(&prefix)?;
            key.split('/').next().map(str::to_string)
        })
        .collect())
}

/// What the store showed of a job's artifact when its worker was killed.
struct AtKill {
    location: ArtifactLocation,
    attempts: BTreeSet<String>,
}

/// Right after the kill: the killed attempt committed nothing (no manifest, so no reader
/// trusts any of its objects).
async fn nothing_committed(cluster: &Cluster, job: &JobInfo) -> Result<AtKill> {
    let store = Store::open(&cluster.store_url)?;
    let location = output_location(job)?;
    assert!(
        store.head(&location.manifest_key()).await?.is_none(),
        "a manifest of {} right after the kill",
        job.id
    );
    let attempts = attempts(&store, &location).await?;
    Ok(AtKill { location, attempts })
}

/// After the run succeeded: the killed job was leased again and completed once, by the other
/// worker, whose attempt (not one that existed at the kill) is the committed manifest; a late
/// completion under the killed worker's token is refused with 409.
async fn assert_taken_over(
    cluster: &Cluster,
    killed: &JobInfo,
    at_kill: &AtKill,
    token: &str,
) -> Result<()> {
    let after: JobInfo = cluster.api.get(&format!("/api/jobs/{}", killed.id)).await?;
    assert_eq!(after.state, JobState::Succeeded);
    assert_eq!(after.num_leases, 2, "leased again after the expiry");
    assert_eq!(after.num_completions, 1);
    assert!(
        after.worker_id.is_some() && after.worker_id != killed.worker_id,
        "the other worker finished it: {:?}",
        after.worker_id
    );
    assert_eq!(
        after.manifest_key.as_deref(),
        Some(at_kill.location.manifest_key().as_str())
    );
    let store = Store::open(&cluster.store_url)?;
    let manifest = read_manifest(&store, &at_kill.location).await?.unwrap();
    assert_eq!(manifest.producing_job.as_deref(), Some(killed.id.as_str()));
    assert!(
        !at_kill.attempts.contains(&manifest.attempt_id),
        "the committed attempt {} had started before the kill",
        manifest.attempt_id
    );
    let (status, text) = cluster
        .api
        .post(
            &format!("/api/jobs/{}/complete", killed.id),
            &serde_json::json!({"lease_token": token, "manifest_key": at_kill.location.manifest_key()}),
        )
        .await?;
    assert_eq!(
        status, 409,
        "a late completion under the killed worker's token: {text}"
    );
    let again: JobInfo = cluster.api.get(&format!("/api/jobs/{}", killed.id)).await?;
    assert_eq!(again.num_completions, 1, "the late completion counted");
    Ok(())
}

/// A lift that takes a few seconds in a debug build, so a kill lands in its middle.
const SLOW: SceneSize = SceneSize {
    num_gaussians: 20_000,
    num_train_views: 60,
    width: 160,
    height: 120,
};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_killed_mid_lift_loses_its_lease_to_the_other() -> Result<()> {
    let mut cluster = Cluster::start(None, &Scenes::Plain(1, SLOW), 2, 1_500).await?;
    let run = cluster.submit_lift_run().await?;
    let lift = cluster.wait_for_progress(&run.run_id, "lift").await?;
    assert!(
        lift.progress_done < lift.progress_total,
        "killed in the middle"
    );
    let token = cluster.kill_holder(&lift).await?;
    let at_kill = nothing_committed(&cluster, &lift).await?;
    cluster
        .wait_for_success(&run.run_id, Duration::from_secs(120))
        .await?;
    assert_taken_over(&cluster, &lift, &at_kill, &token).await
}

/// A sweep of `gamma × lambda_cos` on the synthetic scenes, with small regularize params
/// (`epochs` epochs of a 64 wide MLP); seed 0.
fn sweep_request(
    gamma: &[f64],
    lambda_cos: &[f64],
    epochs: u32,
    baseline: bool,
) -> serde_json::Value {
    serde_json::json!({
        "dataset": DATASET,
        "baseline": baseline,
        "grid": {
            "gamma": gamma,
            "lambda_cos": lambda_cos,
            "base": {"epochs": epochs, "hidden_width": 64, "batch_size": 1024},
        },
    })
}

/// Runs `request` to its end on a fresh cluster (new database and store) of `num_workers`
/// workers; returns the run's result rows. Every job succeeded, each exactly once.
async fn results_of_a_fault_free_run(
    scenes: &Scenes,
    num_workers: usize,
    request: &serde_json::Value,
) -> Result<Vec<ResultRow>> {
    let cluster = Cluster::start(None, scenes, num_workers, 3_000).await?;
    let run = cluster.submit(request).await?;
    cluster
        .wait_for_success(&run.run_id, Duration::from_secs(300))
        .await?;
    let jobs = cluster.jobs_each_run_once(&run).await?;
    let info = cluster.run(&run.run_id).await?;
    let lifts: Vec<&JobInfo> = jobs.iter().filter(|j| j.stage.as_str() == "lift").collect();
    let lifted_scenes: BTreeSet<&str> = lifts.iter().map(|j| j.scene.as_str()).collect();
    assert_eq!(lifts.len(), info.scenes.len(), "one lift per scene");
    assert_eq!(lifted_scenes.len(), info.scenes.len(), "every scene lifted");
    let workers: Vec<WorkerInfo> = cluster.api.get("/api/workers").await?;
    assert_eq!(workers.len(), num_workers);
    let busy: BTreeSet<&str> = jobs.iter().filter_map(|j| j.worker_id.as_deref()).collect();
    assert_eq!(busy.len(), num_workers, "every worker ran jobs");
    cluster.results(&run.run_id).await
}

/// A regularize trial long enough that a kill lands in the middle of its training on a fast
/// machine too: 40 epochs on 7 500 samples, about 16 s in a debug build on 2 busy cores here
/// (0.4 s an epoch). With 16 epochs, CI's machine of stop 30 was past the middle at the first
/// progress the test read (9/16).
const KILL_EPOCHS: u32 = 40;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_killed_mid_regularize_loses_its_lease_and_the_results_stand() -> Result<()> {
    let scenes = synth_scenes(1);
    let request = sweep_request(&[3.0], &[1.0], KILL_EPOCHS, false);
    let mut cluster = Cluster::start(None, &scenes, 2, 1_500).await?;
    let run = cluster.submit(&request).await?;
    assert_eq!(run.num_jobs, 4, "ingest, lift, regularize, evaluate");
    let regularize = cluster.wait_for_progress(&run.run_id, "regularize").await?;
    // Progress arrives with heartbeats (lease / 3 = 0.5 s apart), so it can lag the worker
    // by one: seen before the last epoch, the kill lands at least a few epochs before the end
    // on any machine this runs on; `nothing_committed` below checks that it did.
    assert!(
        regularize.progress_done < regularize.progress_total,
        "killed in the middle: {}/{}",
        regularize.progress_done,
        regularize.progress_total
    );
    nrgs_tests::figure!(
        "killing the regularize at epoch {}/{}",
        regularize.progress_done,
        regularize.progress_total
    );
    let token = cluster.kill_holder(&regularize).await?;
    let at_kill = nothing_committed(&cluster, &regularize).await?;
    cluster
        .wait_for_success(&run.run_id, Duration::from_secs(180))
        .await?;
    assert_taken_over(&cluster, &regularize, &at_kill, &token).await?;
    let results = cluster.results(&run.run_id).await?;
    drop(cluster);

    let fault_free = results_of_a_fault_free_run(&scenes, 1, &request).await?;
    assert!(
        results
            .iter()
            .any(|r| r.metric == "miou" && r.frame.is_none()),
        "the run has scene results: {results:?}"
    );
    assert_same_results(&results, &fault_free, "killed against fault-free");
    Ok(())
}

/// Two runs' result rows are equal, value for value (bitwise). The run and job ids are not
/// compared: each cluster writes its dataset anew, and a local store's file versions (inode,
/// modification time) enter the cache keys and the run's identity (docs/store.md §Input
/// digests).
fn assert_same_results(a: &[ResultRow], b: &[ResultRow], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: numbers of rows");
    let key = |r: &ResultRow| {
        (
            r.trial.clone(),
            r.scene.clone(),
            r.frame.clone(),
            r.query.clone(),
            r.metric.clone(),
        )
    };
    for (a, b) in a.iter().zip(b) {
        assert_eq!(key(a), key(b), "{what}");
        assert_eq!(
            a.value.to_bits(),
            b.value.to_bits(),
            "{what}: {a:?} against {b:?}"
        );
    }
}

/// Two synthetic scenes, a two-cell grid (gamma 0 and 3, lambda_cos 1, 3 epochs) and the
/// baseline, on a fresh cluster of two workers and then on one of a single worker (each with
/// one compute thread, so training is bitwise deterministic): the same result rows.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sweep_gives_the_same_results_with_two_workers_as_with_one() -> Result<()> {
    let scenes = synth_scenes(2);
    let request = sweep_request(&[0.0, 3.0], &[1.0], 3, true);
    let two = results_of_a_fault_free_run(&scenes, 2, &request).await?;
    let one = results_of_a_fault_free_run(&scenes, 1, &request).await?;
    let trials: BTreeSet<&str> = two.iter().map(|r| r.trial.as_str()).collect();
    let scenes_scored: BTreeSet<&str> = two.iter().map(|r| r.scene.as_str()).collect();
    assert_eq!(
        trials.len(),
        3,
        "two grid cells and the baseline: {trials:?}"
    );
    assert_eq!(scenes_scored.len(), 2);
    assert_same_results(&two, &one, "two workers against one");
    Ok(())
}

/// A grid over `epochs × hidden_width` (γ and λ_cos fixed), two seeds, one synthetic scene,
/// two workers: the trials are named by their swept values, the sweep page draws the
/// heatmaps over those two axes, and each trial's training curve over REST is exactly the
/// log its manifest holds, one point per epoch.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_grid_over_epochs_and_hidden_width_runs_and_its_heatmap_shows_those_axes() -> Result<()> {
    let cluster = Cluster::start(None, &synth_scenes(1), 2, 3_000).await?;
    let run = cluster
        .submit(&serde_json::json!({
            "dataset": DATASET,
            "baseline": false,
            "seeds": [0, 1],
            "grid": {"gamma": [3], "lambda_cos": [1], "epochs": [1, 2], "hidden_width": [16, 32],
                     "base": {"batch_size": 1024}},
        }))
        .await?;
    cluster
        .wait_for_success(&run.run_id, Duration::from_secs(300))
        .await
        .map_err(|e| anyhow::anyhow!("{e}\n{}", cluster.logs()))?;
    let info = cluster.run(&run.run_id).await?;
    let mut trials = info.trials.clone();
    trials.sort();
    assert_eq!(trials.len(), 8);
    assert!(
        trials.contains(&"g3_l1_shared_e2_w16_s1".to_string()),
        "{trials:?}"
    );

    let page = reqwest::Client::new()
        .get(format!(
            "{}/runs/{}/sweep?rows=epochs&columns=hidden_width",
            cluster.api.base_url, run.run_id
        ))
        .bearer_auth(nrgs_tests::TEST_TOKEN)
        .send()
        .await?
        .error_for_status()?
        .text()
        .await?;
    assert!(page.contains("data-rows-axis=\"epochs\" data-columns-axis=\"hidden_width\""));
    for (epochs, width) in [(1, 16), (1, 32), (2, 16), (2, 32)] {
        let needle = format!(
            "data-row=\"{epochs}\" data-column=\"{width}\" data-trial=\"g3_l1_shared_e{epochs}_w{width}\""
        );
        assert!(page.contains(&needle), "no cell {needle}");
    }
    assert_eq!(
        page.matches("data-n=\"2\" data-seeds=\"2\"").count(),
        2 * 4,
        "every cell has both seeds, in both metrics' heatmaps"
    );

    // Training curves: REST equals the manifest, one point per epoch of the trial.
    let store = Store::open(&cluster.store_url)?;
    let jobs = cluster.jobs(&run.run_id).await?;
    let regularize: Vec<&JobInfo> = jobs
        .iter()
        .filter(|j| j.stage.as_str() == "regularize")
        .collect();
    assert_eq!(regularize.len(), 8);
    for job in regularize {
        let curves: nrgs_schemas::api::TrainingCurves = cluster
            .api
            .get(&format!("/api/jobs/{}/training", job.id))
            .await?;
        let manifest = read_manifest(&store, &output_location(job)?)
            .await?
            .context("the regularize manifest")?;
        let log = &manifest.summary["training_log"]["shared"];
        let points = &curves.models["shared"];
        let epochs = manifest.params["epochs"].as_u64().context("epochs")?;
        assert_eq!(points.len() as u64, epochs, "{}", job.id);
        for (point, logged) in points.iter().zip(log.as_array().context("a log")?) {
            assert_eq!(point.loss, logged["loss"].as_f64().context("a loss")?);
            assert!(point.loss.is_finite() && point.loss > 0.0);
        }
    }
    Ok(())
}

/// Lifts of about a second each, so the run is still going when the coordinator dies.
const MEDIUM: SceneSize = SceneSize {
    num_gaussians: 8_000,
    num_train_views: 24,
    width: 128,
    height: 96,
};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_coordinator_resumes_without_rerunning_finished_jobs() -> Result<()> {
    let mut cluster = Cluster::start(None, &Scenes::Plain(4, MEDIUM), 2, 3_000).await?;
    let run = cluster.submit_lift_run().await?;
    let finished = wait_for(
        "a first lift to finish",
        Duration::from_secs(60),
        || async {
            let jobs = cluster.jobs(&run.run_id).await?;
            let finished: Vec<JobInfo> = jobs
                .into_iter()
                .filter(|j| j.state == JobState::Succeeded)
                .collect();
            Ok(finished
                .iter()
                .any(|j| j.stage.as_str() == "lift")
                .then_some(finished))
        },
    )
    .await
    .map_err(|e| anyhow::anyhow!("{e}\n{}", cluster.logs()))?;
    let listen = cluster
        .api
        .base_url
        .trim_start_matches("http://")
        .to_string();
    cluster.coordinator.kill();
    let info_before = finished.len();
    assert!(
        info_before < 8,
        "the run was still going when the coordinator died"
    );
    let (coordinator, url) = start_coordinator(
        &cluster.database,
        &cluster.store_url,
        &listen,
        TestTimings::lease(3_000),
        &cluster.dir.path().join("coordinator-restarted.log"),
    )?;
    assert_eq!(url, cluster.api.base_url);
    cluster.coordinator = coordinator;
    cluster
        .wait_for_success(&run.run_id, Duration::from_secs(120))
        .await?;
    let jobs = cluster.jobs(&run.run_id).await?;
    for before in &finished {
        let after = jobs.iter().find(|j| j.id == before.id).unwrap();
        assert_eq!(
            after.num_leases, before.num_leases,
            "{} ran again",
            before.id
        );
        assert_eq!(after.num_completions, 1);
    }
    assert!(
        jobs.iter()
            .all(|j| j.state == JobState::Succeeded && j.num_completions == 1)
    );
    // A worker stops on SIGTERM.
    let status = cluster.workers[0].terminate(Duration::from_secs(20))?;
    assert!(status.success(), "worker exit status {status}");
    Ok(())
}

/// A lift of many seconds, so that a cancellation surely lands before it could commit.
const SLOWER: SceneSize = SceneSize {
    num_gaussians: 100_000,
    ..SLOW
};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancelling_a_run_stops_the_running_lift_within_seconds() -> Result<()> {
    let cluster = Cluster::start(None, &Scenes::Plain(1, SLOWER), 1, 1_500).await?;
    let run = cluster.submit_lift_run().await?;
    let api = cluster.api.clone();
    let lift = wait_for(
        "the lift to report progress",
        Duration::from_secs(60),
        || async {
            let jobs: Vec<JobInfo> = api.get("/api/jobs?stage=lift").await?;
            Ok(jobs
                .first()
                .filter(|job| job.state == JobState::Leased && job.progress_done >= 1)
                .cloned())
        },
    )
    .await
    .map_err(|e| anyhow::anyhow!("{e}\n{}", cluster.logs()))?;
    let (status, text) = cluster
        .api
        .post(
            &format!("/api/runs/{}/cancel", run.run_id),
            &serde_json::json!({}),
        )
        .await?;
    assert_eq!(status, 200, "{text}");
    let log = cluster.dir.path().join("w0.log");
    wait_until(
        "the worker to stop the lift",
        Duration::from_secs(5),
        || async { Ok(std::fs::read_to_string(&log)?.contains("cancelled by the coordinator")) },
    )
    .await
    .map_err(|e| anyhow::anyhow!("{e}\n{}", cluster.logs()))?;
    let after: JobInfo = cluster.api.get(&format!("/api/jobs/{}", lift.id)).await?;
    assert_eq!(
        (after.state.as_str(), after.num_completions),
        ("cancelled", 0)
    );
    let store = Store::open(&cluster.store_url)?;
    let manifest_key = format!(
        "artifacts/{DATASET}/scene_00/lifted/{}/manifest.json",
        lift.cache_key
    );
    assert!(
        store.head(&manifest_key).await?.is_none(),
        "the cancelled lift committed nothing"
    );
    let info = cluster.run(&run.run_id).await?;
    assert_eq!(info.state, RunState::Cancelled);
    Ok(())
}

#[path = "orchestration/storm.rs"]
mod storm;

#[path = "orchestration/two_coordinators.rs"]
mod two_coordinators;

#[path = "orchestration/slurm.rs"]
mod slurm;

#[path = "orchestration/postgres_restart.rs"]
mod postgres_restart;
