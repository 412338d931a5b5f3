//! A Slurm job array of workers (needs a running Slurm whose `SLURM_CONF` is set and
//! `NRGS_TEST_SLURM=1`, as `.ci/run` starts with `.ci/slurm.sh`; skips without):
//! `nrgs-coordinator slurm-submit --workers 2` against a coordinator with a tiny sweep; the
//! array's two workers take the store from the coordinator, run the sweep, and end by
//! themselves (`--exit-when-idle`) once it is done; the results equal those of two workers
//! started by hand. The timeline (submitted, run done, array ended) is printed.

use super::*;
use std::time::Instant;

/// Whether the array job `job` still has tasks in the queue.
fn in_queue(job: &str) -> Result<bool> {
    let output = std::process::Command::new("squeue")
        .args(["-h", "-o", "%i", "-j", job])
        .output()
        .context("running squeue")?;
    // squeue exits non-zero for a job id it no longer knows.
    Ok(output.status.success() && !String::from_utf8_lossy(&output.stdout).trim().is_empty())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_slurm_job_array_of_workers_runs_a_sweep_and_ends_by_itself() -> Result<()> {
    if std::env::var("NRGS_TEST_SLURM").as_deref() != Ok("1") {
        eprintln!("skipped: NRGS_TEST_SLURM is not 1 (no Slurm cluster to submit to)");
        return Ok(());
    }
    let scenes = synth_scenes(2);
    let request = sweep_request(&[3.0], &[1.0, 2.0], 6, true);
    let expected = results_of_a_fault_free_run(&scenes, 2, &request).await?;

    let cluster = Cluster::start(None, &scenes, 0, 3_000).await?;
    let run = cluster.submit(&request).await?;
    let started = Instant::now();
    let submitted = std::process::Command::new(nrgs_tests::binary("nrgs-coordinator"))
        .args(["slurm-submit", "--workers", "2", "--cpus-per-task", "1"])
        .args([
            "--coordinator",
            &cluster.api.base_url,
            "--exit-when-idle",
            "3",
        ])
        .arg("--worker-bin")
        .arg(nrgs_tests::binary("nrgs-worker"))
        .arg("--log-dir")
        .arg(cluster.dir.path())
        .args(["--job-name", &format!("nrgs-test-{}", std::process::id())])
        .env("NRGS_TOKEN", nrgs_tests::TEST_TOKEN)
        .env("RUST_LOG", "info")
        .env_remove("NRGS_STORE")
        .output()?;
    let stdout = String::from_utf8_lossy(&submitted.stdout);
    anyhow::ensure!(
        submitted.status.success(),
        "slurm-submit: {stdout} {}",
        String::from_utf8_lossy(&submitted.stderr)
    );
    let job = stdout
        .trim()
        .strip_prefix("submitted job array ")
        .and_then(|rest| rest.split(':').next())
        .with_context(|| format!("no job id in {stdout:?}"))?
        .to_string();
    cluster
        .wait_for_success(&run.run_id, Duration::from_secs(300))
        .await?;
    let done = started.elapsed();
    wait_until(
        "the array's tasks to end by themselves",
        Duration::from_secs(60),
        || async { Ok(!in_queue(&job)?) },
    )
    .await
    .map_err(|e| anyhow::anyhow!("{e}\n{}", cluster.logs()))?;
    let ended = started.elapsed();
    nrgs_tests::figure!(
        "timeline: array {job} submitted at 0.0 s, run done at {:.1} s, array ended at {:.1} s",
        done.as_secs_f64(),
        ended.as_secs_f64()
    );
    // Both tasks ran a worker that registered and exited on its idle timeout.
    let workers: Vec<WorkerInfo> = cluster.api.get("/api/workers").await?;
    let names: BTreeSet<String> = workers.iter().map(|w| w.name.clone()).collect();
    assert_eq!(
        names,
        BTreeSet::from([format!("slurm-{job}-0"), format!("slurm-{job}-1")]),
        "one worker per array task, named after it"
    );
    for task in 0..2 {
        let log = cluster
            .dir
            .path()
            .join(format!("nrgs-worker-{job}_{task}.log"));
        let text = std::fs::read_to_string(&log)
            .with_context(|| format!("the task's log {}", log.display()))?;
        assert!(
            text.contains("exiting"),
            "task {task} did not exit on its idle timeout:\n{text}"
        );
    }
    let jobs = cluster.jobs(&run.run_id).await?;
    for job in &jobs {
        assert_eq!(job.state, JobState::Succeeded, "{job:?}");
        assert_eq!(job.num_completions, 1, "{job:?}");
    }
    assert_same_results(
        &cluster.results(&run.run_id).await?,
        &expected,
        "a Slurm array",
    );
    Ok(())
}
