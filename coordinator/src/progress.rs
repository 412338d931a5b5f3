//! The CLI's progress display of a run: an indicatif bar of finished jobs with the per-stage
//! counts on a terminal; where stderr is not a terminal (CI logs, pipes), one plain line each
//! time the counts change, so logs show progress without carriage-return noise.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use nrgs_schemas::api::RunInfo;
use std::io::IsTerminal;
use std::sync::Mutex;

/// Progress of one run's jobs.
pub struct JobsBar {
    bar: Option<ProgressBar>,
    last_line: Mutex<String>,
    started: std::time::Instant,
}

impl Default for JobsBar {
    fn default() -> Self {
        JobsBar::new()
    }
}

impl JobsBar {
    pub fn new() -> JobsBar {
        let bar = std::io::stderr().is_terminal().then(|| {
            let bar = ProgressBar::with_draw_target(Some(0), ProgressDrawTarget::stderr());
            bar.set_style(
                ProgressStyle::with_template(
                    "{elapsed_precise} [{bar:30.cyan/blue}] {pos}/{len} jobs · {msg}",
                )
                .expect("a valid template")
                .progress_chars("#>-"),
            );
            bar
        });
        JobsBar {
            bar,
            last_line: Mutex::new(String::new()),
            started: std::time::Instant::now(),
        }
    }

    /// Shows the run's counts.
    pub fn update(&self, info: &RunInfo) {
        let jobs = &info.jobs;
        let done = jobs.succeeded + jobs.failed + jobs.cancelled;
        let stages: Vec<String> = info
            .stages
            .iter()
            .map(|s| format!("{} {}/{}", s.stage, s.jobs.succeeded, s.jobs.total()))
            .collect();
        let message = format!(
            "{} running, {} failed | {}",
            jobs.leased,
            jobs.failed,
            stages.join(", ")
        );
        match &self.bar {
            Some(bar) => {
                bar.set_length(jobs.total());
                bar.set_position(done);
                bar.set_message(message);
            }
            None => {
                let line = format!("{done}/{} jobs: {message}", jobs.total());
                let mut last = self.last_line.lock().expect("not poisoned");
                if *last != line {
                    eprintln!("[{:>6.0} s] {line}", self.started.elapsed().as_secs_f64());
                    *last = line;
                }
            }
        }
    }

    /// Leaves the bar's last state on screen.
    pub fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish();
        }
    }
}
