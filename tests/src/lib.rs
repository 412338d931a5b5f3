//! Helpers of the workspace-level integration tests (tests/tests/): the project's binaries as
//! real processes on 127.0.0.1, a REST client, a `wait_until` that polls instead of sleeping,
//! and a small scene written with the project's own writers.

pub mod scene;

use anyhow::{Context, Result, bail};
use serde::de::DeserializeOwned;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// Whether `python3` can import `modules` (e.g. `"pyarrow, numpy"`), for the checks against
/// an independent implementation. `.ci/run` installs them, so under `CI=true` a missing one
/// fails the test instead of skipping it; elsewhere the test says it skips.
pub fn python_has(modules: &str) -> bool {
    let ok = Command::new("python3")
        .args(["-c", &format!("import {modules}")])
        .status()
        .map(|status| status.success())
        .unwrap_or(false);
    if !ok {
        assert!(
            std::env::var("CI").is_err(),
            "CI must have python3 with {modules} installed (see .ci/run)"
        );
        eprintln!("skipping: python3 with {modules} not found (pip install {modules})");
    }
    ok
}

/// The bearer token the test processes share.
pub const TEST_TOKEN: &str = "nrgs-integration-token";

/// Builds (once per test binary) and returns the path of a workspace binary.
pub fn binary(name: &str) -> PathBuf {
    static BUILT: OnceLock<()> = OnceLock::new();
    let exe = std::env::current_exe().expect("the test binary's path");
    // target/<profile>/deps/<test> → target/<profile>
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>");
    BUILT.get_or_init(|| {
        let target_dir = profile_dir.parent().expect("target dir");
        let mut command = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()));
        command
            .args([
                "build",
                "-p",
                "nrgs-coordinator",
                "-p",
                "nrgs-worker",
                "-p",
                "nrgs-demo",
                "--bins",
            ])
            .arg("--target-dir")
            .arg(target_dir);
        if profile_dir.file_name().is_some_and(|n| n == "release") {
            command.arg("--release");
        }
        let status = command.status().expect("running cargo build");
        assert!(status.success(), "building the binaries failed");
    });
    profile_dir.join(name)
}

/// Polls `check` every 20 ms until it is true; fails after `timeout` saying what it waited for.
pub async fn wait_until<F, Fut>(what: &str, timeout: Duration, mut check: F) -> Result<()>
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Result<bool>>,
{
    wait_for(what, timeout, || {
        let checked = check();
        async move { Ok(checked.await?.then_some(())) }
    })
    .await
}

