//! PostgreSQL going away in the middle of a run, and coming back. The test starts a PostgreSQL
//! cluster of its own (Debian's `initdb` and `pg_ctl`; it runs when `NRGS_TEST_POSTGRES_URL`
//! says PostgreSQL is installed here and skips without, like the rest of the PostgreSQL
//! tests), because it stops that server: the shared one serves the other tests meanwhile.
//!
//! A coordinator on it and one worker run a tiny sweep. While a regularize job trains, the
//! server is stopped (`pg_ctl stop -m fast`): the coordinator stays up and answers 503 (the
//! database is unavailable; retry), the worker keeps its job and retries its calls. The server
//! is started again: the coordinator answers 200 without a restart, and the run completes
//! with every job leased and completed exactly once and the results of a fault-free run.
//! The timeline (stop at t, first 503 at t', start at t'', first 200 at t''', done) is
//! printed.

use super::*;
use std::process::Command;
use std::time::Instant;

/// The folder of Debian's PostgreSQL server programs (`NRGS_TEST_POSTGRES_BIN`, or the newest
/// `/usr/lib/postgresql/*/bin` with an `initdb`).
fn postgres_bin() -> Option<PathBuf> {
    if let Ok(dir) = std::env::var("NRGS_TEST_POSTGRES_BIN") {
        return Some(PathBuf::from(dir));
    }
    let mut found: Vec<(u32, PathBuf)> = std::fs::read_dir("/usr/lib/postgresql")
        .ok()?
        .flatten()
        .filter_map(|entry| {
            let version = entry.file_name().to_str()?.parse::<u32>().ok()?;
            let bin = entry.path().join("bin");
            bin.join("initdb").exists().then_some((version, bin))
        })
        .collect();
    found.sort();
    found.pop().map(|(_, bin)| bin)
}

/// A PostgreSQL cluster in a temporary folder, on a free loopback port, run as Debian's
/// `postgres` user when the test runs as root (PostgreSQL refuses root). Stopped when dropped.
struct OwnPostgres {
    bin: PathBuf,
    dir: tempfile::TempDir,
    port: u16,
    as_root: bool,
}

impl OwnPostgres {
    fn init(bin: PathBuf) -> Result<OwnPostgres> {
        let dir = tempfile::tempdir()?;
        let uid = Command::new("id").arg("-u").output()?;
        let as_root = String::from_utf8_lossy(&uid.stdout).trim() == "0";
        if as_root {
            let known = Command::new("id").args(["-u", "postgres"]).output()?;
            anyhow::ensure!(
                known.status.success(),
                "running as root, the test runs PostgreSQL as the user postgres, and there is none"
            );
            let status = Command::new("chown")
                .arg("postgres")
                .arg(dir.path())
                .status()?;
            anyhow::ensure!(status.success(), "chown postgres {}", dir.path().display());
        }
        let port = std::net::TcpListener::bind("127.0.0.1:0")?
            .local_addr()?
            .port();
        let server = OwnPostgres {
            bin,
            dir,
            port,
            as_root,
        };
        let data = server.data();
        server.run(
            "initdb",
            &["-D", &data, "-U", "nrgs", "--auth=trust", "-E", "UTF8"],
        )?;
        server.start()?;
        Ok(server)
    }

    fn data(&self) -> String {
        self.dir.path().join("data").to_string_lossy().into_owned()
    }

    fn url(&self) -> String {
        format!("postgres://nrgs@127.0.0.1:{}/postgres", self.port)
    }

    /// Runs one of the server's programs (as `postgres` when root) and checks its exit.
    fn run(&self, program: &str, args: &[&str]) -> Result<()> {
        let path = self.bin.join(program);
        let mut command = if self.as_root {
            let mut command = Command::new("runuser");
            command.args(["-u", "postgres", "--"]).arg(&path);
            command
        } else {
            Command::new(&path)
        };
        let output = command.args(args).output()?;
        anyhow::ensure!(
            output.status.success(),
            "{program} {args:?}: {}\n{}",
            output.status,
            String::from_utf8_lossy(&output.stderr)
        );
        Ok(())
    }

    fn start(&self) -> Result<()> {
        let options = format!(
            "-p {} -k {} -c listen_addresses=127.0.0.1 -c fsync=off",
            self.port,
            self.dir.path().display()
        );
        let log = self.dir.path().join("server.log");
        self.run(
            "pg_ctl",
            &[
                "-D",
                &self.data(),
                "-l",
                &log.to_string_lossy(),
                "-w",
                "-o",
                &options,
                "start",
            ],
        )
    }

