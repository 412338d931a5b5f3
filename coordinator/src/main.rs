//! `nrgs-coordinator`: the command line of `coordinator/src/cli.rs`. Thin: everything lives
//! in the lib. The demo sweep is `nrgs-demo` (crate `demo/`), which links the worker too.

use anyhow::Result;
use clap::Parser;
use nrgs_coordinator::cli::{Cli, run};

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
