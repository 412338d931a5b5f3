//! The `nrgs-demo` binary: [`nrgs_demo::run`] on the command line's arguments.

use anyhow::Result;
use clap::Parser;
use nrgs_demo::{DemoArgs, run};

/// The allocator of the worker binary, for the in-process workers' per-step tensors.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let args = DemoArgs::parse();
    // The in-process workers have one compute thread each.
    // SAFETY: nothing has started a thread yet (the tokio runtime is built below).
    #[allow(unsafe_code)]
    unsafe {
        nrgs_worker::machine::size_candle_pool(1)
    };
    tokio::runtime::Runtime::new()?.block_on(run(args))
}
