//! `nrgs-coordinator slurm-submit`: fills `deploy/slurm/workers.sbatch` (embedded here) with an
//! array of N workers of C CPUs each, the coordinator URL(s), the idle timeout and the worker
//! binary, and submits it with `sbatch` (the script on its standard input), or prints it with
//! `--dry-run`. The token is not written into the script: sbatch exports the environment, so
//! `NRGS_TOKEN` or `NRGS_TOKEN_FILE` must be set where this runs.

use anyhow::{Context, Result, bail};
use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Stdio};

/// The job-array script, as committed.
pub const TEMPLATE: &str = include_str!("../../deploy/slurm/workers.sbatch");

/// The line after which the settings are written.
const SETTINGS_MARKER: &str =
    "# nrgs-coordinator slurm-submit writes its settings below this line.";

/// Flags of `slurm-submit`.
#[derive(Debug, Clone, clap::Args)]
pub struct SlurmSubmitArgs {
    /// Array tasks, one worker each.
    #[arg(long)]
    pub workers: u32,
    /// CPUs per task; the worker runs that many compute threads.
    #[arg(long, default_value_t = 2)]
    pub cpus_per_task: u32,
    /// The coordinator URL(s) the workers use, comma-separated (they fail over in order).
    #[arg(
        long,
        env = "NRGS_COORDINATOR",
        default_value = "http://127.0.0.1:8080"
    )]
    pub coordinator: String,
    /// Seconds without work after which a worker exits 0 (and its array task ends).
    #[arg(long, default_value_t = 120.0)]
    pub exit_when_idle: f64,
    /// The worker binary as the compute nodes see it.
    #[arg(long, default_value = "nrgs-worker")]
    pub worker_bin: String,
    /// The job name.
    #[arg(long, default_value = "nrgs-workers")]
    pub job_name: String,
    /// The folder of the tasks' logs (`nrgs-worker-<job>_<task>.log`), as the nodes see it.
    #[arg(long, default_value = ".")]
    pub log_dir: PathBuf,
    /// A partition to submit to (default: the cluster's).
    #[arg(long)]
    pub partition: Option<String>,
    /// A time limit (`sbatch --time`, e.g. `2:00:00`).
    #[arg(long)]
    pub time: Option<String>,
    /// Print the filled script instead of submitting it.
    #[arg(long)]
    pub dry_run: bool,
}

/// Single-quoted for a POSIX shell.
fn quoted(text: &str) -> String {
    format!("'{}'", text.replace('\'', r"'\''"))
}

/// The script for `args`: the template's `#SBATCH` lines set, the settings exported after the
/// marker line.
pub fn render(args: &SlurmSubmitArgs) -> Result<String> {
    if args.workers == 0 {
        bail!("--workers must be at least 1");
    }
    if args.cpus_per_task == 0 {
        bail!("--cpus-per-task must be at least 1");
    }
    if !(args.exit_when_idle.is_finite() && args.exit_when_idle >= 0.0) {
        bail!("--exit-when-idle must be a number of seconds, 0 or more");
    }
    if args.coordinator.split(',').all(|url| url.trim().is_empty()) {
        bail!("--coordinator names no URL");
    }
    let mut directives = vec![
        format!("#SBATCH --job-name={}", args.job_name),
        format!("#SBATCH --array=0-{}", args.workers - 1),
        "#SBATCH --ntasks=1".to_string(),
        format!("#SBATCH --cpus-per-task={}", args.cpus_per_task),
        format!(
            "#SBATCH --output={}",
            args.log_dir.join("nrgs-worker-%A_%a.log").display()
        ),
    ];
    if let Some(partition) = &args.partition {
        directives.push(format!("#SBATCH --partition={partition}"));
    }
    if let Some(time) = &args.time {
        directives.push(format!("#SBATCH --time={time}"));
    }
    let mut out = String::new();
    let mut wrote_directives = false;
    for line in TEMPLATE.lines() {
        if line.starts_with("#SBATCH ") {
            if !wrote_directives {
                for directive in &directives {
                    out += directive;
                    out.push('\n');
                }
                wrote_directives = true;
            }
            continue;
        }
        out += line;
        out.push('\n');
        if line == SETTINGS_MARKER {
            out += &format!("export NRGS_COORDINATOR={}\n", quoted(&args.coordinator));
            out += &format!("export NRGS_EXIT_WHEN_IDLE={}\n", args.exit_when_idle);
            out += &format!("export NRGS_WORKER_BIN={}\n", quoted(&args.worker_bin));
        }
    }
    anyhow::ensure!(
        wrote_directives && out.contains("export NRGS_COORDINATOR="),
        "deploy/slurm/workers.sbatch lost its #SBATCH lines or its settings marker"
    );
    Ok(out)
}

