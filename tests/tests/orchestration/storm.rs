//! The kill storm: a `tiny` sweep of 8 trials on 2 scenes with two workers, while a worker is
//! SIGKILLed (and restarted) 20 times at random moments and the coordinator 5 times (SIGKILL,
//! then a restart on the same database and address), and the workers' stores fail 2 % of
//! their calls (`NRGS_STORE_FAULTS`). Then: the run succeeded; every job
//! succeeded exactly once (one completion; its manifest names one attempt, whose shards are its
//! own); results equal, bit for bit, those of a fault-free run of the same request.
//!
//! The fault schedule comes from a seed, printed first; `NRGS_STORM_SEED=<n>` replays one. The
//! figures (kills, restarts, leases lost and re-leased, recovery p50/max, wall time against
//! the fault-free run) are printed at the end (`cargo test -p nrgs-tests --test orchestration
//! storm -- --nocapture`).

use super::*;
use std::time::Instant;

const WORKER_KILLS: usize = 20;
const COORDINATOR_KILLS: usize = 5;

/// The fault schedule: a SplitMix64 sequence from the printed seed.
struct Schedule(u64);

impl Schedule {
    fn below(&mut self, n: u64) -> u64 {
        nrgs_store::faults::splitmix64(&mut self.0) % n
    }
}

/// A fault of the storm.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Fault {
    Worker(usize),
    Coordinator,
}

/// 20 worker kills and 5 coordinator kills in a shuffled order, each after a pause of
/// 150..=900 ms.
fn faults(schedule: &mut Schedule) -> Vec<(Fault, Duration)> {
    let mut faults: Vec<Fault> = (0..WORKER_KILLS)
        .map(|_| Fault::Worker(schedule.below(2) as usize))
        .chain(std::iter::repeat_n(Fault::Coordinator, COORDINATOR_KILLS))
        .collect();
    for i in (1..faults.len()).rev() {
        faults.swap(i, schedule.below(i as u64 + 1) as usize);
    }
    faults
        .into_iter()
        .map(|fault| (fault, Duration::from_millis(150 + schedule.below(751))))
        .collect()
}

/// Completions so far of the run's jobs.
async fn completions(cluster: &Cluster, run_id: &str) -> Result<u64> {
    Ok(cluster
        .jobs(run_id)
        .await?
        .iter()
        .map(|job| u64::from(job.num_completions))
        .sum())
}

