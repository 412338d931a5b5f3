//! The REST lease cycle as the speed goals measure it (docs/benchmarks.md §leases): a
//! coordinator on a fresh database, 8 clients that each register a worker and then lease,
//! heartbeat and complete jobs until none is left. `cargo bench -p nrgs-coordinator --bench
//! leases` and `nrgs-bench` (the demo crate's one bench command) both run it.

use crate::config::{ServeConfig, Timings};
use crate::server::{RunningServer, start};
use nrgs_schemas::api::{LeaseResponse, RunCreated, WorkerInfo};
use std::time::Instant;

/// The bearer token of the bench's coordinator.
pub const TOKEN: &str = "bench-token-123";
/// Concurrent clients of the lease cycle.
pub const CLIENTS: usize = 8;

/// A coordinator on `database` (a SQLite path or a PostgreSQL URL) with an in-memory store and
/// 60 s leases, on a free loopback port.
pub async fn server(database: String) -> anyhow::Result<RunningServer> {
    let config = ServeConfig {
        listen: "127.0.0.1:0".parse()?,
        database,
        store: "memory://".into(),
        max_body_bytes: 4 << 20,
        timings: Timings {
            lease_ms: 60_000,
            ..Timings::default()
        },
        token: Default::default(),
    };
    start(&config, TOKEN).await
}

/// POSTs `body` with the bench's token; `None` for 204.
pub async fn post<T: serde::de::DeserializeOwned>(
    client: &reqwest::Client,
    url: String,
    body: serde_json::Value,
) -> anyhow::Result<Option<T>> {
    let response = client
        .post(url)
        .bearer_auth(TOKEN)
        .json(&body)
        .send()
        .await?;
    let status = response.status();
    anyhow::ensure!(status.is_success(), "{status}: {}", response.text().await?);
    if status == reqwest::StatusCode::NO_CONTENT {
        return Ok(None);
    }
    Ok(Some(response.json().await?))
}

/// Registers the dataset `bench` with scenes `s0000`, `s0001`, ….
pub async fn register_dataset(
    client: &reqwest::Client,
    base: &str,
    num_scenes: usize,
) -> anyhow::Result<()> {
    let scenes: Vec<String> = (0..num_scenes).map(|i| format!("s{i:04}")).collect();
    post::<serde_json::Value>(
        client,
        format!("{base}/api/datasets"),
        serde_json::json!({"name": "bench", "scenes": scenes}),
    )
    .await?;
    Ok(())
}

/// What [`lease_cycles`] measured.
#[derive(Debug, Clone, Copy)]
pub struct LeaseCycles {
    /// Completed lease → heartbeat → complete cycles (one per job).
    pub cycles: u64,
    /// Scenes of the run: one ingest and one lift job each.
    pub scenes: usize,
    pub seconds: f64,
    /// What SQLite's writer thread did meanwhile (`None` on PostgreSQL).
    pub writer: Option<crate::db::writer::WriterStats>,
}

impl LeaseCycles {
    pub fn per_second(&self) -> f64 {
        self.cycles as f64 / self.seconds
    }

    /// The writer's batches in words: "6000 write transactions in 1890 commits (3.2 a
    /// commit), 0 replayed".
    pub fn writer_summary(&self) -> Option<String> {
        self.writer.map(|stats| {
            format!(
                "{} write transactions in {} commits ({:.1} a commit), {} replayed",
                stats.requests,
                stats.batches,
                stats.requests as f64 / stats.batches.max(1) as f64,
                stats.replays
            )
        })
    }
}

