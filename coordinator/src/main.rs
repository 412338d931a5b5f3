use clap::{Parser, Subcommand};

/// The NRGS coordinator.
#[derive(Parser)]
#[command(name = "nrgs-coordinator", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the demo sweep on the embedded defaults (SQLite and a local store).
    Demo,
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Demo => println!("{}", nrgs_coordinator::DEMO_PLAN),
    }
    Ok(())
}
