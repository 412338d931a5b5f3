//! `nrgs-bench`: every figure of the speed goals (docs/benchmarks.md §Speed goals) in one
//! command, each beside its goal, with the machine: the worker's figures (`nrgs-worker bench`:
//! shard writes, the garden render, the MLP against PyTorch, the lift, the `lerf` chain), the
//! REST lease cycle on SQLite (the coordinator's `bench::lease_cycles`), and the demo sweep
//! with two in-process workers against one.
//!
//! `cargo run --release -p nrgs-demo --bin nrgs-bench -- [--full] [--only SECTIONS]`. The two
//! demo sweeps run in child processes of this binary (`nrgs-bench demo-child …`): the demo's
//! workers size candle's pool to one thread each, a process-wide setting that the MLP figures
//! of this process must not inherit.

use anyhow::{Context, Result};
use clap::Parser;
use nrgs_worker::bench::{BenchArgs, Figure, SECTIONS, figures, print_host_checks, print_table};
use std::process::{Command, Stdio};
use std::time::Instant;

#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// The sections of this command beyond the worker's.
const OWN_SECTIONS: [&str; 2] = ["leases", "workers"];

/// Every figure of the speed goals, each beside its goal.
#[derive(Debug, Parser)]
#[command(
    name = "nrgs-bench",
    version,
    after_help = "Sections for --only: shards, render, mlp, lift, chain (as `nrgs-worker bench`), \
                  leases (the REST lease cycle, 8 clients, SQLite) and workers (the demo sweep \
                  with two in-process workers against one)."
)]
struct Args {
    #[command(flatten)]
    bench: BenchArgs,
}

fn main() -> Result<()> {
    let argv: Vec<String> = std::env::args().collect();
    if argv.get(1).map(String::as_str) == Some("demo-child") {
        return demo_child(&argv[2..]);
    }
    let args = Args::parse();
    let threads = std::thread::available_parallelism().map_or(1, |count| count.get());
    // As `nrgs-worker` does: candle's element-wise pool as wide as the machine.
    // SAFETY: nothing has started a thread yet.
    #[allow(unsafe_code)]
    unsafe {
        nrgs_worker::machine::size_candle_pool(threads)
    };
    for name in &args.bench.only {
        anyhow::ensure!(
            SECTIONS.contains(&name.as_str()) || OWN_SECTIONS.contains(&name.as_str()),
            "unknown bench section {name:?}: expected {} or {}",
            SECTIONS.join(", "),
            OWN_SECTIONS.join(", ")
        );
    }
    let wanted =
        |name: &str| args.bench.only.is_empty() || args.bench.only.iter().any(|o| o == name);
    println!(
        "nrgs-bench ({} mode): {}",
        if args.bench.full { "full" } else { "short" },
        nrgs_worker::machine::describe()
    );
    let at_start = nrgs_worker::bench::host::check();
    println!("host check at the start: {at_start}");
    let mut all = Vec::new();
    if SECTIONS.iter().any(|section| wanted(section)) {
        all.extend(figures(&args.bench)?);
    }
    if wanted("leases") {
        all.push(leases()?);
    }
    if wanted("workers") {
        all.push(workers(args.bench.full)?);
    }
    print_table(&all);
    print_host_checks(at_start, nrgs_worker::bench::host::check());
    Ok(())
}

