//! The `nrgs-coordinator` command line: `serve`, `report` (unless given `--coordinator`),
//! `slurm-submit` and `completions` run here; every other command is a client of a running coordinator's REST API
//! (`--coordinator`, `NRGS_COORDINATOR`), so it works from any host that reaches it. Every
//! listing takes `--json` for scripts.

use crate::config::{ServeConfig, TokenArgs};
use crate::report::ReportArgs;
use anyhow::{Context, Result, bail};
use clap::{CommandFactory, Parser, Subcommand};
use nrgs_schemas::api::{
    DatasetInfo, JobInfo, RetriedJobs, RunCreated, RunInfo, RunRequest, SceneSelection, SweepGrid,
    SynthDatasetCreated,
};
use nrgs_schemas::{DatasetName, RunState, SceneName};
use serde_json::Value;
use std::collections::BTreeMap;
use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::time::Duration;

/// The NRGS coordinator: serves the REST API and dashboard over its database, and talks to a
/// running one (datasets, runs, results, status).
#[derive(Parser)]
#[command(name = "nrgs-coordinator", version, about)]
pub struct Cli {
    /// How log lines are written to stderr: text, or one JSON object per line.
    #[arg(long, global = true, env = "NRGS_LOG_FORMAT", value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,
    #[command(subcommand)]
    pub command: Command,
}

/// How log lines are written to stderr (`--log-format`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    /// Human-readable lines.
    #[default]
    Text,
    /// One JSON object per line (`timestamp`, `level`, `target`, `fields`), for log
    /// collectors.
    Json,
}

/// Installs the process's log subscriber: `RUST_LOG` filters (default `info`), stderr.
pub fn init_logging(format: LogFormat) {
    let filter =
        tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into());
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    match format {
        LogFormat::Text => builder.init(),
        LogFormat::Json => builder.json().init(),
    }
}

#[derive(Subcommand)]
pub enum Command {
    /// Serve the REST API and the dashboard over the database (SQLite or PostgreSQL).
    Serve(ServeConfig),
    /// Submit a run or a sweep (from flags or a JSON file).
    Submit(SubmitArgs),
    /// One run's per-trial progress (live with --watch), or the list of runs.
    Status(StatusArgs),
    /// List, register or generate datasets.
    #[command(subcommand)]
    Datasets(DatasetsCommand),
    /// List, show, cancel or retry runs.
    #[command(subcommand)]
    Runs(RunsCommand),
    /// Export a run's results.
    #[command(subcommand)]
    Results(ResultsCommand),
    /// Write the benchmark report (Markdown + SVG, LaTeX tables) of a run from the database, or
    /// from a running coordinator over REST (`--coordinator`).
    Report(ReportArgs),
    /// Submit a Slurm job array of workers (deploy/slurm/workers.sbatch, filled), or print it.
    SlurmSubmit(crate::slurm::SlurmSubmitArgs),
    /// Print a shell completion script (bash, zsh, fish, elvish, powershell).
    Completions {
        /// The shell to complete for.
        shell: clap_complete::Shell,
    },
}

/// Where the coordinator is and how to authenticate.
#[derive(Debug, Clone, clap::Args)]
pub struct ClientArgs {
    /// The coordinator's base URL.
    #[arg(
        long,
        env = "NRGS_COORDINATOR",
        default_value = "http://127.0.0.1:8080"
    )]
    pub coordinator: String,
    #[command(flatten)]
    pub token: TokenArgs,
}

