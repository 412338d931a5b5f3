//! `nrgs-coordinator`: the command line of `coordinator/src/cli.rs`. Thin: everything lives
//! in the lib. The demo sweep is `nrgs-demo` (crate `demo/`), which links the worker too.

use anyhow::Result;
use clap::Parser;
use nrgs_coordinator::cli::{Cli, init_logging, run};

fn main() -> Result<()> {
    let cli = Cli::parse();
    init_logging(cli.log_format);
    tokio::runtime::Runtime::new()?.block_on(run(cli))
}