/// The REST lease cycle, 8 clients, SQLite in WAL mode on a temporary file.
fn leases() -> Result<Figure> {
    let runtime = tokio::runtime::Runtime::new()?;
    let (measured, floor) = runtime.block_on(async {
        let folder = tempfile::tempdir()?;
        let database = |name: &str| folder.path().join(name).display().to_string();
        let measured = nrgs_coordinator::bench::lease_cycles(database("leases.db")).await?;
        let floor = nrgs_coordinator::bench::healthz_rate(database("healthz.db"), 2_000).await?;
        anyhow::Ok((measured, floor))
    })?;
    let rate = measured.per_second();
    println!(
        "leases: {} lease -> heartbeat -> complete cycles ({} ingest + {} lift jobs), {} clients, \
         SQLite: {:.2} s = {rate:.0} cycles/s",
        measured.cycles,
        measured.scenes,
        measured.scenes,
        nrgs_coordinator::bench::CLIENTS,
        measured.seconds
    );
    if let Some(summary) = measured.writer_summary() {
        println!("leases: SQLite's writer thread: {summary}");
    }
    println!(
        "leases: the REST floor, GET /healthz (routing, token, one read) from {} clients: \
         {floor:.0} requests/s, {:.0} per three requests (a cycle is three, each with a write)",
        nrgs_coordinator::bench::CLIENTS,
        floor / 3.0
    );
    Ok(Figure::new(
        format!(
            "lease → heartbeat → complete through REST, {} clients, SQLite",
            nrgs_coordinator::bench::CLIENTS
        ),
        format!(
            "{rate:.0} cycles/s (the floor of three `GET /healthz`: {:.0})",
            floor / 3.0
        ),
        "≥ 3,000 cycles/s",
        Some(rate >= 3_000.0),
    ))
}

/// The demo sweep (`tiny`, 2 scenes, γ {0, 3} × λ_cos {0.5, 1} + the baseline: 8 regularize
/// trials) with one in-process worker of one thread and with two, each from a fresh data
/// folder: synthesis, ingest, lift, regularize and evaluate, wall time of the child process.
/// The sweeps run in the order one, two, two, one, and the ratio is of the sums: a drift of the
/// host's speed during the four (tens of percent within minutes here) then reaches both
/// counts alike, where one sweep each would put it into the ratio.
fn workers(full: bool) -> Result<Figure> {
    let epochs = if full { 8 } else { 2 };
    let mut seconds = [0.0f64; 2];
    for workers in [1usize, 2, 2, 1] {
        let folder = tempfile::tempdir()?;
        let started = Instant::now();
        let output = Command::new(std::env::current_exe()?)
            .arg("demo-child")
            .args(["--workers", &workers.to_string()])
            .args(["--epochs", &epochs.to_string()])
            .arg("--data-dir")
            .arg(folder.path())
            .env("RUST_LOG", "warn")
            .stdin(Stdio::null())
            .output()
            .context("running the demo sweep in a child process")?;
        let elapsed = started.elapsed().as_secs_f64();
        seconds[workers - 1] += elapsed;
        if !output.status.success() {
            let tail = |bytes: &[u8]| {
                let text = String::from_utf8_lossy(bytes).into_owned();
                let lines: Vec<&str> = text.lines().collect();
                lines[lines.len().saturating_sub(20)..].join("\n")
            };
            anyhow::bail!(
                "the demo sweep with {workers} worker(s) failed ({}):\n{}\n{}",
                output.status,
                tail(&output.stdout),
                tail(&output.stderr)
            );
        }
        println!(
            "workers: the demo sweep (tiny, 2 scenes, 8 trials + baseline, {epochs} epochs) with \
             {workers} in-process worker(s) of one thread: {elapsed:.1} s"
        );
    }
    let ratio = seconds[0] / seconds[1];
    Ok(Figure::new(
        format!("two workers vs one, demo sweep (`tiny`, 8 trials, {epochs} epochs)"),
        format!(
            "{:.1} s with one, {:.1} s with two (two sweeps each): {ratio:.2}×",
            seconds[0], seconds[1]
        ),
        "≥ 1.8×",
        full.then_some(ratio >= 1.8),
    ))
}

/// `nrgs-bench demo-child ARGS`: the demo with `ARGS` ([`nrgs_demo::DemoArgs`]) as
/// `nrgs-demo` runs it (`RUST_LOG` set by the parent).
fn demo_child(args: &[String]) -> Result<()> {
    let demo = nrgs_demo::DemoArgs::parse_from(
        std::iter::once("nrgs-bench demo-child".to_string()).chain(args.iter().cloned()),
    );
    // SAFETY: nothing has started a thread yet (`main` came straight here).
    #[allow(unsafe_code)]
    unsafe {
        nrgs_demo::run_process(demo)
    }
}