#[derive(Debug, clap::Args)]
pub struct SubmitArgs {
    #[command(flatten)]
    pub client: ClientArgs,
    /// A JSON file holding the RunRequest; the flags below are then ignored.
    #[arg(long)]
    pub file: Option<PathBuf>,
    /// The dataset to run on.
    #[arg(long)]
    pub dataset: Option<DatasetName>,
    /// Scenes (comma separated); all registered scenes when absent.
    #[arg(long, value_delimiter = ',')]
    pub scenes: Vec<SceneName>,
    /// Gamma values of the grid (comma separated); the same as --grid gamma=….
    #[arg(long, value_delimiter = ',')]
    pub gamma: Vec<f64>,
    /// Lambda_cos values of the grid (comma separated); the same as --grid lambda_cos=….
    #[arg(long = "lambda-cos", value_delimiter = ',')]
    pub lambda_cos: Vec<f64>,
    /// Variants of the grid (shared, independent; comma separated).
    #[arg(long, value_delimiter = ',')]
    pub variants: Vec<String>,
    /// A grid axis, `KEY=V1,V2,…`, for any field of the grid: gamma, lambda_cos, variants,
    /// variance_weighted, epochs, hidden_width, num_blocks, pe_frequencies, batch_size,
    /// learning_rate, weight_decay (repeat the flag for several axes).
    #[arg(long = "grid", value_name = "KEY=V1,V2")]
    pub grid: Vec<String>,
    /// A regularize param for every trial, `KEY=VALUE` (e.g. `epochs=10`; repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Seeds of every setting (comma separated): each is a replicate.
    #[arg(long, value_delimiter = ',', default_value = "0")]
    pub seeds: Vec<u64>,
    /// Priority of the run's jobs (higher first).
    #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
    pub priority: i64,
    /// Leave out the lift-only baseline.
    #[arg(long)]
    pub no_baseline: bool,
    /// Print the coordinator's answer as JSON.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, clap::Args)]
pub struct StatusArgs {
    #[command(flatten)]
    pub client: ClientArgs,
    /// The run to show; all runs when absent.
    pub run: Option<String>,
    /// Redraw the run's per-trial table until the run finishes.
    #[arg(long)]
    pub watch: bool,
    /// How often --watch asks, in milliseconds.
    #[arg(long, default_value_t = 2_000)]
    pub interval_ms: u64,
    /// Print JSON (with --watch, one line per change).
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Subcommand)]
pub enum DatasetsCommand {
    /// The registered datasets and their scenes.
    List {
        #[command(flatten)]
        client: ClientArgs,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Register a dataset whose files are already in the store (idempotent; adds scenes).
    Add {
        #[command(flatten)]
        client: ClientArgs,
        /// The dataset's name (its folder under `datasets/` in the store).
        #[arg(long)]
        name: DatasetName,
        /// Its scenes (comma separated).
        #[arg(long, value_delimiter = ',', required = true)]
        scenes: Vec<SceneName>,
        /// `nrgs` (the paper's: labelled frames held out of the lift) or `langsplat` (every
        /// image lifted, labelled frames scored); fixed at the first registration.
        #[arg(long, default_value = "nrgs")]
        protocol: nrgs_schemas::stage::Protocol,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Generate a synthetic dataset with the workers (`synth` jobs) and register it.
    Synth {
        #[command(flatten)]
        client: ClientArgs,
        /// The dataset's name.
        #[arg(long)]
        name: DatasetName,
        /// Number of scenes.
        #[arg(long, default_value_t = 2)]
        scenes: u32,
        /// Size preset: tiny, small or lerf.
        #[arg(long, default_value = "tiny")]
        preset: String,
        /// Seed of the generator.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Priority of the synth jobs.
        #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
        priority: i64,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Debug, Subcommand)]
pub enum RunsCommand {
    /// Every run with its state and job counts.
    List {
        #[command(flatten)]
        client: ClientArgs,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// One run: state, jobs per stage, scenes and trials.
    Show {
        #[command(flatten)]
        client: ClientArgs,
        /// The run's id (`run-…`).
        run: String,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Cancel a run: its queued jobs are cancelled, its running ones stop at their next
    /// heartbeat.
    Cancel {
        #[command(flatten)]
        client: ClientArgs,
        /// The run's id (`run-…`).
        run: String,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Retry every failed job of a run: those that failed of their own (upstream first, a
    /// synth job included) get a fresh attempt count, the jobs that failed because of them
    /// come back with them.
    RetryFailed {
        #[command(flatten)]
        client: ClientArgs,
        /// The run's id (`run-…`).
        run: String,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

/// The export formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ExportFormat {
    Csv,
    Parquet,
}

#[derive(Debug, Subcommand)]
pub enum ResultsCommand {
    /// Write a run's results (one row per trial, scene, frame and query, with every
    /// regularize param as a column) to a file.
    Export {
        #[command(flatten)]
        client: ClientArgs,
        /// The run's id (`run-…`).
        #[arg(long)]
        run: String,
        /// csv or parquet (zstd).
        #[arg(long, value_enum, default_value_t = ExportFormat::Csv)]
        format: ExportFormat,
        /// The file to write (written whole or not at all).
        #[arg(long)]
        out: PathBuf,
        /// Export the job runtimes (`jobs.csv`) instead of the results.
        #[arg(long)]
        jobs: bool,
    },
}

/// A client of one coordinator.
pub struct Client {
    base: String,
    token: Option<String>,
    http: reqwest::Client,
}

impl Client {
    pub fn new(args: &ClientArgs) -> Client {
        Client {
            base: args.coordinator.trim_end_matches('/').to_string(),
            // Reads need no token on a loopback coordinator; send one when there is one.
            token: args.token.resolve().ok(),
            http: reqwest::Client::new(),
        }
    }

    fn with_token(&self, request: reqwest::RequestBuilder) -> reqwest::RequestBuilder {
        match &self.token {
            Some(token) => request.bearer_auth(token),
            None => request,
        }
    }

    async fn answer(&self, request: reqwest::RequestBuilder) -> Result<bytes::Bytes> {
        let response = self
            .with_token(request)
            .send()
            .await
            .with_context(|| format!("the coordinator at {} did not answer", self.base))?;
        let status = response.status();
        let body = response.bytes().await?;
        if !status.is_success() {
            let message = serde_json::from_slice::<nrgs_schemas::api::ErrorBody>(&body)
                .map(|e| e.message)
                .unwrap_or_else(|_| String::from_utf8_lossy(&body).into_owned());
            bail!("the coordinator answered {status}: {message}");
        }
        Ok(body)
    }

    /// GET `path`, decoded from JSON.
    pub async fn get<T: serde::de::DeserializeOwned>(&self, path: &str) -> Result<T> {
        let body = self
            .answer(self.http.get(format!("{}{path}", self.base)))
            .await?;
        serde_json::from_slice(&body).with_context(|| format!("decoding GET {path}"))
    }

    /// GET `path` as bytes.
    pub async fn get_bytes(&self, path: &str) -> Result<bytes::Bytes> {
        self.answer(self.http.get(format!("{}{path}", self.base)))
            .await
    }

    /// POST `body` as JSON to `path`; the answer decoded from JSON.
    pub async fn post<T: serde::de::DeserializeOwned>(
        &self,
        path: &str,
        body: &Value,
    ) -> Result<T> {
        if self.token.is_none() {
            bail!(
                "a bearer token is required to change anything: set NRGS_TOKEN, --token or --token-file"
            );
        }
        let answer = self
            .answer(self.http.post(format!("{}{path}", self.base)).json(body))
            .await?;
        serde_json::from_slice(&answer).with_context(|| format!("decoding POST {path}"))
    }
}

/// Prints a value as pretty JSON.
fn print_json<T: serde::Serialize>(value: &T) -> Result<()> {
    println!("{}", serde_json::to_string_pretty(value)?);
    Ok(())
}

/// A JSON value from a command-line word: a number, bool or JSON literal as such, anything
/// else as a string.
fn word_value(word: &str) -> Value {
    serde_json::from_str(word).unwrap_or_else(|_| Value::String(word.to_string()))
}

/// `KEY=VALUE` split at the first `=`.
fn key_value<'a>(flag: &str, text: &'a str) -> Result<(&'a str, &'a str)> {
    text.split_once('=')
        .filter(|(key, _)| !key.is_empty())
        .with_context(|| format!("{flag} {text:?}: expected KEY=VALUE"))
}

/// The request the submit flags describe (or the JSON file's).
pub fn run_request(args: &SubmitArgs) -> Result<RunRequest> {
    if let Some(path) = &args.file {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        return serde_json::from_str(&text)
            .with_context(|| format!("{} is not a valid run request", path.display()));
    }
    let Some(dataset) = args.dataset.clone() else {
        bail!("give --dataset (or --file with a JSON run request)");
    };
    let mut base = serde_json::Map::new();
    for set in &args.set {
        let (key, value) = key_value("--set", set)?;
        base.insert(key.to_string(), word_value(value));
    }
    let mut axes = serde_json::Map::new();
    let numbers = |v: &[f64]| Value::Array(v.iter().map(|x| serde_json::json!(x)).collect());
    if !args.gamma.is_empty() {
        axes.insert("gamma".into(), numbers(&args.gamma));
    }
    if !args.lambda_cos.is_empty() {
        axes.insert("lambda_cos".into(), numbers(&args.lambda_cos));
    }
    if !args.variants.is_empty() {
        let variants = args.variants.iter().map(|v| Value::String(v.clone()));
        axes.insert("variants".into(), Value::Array(variants.collect()));
    }
    for axis in &args.grid {
        let (key, values) = key_value("--grid", axis)?;
        let key = if key == "variant" { "variants" } else { key };
        if key == "base" {
            bail!("--grid base=…: give the fixed params with --set KEY=VALUE");
        }
        let values = values.split(',').map(word_value).collect();
        axes.insert(key.to_string(), Value::Array(values));
    }
    let mut request: RunRequest =
        serde_json::from_value(serde_json::json!({ "dataset": dataset }))?;
    if axes.is_empty() {
        if !base.is_empty() {
            // No grid: one trial of the given params.
            request.trials = vec![
                serde_json::from_value(serde_json::json!({ "params": base })).context("--set")?,
            ];
        }
    } else {
        if !(axes.contains_key("gamma") && axes.contains_key("lambda_cos")) {
            bail!(
                "a grid needs gamma and lambda_cos: --gamma and --lambda-cos, or --grid gamma=… \
                 and --grid lambda_cos=…"
            );
        }
        axes.insert("base".into(), Value::Object(base));
        let grid: SweepGrid = serde_json::from_value(Value::Object(axes))
            .context("the grid (--grid, --gamma, --lambda-cos, --variants, --set)")?;
        request.grid = Some(grid);
    }
    request.scenes = if args.scenes.is_empty() {
        SceneSelection::All
    } else {
        SceneSelection::Only(args.scenes.clone())
    };
    request.seeds = args.seeds.clone();
    request.priority = args.priority;
    request.baseline = !args.no_baseline;
    Ok(request)
}

/// One line of a run.
pub fn run_line(run: &RunInfo) -> String {
    let jobs = &run.jobs;
    format!(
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
    )
}

/// One job of `jobs.csv`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct JobLine {
    pub job_id: String,
    pub stage: String,
    pub scene: String,
    pub state: String,
    pub trials: Vec<String>,
}

/// Reads `/api/runs/{id}/jobs.csv` (no field there holds a comma).
pub fn parse_jobs_csv(text: &str) -> Result<Vec<JobLine>> {
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .context("jobs.csv is empty")?
        .split(',')
        .collect();
    let column = |name: &str| {
        header
            .iter()
            .position(|c| *c == name)
            .with_context(|| format!("jobs.csv has no column {name}"))
    };
    let (id, stage, scene, state, trials) = (
        column("job_id")?,
        column("stage")?,
        column("scene")?,
        column("state")?,
        column("trials")?,
    );
    lines
        .filter(|l| !l.is_empty())
        .map(|line| {
            let fields: Vec<&str> = line.split(',').collect();
            let field = |i: usize| {
                fields
                    .get(i)
                    .map(|f| f.to_string())
                    .with_context(|| format!("jobs.csv line {line:?} is short"))
            };
            Ok(JobLine {
                job_id: field(id)?,
                stage: field(stage)?,
                scene: field(scene)?,
                state: field(state)?,
                trials: field(trials)?
                    .split(';')
                    .filter(|t| !t.is_empty())
                    .map(str::to_string)
                    .collect(),
            })
        })
        .collect()
}

/// One trial's progress in `status`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TrialStatus {
    pub trial: String,
    /// `regularize` and `evaluate`: (succeeded, total) of the trial's jobs.
    pub stages: BTreeMap<String, (u64, u64)>,
    /// `failed`, `running`, `succeeded`, `cancelled` or `waiting`.
    pub state: String,
    /// The trial's running jobs: `stage scene done/total message`.
    pub running: Vec<String>,
}

/// The per-trial table of a run from its jobs and their live progress.
pub fn trial_statuses(run: &RunInfo, jobs: &[JobLine], live: &[JobInfo]) -> Vec<TrialStatus> {
    let live: BTreeMap<&str, &JobInfo> = live.iter().map(|j| (j.id.as_str(), j)).collect();
    run.trials
        .iter()
        .map(|trial| {
            let mine: Vec<&JobLine> = jobs
                .iter()
                .filter(|j| {
                    (j.stage == "regularize" || j.stage == "evaluate")
                        && j.trials.iter().any(|t| t == trial)
                })
                .collect();
            let mut stages = BTreeMap::new();
            for job in &mine {
                let entry = stages.entry(job.stage.clone()).or_insert((0, 0));
                entry.1 += 1;
                if job.state == "succeeded" {
                    entry.0 += 1;
                }
            }
            let any = |state: &str| mine.iter().any(|j| j.state == state);
            let state = if any("failed") {
                "failed"
            } else if any("leased") {
                "running"
            } else if !mine.is_empty() && mine.iter().all(|j| j.state == "succeeded") {
                "succeeded"
            } else if any("cancelled") {
                "cancelled"
            } else {
                "waiting"
            };
            let running = mine
                .iter()
                .filter(|j| j.state == "leased")
                .map(|j| match live.get(j.job_id.as_str()) {
                    Some(info) => format!(
                        "{} {} {}/{} {}",
                        j.stage,
                        j.scene,
                        info.progress_done,
                        info.progress_total,
                        info.progress_message
                    ),
                    None => format!("{} {}", j.stage, j.scene),
                })
                .collect();
            TrialStatus {
                trial: trial.clone(),
                stages,
                state: state.to_string(),
                running,
            }
        })
        .collect()
}

/// The per-trial table as text.
pub fn status_table(run: &RunInfo, trials: &[TrialStatus]) -> String {
    let mut out = run_line(run);
    out.push('\n');
    let width = trials
        .iter()
        .map(|t| t.trial.len())
        .max()
        .unwrap_or(5)
        .max(5);
    out.push_str(&format!(
        "{:width$}  {:>10}  {:>10}  {:9}  running\n",
        "trial", "regularize", "evaluate", "state"
    ));
    for t in trials {
        let count = |stage: &str| {
            t.stages
                .get(stage)
                .map_or("–".to_string(), |(done, total)| format!("{done}/{total}"))
        };
        out.push_str(&format!(
            "{:width$}  {:>10}  {:>10}  {:9}  {}\n",
            t.trial,
            count("regularize"),
            count("evaluate"),
            t.state,
            t.running.join("; ")
        ));
    }
    out
}

async fn status(args: &StatusArgs) -> Result<()> {
    let client = Client::new(&args.client);
    let Some(run_id) = &args.run else {
        if args.watch {
            bail!("--watch needs a run: status RUN --watch");
        }
        let runs: Vec<RunInfo> = client.get("/api/runs").await?;
        if args.json {
            return print_json(&runs);
        }
        for run in &runs {
            println!("{}", run_line(run));
        }
        return Ok(());
    };
    let terminal = std::io::stdout().is_terminal();
    let mut last = String::new();
    loop {
        let run: RunInfo = client.get(&format!("/api/runs/{run_id}")).await?;
        let csv = client
            .get_bytes(&format!("/api/runs/{run_id}/jobs.csv"))
            .await?;
        let jobs = parse_jobs_csv(&String::from_utf8_lossy(&csv))?;
        let live: Vec<JobInfo> = client
            .get(&format!("/api/jobs?run={run_id}&state=leased&limit=100000"))
            .await?;
        let trials = trial_statuses(&run, &jobs, &live);
        let text = if args.json {
            serde_json::to_string(&serde_json::json!({"run": run, "trials": trials}))?
        } else {
            status_table(&run, &trials)
        };
        if text != last {
            if args.watch && terminal && !args.json {
                // Clear the screen and redraw.
                print!("\x1b[2J\x1b[H");
            }
            if args.json {
                println!("{text}");
            } else {
                print!("{text}");
            }
            std::io::stdout().flush()?;
            last = text;
        }
        if !args.watch || run.state != RunState::Active {
            return Ok(());
        }
        tokio::time::sleep(Duration::from_millis(args.interval_ms.max(100))).await;
    }
}

async fn datasets(command: &DatasetsCommand) -> Result<()> {
    match command {
        DatasetsCommand::List { client, json } => {
            let datasets: Vec<DatasetInfo> = Client::new(client).get("/api/datasets").await?;
            if *json {
                return print_json(&datasets);
            }
            for d in &datasets {
                println!(
                    "{}  protocol {}  {} scenes: {}",
                    d.name,
                    d.protocol,
                    d.scenes.len(),
                    d.scenes.join(", ")
                );
            }
        }
        DatasetsCommand::Add {
            client,
            name,
            scenes,
            protocol,
            json,
        } => {
            let info: DatasetInfo = Client::new(client)
                .post(
                    "/api/datasets",
                    &serde_json::json!({"name": name, "scenes": scenes, "protocol": protocol}),
                )
                .await?;
            if *json {
                return print_json(&info);
            }
            println!(
                "dataset {} (protocol {}): {} scenes",
                info.name,
                info.protocol,
                info.scenes.len()
            );
        }
        DatasetsCommand::Synth {
            client,
            name,
            scenes,
            preset,
            seed,
            priority,
            json,
        } => {
            let created: SynthDatasetCreated = Client::new(client)
                .post(
                    "/api/datasets/synth",
                    &serde_json::json!({"name": name, "scenes": scenes, "priority": priority,
                        "params": {"preset": preset, "seed": seed}}),
                )
                .await?;
            if *json {
                return print_json(&created);
            }
            println!(
                "dataset {}: {} scenes, {} synth jobs {}",
                created.dataset,
                created.scenes.len(),
                created.jobs.len(),
                if created.created {
                    "queued"
                } else {
                    "(already requested)"
                }
            );
        }
    }
    Ok(())
}

async fn runs(command: &RunsCommand) -> Result<()> {
    match command {
        RunsCommand::List { client, json } => {
            let runs: Vec<RunInfo> = Client::new(client).get("/api/runs").await?;
            if *json {
                return print_json(&runs);
            }
            for run in &runs {
                println!("{}", run_line(run));
            }
        }
        RunsCommand::Show { client, run, json } => {
            let info: RunInfo = Client::new(client).get(&format!("/api/runs/{run}")).await?;
            if *json {
                return print_json(&info);
            }
            println!("{}", run_line(&info));
            for stage in &info.stages {
                let jobs = &stage.jobs;
                println!(
                    "  {:10} {}/{} succeeded, {} leased, {} failed",
                    stage.stage.as_str(),
                    jobs.succeeded,
                    jobs.total(),
                    jobs.leased,
                    jobs.failed
                );
            }
            println!("  scenes: {}", info.scenes.join(", "));
            println!("  trials: {}", info.trials.join(", "));
        }
        RunsCommand::Cancel { client, run, json } => {
            let info: RunInfo = Client::new(client)
                .post(&format!("/api/runs/{run}/cancel"), &Value::Null)
                .await?;
            if *json {
                return print_json(&info);
            }
            println!("{}", run_line(&info));
        }
        RunsCommand::RetryFailed { client, run, json } => {
            let retried: RetriedJobs = Client::new(client)
                .post(&format!("/api/runs/{run}/retry-failed"), &Value::Null)
                .await?;
            if *json {
                return print_json(&retried);
            }
            println!(
                "run {run}: {} failed jobs retried ({}), {} downstream jobs back with them",
                retried.retried.len(),
                retried.retried.join(", "),
                retried.downstream
            );
        }
    }
    Ok(())
}

/// Writes `bytes` to `path` whole or not at all (a temporary file beside it, renamed).
pub fn write_whole(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    let folder = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(std::path::Path::new("."));
    let mut file = tempfile::NamedTempFile::new_in(folder)
        .with_context(|| format!("creating a file in {}", folder.display()))?;
    file.write_all(bytes)?;
    file.persist(path)
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

async fn results(command: &ResultsCommand) -> Result<()> {
    let ResultsCommand::Export {
        client,
        run,
        format,
        out,
        jobs,
    } = command;
    let path = match (jobs, format) {
        (true, ExportFormat::Csv) => format!("/api/runs/{run}/jobs.csv"),
        (true, ExportFormat::Parquet) => bail!("--jobs exports CSV only (--format csv)"),
        (false, ExportFormat::Csv) => format!("/api/runs/{run}/results.csv"),
        (false, ExportFormat::Parquet) => format!("/api/runs/{run}/results.parquet"),
    };
    let bytes = Client::new(client).get_bytes(&path).await?;
    write_whole(out, &bytes)?;
    println!("wrote {} ({} bytes)", out.display(), bytes.len());
    Ok(())
}

/// Runs a command line.
pub async fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Serve(config) => {
            let token = config.token.resolve()?;
            let server = crate::server::start(&config, &token).await?;
            println!("listening on {}", server.url());
            server.serve_until_signal().await?;
        }
        Command::Submit(args) => {
            let request = run_request(&args)?;
            let created: RunCreated = Client::new(&args.client)
                .post("/api/runs", &serde_json::to_value(&request)?)
                .await?;
            if args.json {
                return print_json(&created);
            }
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
        Command::Status(args) => status(&args).await?,
        Command::Datasets(command) => datasets(&command).await?,
        Command::Runs(command) => runs(&command).await?,
        Command::Results(command) => results(&command).await?,
        Command::Report(args) => {
            let path = match &args.coordinator {
                Some(coordinator) => crate::report::fetch(coordinator, &args).await?,
                None => {
                    let pool = crate::db::open(&args.database).await?;
                    crate::report::write(&pool, &args).await?
                }
            };
            println!("wrote {}", path.display());
        }
        Command::SlurmSubmit(args) => crate::slurm::submit(&args)?,
        Command::Completions { shell } => {
            clap_complete::generate(
                shell,
                &mut Cli::command(),
                "nrgs-coordinator",
                &mut std::io::stdout(),
            );
        }
    }
    Ok(())
}
