use anyhow::Result;

/// mimalloc keeps freed pages for reuse: the MLP's per-step tensors (batch × 512) otherwise
/// cost an mmap/munmap and page faults each step with the system allocator.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;
use clap::Parser;
use nrgs_worker::cli::{self, Cli, Command, init_logging};

fn main() -> Result<()> {
    let cli = Cli::parse();
    init_logging(cli.log_format);
    let threads = cli
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |count| count.get()));
    // SAFETY: nothing has started a thread yet (no runtime, no rayon pool, no candle op).
    #[allow(unsafe_code)]
    unsafe {
        nrgs_worker::machine::size_candle_pool(threads)
    };
    if let Command::Run(args) = cli.command {
        return tokio::runtime::Runtime::new()?.block_on(cli::run::run(args, threads));
    }
    if let Some(threads) = cli.threads {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build_global()?;
    }
    match cli.command {
        Command::Inspect { path, json } => cli::inspect::run(&path, json),
        Command::Render(args) => cli::render::run(&args),
        Command::Stage(command) => {
            tokio::runtime::Runtime::new()?.block_on(cli::stage::run(command))
        }
        Command::Synth(args) => {
            tokio::runtime::Runtime::new()?.block_on(nrgs_worker::stages::synth::cli::run_cli(args))
        }
        Command::Calibrate(args) => {
            tokio::runtime::Runtime::new()?.block_on(nrgs_worker::calibrate::run_cli(args))
        }
        Command::Export(cli::export::ExportCommand::Relevancy(args)) => {
            tokio::runtime::Runtime::new()?.block_on(cli::export::run(args))
        }
        Command::Import(command) => {
            tokio::runtime::Runtime::new()?.block_on(nrgs_worker::import::run_cli(command))
        }
        Command::Bench(args) => nrgs_worker::bench::run(&args),
        Command::Run(_) => unreachable!("handled above"),
    }
}