/// Polls `check` every 20 ms until it gives a value; fails after `timeout`.
pub async fn wait_for<T, F, Fut>(what: &str, timeout: Duration, mut check: F) -> Result<T>
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Result<Option<T>>>,
{
    let started = Instant::now();
    let mut last_error = None;
    loop {
        match check().await {
            Ok(Some(value)) => return Ok(value),
            Ok(None) => {}
            Err(error) => last_error = Some(error),
        }
        if started.elapsed() > timeout {
            bail!("timed out after {timeout:?} waiting for {what} (last error: {last_error:?})");
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Prints a line of a test's figures (a timeline, a fault schedule's seed and counts) to the
/// process's stderr directly, named after the test: not through `eprintln!`, which the test
/// harness captures and shows only for failing tests, so that `cargo test` (and CI's log)
/// shows the figures of passing tests too.
pub fn figure_line(line: &str) {
    use std::io::Write;
    let thread = std::thread::current();
    let test = thread.name().unwrap_or("test");
    let _ = writeln!(std::io::stderr().lock(), "[{test}] {line}");
}

/// [`figure_line`] with `format!`'s arguments.
#[macro_export]
macro_rules! figure {
    ($($arg:tt)*) => {
        $crate::figure_line(&format!($($arg)*))
    };
}

/// A child process killed when dropped.
pub struct Process {
    pub child: Child,
    pub name: String,
}

impl Process {
    /// SIGKILL, and reap.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// SIGTERM (through the `kill` command), then wait for the exit up to `timeout`.
    pub fn terminate(&mut self, timeout: Duration) -> Result<std::process::ExitStatus> {
        Command::new("kill")
            .arg("-TERM")
            .arg(self.child.id().to_string())
            .status()?;
        let started = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait()? {
                return Ok(status);
            }
            if started.elapsed() > timeout {
                bail!("{} did not exit within {timeout:?} of SIGTERM", self.name);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Lease timings of the test coordinator.
#[derive(Debug, Clone, Copy)]
pub struct TestTimings {
    pub lease_ms: u64,
    /// Attempts of a job before it fails for good (the coordinator's default is 3).
    pub max_attempts: u32,
}

impl TestTimings {
    /// Leases of `lease_ms`, the default 3 attempts.
    pub fn lease(lease_ms: u64) -> TestTimings {
        TestTimings {
            lease_ms,
            max_attempts: 3,
        }
    }
}

/// Starts `nrgs-coordinator serve` on `listen` (port 0 for a free one); returns it and its URL.
pub fn start_coordinator(
    database: &Path,
    store: &str,
    listen: &str,
    timings: TestTimings,
    log: &Path,
) -> Result<(Process, String)> {
    let mut child = Command::new(binary("nrgs-coordinator"))
        .arg("serve")
        .args(["--listen", listen, "--store", store])
        .arg("--db")
        .arg(database)
        .args(["--lease-ms", &timings.lease_ms.to_string()])
        .args(["--max-attempts", &timings.max_attempts.to_string()])
        .args([
            "--reaper-interval-ms",
            "50",
            "--backoff-base-ms",
            "0",
            "--poll-ms",
            "20",
        ])
        .env("NRGS_TOKEN", TEST_TOKEN)
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(log)?)
        .spawn()
        .context("starting nrgs-coordinator")?;
    let stdout = child.stdout.take().context("coordinator stdout")?;
    let mut line = String::new();
    BufReader::new(stdout).read_line(&mut line)?;
    let url = line
        .trim()
        .strip_prefix("listening on ")
        .with_context(|| format!("unexpected first line of the coordinator: {line:?}"))?
        .to_string();
    Ok((
        Process {
            child,
            name: "coordinator".into(),
        },
        url,
    ))
}

/// Starts `nrgs-worker run` with one compute thread.
pub fn start_worker(coordinator: &str, store: &str, name: &str, log: &Path) -> Result<Process> {
    start_worker_with(coordinator, store, name, log, &[])
}

/// [`start_worker`] with extra environment variables (`NRGS_STORE_FAULTS`, say).
pub fn start_worker_with(
    coordinator: &str,
    store: &str,
    name: &str,
    log: &Path,
    env: &[(String, String)],
) -> Result<Process> {
    let child = Command::new(binary("nrgs-worker"))
        .envs(env.iter().map(|(k, v)| (k.as_str(), v.as_str())))
        .args([
            "--threads",
            "1",
            "run",
            "--coordinator",
            coordinator,
            "--store",
            store,
        ])
        .args(["--name", name, "--poll-wait-ms", "300", "--retry-ms", "50"])
        .env("NRGS_TOKEN", TEST_TOKEN)
        .env("RUST_LOG", "info")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(log)?)
        .spawn()
        .context("starting nrgs-worker")?;
    Ok(Process {
        child,
        name: name.into(),
    })
}

/// A REST client of the test coordinator.
#[derive(Clone)]
pub struct Api {
    pub base_url: String,
    http: reqwest::Client,
}

impl Api {
    pub fn new(base_url: &str) -> Api {
        Api {
            base_url: base_url.to_string(),
            http: reqwest::Client::new(),
        }
    }

    /// GET a JSON document.
    pub async fn get<T: DeserializeOwned>(&self, path: &str) -> Result<T> {
        let (status, text) = self.get_status(path).await?;
        if !(200..300).contains(&status) {
            let status = reqwest::StatusCode::from_u16(status)?;
            bail!("GET {path}: {status}: {text}");
        }
        Ok(serde_json::from_str(&text)?)
    }

    /// GET `path`; returns the status and the body text, whatever the status (an error only
    /// when the coordinator could not be reached or did not answer within 10 s).
    pub async fn get_status(&self, path: &str) -> Result<(u16, String)> {
        let response = self
            .http
            .get(format!("{}{path}", self.base_url))
            .bearer_auth(TEST_TOKEN)
            .timeout(Duration::from_secs(10))
            .send()
            .await?;
        Ok((response.status().as_u16(), response.text().await?))
    }

    /// POST a JSON body; returns the status and the body text.
    pub async fn post(&self, path: &str, body: &serde_json::Value) -> Result<(u16, String)> {
        let response = self
            .http
            .post(format!("{}{path}", self.base_url))
            .bearer_auth(TEST_TOKEN)
            .timeout(Duration::from_secs(10))
            .json(body)
            .send()
            .await?;
        Ok((response.status().as_u16(), response.text().await?))
    }
}