/// Prints or submits the script; on submission, prints sbatch's answer (the job id).
pub fn submit(args: &SlurmSubmitArgs) -> Result<()> {
    let script = render(args)?;
    if args.dry_run {
        print!("{script}");
        return Ok(());
    }
    if std::env::var_os("NRGS_TOKEN").is_none() && std::env::var_os("NRGS_TOKEN_FILE").is_none() {
        bail!(
            "set NRGS_TOKEN or NRGS_TOKEN_FILE: sbatch exports this environment to the workers, \
             and the script does not hold the token"
        );
    }
    let mut child = Command::new("sbatch")
        .arg("--parsable")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .context("running sbatch (is Slurm's client installed and on PATH?)")?;
    child
        .stdin
        .take()
        .context("sbatch's standard input")?
        .write_all(script.as_bytes())?;
    let output = child.wait_with_output()?;
    if !output.status.success() {
        bail!(
            "sbatch refused the job array ({}): {}",
            output.status,
            String::from_utf8_lossy(&output.stderr).trim()
        );
    }
    let job = String::from_utf8_lossy(&output.stdout).trim().to_string();
    println!(
        "submitted job array {job}: {} workers × {} CPUs against {}",
        args.workers, args.cpus_per_task, args.coordinator
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Wrapper {
        #[command(flatten)]
        args: SlurmSubmitArgs,
    }

    fn args(flags: &[&str]) -> SlurmSubmitArgs {
        let mut all = vec!["slurm-submit"];
        all.extend_from_slice(flags);
        Wrapper::parse_from(all).args
    }

    #[test]
    fn the_script_is_filled_with_the_array_cpus_urls_and_idle_timeout() {
        let script = render(&args(&[
            "--workers",
            "8",
            "--cpus-per-task",
            "4",
            "--coordinator",
            "http://a:8080,http://b:8080",
            "--exit-when-idle",
            "60",
            "--log-dir",
            "/shared/logs",
            "--time",
            "2:00:00",
            "--worker-bin",
            "/opt/nrgs/it's/nrgs-worker",
        ]))
        .unwrap();
        let directives: Vec<&str> = script
            .lines()
            .filter(|l| l.starts_with("#SBATCH"))
            .collect();
        assert_eq!(
            directives,
            [
                "#SBATCH --job-name=nrgs-workers",
                "#SBATCH --array=0-7",
                "#SBATCH --ntasks=1",
                "#SBATCH --cpus-per-task=4",
                "#SBATCH --output=/shared/logs/nrgs-worker-%A_%a.log",
                "#SBATCH --time=2:00:00",
            ]
        );
        assert!(script.contains("export NRGS_COORDINATOR='http://a:8080,http://b:8080'\n"));
        assert!(script.contains("export NRGS_EXIT_WHEN_IDLE=60\n"));
        assert!(script.contains(r"export NRGS_WORKER_BIN='/opt/nrgs/it'\''s/nrgs-worker'"));
        // The settings come before the script reads them, and the token is never written.
        let settings = script.find("export NRGS_COORDINATOR").unwrap();
        assert!(settings < script.find("exec ").unwrap());
        assert!(!script.contains("NRGS_TOKEN="));
        assert!(script.starts_with("#!/bin/bash\n"));
    }

    #[test]
    fn bad_sizes_are_refused() {
        for (flags, expected) in [
            (&["--workers", "0"][..], "--workers"),
            (
                &["--workers", "2", "--cpus-per-task", "0"][..],
                "--cpus-per-task",
            ),
            (
                &["--workers", "2", "--exit-when-idle=-1"][..],
                "--exit-when-idle",
            ),
            (
                &["--workers", "2", "--coordinator", " , "][..],
                "--coordinator",
            ),
        ] {
            let error = render(&args(flags)).unwrap_err().to_string();
            assert!(error.contains(expected), "{flags:?}: {error}");
        }
    }
}
