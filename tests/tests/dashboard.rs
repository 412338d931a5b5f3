//! The dashboard in a real browser: `nrgs-demo --serve` finishes a small sweep
//! (2 `tiny` scenes, γ ∈ {0, 3}, λ_cos = 1, 1 epoch, two workers), then headless Chromium
//! loads every page; the table cells and heatmap cells it rendered are checked against the
//! REST results, the relevancy pictures are fetched, and a screenshot of the run page is
//! saved under the target folder.
//!
//! Chromium comes from `NRGS_CHROMIUM` or `/usr/bin/chromium` (`.ci/run` installs Debian's
//! package). Without it the test says so and passes, except under `CI=true`, where it fails.

use anyhow::{Context, Result, bail, ensure};
use nrgs_schemas::api::{GridCell, ResultRow, RunInfo};
use nrgs_tests::{Api, Process, TEST_TOKEN, binary};
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

fn chromium() -> Option<PathBuf> {
    let path = std::env::var_os("NRGS_CHROMIUM")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/usr/bin/chromium"));
    path.exists().then_some(path)
}

/// Runs headless Chromium with the flags that work offline; returns stdout.
fn run_chromium(chromium: &Path, profile: &Path, args: &[String]) -> Result<String> {
    let output = Command::new("timeout")
        .arg("120")
        .arg(chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--hide-scrollbars",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .args(args)
        .stdin(Stdio::null())
        .output()
        .context("starting chromium")?;
    ensure!(
        output.status.success(),
        "chromium {args:?} failed ({}): {}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    Ok(String::from_utf8(output.stdout)?)
}

/// The DOM of a page after its scripts ran.
fn dump_dom(chromium: &Path, profile: &Path, url: &str) -> Result<String> {
    let dom = run_chromium(
        chromium,
        profile,
        &["--dump-dom".to_string(), url.to_string()],
    )?;
    ensure!(dom.contains("</html>"), "{url}: no document: {dom}");
    Ok(dom)
}

/// The attributes of every start tag that has `attribute` (a tiny scanner, enough for the
/// well-formed markup Chromium serializes).
fn elements_with(dom: &str, attribute: &str) -> Vec<BTreeMap<String, String>> {
    let mut out = Vec::new();
    for tag in dom.split('<').skip(1) {
        let Some(end) = tag.find('>') else { continue };
        let tag = &tag[..end];
        let mut attributes = BTreeMap::new();
        let mut rest = tag.split_once(' ').map_or("", |(_, r)| r);
        while let Some(eq) = rest.find("=\"") {
            let name = rest[..eq].trim().to_string();
            let after = &rest[eq + 2..];
            let Some(close) = after.find('"') else { break };
            attributes.insert(name, after[..close].replace("&amp;", "&"));
            rest = &after[close + 1..];
        }
        if attributes.contains_key(attribute) {
            out.push(attributes);
        }
    }
    out
}

/// The part of the DOM from the element with `id` to the end of its table.
fn table<'a>(dom: &'a str, id: &str) -> Result<&'a str> {
    let start = dom
        .find(&format!("id=\"{id}\""))
        .with_context(|| format!("no table {id}"))?;
    let end = dom[start..]
        .find("</table>")
        .context("unterminated table")?
        + start;
    Ok(&dom[start..end])
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_page_renders_the_rest_results_in_headless_chromium() -> Result<()> {
    let Some(chromium) = chromium() else {
        if std::env::var("CI").is_ok_and(|v| v == "true") {
            bail!("CI=true but Chromium is missing: .ci/run installs Debian's chromium package");
        }
        eprintln!("skipping: no Chromium at /usr/bin/chromium (set NRGS_CHROMIUM)");
        return Ok(());
    };
    let dir = tempfile::tempdir()?;
    let profile = dir.path().join("chromium-profile");

    // A finished demo run, served.
    let log = std::fs::File::create(dir.path().join("demo.log"))?;
    let mut child = Command::new(binary("nrgs-demo"))
        .args(["--scenes", "2", "--gamma", "0,3", "--lambda-cos", "1"])
        .args(["--epochs", "1", "--workers", "2", "--serve", "--data-dir"])
        .arg(dir.path().join("data"))
        .env("NRGS_TOKEN", TEST_TOKEN)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(log)
        .spawn()?;
    let stdout = child.stdout.take().context("demo stdout")?;
    let _demo = Process {
        child,
        name: "demo".into(),
    };
    let (sender, receiver) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            println!("demo: {line}");
            if let Some(rest) = line.strip_prefix("serving ") {
                let url = rest.split_whitespace().next().unwrap_or("").to_string();
                let _ = sender.send(url);
            }
        }
    });
    let url = tokio::task::spawn_blocking(move || receiver.recv_timeout(Duration::from_secs(900)))
        .await?
        .with_context(|| {
            let log = std::fs::read_to_string(dir.path().join("demo.log")).unwrap_or_default();
            format!("the demo did not start serving; its log:\n{log}")
        })?;
    let api = Api::new(&url);
    let runs: Vec<RunInfo> = api.get("/api/runs").await?;
    ensure!(runs.len() == 1, "one demo run, got {}", runs.len());
    let run = &runs[0];
    ensure!(
        run.state == nrgs_schemas::RunState::Succeeded,
        "the demo run is {}",
        run.state
    );
    let id = &run.id;

    // The runs list and the run page.
    let dom = dump_dom(&chromium, &profile, &format!("{url}/"))?;
    ensure!(
        elements_with(&dom, "data-run")
            .iter()
            .any(|e| e["data-run"] == *id),
        "the runs page lists {id}"
    );
    let progress = elements_with(&dom, "data-stage");
    ensure!(progress.len() == 4, "four stage bars: {progress:?}");
    for bar in &progress {
        ensure!(
            bar["data-succeeded"] == bar["data-total"],
            "a finished run's bars are full: {bar:?}"
        );
    }

    let results: Vec<ResultRow> = api
        .get(&format!("/api/runs/{id}/results?limit=100000"))
        .await?;
    let dom = dump_dom(&chromium, &profile, &format!("{url}/runs/{id}"))?;
    let mut checked = 0;
    for metric in ["miou", "localization_accuracy"] {
        let cells = elements_with(table(&dom, &format!("table-{metric}"))?, "data-column");
        let mut means: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
        for row in results
            .iter()
            .filter(|r| r.metric == metric && r.frame.is_none())
        {
            let cell = cells
                .iter()
                .find(|c| c["data-trial"] == row.trial && c["data-column"] == row.scene)
                .with_context(|| format!("no {metric} cell for {} {}", row.trial, row.scene))?;
            let shown: f64 = cell["data-value"].parse()?;
            ensure!(
                shown == row.value,
                "{metric} {} {}: page {shown}, REST {}",
                row.trial,
                row.scene,
                row.value
            );
            means.entry(&row.trial).or_default().push(row.value);
            checked += 1;
        }
        ensure!(means.len() == 3, "baseline + 2 trials: {means:?}");
        let best = means
            .iter()
            .map(|(t, v)| (*t, v.iter().sum::<f64>() / v.len() as f64))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        let cell = cells
            .iter()
            .find(|c| c["data-trial"] == best.0 && c["data-column"] == "mean")
            .context("a mean cell")?;
        ensure!(
            (cell["data-value"].parse::<f64>()? - best.1).abs() < 1e-12,
            "mean of {}",
            best.0
        );
        ensure!(
            cell.get("class").is_some_and(|c| c == "best"),
            "the best mean is bold: {cell:?}"
        );
    }
    ensure!(
        checked == 12,
        "2 metrics × 3 trials × 2 scenes, got {checked}"
    );

    // The heatmaps against /api/sweeps/{id}/grid.
    let grid: Vec<GridCell> = api.get(&format!("/api/sweeps/{id}/grid")).await?;
    let dom = dump_dom(&chromium, &profile, &format!("{url}/runs/{id}/sweep"))?;
    let boxes: Vec<&str> = dom.split("class=\"heatmap-box\"").skip(1).collect();
    ensure!(
        boxes.len() == 2,
        "a heatmap per metric, got {}",
        boxes.len()
    );
    for piece in boxes {
        let metric = elements_with(piece, "data-metric")[0]["data-metric"].clone();
        let cells = elements_with(piece, "data-gamma");
        ensure!(cells.len() == 2, "2 cells of {metric}: {cells:?}");
        for cell in &cells {
            let expected = grid
                .iter()
                .find(|g| g.metric == metric && g.trial == cell["data-trial"])
                .with_context(|| format!("no grid cell for {cell:?}"))?;
            ensure!(cell["data-value"].parse::<f64>()? == expected.mean);
            ensure!(cell["data-gamma"].parse::<f64>()? == expected.gamma.unwrap_or(f64::NAN));
        }
        let best = grid
            .iter()
            .filter(|g| g.metric == metric && g.trial != "baseline")
            .max_by(|a, b| a.mean.total_cmp(&b.mean))
            .unwrap();
        let marked: Vec<_> = cells.iter().filter(|c| c["data-best"] == "true").collect();
        ensure!(marked.len() == 1 && marked[0]["data-trial"] == best.trial);
    }
    dump_dom(
        &chromium,
        &profile,
        &format!("{url}/runs/{id}/sweep?scene=scene_001"),
    )?;

    // Relevancy pictures: every image the page names is a PNG the coordinator serves.
    let dom = dump_dom(
        &chromium,
        &profile,
        &format!("{url}/runs/{id}/relevancy?scene=scene_000&trial=baseline"),
    )?;
    let images = elements_with(&dom, "src");
    ensure!(!images.is_empty(), "relevancy pictures: {dom}");
    let http = reqwest::Client::new();
    for image in images.iter().take(3) {
        let bytes = http
            .get(format!("{url}{}", image["src"]))
            .send()
            .await?
            .error_for_status()?
            .bytes()
            .await?;
        ensure!(bytes.starts_with(b"\x89PNG"), "{} is a PNG", image["src"]);
    }

    // Jobs and workers.
    let dom = dump_dom(&chromium, &profile, &format!("{url}/jobs?run={id}"))?;
    let jobs = elements_with(&dom, "data-job");
    ensure!(
        jobs.len() as u64 == run.jobs.total()
            && jobs.iter().all(|j| j["data-state"] == "succeeded"),
        "every job of the run, succeeded: {jobs:?}"
    );
    let dom = dump_dom(&chromium, &profile, &format!("{url}/workers"))?;
    ensure!(elements_with(&dom, "data-worker").len() == 2, "two workers");

    // A screenshot of the run page, kept for people to look at.
    let shots = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("dashboard");
    std::fs::create_dir_all(&shots)?;
    let shot = shots.join("run.png");
    run_chromium(
        &chromium,
        &profile,
        &[
            "--window-size=1280,2200".into(),
            format!("--screenshot={}", shot.display()),
            format!("{url}/runs/{id}"),
        ],
    )?;
    let bytes = std::fs::read(&shot)?;
    ensure!(
        bytes.starts_with(b"\x89PNG") && bytes.len() > 20_000,
        "a real screenshot ({} bytes)",
        bytes.len()
    );
    println!("screenshot: {}", shot.display());
    Ok(())
}
