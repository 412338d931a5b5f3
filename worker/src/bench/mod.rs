//! `nrgs-worker bench`: the figures of the speed goals (docs/benchmarks.md), each measured in
//! this process and printed beside its goal, with the machine and the thread counts.
//!
//! `--full` runs the sizes the goals name (a LERF-size scene with 150 training views, the
//! default regularize schedule; about 20 minutes on 2 cores); the default short mode runs
//! smaller sizes of the same code (a few minutes) and says which. The `cargo bench` targets
//! print more detail for one figure each; the coordinator's REST figure is
//! `cargo bench -p nrgs-coordinator --bench leases`.

pub mod chain;
pub mod host;
pub mod lift;
pub mod mlp;
pub mod render;
pub mod shards;

use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

/// Arguments of `nrgs-worker bench`.
#[derive(Args, Debug, Clone)]
pub struct BenchArgs {
    /// The sizes of the goals table instead of the short ones.
    #[arg(long)]
    pub full: bool,
    /// Only these sections (comma-separated): shards, render, mlp, lift, chain.
    #[arg(long, value_delimiter = ',')]
    pub only: Vec<String>,
    /// gsplat's `assets/test_garden.npz` for the render figure (default:
    /// `../shared/data/gsplat_test_garden.npz` when it exists; skipped otherwise).
    #[arg(long, env = "NRGS_GARDEN_NPZ")]
    pub garden: Option<PathBuf>,
}

/// Short or full sizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Short,
    Full,
}

/// One row of the goals table.
#[derive(Debug, Clone)]
pub struct Figure {
    pub what: String,
    pub measured: String,
    pub goal: String,
    /// `Some(true)` when the goal holds, `None` when there is nothing to compare (short mode's
    /// smaller sizes, a skipped column).
    pub met: Option<bool>,
}

impl Figure {
    pub fn new(
        what: impl Into<String>,
        measured: impl Into<String>,
        goal: impl Into<String>,
        met: Option<bool>,
    ) -> Self {
        Figure {
            what: what.into(),
            measured: measured.into(),
            goal: goal.into(),
            met,
        }
    }
}

/// A rayon pool of `threads` threads for one measurement.
pub fn pool(threads: usize) -> Result<rayon::ThreadPool> {
    Ok(rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?)
}

/// The median of some seconds (the machine's neighbours come and go).
pub fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

/// The sections this command runs.
pub const SECTIONS: [&str; 5] = ["shards", "render", "mlp", "lift", "chain"];

/// The `bench` command: the worker's figures, then their table. The REST lease cycle and the
/// two-workers figure need a coordinator: `nrgs-bench` (the demo crate) runs them with these.
pub fn run(args: &BenchArgs) -> Result<()> {
    for name in &args.only {
        if !SECTIONS.contains(&name.as_str()) {
            anyhow::bail!(
                "unknown bench section {name:?}: expected shards, render, mlp, lift or chain"
            );
        }
    }
    println!(
        "nrgs-worker bench ({} mode): {}",
        if args.full { "full" } else { "short" },
        crate::machine::describe()
    );
    let at_start = host::check();
    println!("host check at the start: {at_start}");
    let figures = figures(args)?;
    print_table(&figures);
    print_host_checks(at_start, host::check());
    println!(
        "(the REST lease cycle and two workers against one: `cargo run --release -p nrgs-demo \
         --bin nrgs-bench`, which runs these too)"
    );
    Ok(())
}

/// Measures the sections of `args.only` that are this crate's (all of them when it is empty;
/// other names are ignored), each printing its detail as it goes.
pub fn figures(args: &BenchArgs) -> Result<Vec<Figure>> {
    let mode = if args.full { Mode::Full } else { Mode::Short };
    let wanted = |name: &str| args.only.is_empty() || args.only.iter().any(|o| o == name);
    let runtime = tokio::runtime::Runtime::new()?;
    let mut figures = Vec::new();
    if wanted("shards") {
        figures.extend(runtime.block_on(shards::run(mode))?);
    }
    if wanted("render") {
        figures.extend(render::run(args.garden.clone())?);
    }
    if wanted("mlp") {
        figures.extend(mlp::run(mode)?);
    }
    if wanted("lift") {
        figures.extend(lift::run(&runtime, mode)?);
    }
    if wanted("chain") {
        figures.extend(chain::run(&runtime, mode)?);
    }
    Ok(figures)
}

/// The host check of the start beside the one of the end, under the table: where either is
/// well above the figures of a calm hour (docs/benchmarks.md §Speed goals), so is every figure.
pub fn print_host_checks(at_start: host::HostCheck, at_end: host::HostCheck) {
    println!("host check at the start: {at_start}");
    println!("host check at the end:   {at_end}");
}

/// The goals table of some figures, as Markdown.
pub fn print_table(figures: &[Figure]) {
    println!();
    println!("| what | measured | goal | met |");
    println!("|---|---|---|---|");
    for figure in figures {
        let met = match figure.met {
            Some(true) => "yes",
            Some(false) => "no",
            None => "-",
        };
        println!(
            "| {} | {} | {} | {met} |",
            figure.what, figure.measured, figure.goal
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unknown_section_is_refused_before_anything_runs() {
        let args = BenchArgs {
            full: false,
            only: vec!["lift".into(), "rest".into()],
            garden: None,
        };
        let error = run(&args).unwrap_err().to_string();
        assert!(
            error.contains("\"rest\"") && error.contains("shards, render, mlp, lift or chain"),
            "{error}"
        );
    }

    #[test]
    fn the_median_is_the_middle_value() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(vec![5.0]), 5.0);
    }
}
