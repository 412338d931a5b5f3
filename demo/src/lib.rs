//! `nrgs-demo`: the README's main command (this library; `src/main.rs` is its binary). On a fresh clone it starts a coordinator (SQLite and
//! the local store under `./nrgs-data`) and two workers in this process (one compute thread
//! each), then drives the coordinator over REST only, as any user would:
//! `POST /api/datasets/synth` generates the synthetic `tiny` suite on the workers,
//! `POST /api/runs` sweeps gamma × lambda_cos plus the lift-only baseline, `GET /api/runs/{id}`
//! shows progress, and the tables are the coordinator's own (`summary`), built from
//! `GET /api/runs/{id}` and `GET /api/runs/{id}/results`.
//!
//! This crate is the one place that links both the coordinator and the worker: the
//! coordinator's binary does not contain the rasterizer, candle or the generator.

use anyhow::{Context, Result, bail};
use clap::Parser;
use nrgs_coordinator::config::ServeConfig;
use nrgs_coordinator::progress::JobsBar;
use nrgs_coordinator::report::markdown_table;
use nrgs_coordinator::rest::send;
use nrgs_coordinator::summary::{METRICS, RunSummary};
use nrgs_schemas::DatasetName;
use nrgs_schemas::api::{
    ResultRow, RunCreated, RunInfo, RunRequest, SceneSelection, SweepGrid, SynthDatasetCreated,
    SynthDatasetRequest,
};
use nrgs_schemas::stage::RegularizeParams;
use nrgs_schemas::synth::{SynthParams, SynthPreset};
use nrgs_worker::runner::{RunnerConfig, run_worker};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Runs the demo sweep on the embedded defaults: a synthetic `tiny` dataset, SQLite and a local
/// store under `--data-dir`, two in-process workers.
#[derive(Debug, Parser)]
#[command(name = "nrgs-demo", version)]
pub struct DemoArgs {
    /// Folder of the database and the store.
    #[arg(long, default_value = "./nrgs-data")]
    pub data_dir: PathBuf,
    /// Number of synthetic scenes.
    #[arg(long, default_value_t = 2)]
    pub scenes: u32,
    /// Gamma values of the sweep.
    #[arg(long, value_delimiter = ',', default_value = "0,3")]
    pub gamma: Vec<f64>,
    /// Lambda_cos values of the sweep.
    #[arg(long = "lambda-cos", value_delimiter = ',', default_value = "0.5,1")]
    pub lambda_cos: Vec<f64>,
    /// Seeds of every setting (each seed is a replicate: the tables show the mean ± std).
    #[arg(long, value_delimiter = ',', default_value = "0")]
    pub seeds: Vec<u64>,
    /// Number of in-process workers.
    #[arg(long, default_value_t = 2)]
    pub workers: usize,
    /// Address of the coordinator (port 0: any free port).
    #[arg(long, default_value = "127.0.0.1:0")]
    pub listen: std::net::SocketAddr,
    /// Training epochs of every trial (default: the regularize default, 30); fewer gives a
    /// quicker but underfit look.
    #[arg(long)]
    pub epochs: Option<u32>,
    /// Keep serving after the run finished (Ctrl-C stops).
    #[arg(long)]
    pub serve: bool,
}

const DATASET: &str = "synth-tiny";

/// A client of the coordinator at `url` with the bearer token.
struct Coordinator {
    url: String,
    token: String,
    client: reqwest::Client,
}

impl Coordinator {
    async fn get<T: serde::de::DeserializeOwned>(&self, path: &str) -> Result<T> {
        send(
            self.client
                .get(format!("{}{path}", self.url))
                .bearer_auth(&self.token),
        )
        .await
    }

    async fn post<T: serde::de::DeserializeOwned>(
        &self,
        path: &str,
        body: &impl serde::Serialize,
    ) -> Result<T> {
        send(
            self.client
                .post(format!("{}{path}", self.url))
                .bearer_auth(&self.token)
                .json(body),
        )
        .await
    }
}

/// What a process running the demo does: logs to stderr (`RUST_LOG`, default `info`), sizes
/// candle's pool to one thread for the in-process workers of one thread each, and runs
/// [`run`] on a tokio runtime. `nrgs-demo` and `nrgs-bench demo-child` are this.
///
/// # Safety
/// It sets an environment variable ([`nrgs_worker::machine::size_candle_pool`]): call it
/// first in `main`, before any other thread exists.
#[allow(unsafe_code)]
pub unsafe fn run_process(args: DemoArgs) -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    // SAFETY: the caller guarantees that no other thread exists yet.
    unsafe { nrgs_worker::machine::size_candle_pool(1) };
    tokio::runtime::Runtime::new()?.block_on(run(args))
}

