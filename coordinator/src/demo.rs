//! `nrgs-coordinator demo`: the README's main command. On a fresh clone it generates the
//! synthetic `tiny` suite into the local store, starts the coordinator (SQLite and the local
//! store under `./nrgs-data`) and two workers (in this process, each with one compute thread,
//! speaking REST to the coordinator like any other worker), sweeps gamma × lambda_cos plus the
//! lift-only baseline, shows progress, and prints the per-scene table.

use crate::config::ServeConfig;
use crate::rest::send;
use anyhow::{Context, Result, bail};
use nrgs_schemas::api::{
    RegisterDataset, ResultRow, RunCreated, RunInfo, RunRequest, SceneSelection, SweepGrid,
};
use nrgs_schemas::synth::{SynthParams, SynthPreset};
use nrgs_schemas::{DatasetName, SceneName};
use nrgs_worker::runner::{RunnerConfig, run_worker};
use nrgs_worker::store::Store;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Flags of `demo`.
#[derive(Debug, clap::Args)]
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

/// Runs the demo.
pub async fn run(args: DemoArgs) -> Result<()> {
    std::fs::create_dir_all(&args.data_dir)
        .with_context(|| format!("creating {}", args.data_dir.display()))?;
    let store_path = args.data_dir.join("store");
    let store_url = store_path.display().to_string();
    let store = Store::open(&store_url)?;
    let dataset = DatasetName::new(DATASET)?;
    let scenes: Vec<SceneName> = (0..args.scenes)
        .map(nrgs_worker::stages::synth::scene_name)
        .collect();

    // 1. The synthetic suite (generated once; the same seed gives the same bytes).
    let embeddings_key = nrgs_worker::stages::synth::text_embeddings_key(&dataset);
    let last_scene_ply = nrgs_schemas::artifact::dataset_file_key(
        &dataset,
        scenes.last().expect("at least one scene"),
        "point_cloud.ply",
    );
    if store.head(&embeddings_key).await?.is_none() || store.head(&last_scene_ply).await?.is_none()
    {
        println!(
            "generating the synthetic `tiny` suite ({} scenes) into {store_url}",
            args.scenes
        );
        let params = SynthParams {
            preset: SynthPreset::Tiny,
            num_scenes: args.scenes,
            ..Default::default()
        };
        let started = Instant::now();
        nrgs_worker::stages::synth::run_synth(
            &store,
            &dataset,
            &params,
            |done, total, message: &str| {
                eprint!("\r  synth {done}/{total} {message:<40}");
            },
        )
        .await
        .map_err(|e| anyhow::anyhow!("synth: {e}"))?;
        eprintln!();
        println!("  generated in {:.1} s", started.elapsed().as_secs_f64());
    } else {
        println!("using the synthetic `tiny` suite already in {store_url}");
    }

    // 2. The coordinator.
    let token = std::env::var("NRGS_TOKEN").unwrap_or_else(|_| {
        use rand::Rng;
        let bytes: [u8; 16] = rand::rng().random();
        hex::encode(bytes)
    });
    let config = ServeConfig {
        listen: args.listen,
        database: args.data_dir.join("nrgs.db").display().to_string(),
        store: store_url.clone(),
        max_body_bytes: crate::config::DEFAULT_MAX_BODY_BYTES,
        timings: Default::default(),
        token: Default::default(),
    };
    let server = crate::server::start(&config, &token).await?;
    let url = server.url();
    println!(
        "coordinator at {url} (database {}, store {store_url})",
        config.database
    );

    // 3. The workers.
    let (stop_workers, stop_signal) = tokio::sync::watch::channel(false);
    let mut workers = Vec::new();
    for index in 0..args.workers {
        let mut worker = RunnerConfig::new(&url, &store_url, &token, 1);
        worker.name = format!("demo-worker-{index}");
        worker.poll_wait_ms = 1_000;
        workers.push(tokio::spawn(run_worker(worker, stop_signal.clone())));
    }

    // 4. The sweep.
    let client = reqwest::Client::new();
    let register = RegisterDataset {
        name: dataset.clone(),
        scenes: scenes.clone(),
    };
    send::<serde_json::Value>(
        client
            .post(format!("{url}/api/datasets"))
            .bearer_auth(&token)
            .json(&register),
    )
    .await?;
    let mut request: RunRequest =
        serde_json::from_value(serde_json::json!({ "dataset": DATASET }))?;
    request.scenes = SceneSelection::All;
    request.grid = Some(SweepGrid {
        gamma: args.gamma.clone(),
        lambda_cos: args.lambda_cos.clone(),
        variants: vec![Default::default()],
        variance_weighted: vec![true],
        base: nrgs_schemas::stage::RegularizeParams {
            epochs: args
                .epochs
                .unwrap_or(nrgs_schemas::stage::RegularizeParams::default().epochs),
            ..Default::default()
        },
    });
    request.baseline = true;
    let created: RunCreated = send(
        client
            .post(format!("{url}/api/runs"))
            .bearer_auth(&token)
            .json(&request),
    )
    .await?;
    println!(
        "run {} {}: {} trials x {} scenes = {} jobs",
        created.run_id,
        if created.created {
            "submitted"
        } else {
            "resumed (already submitted)"
        },
        created.num_trials,
        scenes.len(),
        created.num_jobs
    );

    // 5. Progress until the run is finished (a bar on a terminal, a line per change otherwise).
    let started = Instant::now();
    let bar = crate::progress::JobsBar::new();
    let info = loop {
        let info: RunInfo = send(
            client
                .get(format!("{url}/api/runs/{}", created.run_id))
                .bearer_auth(&token),
        )
        .await?;
        bar.update(&info);
        if info.jobs.is_finished() {
            bar.finish();
            break info;
        }
        tokio::time::sleep(Duration::from_millis(1_000)).await;
    };
    let _ = stop_workers.send(true);
    for worker in workers {
        let _ = worker.await;
    }

    // 6. The table.
    let rows: Vec<ResultRow> = send(
        client
            .get(format!(
                "{url}/api/runs/{}/results?limit=100000",
                created.run_id
            ))
            .bearer_auth(&token),
    )
    .await?;
    println!("{}", table(&rows, &info, "miou", "mIoU"));
    println!(
        "{}",
        table(
            &rows,
            &info,
            "localization_accuracy",
            "localization accuracy"
        )
    );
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

/// The per-scene table of one metric in the paper's layout: trials as rows, scenes and the
/// mean as columns.
pub fn table(rows: &[ResultRow], info: &RunInfo, metric: &str, title: &str) -> String {
    let mut values: BTreeMap<(&str, &str), f64> = BTreeMap::new();
    for row in rows
        .iter()
        .filter(|r| r.metric == metric && r.frame.is_none())
    {
        values.insert((row.trial.as_str(), row.scene.as_str()), row.value);
    }
    let mut out = format!("\n{title}\n{:<28}", "trial");
    for scene in &info.scenes {
        out += &format!("{scene:>12}");
    }
    out += &format!("{:>12}\n", "mean");
    for trial in &info.trials {
        out += &format!("{trial:<28}");
        let mut sum = 0.0;
        let mut count = 0;
        for scene in &info.scenes {
            match values.get(&(trial.as_str(), scene.as_str())) {
                Some(value) => {
                    out += &format!("{value:>12.4}");
                    sum += value;
                    count += 1;
                }
                None => out += &format!("{:>12}", "-"),
            }
        }
        if count == info.scenes.len() && count > 0 {
            out += &format!("{:>12.4}\n", sum / count as f64);
        } else {
            out += &format!("{:>12}\n", "-");
        }
    }
    out
}
