//! Two coordinators on one PostgreSQL database (needs `NRGS_TEST_POSTGRES_URL`; skips
//! without): two workers given both coordinators' URLs run a tiny sweep; coordinator A is
//! SIGKILLed mid-run; the workers fail over to B, B's reaper requeues what A had leased and
//! lost, and the run completes: every job succeeded exactly once (one completion each), and
//! the results equal a fault-free run's on SQLite. The timeline (kill, failover, done) is
//! printed.

use super::*;
use std::time::Instant;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_coordinators_on_one_postgres_database_survive_the_kill_of_one() -> Result<()> {
    let Ok(server) = std::env::var("NRGS_TEST_POSTGRES_URL") else {
        eprintln!("skipped: NRGS_TEST_POSTGRES_URL is not set");
        return Ok(());
    };
    let scenes = synth_scenes(2);
    let request = sweep_request(&[3.0], &[1.0, 2.0], 6, true);
    let expected = results_of_a_fault_free_run(&scenes, 2, &request).await?;

    let dir = tempfile::tempdir()?;
    let store_url = dir.path().join("store").to_string_lossy().into_owned();
    let names = scenes
        .write(&Store::open(&store_url)?, &DatasetName::new(DATASET)?)
        .await?;
    let database = nrgs_coordinator::db::create_database(&server, "nrgs_cluster").await?;
    let timings = TestTimings::lease(3_000);
    let (mut a, a_url) = start_coordinator(
        std::path::Path::new(&database),
        &store_url,
        "127.0.0.1:0",
        timings,
        &dir.path().join("coordinator-a.log"),
    )?;
    let (_b, b_url) = start_coordinator(
        std::path::Path::new(&database),
        &store_url,
        "127.0.0.1:0",
        timings,
        &dir.path().join("coordinator-b.log"),
    )?;
    let (api_a, api_b) = (Api::new(&a_url), Api::new(&b_url));
    let (status, text) = api_a
        .post(
            "/api/datasets",
            &serde_json::json!({"name": DATASET, "scenes": names}),
        )
        .await?;
    anyhow::ensure!(status == 200, "registering the dataset: {status} {text}");
    let both = format!("{a_url},{b_url}");
    let _workers = [
        start_worker_with(&both, &store_url, "w0", &dir.path().join("w0.log"), &[])?,
        start_worker_with(&both, &store_url, "w1", &dir.path().join("w1.log"), &[])?,
    ];
    let logs = || {
        let mut out = String::new();
        for name in ["coordinator-a", "coordinator-b", "w0", "w1"] {
            let text =
                std::fs::read_to_string(dir.path().join(format!("{name}.log"))).unwrap_or_default();
            let tail: Vec<&str> = text.lines().rev().take(12).collect();
            out += &format!("--- {name}\n");
            out.extend(tail.into_iter().rev().map(|line| format!("{line}\n")));
        }
        out
    };
    let started = Instant::now();
    let (status, text) = api_a.post("/api/runs", &request).await?;
    anyhow::ensure!(status == 200, "submitting: {status} {text}");
    let run: RunCreated = serde_json::from_str(&text)?;
    // B sees A's run at once: one database.
    let seen: RunInfo = api_b.get(&format!("/api/runs/{}", run.run_id)).await?;
    assert_eq!(seen.id, run.run_id);

    // Kill A once the sweep is under way (the lifts done, regularize running).
    wait_until(
        "a regularize job to start",
        Duration::from_secs(120),
        || async {
            let jobs: Vec<JobInfo> = api_b.get(&format!("/api/jobs?run={}", run.run_id)).await?;
            Ok(jobs
                .iter()
                .any(|j| j.stage.as_str() == "regularize" && j.state == JobState::Leased))
        },
    )
    .await
    .map_err(|e| anyhow::anyhow!("{e}\n{}", logs()))?;
    let succeeded_at_kill = {
        let jobs: Vec<JobInfo> = api_b.get(&format!("/api/jobs?run={}", run.run_id)).await?;
        jobs.iter()
            .filter(|j| j.state == JobState::Succeeded)
            .count()
    };
    a.kill();
    let killed = started.elapsed();

    let failover = std::sync::Mutex::new(None::<Duration>);
    wait_until(
        "the run to succeed on B",
        Duration::from_secs(300),
        || async {
            let jobs: Vec<JobInfo> = api_b.get(&format!("/api/jobs?run={}", run.run_id)).await?;
            let succeeded = jobs
                .iter()
                .filter(|j| j.state == JobState::Succeeded)
                .count();
            if succeeded > succeeded_at_kill {
                failover
                    .lock()
                    .unwrap()
                    .get_or_insert_with(|| started.elapsed());
            }
            let info: RunInfo = api_b.get(&format!("/api/runs/{}", run.run_id)).await?;
            anyhow::ensure!(
                info.state != RunState::Failed,
                "the run failed: {:?}",
                info.jobs
            );
            Ok(info.state == RunState::Succeeded)
        },
    )
    .await
    .map_err(|e| anyhow::anyhow!("{e}\n{}", logs()))?;
    let done = started.elapsed();
    nrgs_tests::figure!(
        "timeline: coordinator A killed at {:.1} s ({succeeded_at_kill} jobs done), first \
         completion through B at {:.1} s, run done at {:.1} s",
        killed.as_secs_f64(),
        failover.lock().unwrap().unwrap_or(done).as_secs_f64(),
        done.as_secs_f64()
    );

    let jobs: Vec<JobInfo> = api_b.get(&format!("/api/jobs?run={}", run.run_id)).await?;
    assert_eq!(jobs.len() as u64, run.num_jobs);
    for job in &jobs {
        assert_eq!(job.state, JobState::Succeeded, "{job:?}");
        assert_eq!(
            job.num_completions, 1,
            "{} completed more than once",
            job.id
        );
    }
    let rows = results_from(&api_b, &run.run_id).await?;
    assert_same_results(&rows, &expected, "two coordinators, one killed");
    Ok(())
}
