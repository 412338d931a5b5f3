//! `nrgs-worker run --coordinator URL [--store URL] --threads N --token-file F`: the worker
//! loop against a coordinator, until SIGTERM or Ctrl-C, `--max-jobs` jobs, or
//! `--exit-when-idle` seconds without work.

use crate::runner::{RunnerConfig, run_worker};
use anyhow::{Context, Result, bail};
use std::path::PathBuf;

/// Flags of `run`.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// The coordinator's base URL.
    #[arg(
        long,
        env = "NRGS_COORDINATOR",
        default_value = "http://127.0.0.1:8080"
    )]
    pub coordinator: String,
    /// Object store URL shared with the other workers; without it, the coordinator's store
    /// (which it names at registration). One that is not the coordinator's is refused.
    #[arg(long, env = "NRGS_STORE")]
    pub store: Option<String>,
    /// The bearer token.
    #[arg(long, env = "NRGS_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// A file holding the bearer token.
    #[arg(long, env = "NRGS_TOKEN_FILE")]
    pub token_file: Option<PathBuf>,
    /// A name shown in the coordinator's worker list.
    #[arg(long)]
    pub name: Option<String>,
    /// How long one lease request waits for work, in ms.
    #[arg(long, env = "NRGS_POLL_WAIT_MS", default_value_t = 10_000)]
    pub poll_wait_ms: u64,
    /// Delay between tries while the coordinator is unreachable, in ms.
    #[arg(long, env = "NRGS_RETRY_MS", default_value_t = 500)]
    pub retry_ms: u64,
    /// Exit after this many jobs.
    #[arg(long)]
    pub max_jobs: Option<u64>,
    /// Exit with status 0 once nothing could be leased for this many seconds (batch jobs,
    /// Slurm array tasks).
    #[arg(long, env = "NRGS_EXIT_WHEN_IDLE", value_name = "SECONDS")]
    pub exit_when_idle: Option<f64>,
}

fn token(args: &RunArgs) -> Result<String> {
    match (&args.token, &args.token_file) {
        (Some(token), _) => Ok(token.clone()),
        (None, Some(path)) => Ok(std::fs::read_to_string(path)
            .with_context(|| format!("reading the token file {}", path.display()))?
            .trim_end()
            .to_string()),
        (None, None) => {
            bail!("a bearer token is required: set NRGS_TOKEN, --token or --token-file")
        }
    }
}

/// Runs the worker loop.
pub async fn run(args: RunArgs, threads: usize) -> Result<()> {
    let mut config = RunnerConfig::new(&args.coordinator, "", &token(&args)?, threads);
    config.store = args.store.clone();
    if let Some(seconds) = args.exit_when_idle {
        if !(seconds.is_finite() && seconds >= 0.0) {
            bail!("--exit-when-idle must be a number of seconds, 0 or more (got {seconds})");
        }
        config.exit_when_idle = Some(std::time::Duration::from_secs_f64(seconds));
    }
    if let Some(name) = &args.name {
        config.name = name.clone();
    }
    config.poll_wait_ms = args.poll_wait_ms;
    config.retry_ms = args.retry_ms;
    config.max_jobs = args.max_jobs;
    let (stop, stopped) = tokio::sync::watch::channel(false);
    tokio::spawn(async move {
        shutdown_signal().await;
        let _ = stop.send(true);
    });
    let stats = run_worker(config, stopped).await?;
    tracing::info!(?stats, "done");
    Ok(())
}

async fn shutdown_signal() {
    #[cfg(unix)]
    {
        if let Ok(mut terminate) =
            tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {},
                _ = terminate.recv() => {},
            }
            return;
        }
    }
    let _ = tokio::signal::ctrl_c().await;
}
