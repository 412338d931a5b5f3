//! `nrgs-coordinator`: `serve`, `submit`, `status`, `report`. Thin: everything lives in the lib.
//! The demo sweep is `nrgs-demo` (crate `demo/`), which links the worker too.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use nrgs_coordinator::config::{ServeConfig, TokenArgs};
use nrgs_coordinator::rest::send;
use nrgs_schemas::api::{RunCreated, RunInfo, RunRequest, SceneSelection, SweepGrid};
use nrgs_schemas::{DatasetName, SceneName};
use std::path::PathBuf;

/// The NRGS coordinator.
#[derive(Parser)]
#[command(name = "nrgs-coordinator", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Serve the REST API over the SQLite database.
    Serve(ServeConfig),
    /// Submit a run or a sweep (from flags or a JSON file).
    Submit(SubmitArgs),
    /// Show one run, or list the runs.
    Status(StatusArgs),
    /// Write the benchmark report (Markdown + SVG) of a run from the stored results.
    Report(nrgs_coordinator::report::ReportArgs),
}

#[derive(clap::Args)]
struct ClientArgs {
    /// The coordinator's base URL.
    #[arg(
        long,
        env = "NRGS_COORDINATOR",
        default_value = "http://127.0.0.1:8080"
    )]
    coordinator: String,
    #[command(flatten)]
    token: TokenArgs,
}

#[derive(clap::Args)]
struct SubmitArgs {
    #[command(flatten)]
    client: ClientArgs,
    /// A JSON file holding the RunRequest; the flags below are then ignored.
    #[arg(long)]
    file: Option<PathBuf>,
    #[arg(long)]
    dataset: Option<DatasetName>,
    /// Scenes (comma separated); all registered scenes when absent.
    #[arg(long, value_delimiter = ',')]
    scenes: Vec<SceneName>,
    /// Gamma values of the grid (comma separated).
    #[arg(long, value_delimiter = ',')]
    gamma: Vec<f64>,
    /// Lambda_cos values of the grid (comma separated).
    #[arg(long = "lambda-cos", value_delimiter = ',')]
    lambda_cos: Vec<f64>,
    /// Seeds (comma separated).
    #[arg(long, value_delimiter = ',', default_value = "0")]
    seeds: Vec<u64>,
    /// Leave out the lift-only baseline.
    #[arg(long)]
    no_baseline: bool,
}

#[derive(clap::Args)]
struct StatusArgs {
    #[command(flatten)]
    client: ClientArgs,
    /// The run to show; all runs when absent.
    run: Option<String>,
}

fn run_request(args: &SubmitArgs) -> Result<RunRequest> {
    if let Some(path) = &args.file {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        return serde_json::from_str(&text)
            .with_context(|| format!("{} is not a valid run request", path.display()));
    }
    let Some(dataset) = args.dataset.clone() else {
        bail!("give --dataset (or --file with a JSON run request)");
    };
    let grid = match (args.gamma.is_empty(), args.lambda_cos.is_empty()) {
        (true, true) => None,
        (false, false) => Some(SweepGrid::over(
            args.gamma.clone(),
            args.lambda_cos.clone(),
            Default::default(),
        )),
        _ => bail!("a grid needs both --gamma and --lambda-cos"),
    };
    let mut request: RunRequest =
        serde_json::from_value(serde_json::json!({ "dataset": dataset }))?;
    request.scenes = if args.scenes.is_empty() {
        SceneSelection::All
    } else {
        SceneSelection::Only(args.scenes.clone())
    };
    request.grid = grid;
    request.seeds = args.seeds.clone();
    request.baseline = !args.no_baseline;
    Ok(request)
}

fn print_run(run: &RunInfo) {
    let jobs = &run.jobs;
    println!(
        "{}  {}  dataset {}  scenes {}  trials {}  jobs: {} succeeded, {} leased, {} queued, {} blocked, {} failed, {} cancelled",
        run.id,
        run.state,
        run.dataset,
        run.scenes.len(),
        run.trials.len(),
        jobs.succeeded,
        jobs.leased,
        jobs.queued,
        jobs.blocked,
        jobs.failed,
        jobs.cancelled
    );
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    tokio::runtime::Runtime::new()?.block_on(run(cli))
}

async fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Serve(config) => {
            let token = config.token.resolve()?;
            let server = nrgs_coordinator::server::start(&config, &token).await?;
            println!("listening on {}", server.url());
            server.serve_until_signal().await?;
        }
        Command::Submit(args) => {
            let request = run_request(&args)?;
            let token = args.client.token.resolve()?;
            let client = reqwest::Client::new();
            let created: RunCreated = send(
                client
                    .post(format!("{}/api/runs", args.client.coordinator))
                    .bearer_auth(token)
                    .json(&request),
            )
            .await?;
            println!(
                "{} {} ({} jobs, {} trials)",
                created.run_id,
                if created.created {
                    "created"
                } else {
                    "already submitted"
                },
                created.num_jobs,
                created.num_trials
            );
        }
        Command::Status(args) => {
            let client = reqwest::Client::new();
            let with_token = |builder: reqwest::RequestBuilder| match args.client.token.resolve() {
                Ok(token) => builder.bearer_auth(token),
                Err(_) => builder,
            };
            match &args.run {
                Some(run) => {
                    let info: RunInfo = send(with_token(
                        client.get(format!("{}/api/runs/{run}", args.client.coordinator)),
                    ))
                    .await?;
                    print_run(&info);
                }
                None => {
                    let runs: Vec<RunInfo> = send(with_token(
                        client.get(format!("{}/api/runs", args.client.coordinator)),
                    ))
                    .await?;
                    runs.iter().for_each(print_run);
                }
            }
        }
        Command::Report(args) => {
            let pool = nrgs_coordinator::db::open(&args.database).await?;
            let path = nrgs_coordinator::report::write(&pool, &args).await?;
            println!("wrote {}", path.display());
        }
    }
    Ok(())
}
