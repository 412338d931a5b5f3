//! Benchmark (harness = false): lease → heartbeat → complete cycles per second through REST
//! with 8 concurrent clients, and the p50/p99 latency of the results endpoints and of the
//! dashboard's pages with 10k jobs and 100k result rows. `cargo bench -p nrgs-coordinator --bench leases`
//! on SQLite (a temporary file), `… -- --db postgres://user@host:port/db` on PostgreSQL (each
//! part of the bench creates a fresh database on that server); `… -- --only leases` or
//! `--only results` runs one part.

use nrgs_coordinator::bench::{CLIENTS, TOKEN, lease_cycles, post, register_dataset};
use nrgs_coordinator::db;
use nrgs_coordinator::server::RunningServer;
use nrgs_schemas::api::{MetricRow, RunCreated};
use std::time::{Duration, Instant};

/// The PostgreSQL server of `--db`, when given.
static POSTGRES: std::sync::OnceLock<Option<String>> = std::sync::OnceLock::new();

/// The database of one part of the bench: a SQLite file in `dir`, or a fresh database on the
/// `--db` PostgreSQL server.
async fn database(dir: &tempfile::TempDir) -> anyhow::Result<String> {
    let Some(server) = POSTGRES.get().cloned().flatten() else {
        return Ok(dir.path().join("bench.db").to_string_lossy().into_owned());
    };
    Ok(db::create_database(&server, "nrgs_bench").await?)
}

async fn server(dir: &tempfile::TempDir) -> anyhow::Result<RunningServer> {
    nrgs_coordinator::bench::server(database(dir).await?).await
}

async fn leases() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let measured = lease_cycles(database(&dir).await?).await?;
    println!(
        "lease -> heartbeat -> complete: {} cycles ({} ingest + {} lift jobs) \
         with {CLIENTS} clients in {:.2} s = {:.0} cycles/s",
        measured.cycles,
        measured.scenes,
        measured.scenes,
        measured.seconds,
        measured.per_second()
    );
    if let Some(summary) = measured.writer_summary() {
        println!("SQLite's writer thread: {summary}");
    }
    let dir = tempfile::tempdir()?;
    let rate = nrgs_coordinator::bench::healthz_rate(database(&dir).await?, 2_000).await?;
    println!(
        "the REST floor: GET /healthz (routing, token, one read), {CLIENTS} clients: {rate:.0} \
         requests/s, {:.0} per three",
        rate / 3.0
    );
    Ok(())
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() as f64 - 1.0) * p).round() as usize]
}

