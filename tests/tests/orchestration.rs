//! End to end: a real coordinator and real `nrgs-worker run` processes on 127.0.0.1, over a
//! store in a temporary folder (and over S3 when `NRGS_TEST_S3_URL` is set), running the
//! ingest and lift of small scenes: every job succeeds once; a worker killed with SIGKILL in
//! the middle of a lift loses its lease to the other worker and its late completion is
//! refused; a coordinator killed mid-run resumes without running a finished job again.

use anyhow::Result;
use nrgs_schemas::api::{JobInfo, RunCreated, RunInfo, WorkerInfo};
use nrgs_schemas::artifact::ArtifactLocation;
use nrgs_schemas::{DatasetName, SceneName};
use nrgs_tests::scene::{SceneSize, write_scene};
use nrgs_tests::{
    Api, Process, TestTimings, start_coordinator, start_worker, wait_for, wait_until,
};
use nrgs_worker::store::Store;
use nrgs_worker::store::artifact::read_manifest;
use std::path::PathBuf;
use std::time::Duration;

const DATASET: &str = "synth";

struct Cluster {
    dir: tempfile::TempDir,
    store_url: String,
    database: PathBuf,
    coordinator: Process,
    api: Api,
    workers: Vec<Process>,
}

impl Cluster {
    /// Writes `scenes` scenes of `size`, starts a coordinator and `num_workers` workers, and
    /// registers the dataset.
    async fn start(
        store_url: Option<String>,
        scenes: usize,
        size: SceneSize,
        num_workers: usize,
        lease_ms: u64,
    ) -> Result<Cluster> {
        let dir = tempfile::tempdir()?;
        let store_url =
            store_url.unwrap_or_else(|| dir.path().join("store").to_string_lossy().into_owned());
        let store = Store::open(&store_url)?;
        let dataset = DatasetName::new(DATASET)?;
        let names: Vec<String> = (0..scenes).map(|i| format!("scene_{i:02}")).collect();
        for name in &names {
            write_scene(&store, &dataset, &SceneName::new(name.clone())?, size).await?;
        }
        let database = dir.path().join("nrgs.db");
        let (coordinator, url) = start_coordinator(
            &database,
            &store_url,
            "127.0.0.1:0",
            TestTimings { lease_ms },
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
        };
        for index in 0..num_workers {
            cluster.add_worker(&format!("w{index}"))?;
        }
        Ok(cluster)
    }

    fn add_worker(&mut self, name: &str) -> Result<()> {
        let log = self.dir.path().join(format!("{name}.log"));
        let worker = start_worker(&self.api.base_url, &self.store_url, name, &log)?;
        self.workers.push(worker);
        Ok(())
    }

    async fn submit_lift_run(&self) -> Result<RunCreated> {
        let request = serde_json::json!({
            "dataset": DATASET,
            "baseline": false,
            "ingest": {"rows_per_shard": 4096},
            "lift": {"feature_dim": 4, "precision": "f32", "rows_per_shard": 4096},
        });
        let (status, text) = self.api.post("/api/runs", &request).await?;
        anyhow::ensure!(status == 200, "submitting: {status} {text}");
        Ok(serde_json::from_str(&text)?)
    }

    async fn run(&self, id: &str) -> Result<RunInfo> {
        self.api.get(&format!("/api/runs/{id}")).await
    }

    async fn jobs(&self, run_id: &str) -> Result<Vec<JobInfo>> {
        self.api.get(&format!("/api/jobs?run={run_id}")).await
    }