/// Runs every job of a 1,000-scene run without a baseline (1,000 ingest + 1,000 lift jobs)
/// through [`CLIENTS`] REST clients: lease, heartbeat, put the manifest the completion names,
/// complete with one metric row. The database is `database`, a fresh one.
pub async fn lease_cycles(database: String) -> anyhow::Result<LeaseCycles> {
    let server = server(database).await?;
    let base = server.url();
    let client = reqwest::Client::new();
    let num_scenes = 1_000; // MAX_SCENES_PER_DATASET
    register_dataset(&client, &base, num_scenes).await?;
    let run: RunCreated = post(
        &client,
        format!("{base}/api/runs"),
        serde_json::json!({"dataset": "bench", "baseline": false}),
    )
    .await?
    .expect("a run is created");
    let writer = || server.state.pool.writer().map(|writer| writer.stats());
    let before = writer();
    let started = Instant::now();
    let mut tasks = Vec::new();
    for index in 0..CLIENTS {
        let (client, base) = (client.clone(), base.clone());
        let store = server.state.store.clone();
        tasks.push(tokio::spawn(async move {
            let worker: WorkerInfo = post(
                &client,
                format!("{base}/api/workers"),
                serde_json::json!({"name": format!("bench-{index}"), "threads": 1, "stages": ["ingest", "lift"]}),
            )
            .await?
            .expect("a worker is registered");
            let mut cycles = 0u64;
            loop {
                let answer: LeaseResponse = post(
                    &client,
                    format!("{base}/api/leases"),
                    serde_json::json!({"worker_id": worker.id, "wait_ms": 0}),
                )
                .await?
                .expect("a lease answer");
                let Some(lease) = answer.lease else { break };
                let job = &lease.job.job_id;
                post::<serde_json::Value>(
                    &client,
                    format!("{base}/api/jobs/{job}/heartbeat"),
                    serde_json::json!({"lease_token": lease.lease_token, "done": 1, "total": 2}),
                )
                .await?;
                // What a worker's commit leaves: the manifest the completion names.
                store
                    .put(
                        &lease.job.output.manifest_key(),
                        bytes::Bytes::from_static(b"{}"),
                    )
                    .await?;
                post::<serde_json::Value>(
                    &client,
                    format!("{base}/api/jobs/{job}/complete"),
                    serde_json::json!({"lease_token": lease.lease_token, "manifest_key": lease.job.output.manifest_key(),
                        "metrics": [{"metric": "seconds", "value": 0.5}]}),
                )
                .await?;
                cycles += 1;
            }
            anyhow::Ok(cycles)
        }));
    }
    let mut total = 0;
    for task in tasks {
        total += task.await??;
    }
    let seconds = started.elapsed().as_secs_f64();
    let writer = writer()
        .zip(before)
        .map(|(after, before)| crate::db::writer::WriterStats {
            batches: after.batches - before.batches,
            requests: after.requests - before.requests,
            replays: after.replays - before.replays,
        });
    anyhow::ensure!(
        total == run.num_jobs,
        "{total} cycles for {} jobs",
        run.num_jobs
    );
    server.shutdown().await?;
    Ok(LeaseCycles {
        cycles: total,
        scenes: num_scenes,
        seconds,
        writer,
    })
}

/// The REST floor under [`lease_cycles`]: [`CLIENTS`] clients each sending `requests` `GET
/// /healthz` (the API's cheapest request: routing, the token check and one read on a pooled
/// read connection) to a coordinator on `database`, back to back. Returns requests per
/// second; a lease cycle is three requests, each with a write besides.
pub async fn healthz_rate(database: String, requests: usize) -> anyhow::Result<f64> {
    let server = server(database).await?;
    let base = server.url();
    let client = reqwest::Client::new();
    let started = Instant::now();
    let mut tasks = Vec::new();
    for _ in 0..CLIENTS {
        let (client, url) = (client.clone(), format!("{base}/healthz"));
        tasks.push(tokio::spawn(async move {
            for _ in 0..requests {
                let response = client.get(&url).bearer_auth(TOKEN).send().await?;
                anyhow::ensure!(response.status().is_success(), "{}", response.status());
                response.bytes().await?;
            }
            anyhow::Ok(())
        }));
    }
    for task in tasks {
        task.await??;
    }
    let rate = (CLIENTS * requests) as f64 / started.elapsed().as_secs_f64();
    server.shutdown().await?;
    Ok(rate)
}
