use anyhow::Result;

/// mimalloc keeps freed pages for reuse: the MLP's per-step tensors (batch × 512) otherwise
/// cost an mmap/munmap and page faults each step with the system allocator.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;
use clap::{Parser, Subcommand};
use nrgs_worker::cli;
use std::path::PathBuf;

/// The NRGS worker: runs stages, inspects files, renders scenes.
#[derive(Parser)]
#[command(name = "nrgs-worker", version, about)]
struct Cli {
    /// Threads of the compute pool (rasterizer, lift, MLP); default: one per core.
    #[arg(long, global = true, env = "NRGS_THREADS")]
    threads: Option<usize>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Tell what a file holds: PLY, npy/npz, LERF label JSON, cameras.json, manifest, Parquet.
    Inspect {
        path: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Render one view of a scene to PNG and npy files.
    Render(cli::render::RenderArgs),
    /// Generate a synthetic dataset in the real on-disk formats, with known ground truth.
    Synth(nrgs_worker::stages::synth::cli::SynthArgs),
    /// Measure a dataset (or a PLY) against the targets of CLIP's embedding geometry and of
    /// real trained 3DGS scenes.
    Calibrate(nrgs_worker::calibrate::CalibrateArgs),
    /// Work for a coordinator: lease jobs, run their stages, report back (until SIGTERM).
    #[command(alias = "work")]
    Run(cli::run::RunArgs),
    /// Run one stage of one scene locally.
    #[command(subcommand)]
    Stage(cli::stage::StageCommand),
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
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
        Command::Run(_) => unreachable!("handled above"),
    }
}
