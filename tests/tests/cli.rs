//! Every `nrgs-coordinator` client command against a real coordinator process: datasets
//! (list, add, synth), submit with `--grid` axes, seeds, priority and variants, runs (list,
//! show, cancel, retry-failed), status (table and JSON), results export (CSV, Parquet, job
//! runtimes), the report as a zip over REST, as LaTeX and through `report --coordinator`, and
//! `completions bash` (checked by `bash -n`). No worker runs: a job is leased and failed by
//! hand through REST.

use anyhow::{Context, Result, ensure};
use nrgs_schemas::api::{
    DatasetInfo, JobInfo, LeaseResponse, RetriedJobs, RunCreated, RunInfo, SynthDatasetCreated,
    WorkerInfo,
};
use nrgs_tests::{Api, TEST_TOKEN, TestTimings, binary, start_coordinator};
use std::path::Path;
use std::process::Command;

/// Runs `nrgs-coordinator ARGS` against `url`; returns stdout, failing with stderr.
fn cli(url: &str, args: &[&str]) -> Result<String> {
    let output = Command::new(binary("nrgs-coordinator"))
        .args(args)
        .env("NRGS_COORDINATOR", url)
        .env("NRGS_TOKEN", TEST_TOKEN)
        .env("RUST_LOG", "warn")
        .output()
        .context("running nrgs-coordinator")?;
    ensure!(
        output.status.success(),
        "nrgs-coordinator {args:?} failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    Ok(String::from_utf8(output.stdout)?)
}

/// The same, expecting a failure; returns stderr.
fn cli_fails(url: &str, args: &[&str]) -> Result<String> {
    let output = Command::new(binary("nrgs-coordinator"))
        .args(args)
        .env("NRGS_COORDINATOR", url)
        .env("NRGS_TOKEN", TEST_TOKEN)
        .output()?;
    ensure!(!output.status.success(), "{args:?} should fail");
    Ok(String::from_utf8(output.stderr)?)
}

fn json<T: serde::de::DeserializeOwned>(text: &str) -> Result<T> {
    serde_json::from_str(text).with_context(|| format!("not the JSON expected: {text}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_client_command_works_against_a_real_coordinator() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let store = dir.path().join("store");
    std::fs::create_dir_all(&store)?;
    let database = dir.path().join("coordinator.db");
    let (_coordinator, url) = start_coordinator(
        &database,
        store.to_str().context("a UTF-8 path")?,
        "127.0.0.1:0",
        TestTimings::lease(30_000),
        &dir.path().join("coordinator.log"),
    )?;
    let api = Api::new(&url);

    // Datasets: a synthetic one through its jobs, and one registered by name.
    let created: SynthDatasetCreated = json(&cli(
        &url,
        &[
            "datasets", "synth", "--name", "s", "--scenes", "2", "--seed", "3", "--json",
        ],
    )?)?;
    ensure!(created.created && created.scenes.len() == 2, "{created:?}");
    let added: DatasetInfo = json(&cli(
        &url,
        &[
            "datasets", "add", "--name", "plain", "--scenes", "a,b", "--json",
        ],
    )?)?;
    ensure!(added.scenes == ["a", "b"], "{added:?}");
    let listed: Vec<DatasetInfo> = json(&cli(&url, &["datasets", "list", "--json"])?)?;
    ensure!(listed.len() == 2, "{listed:?}");
    ensure!(cli(&url, &["datasets", "list"])?.contains("plain  protocol nrgs  2 scenes: a, b"));

    // Submit: any axis with --grid, seeds, priority, variants, fixed params with --set.
    let run: RunCreated = json(&cli(
        &url,
        &[
            "submit",
            "--dataset",
            "s",
            "--grid",
            "gamma=0,3",
            "--grid",
            "lambda_cos=1",
            "--grid",
            "epochs=1,2",
            "--variants",
            "shared",
            "--set",
            "hidden_width=16",
            "--seeds",
            "0,1",
            "--priority",
            "5",
            "--json",
        ],
    )?)?;
    ensure!(run.created && run.num_trials == 2 * 2 * 2 + 1, "{run:?}");
    let info: RunInfo = api.get(&format!("/api/runs/{}", run.run_id)).await?;
    ensure!(
        info.trials.contains(&"g3_l1_shared_e2_s1".to_string()),
        "{:?}",
        info.trials
    );
    ensure!(info.request["priority"] == 5, "{}", info.request);
    ensure!(info.request["grid"]["base"]["hidden_width"] == 16);
    let jobs: Vec<JobInfo> = api.get(&format!("/api/jobs?run={}", run.run_id)).await?;
    ensure!(jobs.iter().any(|j| j.stage.as_str() == "regularize"));
    // A bad axis is refused with its name, before anything is sent.
    let error = cli_fails(
        &url,
        &[
            "submit",
            "--dataset",
            "s",
            "--grid",
            "gamma=1",
            "--grid",
            "lambda_cos=1",
            "--grid",
            "epoch=3",
        ],
    )?;
    ensure!(error.contains("epoch"), "{error}");

    // Runs: list, show, status.
    let runs: Vec<RunInfo> = json(&cli(&url, &["runs", "list", "--json"])?)?;
    ensure!(runs.iter().any(|r| r.id == run.run_id));
    let shown: RunInfo = json(&cli(&url, &["runs", "show", &run.run_id, "--json"])?)?;
    ensure!(shown.id == run.run_id);
    ensure!(cli(&url, &["runs", "show", &run.run_id])?.contains("trials: baseline"));
    let status: serde_json::Value = json(&cli(&url, &["status", &run.run_id, "--json"])?)?;
    let trials = status["trials"].as_array().context("trials")?;
    ensure!(trials.len() == 9, "{status}");
    let one = trials
        .iter()
        .find(|t| t["trial"] == "g0_l1_shared_e1_s0")
        .context("a trial")?;
    ensure!(
        one["stages"]["regularize"] == serde_json::json!([0, 2]),
        "{one}"
    );
    ensure!(
        one["stages"]["evaluate"] == serde_json::json!([0, 2]),
        "{one}"
    );
    ensure!(one["state"] == "waiting", "{one}");
    let table = cli(&url, &["status", &run.run_id])?;
    ensure!(
        table.contains("g0_l1_shared_e1_s0") && table.contains("0/2"),
        "{table}"
    );

    // A failed job, failed by hand through a lease, comes back with retry-failed.
    let (_, body) = api
        .post(
            "/api/workers",
            &serde_json::json!({"name": "by-hand", "threads": 1, "stages": ["synth"]}),
        )
        .await?;
    let worker: WorkerInfo = json(&body)?;
    let (_, body) = api
        .post(
            "/api/leases",
            &serde_json::json!({"worker_id": worker.id, "wait_ms": 0}),
        )
        .await?;
    let lease: LeaseResponse = json(&body)?;
    let lease = lease.lease.context("a synth job to lease")?;
    let (status_code, body) = api
        .post(
            &format!("/api/jobs/{}/fail", lease.job.job_id),
            &serde_json::json!({"lease_token": lease.lease_token, "error": "made up", "retryable": false}),
        )
        .await?;
    ensure!(status_code < 300, "fail: {status_code} {body}");
    // Its run's jobs downstream failed with it; the synth job is outside the run.
    let failed: Vec<JobInfo> = api
        .get(&format!("/api/jobs?run={}&state=failed", run.run_id))
        .await?;
    ensure!(
        !failed.is_empty(),
        "downstream jobs failed with the synth job"
    );
    let retried: RetriedJobs = json(&cli(
        &url,
        &["runs", "retry-failed", &run.run_id, "--json"],
    )?)?;
    ensure!(
        retried.retried == [lease.job.job_id.clone()] && retried.downstream >= failed.len() as u64,
        "the failed synth job is retried and its downstream jobs come back: {retried:?}"
    );
    let job: JobInfo = api.get(&format!("/api/jobs/{}", lease.job.job_id)).await?;
    ensure!(job.state == nrgs_schemas::JobState::Queued, "{job:?}");
    let failed: Vec<JobInfo> = api
        .get(&format!("/api/jobs?run={}&state=failed", run.run_id))
        .await?;
    ensure!(
        failed.is_empty(),
        "nothing of the run is failed any more: {failed:?}"
    );

    // Exports, written whole.
    let csv = dir.path().join("results.csv");
    cli(
        &url,
        &[
            "results",
            "export",
            "--run",
            &run.run_id,
            "--out",
            csv.to_str().context("path")?,
        ],
    )?;
    ensure!(
        std::fs::read_to_string(&csv)?
            .starts_with("run_id,dataset,protocol,trial,setting,baseline")
    );
    let parquet = dir.path().join("results.parquet");
    cli(
        &url,
        &[
            "results",
            "export",
            "--run",
            &run.run_id,
            "--format",
            "parquet",
            "--out",
            parquet.to_str().context("path")?,
        ],
    )?;
    ensure!(std::fs::read(&parquet)?.starts_with(b"PAR1"));
    let jobs_csv = dir.path().join("jobs.csv");
    cli(
        &url,
        &[
            "results",
            "export",
            "--run",
            &run.run_id,
            "--jobs",
            "--out",
            jobs_csv.to_str().context("path")?,
        ],
    )?;
    let lines = std::fs::read_to_string(&jobs_csv)?;
    ensure!(lines.lines().count() as u64 == 1 + run.num_jobs, "{lines}");

    // The report: a zip over REST, LaTeX tables from the database.
    let zip = reqwest::Client::new()
        .get(format!("{url}/api/runs/{}/report", run.run_id))
        .bearer_auth(TEST_TOKEN)
        .send()
        .await?
        .error_for_status()?
        .bytes()
        .await?;
    ensure!(zip.starts_with(b"PK\x03\x04"), "a zip archive");
    let text = String::from_utf8_lossy(&zip);
    ensure!(text.contains("report.md") && text.contains("tables.tex"));
    let out = dir.path().join("report");
    cli(
        &url,
        &[
            "report",
            "--run",
            &run.run_id,
            "--format",
            "latex",
            "--db",
            database.to_str().context("path")?,
            "--store",
            store.to_str().context("path")?,
            "--out",
            out.to_str().context("path")?,
        ],
    )?;
    let tex = std::fs::read_to_string(out.join("tables.tex"))?;
    ensure!(
        tex.contains("\\toprule") && tex.contains("\\bottomrule"),
        "{tex}"
    );
    ensure!(out.join("report.md").exists());
    // The same report over REST, from a host with no database: the same files, byte for byte.
    let fetched = dir.path().join("report-rest");
    cli(
        &url,
        &[
            "report",
            "--run",
            &run.run_id,
            "--format",
            "latex",
            "--coordinator",
            &url,
            "--db",
            "/nonexistent/never-opened.db",
            "--out",
            fetched.to_str().context("path")?,
        ],
    )?;
    let listing = |folder: &Path| -> Result<Vec<(String, Vec<u8>)>> {
        let mut files = Vec::new();
        for entry in std::fs::read_dir(folder)? {
            let path = entry?.path();
            let name = path
                .file_name()
                .context("name")?
                .to_string_lossy()
                .into_owned();
            files.push((name, std::fs::read(&path)?));
        }
        files.sort();
        Ok(files)
    };
    let (local, remote) = (listing(&out)?, listing(&fetched)?);
    ensure!(
        local.len() > 2,
        "report.md, tables.tex and figures: {}",
        local.len()
    );
    ensure!(
        local == remote,
        "the report over REST differs from the one from the database: {:?} against {:?}",
        local.iter().map(|f| &f.0).collect::<Vec<_>>(),
        remote.iter().map(|f| &f.0).collect::<Vec<_>>()
    );

    // Cancel, then the run says so.
    let cancelled: RunInfo = json(&cli(&url, &["runs", "cancel", &run.run_id, "--json"])?)?;
    ensure!(
        cancelled.state == nrgs_schemas::RunState::Cancelled,
        "{cancelled:?}"
    );
    // --watch draws until the run is finished: a cancelled one at once, one JSON line.
    let watched = cli(
        &url,
        &[
            "status",
            &run.run_id,
            "--watch",
            "--json",
            "--interval-ms",
            "100",
        ],
    )?;
    ensure!(watched.lines().count() == 1, "{watched}");
    let last: serde_json::Value = json(watched.trim())?;
    ensure!(last["run"]["state"] == "cancelled", "{last}");

    // Completions a shell accepts.
    let script = cli(&url, &["completions", "bash"])?;
    let path = dir.path().join("nrgs-coordinator.bash");
    std::fs::write(&path, &script)?;
    check_bash(&path)?;
    ensure!(script.contains("retry-failed"));
    Ok(())
}

fn check_bash(path: &Path) -> Result<()> {
    let status = Command::new("bash").arg("-n").arg(path).status()?;
    ensure!(status.success(), "bash -n refused {}", path.display());
    Ok(())
}

/// `--log-format json` on the coordinator and `NRGS_LOG_FORMAT=json` on a worker: every line
/// either writes to stderr is one JSON object with the event's level and fields, and the
/// events a log collector looks for are there ("coordinator listening", "registered").
#[test]
fn json_logs_are_one_object_per_line_on_both_binaries() -> Result<()> {
    use std::io::{BufRead, BufReader};
    use std::process::Stdio;
    let dir = tempfile::tempdir()?;
    let store = dir.path().join("store").to_string_lossy().into_owned();
    let coordinator_log = dir.path().join("coordinator.log");
    let child = Command::new(binary("nrgs-coordinator"))
        .args(["--log-format", "json", "serve", "--listen", "127.0.0.1:0"])
        .args(["--store", &store, "--db"])
        .arg(dir.path().join("state.db"))
        .env("NRGS_TOKEN", TEST_TOKEN)
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&coordinator_log)?)
        .spawn()?;
    let mut coordinator = nrgs_tests::Process {
        child,
        name: "coordinator".into(),
    };
    let mut line = String::new();
    let stdout = coordinator.child.stdout.take().context("stdout")?;
    BufReader::new(stdout).read_line(&mut line)?;
    let url = line
        .trim()
        .strip_prefix("listening on ")
        .with_context(|| format!("first line {line:?}"))?
        .to_string();
    let worker_log = dir.path().join("worker.log");
    let mut worker = nrgs_tests::start_worker_with(
        &url,
        &store,
        "json-logs",
        &worker_log,
        &[("NRGS_LOG_FORMAT".into(), "json".into())],
    )?;
    let started = std::time::Instant::now();
    while !std::fs::read_to_string(&worker_log)?.contains("registered") {
        ensure!(
            started.elapsed() < std::time::Duration::from_secs(60),
            "the worker did not register: {}",
            std::fs::read_to_string(&worker_log)?
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    worker.kill();
    coordinator.kill();
    for (log, message) in [
        (&coordinator_log, "coordinator listening"),
        (&worker_log, "registered"),
    ] {
        let text = std::fs::read_to_string(log)?;
        let events: Vec<serde_json::Value> = text
            .lines()
            .map(|line| {
                serde_json::from_str(line)
                    .with_context(|| format!("{}: not one JSON object: {line:?}", log.display()))
            })
            .collect::<Result<_>>()?;
        ensure!(
            events.iter().all(|event| event["level"].is_string()
                && event["timestamp"].is_string()
                && event["fields"].is_object()),
            "{}: {text}",
            log.display()
        );
        ensure!(
            events
                .iter()
                .any(|event| event["fields"]["message"] == message && event["level"] == "INFO"),
            "{} has no {message:?} event: {text}",
            log.display()
        );
    }
    Ok(())
}