async fn results_latency() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let server = server(&dir).await?;
    let base = server.url();
    let client = reqwest::Client::new();
    // 99 scenes x (ingest + lift + 49 regularize + 50 evaluate) = 9,999 jobs (the most a run
    // may have is MAX_JOBS_PER_RUN, 10,000).
    register_dataset(&client, &base, 99).await?;
    let grid = [0.0, 0.5, 1.0, 2.0, 3.0, 4.0, 5.0];
    let run: RunCreated = post(
        &client,
        format!("{base}/api/sweeps"),
        serde_json::json!({"dataset": "bench", "grid": {"gamma": grid, "lambda_cos": grid}}),
    )
    .await?
    .unwrap();
    // 20 rows for each of the 4,950 evaluate jobs = 99,000 result rows.
    let pool = &server.state.pool;
    let evaluate_jobs: Vec<(String, String)> =
        sqlx::query_as("SELECT id, scene FROM jobs WHERE stage = 'evaluate'")
            .fetch_all(pool)
            .await?;
    let mut tx = db::begin_write(pool).await?;
    for (index, (job, scene)) in evaluate_jobs.iter().enumerate() {
        let rows: Vec<MetricRow> = (0..20)
            .map(|r| MetricRow {
                frame: (r > 1).then(|| format!("frame_{:05}", r / 6)),
                query: (r > 1).then(|| format!("query_{}", r % 6)),
                metric: if r % 2 == 0 {
                    "miou".into()
                } else {
                    "localization".into()
                },
                value: ((index * 31 + r) % 97) as f64 / 97.0,
            })
            .collect();
        db::results::insert_metrics(&mut tx, job, scene, &rows).await?;
    }
    tx.commit().await?;
    let num_jobs: i64 = sqlx::query_scalar("SELECT count(*) FROM jobs")
        .fetch_one(pool)
        .await?;
    let num_rows: i64 = sqlx::query_scalar("SELECT count(*) FROM results")
        .fetch_one(pool)
        .await?;
    println!(
        "results: {num_jobs} jobs, {num_rows} result rows, run {}",
        run.run_id
    );
    // Where a run page's time goes: loading its summary from the database, then rendering.
    for _ in 0..2 {
        let started = Instant::now();
        let summary = nrgs_coordinator::summary::RunSummary::load(pool, &run.run_id)
            .await?
            .expect("the run");
        let loaded = started.elapsed().as_secs_f64() * 1e3;
        let tables: usize = ["miou", "localization_accuracy"]
            .iter()
            .map(|m| summary.scene_table(m).rows.len())
            .sum();
        let built = started.elapsed().as_secs_f64() * 1e3;
        println!(
            "run summary: load {loaded:.1} ms, tables ({tables} rows) {:.1} ms",
            built - loaded
        );
    }
    let queries = [
        format!("/api/results?run={}&limit=1000", run.run_id),
        format!(
            "/api/results?run={}&trial=g3_l1_shared_s0&scene=s0042",
            run.run_id
        ),
        format!(
            "/api/results?run={}&metric=miou&limit=1000&offset=40000",
            run.run_id
        ),
        format!("/api/sweeps/{}/grid", run.run_id),
        // The dashboard's pages over the same database.
        "/".to_string(),
        format!("/runs/{}", run.run_id),
        format!("/runs/{}/sweep", run.run_id),
        format!("/runs/{}/sweep?scene=s0042", run.run_id),
        format!("/runs/{}/training", run.run_id),
        format!("/api/runs/{}/jobs.csv", run.run_id),
        "/jobs".to_string(),
        format!("/jobs?run={}&stage=evaluate&scene=s0042", run.run_id),
        "/workers".to_string(),
    ];
    for query in &queries {
        let mut latencies = Vec::new();
        for _ in 0..100 {
            let started = Instant::now();
            let response = client
                .get(format!("{base}{query}"))
                .bearer_auth(TOKEN)
                .send()
                .await?;
            anyhow::ensure!(
                response.status().is_success(),
                "{query}: {}",
                response.status()
            );
            let _ = response.bytes().await?;
            latencies.push(started.elapsed().as_secs_f64() * 1e3);
        }
        latencies.sort_by(f64::total_cmp);
        println!(
            "GET {query}: p50 {:.2} ms, p99 {:.2} ms",
            percentile(&latencies, 0.5),
            percentile(&latencies, 0.99)
        );
    }
    server.shutdown().await
}

fn main() -> anyhow::Result<()> {
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let args: Vec<String> = std::env::args().collect();
    let postgres = args
        .iter()
        .position(|arg| arg == "--db")
        .and_then(|at| args.get(at + 1).cloned());
    let backend = match &postgres {
        Some(url) => format!("PostgreSQL at {}", db::redacted(url)),
        None => "SQLite WAL on a temp file".to_string(),
    };
    let only = args
        .iter()
        .position(|arg| arg == "--only")
        .and_then(|at| args.get(at + 1).cloned());
    anyhow::ensure!(
        matches!(only.as_deref(), None | Some("leases" | "results")),
        "--only takes leases or results, not {only:?}"
    );
    POSTGRES.set(postgres).expect("set once");
    println!(
        "machine: {threads} cores available, tokio multi-thread runtime with {threads} threads, {backend}"
    );
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(threads)
        .enable_all()
        .build()?;
    runtime.block_on(async {
        tokio::time::timeout(Duration::from_secs(600), async {
            if only.as_deref() != Some("results") {
                leases().await?;
            }
            if only.as_deref() != Some("leases") {
                results_latency().await?;
            }
            anyhow::Ok(())
        })
        .await?
    })
}
