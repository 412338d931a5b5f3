//! The `nrgs-demo` binary: [`nrgs_demo::run_process`] on the command line's arguments.

use anyhow::Result;
use clap::Parser;
use nrgs_demo::{DemoArgs, run_process};

/// The allocator of the worker binary, for the in-process workers' per-step tensors.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> Result<()> {
    let args = DemoArgs::parse();
    // SAFETY: nothing has started a thread yet.
    #[allow(unsafe_code)]
    unsafe {
        run_process(args)
    }
}
