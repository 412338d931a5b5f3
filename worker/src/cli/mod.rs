//! The `nrgs-worker` command line ([`Cli`]; `src/main.rs` dispatches it): one file per
//! command.

pub mod args;
pub mod evaluate;
pub mod export;
pub mod inspect;
pub mod progress;
pub mod render;
pub mod run;
pub mod stage;

use clap::{Parser, Subcommand};
use std::path::PathBuf;

/// The NRGS worker: runs stages, inspects files, renders scenes.
#[derive(Parser)]
#[command(name = "nrgs-worker", version, about)]
pub struct Cli {
    /// Threads of the compute pool (rasterizer, lift, MLP); default: one per core.
    #[arg(long, global = true, env = "NRGS_THREADS")]
    pub threads: Option<usize>,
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
    /// Tell what a file holds: PLY, npy/npz, LERF label JSON, cameras.json, manifest, Parquet.
    Inspect {
        path: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Render one view of a scene to PNG and npy files.
    Render(render::RenderArgs),
    /// Generate a synthetic dataset in the real on-disk formats, with known ground truth.
    Synth(crate::stages::synth::cli::SynthArgs),
    /// Measure a dataset (or a PLY) against the targets of CLIP's embedding geometry and of
    /// real trained 3DGS scenes.
    Calibrate(crate::calibrate::CalibrateArgs),
    /// Work for a coordinator: lease jobs, run their stages, report back (until SIGTERM).
    #[command(alias = "work")]
    Run(run::RunArgs),
    /// Export what the features say: a scene's Gaussians coloured by a query's relevancy.
    #[command(subcommand)]
    Export(export::ExportCommand),
    /// Import real data into the store (validated first) and register it.
    #[command(subcommand)]
    Import(crate::import::ImportCommand),
    /// Run one stage of one scene locally.
    #[command(subcommand)]
    Stage(stage::StageCommand),
    /// Measure the speed goals (shard writes, the garden render, MLP training against
    /// PyTorch, a LERF-size lift and chain) and print each beside its goal.
    Bench(crate::bench::BenchArgs),
}