/// The storm's request: 4 γ × 2 λ_cos of 20 epochs (about 3 s each in a debug build), and
/// the baseline.
fn storm_request() -> serde_json::Value {
    sweep_request(&[0.0, 1.0, 3.0, 10.0], &[0.5, 1.0], 20, true)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_kill_storm_loses_nothing_and_changes_no_result() -> Result<()> {
    let seed = std::env::var("NRGS_STORM_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_nanos() as u64)
                .unwrap_or(1)
        });
    nrgs_tests::figure!("kill storm: NRGS_STORM_SEED={seed}");
    let mut schedule = Schedule(seed);
    let scenes = synth_scenes(2);
    let request = storm_request();
    let started = Instant::now();
    // A job whose holder is killed again and again must not run out of attempts: a lease lost
    // to a kill counts as one (at-least-once delivery, like an activity's retry policy).
    let timings = TestTimings {
        lease_ms: 1_500,
        max_attempts: 100,
    };
    // The workers' stores fail 2 % of their reads and writes and stall 1 % of their calls.
    let store_faults = format!("put=0.02,get=0.02,stall=0.01:200ms,seed={seed}");
    let worker_env = [(nrgs_store::FAULTS_ENV.to_string(), store_faults)];
    let mut cluster = Cluster::start_with(None, &scenes, 2, timings, &worker_env).await?;
    let run = cluster.submit(&request).await?;
    assert_eq!(run.num_trials, 9, "8 grid cells and the baseline");
    let listen = cluster
        .api
        .base_url
        .trim_start_matches("http://")
        .to_string();
    // Recovery of a fault: from it to the next completion of any job, when one comes before
    // the next fault (measured apart for the two kinds of fault).
    let mut recoveries: [Vec<Duration>; 2] = Default::default();
    let mut unrecovered = 0;
    let (mut worker_kills, mut coordinator_kills) = (0, 0);
    let mut last: Option<(usize, Instant, u64)> = None;
    for (index, (fault, pause)) in faults(&mut schedule).into_iter().enumerate() {
        let pause_ends = Instant::now() + pause;
        while Instant::now() < pause_ends {
            if let Some((kind, at, before)) = last
                && completions(&cluster, &run.run_id).await.unwrap_or(before) > before
            {
                recoveries[kind].push(at.elapsed());
                last = None;
            }
            tokio::time::sleep(Duration::from_millis(25)).await;
        }
        if last.take().is_some() {
            unrecovered += 1;
        }
        let run_state = cluster.run(&run.run_id).await?.state;
        anyhow::ensure!(
            run_state == RunState::Active,
            "the run was {run_state} after {index} of {} faults: the storm needs a longer run \
             (seed {seed})\n{}",
            WORKER_KILLS + COORDINATOR_KILLS,
            cluster.logs()
        );
        let before = completions(&cluster, &run.run_id).await?;
        let kind = match fault {
            Fault::Worker(which) => {
                cluster.workers[which].kill();
                let name = cluster.workers[which].name.clone();
                let log = cluster.dir.path().join(format!("{name}-{index}.log"));
                cluster.workers[which] = start_worker_with(
                    &cluster.api.base_url,
                    &cluster.store_url,
                    &name,
                    &log,
                    &cluster.worker_env,
                )?;
                worker_kills += 1;
                0
            }
            Fault::Coordinator => {
                cluster.coordinator.kill();
                let (coordinator, url) = start_coordinator(
                    &cluster.database,
                    &cluster.store_url,
                    &listen,
                    timings,
                    &cluster.dir.path().join(format!("coordinator-{index}.log")),
                )?;
                anyhow::ensure!(url == cluster.api.base_url, "restarted at {url}");
                cluster.coordinator = coordinator;
                coordinator_kills += 1;
                1
            }
        };
        last = Some((kind, Instant::now(), before));
    }
    cluster
        .wait_for_success(&run.run_id, Duration::from_secs(600))
        .await
        .map_err(|e| anyhow::anyhow!("{e} (seed {seed})"))?;
    let storm_seconds = started.elapsed().as_secs_f64();

    // Every job succeeded exactly once; its manifest is its own one attempt.
    let jobs = cluster.jobs(&run.run_id).await?;
    assert_eq!(jobs.len() as u64, run.num_jobs);
    let store = Store::open(&cluster.store_url)?;
    let mut re_leased = 0;
    for job in &jobs {
        assert_eq!(job.state, JobState::Succeeded, "{job:?} (seed {seed})");
        assert_eq!(job.num_completions, 1, "{job:?} (seed {seed})");
        re_leased += job.num_leases.saturating_sub(1);
        let location = output_location(job)?;
        let manifest = read_manifest(&store, &location)
            .await?
            .with_context(|| format!("{}: no manifest", job.id))?;
        assert_eq!(manifest.producing_job.as_deref(), Some(job.id.as_str()));
        let own = format!("{}/attempts/{}/", location.prefix(), manifest.attempt_id);
        for shard in &manifest.shards {
            assert!(
                shard.key.starts_with(&own),
                "{}: shard {} is not of the committed attempt (seed {seed})",
                job.id,
                shard.key
            );
        }
    }
    let results = cluster.results(&run.run_id).await?;
    drop(cluster);

    let fault_free_started = Instant::now();
    let fault_free = results_of_a_fault_free_run(&scenes, 2, &request).await?;
    let fault_free_seconds = fault_free_started.elapsed().as_secs_f64();
    assert!(
        results
            .iter()
            .any(|r| r.metric == "miou" && r.frame.is_none())
    );
    assert_same_results(&results, &fault_free, "storm against fault-free");

    let figures = |durations: &mut Vec<Duration>| {
        durations.sort();
        match (durations.get(durations.len() / 2), durations.last()) {
            (Some(p50), Some(max)) => format!(
                "p50 {:.2} s, max {:.2} s ({})",
                p50.as_secs_f64(),
                max.as_secs_f64(),
                durations.len()
            ),
            _ => "none observed".to_string(),
        }
    };
    let [mut after_worker, mut after_coordinator] = recoveries;
    nrgs_tests::figure!(
        "kill storm (seed {seed}): {worker_kills} worker kills and restarts, {coordinator_kills} \
         coordinator kills and restarts; {} jobs, {re_leased} leases lost and re-leased; next \
         completion after a worker kill {}, after a coordinator kill {}, {unrecovered} faults \
         followed by another before any completion; wall {storm_seconds:.1} s against \
         {fault_free_seconds:.1} s fault-free; {} result rows equal bit for bit",
        jobs.len(),
        figures(&mut after_worker),
        figures(&mut after_coordinator),
        results.len()
    );
    Ok(())
}