    fn stop(&self, mode: &str) -> Result<()> {
        self.run("pg_ctl", &["-D", &self.data(), "-m", mode, "-w", "stop"])
    }
}

impl Drop for OwnPostgres {
    fn drop(&mut self) {
        let _ = self.stop("immediate");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_going_away_mid_run_gives_503_and_the_run_recovers_when_it_returns() -> Result<()>
{
    if std::env::var("NRGS_TEST_POSTGRES_URL").is_err() {
        eprintln!("skipped: NRGS_TEST_POSTGRES_URL is not set (no PostgreSQL here)");
        return Ok(());
    }
    let Some(bin) = postgres_bin() else {
        eprintln!(
            "skipped: no PostgreSQL server programs (/usr/lib/postgresql/*/bin/initdb, or \
             NRGS_TEST_POSTGRES_BIN) to start a server of the test's own"
        );
        return Ok(());
    };
    let scenes = synth_scenes(1);
    let request = sweep_request(&[3.0], &[1.0, 2.0], 12, false);
    let expected = results_of_a_fault_free_run(&scenes, 1, &request).await?;

    let postgres = OwnPostgres::init(bin)?;
    // Leases far longer than the outage (about 12 s here, more on a slow machine): the
    // worker keeps its job through it.
    let mut cluster = Cluster::start_on(
        Some(&postgres.url()),
        None,
        &scenes,
        1,
        TestTimings::lease(120_000),
        &[],
    )
    .await?;
    let api = cluster.api.clone();
    let started = Instant::now();
    let run = cluster.submit(&request).await?;
    let run_path = format!("/api/runs/{}", run.run_id);

    wait_until(
        "a regularize job to start",
        Duration::from_secs(120),
        || async {
            Ok(cluster
                .jobs(&run.run_id)
                .await?
                .iter()
                .any(|j| j.stage.as_str() == "regularize" && j.state == JobState::Leased))
        },
    )
    .await
    .map_err(|e| anyhow::anyhow!("{e}\n{}", cluster.logs()))?;

    postgres.stop("fast")?;
    let stopped = started.elapsed();
    nrgs_tests::figure!("timeline: PostgreSQL stopped at {stopped:.1?}");
    let (status, text) = wait_for(
        "the coordinator to answer 503",
        Duration::from_secs(30),
        || async {
            let (status, text) = api.get_status(&run_path).await?;
            Ok((status != 200).then_some((status, text)))
        },
    )
    .await
    .map_err(|e| anyhow::anyhow!("{e}\n{}", cluster.logs()))?;
    let unavailable = started.elapsed();
    nrgs_tests::figure!(
        "timeline: first answer without the database at {unavailable:.1?}: {status} {text}"
    );
    assert_eq!(status, 503, "without its database: {text}");
    let body: serde_json::Value = serde_json::from_str(&text)?;
    assert_eq!(body["error"], "unavailable", "{text}");
    // Writes answer 503 too, and the coordinator stays up through the outage.
    let (status, text) = api
        .post(
            "/api/datasets",
            &serde_json::json!({"name": "other", "scenes": ["scene_00"]}),
        )
        .await?;
    assert_eq!(status, 503, "a write without the database: {text}");
    tokio::time::sleep(Duration::from_secs(2)).await;
    assert!(
        cluster.coordinator.child.try_wait()?.is_none(),
        "the coordinator exited while its database was away\n{}",
        cluster.logs()
    );

    postgres.start()?;
    let restarted = started.elapsed();
    nrgs_tests::figure!("timeline: PostgreSQL started again at {restarted:.1?}");
    wait_until(
        "the coordinator to answer 200 again",
        Duration::from_secs(30),
        || async { Ok(api.get_status(&run_path).await?.0 == 200) },
    )
    .await
    .map_err(|e| anyhow::anyhow!("{e}\n{}", cluster.logs()))?;
    let recovered = started.elapsed();
    nrgs_tests::figure!("timeline: the coordinator answers 200 again at {recovered:.1?}");

    cluster
        .wait_for_success(&run.run_id, Duration::from_secs(300))
        .await?;
    nrgs_tests::figure!(
        "timeline: the run succeeded at {:.1?} (outage {:.1?})",
        started.elapsed(),
        restarted - stopped
    );

    cluster.jobs_each_run_once(&run).await?;
    let results = cluster.results(&run.run_id).await?;
    assert_same_results(&expected, &results, "after the database came back");
    let status = cluster.coordinator.terminate(Duration::from_secs(10))?;
    assert!(status.success(), "the coordinator's exit: {status}");
    Ok(())
}