/// The demo: coordinator, workers, synthetic suite, sweep, progress and tables, as the module
/// documentation says.
pub async fn run(args: DemoArgs) -> Result<()> {
    std::fs::create_dir_all(&args.data_dir)
        .with_context(|| format!("creating {}", args.data_dir.display()))?;
    let store_url = args.data_dir.join("store").display().to_string();

    // 1. The coordinator.
    let token = std::env::var("NRGS_TOKEN").unwrap_or_else(|_| {
        use rand::Rng;
        let bytes: [u8; 16] = rand::rng().random();
        hex::encode(bytes)
    });
    let config = ServeConfig {
        listen: args.listen,
        database: args.data_dir.join("nrgs.db").display().to_string(),
        store: store_url.clone(),
        max_body_bytes: nrgs_coordinator::config::DEFAULT_MAX_BODY_BYTES,
        timings: Default::default(),
        token: Default::default(),
    };
    let server = nrgs_coordinator::server::start(&config, &token).await?;
    let url = server.url();
    println!(
        "coordinator at {url} (database {}, store {store_url})",
        config.database
    );
    let coordinator = Coordinator {
        url: url.clone(),
        token: token.clone(),
        client: reqwest::Client::new(),
    };

    // 2. The workers.
    let (stop_workers, stop_signal) = tokio::sync::watch::channel(false);
    let mut workers = Vec::new();
    for index in 0..args.workers {
        let mut worker = RunnerConfig::new(&url, &store_url, &token, 1);
        worker.name = format!("demo-worker-{index}");
        worker.poll_wait_ms = 1_000;
        workers.push(tokio::spawn(run_worker(worker, stop_signal.clone())));
    }

    // 3. The synthetic suite, generated by the workers (the same seed gives the same bytes;
    //    a second demo finds its jobs done).
    let dataset = DatasetName::new(DATASET)?;
    let synth = SynthDatasetRequest {
        name: dataset.clone(),
        params: SynthParams {
            preset: SynthPreset::Tiny,
            ..Default::default()
        },
        scenes: args.scenes,
        priority: 0,
    };
    let generated: SynthDatasetCreated = coordinator
        .post("/api/datasets/synth", &synth)
        .await
        .with_context(|| {
            format!(
                "registering the synthetic dataset {DATASET} (a database of an older demo may \
                 hold it under other params: pass another --data-dir or remove {})",
                args.data_dir.display()
            )
        })?;
    println!(
        "synthetic `tiny` suite {DATASET}: {} scenes, {} synth jobs{}",
        generated.scenes.len(),
        generated.jobs.len(),
        if generated.created {
            ""
        } else {
            " (already requested)"
        }
    );

    // 4. The sweep.
    let mut request: RunRequest =
        serde_json::from_value(serde_json::json!({ "dataset": DATASET }))?;
    request.scenes = SceneSelection::All;
    request.grid = Some(SweepGrid::over(
        args.gamma.clone(),
        args.lambda_cos.clone(),
        RegularizeParams {
            epochs: args.epochs.unwrap_or(RegularizeParams::default().epochs),
            ..Default::default()
        },
    ));
    request.baseline = true;
    request.seeds = args.seeds.clone();
    let created: RunCreated = coordinator.post("/api/runs", &request).await?;
    println!(
        "run {} {}: {} trials x {} scenes = {} jobs",
        created.run_id,
        if created.created {
            "submitted"
        } else {
            "resumed (already submitted)"
        },
        created.num_trials,
        generated.scenes.len(),
        created.num_jobs
    );

    // 5. Progress until the run is finished (a bar on a terminal, a line per change otherwise).
    let started = Instant::now();
    let bar = JobsBar::new();
    let info = loop {
        let info: RunInfo = coordinator
            .get(&format!("/api/runs/{}", created.run_id))
            .await?;
        bar.update(&info);
        if info.jobs.is_finished() {
            bar.finish();
            break info;
        }
        // A quarter second: the run's end is seen within that (the sweep's wall time, which
        // `nrgs-bench` compares between one worker and two, is tens of seconds).
        tokio::time::sleep(Duration::from_millis(250)).await;
    };
    let _ = stop_workers.send(true);
    for worker in workers {
        let _ = worker.await;
    }
    // 6. The tables: the coordinator's summary of what REST returns.
    let rows: Vec<ResultRow> = coordinator
        .get(&format!("/api/runs/{}/results?limit=100000", info.id))
        .await?;
    let summary = RunSummary::from_results(info.clone(), &rows).map_err(anyhow::Error::msg)?;
    for (name, title) in METRICS {
        println!(
            "\n{title}\n\n{}",
            markdown_table(&summary.scene_table(name), "setting")
        );
    }
    println!(
        "run {} {} in {:.0} s; dashboard: {url}/runs/{}; results: {url}/api/runs/{}/results.csv",
        info.id,
        info.state,
        started.elapsed().as_secs_f64(),
        info.id,
        info.id
    );
    if info.jobs.failed > 0 {
        println!(
            "{} jobs failed: see {url}/api/jobs?state=failed",
            info.jobs.failed
        );
    }
    if args.serve {
        println!("serving {url} until Ctrl-C (dashboard: {url}/, API: {url}/api/openapi.json)");
        server.serve_until_signal().await?;
    } else {
        server.shutdown().await?;
    }
    if info.jobs.failed > 0 {
        bail!("{} of {} jobs failed", info.jobs.failed, info.jobs.total());
    }
    Ok(())
}