    async fn wait_for_success(&self, run_id: &str, timeout: Duration) -> Result<()> {
        wait_until("the run to succeed", timeout, || async {
            let run = self.run(run_id).await?;
            anyhow::ensure!(run.state != "failed", "the run failed: {:?}", run.jobs);
            Ok(run.state == "succeeded")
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

/// Every job succeeded exactly once, each lift was leased once.
async fn assert_every_job_ran_once(
    cluster: &Cluster,
    run_id: &str,
    num_scenes: usize,
) -> Result<()> {
    let jobs = cluster.jobs(run_id).await?;
    assert_eq!(jobs.len(), 2 * num_scenes);
    for job in &jobs {
        assert_eq!(job.state, "succeeded", "{job:?}");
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
    let cluster = Cluster::start(store_url, 3, SceneSize::SMALL, 2, 3_000).await?;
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

/// A lift that takes a few seconds in a debug build, so a kill lands in its middle.
const SLOW: SceneSize = SceneSize {
    num_gaussians: 20_000,
    num_train_views: 60,
    width: 160,
    height: 120,
};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_killed_mid_lift_loses_its_lease_to_the_other() -> Result<()> {
    let mut cluster = Cluster::start(None, 1, SLOW, 2, 1_500).await?;
    let run = cluster.submit_lift_run().await?;
    let api = cluster.api.clone();
    let lift = wait_for(
        "the lift to report progress",
        Duration::from_secs(60),
        || async {
            let jobs: Vec<JobInfo> = api.get("/api/jobs?stage=lift").await?;
            Ok(jobs
                .first()
                .filter(|job| job.state == "leased" && job.progress_done >= 1)
                .cloned())
        },
    )
    .await
    .map_err(|e| anyhow::anyhow!("{e}\n{}", cluster.logs()))?;
    assert!(
        lift.progress_done < lift.progress_total,
        "killed in the middle"
    );
    let workers: Vec<WorkerInfo> = cluster.api.get("/api/workers").await?;
    let victim = workers
        .iter()
        .find(|w| Some(&w.id) == lift.worker_id.as_ref())
        .unwrap();
    let index = cluster
        .workers
        .iter()
        .position(|p| p.name == victim.name)
        .unwrap();
    cluster.workers[index].kill();
    // The killed worker's token, read from the database as the worker held it.
    let pool =
        sqlx::SqlitePool::connect(&format!("sqlite://{}?mode=ro", cluster.database.display()))
            .await?;
    let token: String = sqlx::query_scalar("SELECT lease_token FROM jobs WHERE id = ?")
        .bind(&lift.id)
        .fetch_one(&pool)
        .await?;
    pool.close().await;
    // Nothing of the killed attempt is visible: no manifest, so no reader trusts its shards.
    let store = Store::open(&cluster.store_url)?;
    let spec_location: ArtifactLocation = {
        let manifest_key = format!(
            "artifacts/{DATASET}/scene_00/lifted/{}/manifest.json",
            lift.cache_key
        );
        assert!(store.head(&manifest_key).await?.is_none());
        ArtifactLocation {
            dataset: DatasetName::new(DATASET)?,
            scene: SceneName::new("scene_00")?,
            kind: nrgs_schemas::ArtifactKind::Lifted,
            cache_key: lift
                .cache_key
                .clone()
                .try_into()
                .map_err(anyhow::Error::msg)?,
        }
    };
    cluster
        .wait_for_success(&run.run_id, Duration::from_secs(120))
        .await?;
    let after: JobInfo = cluster.api.get(&format!("/api/jobs/{}", lift.id)).await?;
    assert_eq!(after.num_leases, 2, "leased again after the expiry");
    assert_eq!(after.num_completions, 1);
    assert_ne!(
        after.worker_id, lift.worker_id,
        "the other worker finished it"
    );
    let manifest = read_manifest(&store, &spec_location).await?.unwrap();
    assert_eq!(manifest.producing_job.as_deref(), Some(lift.id.as_str()));
    let (status, text) = cluster
        .api
        .post(
            &format!("/api/jobs/{}/complete", lift.id),
            &serde_json::json!({"lease_token": token, "manifest_key": spec_location.manifest_key()}),
        )
        .await?;
    assert_eq!(
        status, 409,
        "a late completion under the killed worker's token: {text}"
    );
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
    let mut cluster = Cluster::start(None, 4, MEDIUM, 2, 3_000).await?;
    let run = cluster.submit_lift_run().await?;
    let finished = wait_for(
        "a first lift to finish",
        Duration::from_secs(60),
        || async {
            let jobs = cluster.jobs(&run.run_id).await?;
            let finished: Vec<JobInfo> = jobs
                .into_iter()
                .filter(|j| j.state == "succeeded")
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
        TestTimings { lease_ms: 3_000 },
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
            .all(|j| j.state == "succeeded" && j.num_completions == 1)
    );
    // A worker stops on SIGTERM.
    let status = cluster.workers[0].terminate(Duration::from_secs(20))?;
    assert!(status.success(), "worker exit status {status}");
    Ok(())
}
