//! The dashboard in a real browser: `nrgs-demo --serve` finishes a small sweep
//! (2 `tiny` scenes, 2 seeds × γ ∈ {0, 3} × λ_cos ∈ {0.5, 1}, 1 epoch, two workers), then
//! headless Chromium loads every page; every table cell, heatmap cell and best it rendered,
//! and every cell of `/api/sweeps/{id}/grid` and `/best`, is checked against the mean over
//! seeds recomputed here from the long export (`results.csv`), the relevancy pictures are
//! fetched, and a screenshot of the run page is saved under the target folder.
//!
//! Chromium comes from `NRGS_CHROMIUM` or `/usr/bin/chromium` (`.ci/run` installs Debian's
//! package). Without it the test says so and passes, except under `CI=true`, where it fails.

use anyhow::{Context, Result, bail, ensure};
use nrgs_schemas::api::{BestCell, GridCell, RunInfo};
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
        .args([
            "--scenes",
            "2",
            "--gamma",
            "0,3",
            "--lambda-cos",
            "0.5,1",
            "--seeds",
            "0,1",
        ])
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

    // The long export, and from it per (setting, metric) the mean over seeds of each seed's
    // mean over scenes, and per (setting, scene, metric) the mean over seeds.
    let csv = reqwest::get(format!("{url}/api/runs/{id}/results.csv"))
        .await?
        .error_for_status()?
        .text()
        .await?;
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().context("a CSV header")?.split(',').collect();
    let column = |name: &str| {
        header
            .iter()
            .position(|c| *c == name)
            .context(name.to_string())
    };
    let (setting_c, seed_c, scene_c, frame_c) = (
        column("setting")?,
        column("seed")?,
        column("scene")?,
        column("frame")?,
    );
    // (metric, setting) → seed → scene → value
    let mut long: BTreeMap<(String, String), BTreeMap<String, BTreeMap<String, f64>>> =
        BTreeMap::new();
    for line in lines {
        let fields: Vec<&str> = line.split(',').collect();
        if !fields[frame_c].is_empty() {
            continue;
        }
        for metric in ["miou", "localization_accuracy"] {
            let value: f64 = fields[column(metric)?].parse()?;
            long.entry((metric.to_string(), fields[setting_c].to_string()))
                .or_default()
                .entry(fields[seed_c].to_string())
                .or_default()
                .insert(fields[scene_c].to_string(), value);
        }
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let expected = |metric: &str, setting: &str, scene: Option<&str>| -> Result<f64> {
        let seeds = long
            .get(&(metric.to_string(), setting.to_string()))
            .with_context(|| format!("no {metric} of {setting} in the export"))?;
        let per_seed: Vec<f64> = seeds
            .values()
            .map(|scenes| match scene {
                Some(scene) => scenes[scene],
                None => mean(&scenes.values().copied().collect::<Vec<_>>()),
            })
            .collect();
        Ok(mean(&per_seed))
    };
    ensure!(
        long.len() == 2 * 5,
        "2 metrics × (baseline + 4 settings): {:?}",
        long.keys()
    );
    for ((_, setting), seeds) in &long {
        let want = if setting == "baseline" { 1 } else { 2 };
        ensure!(
            seeds.len() == want,
            "{setting}: {want} seeds, got {seeds:?}"
        );
    }
    let close = |a: f64, b: f64| (a - b).abs() < 1e-12;

    // REST: the grid and the best.
    let grid: Vec<GridCell> = api.get(&format!("/api/sweeps/{id}/grid")).await?;
    for metric in ["miou", "localization_accuracy"] {
        let cells: Vec<&GridCell> = grid.iter().filter(|c| c.metric == metric).collect();
        ensure!(
            cells.len() == 5,
            "{metric}: 5 grid cells, got {}",
            cells.len()
        );
        for cell in &cells {
            ensure!(
                close(cell.mean, expected(metric, &cell.trial, None)?),
                "grid {metric} {}: {} vs the export",
                cell.trial,
                cell.mean
            );
        }
        let best: BestCell = api
            .get(&format!("/api/sweeps/{id}/best?metric={metric}"))
            .await?;
        let mut ranked: Vec<(String, f64)> = long
            .keys()
            .filter(|(m, s)| m == metric && s != "baseline")
            .map(|(_, s)| Ok((s.clone(), expected(metric, s, None)?)))
            .collect::<Result<_>>()?;
        ranked.sort_by(|a, b| b.1.total_cmp(&a.1));
        ensure!(
            best.best.trial == ranked[0].0,
            "best {metric}: {best:?} vs {ranked:?}"
        );
        ensure!(best.second.as_ref().is_some_and(|s| s.trial == ranked[1].0));
    }

    // pandas, from the Parquet export's parameter columns alone, gives the same heatmap.
    let parquet = reqwest::get(format!("{url}/api/runs/{id}/results.parquet"))
        .await?
        .error_for_status()?
        .bytes()
        .await?;
    let parquet_path = dir.path().join("results.parquet");
    std::fs::write(&parquet_path, &parquet)?;
    let pandas = Command::new("python3")
        .args(["-c", "import pandas, pyarrow"])
        .status()
        .is_ok_and(|s| s.success());
    if pandas {
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/python/sweep_groupby.py");
        for metric in ["miou", "localization_accuracy"] {
            let output = Command::new("python3")
                .arg(script)
                .arg(&parquet_path)
                .arg(metric)
                .output()?;
            ensure!(
                output.status.success(),
                "{script}: {}",
                String::from_utf8_lossy(&output.stderr)
            );
            let cells: Vec<serde_json::Value> = serde_json::from_slice(&output.stdout)?;
            ensure!(cells.len() == 4, "pandas: 4 cells, got {cells:?}");
            for cell in &cells {
                let from_grid = grid
                    .iter()
                    .find(|g| {
                        g.metric == metric
                            && g.gamma == cell["gamma"].as_f64()
                            && g.lambda_cos == cell["lambda_cos"].as_f64()
                            && g.variant.as_deref() == cell["variant"].as_str()
                            && g.variance_weighted == cell["variance_weighted"].as_bool()
                    })
                    .with_context(|| format!("no grid cell for pandas' {cell}"))?;
                let mean = cell["mean"].as_f64().context("mean")?;
                let std = cell["std"].as_f64().context("std")?;
                ensure!(
                    close(from_grid.mean, mean),
                    "{metric} {cell} vs {from_grid:?}"
                );
                ensure!(
                    (from_grid.std.context("std")? - std).abs() < 1e-12,
                    "{metric} {cell} vs {from_grid:?}"
                );
                ensure!(cell["n"] == 2 && from_grid.n == 2);
            }
        }
    } else if std::env::var("CI").is_ok_and(|v| v == "true") {
        bail!("CI=true but python3 lacks pandas/pyarrow: .ci/run installs them");
    } else {
        eprintln!("skipping the pandas group-by: python3 with pandas and pyarrow not found");
    }

    // The run page's tables: a row per setting, every cell the mean over seeds.
    let dom = dump_dom(&chromium, &profile, &format!("{url}/runs/{id}"))?;
    let mut checked = 0;
    for metric in ["miou", "localization_accuracy"] {
        let cells = elements_with(table(&dom, &format!("table-{metric}"))?, "data-column");
        ensure!(
            cells.len() == 5 * 3,
            "5 settings × (2 scenes + mean): {cells:?}"
        );
        for cell in &cells {
            let setting = &cell["data-trial"];
            let scene = (cell["data-column"] != "mean").then_some(cell["data-column"].as_str());
            let shown: f64 = cell["data-value"].parse()?;
            ensure!(
                close(shown, expected(metric, setting, scene)?),
                "{metric} {setting} {scene:?}: page {shown}"
            );
            if setting != "baseline" {
                ensure!(
                    cell.contains_key("data-std"),
                    "a spread over 2 seeds: {cell:?}"
                );
            }
            checked += 1;
        }
        let best = long
            .keys()
            .filter(|(m, _)| m == metric)
            .map(|(_, s)| Ok((s.clone(), expected(metric, s, None)?)))
            .collect::<Result<Vec<_>>>()?
            .into_iter()
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        let cell = cells
            .iter()
            .find(|c| c["data-trial"] == best.0 && c["data-column"] == "mean")
            .context("a mean cell")?;
        ensure!(
            cell.get("class").is_some_and(|c| c == "best"),
            "the best mean is bold: {cell:?}"
        );
    }
    ensure!(
        checked == 30,
        "2 metrics × 5 settings × 3 columns, got {checked}"
    );
    // The per-seed view: one row per trial.
    let dom = dump_dom(&chromium, &profile, &format!("{url}/runs/{id}?seeds=each"))?;
    let rows = elements_with(table(&dom, "table-miou")?, "data-column");
    ensure!(rows.len() == 9 * 3, "9 trials × 3 columns: {}", rows.len());

    // The heatmaps against the export (and the grid).
    let dom = dump_dom(&chromium, &profile, &format!("{url}/runs/{id}/sweep"))?;
    let boxes: Vec<&str> = dom.split("class=\"heatmap-box\"").skip(1).collect();
    ensure!(
        boxes.len() == 2,
        "a heatmap per metric, got {}",
        boxes.len()
    );
    for piece in boxes {
        let metric = elements_with(piece, "data-metric")[0]["data-metric"].clone();
        let cells = elements_with(piece, "data-row");
        ensure!(cells.len() == 4, "4 cells of {metric}: {cells:?}");
        for cell in &cells {
            let want = expected(&metric, &cell["data-trial"], None)?;
            ensure!(
                close(cell["data-value"].parse::<f64>()?, want),
                "{cell:?}: {want}"
            );
            ensure!(
                cell["data-n"] == "2" && cell["data-short"] == "false",
                "{cell:?}"
            );
            let from_grid = grid
                .iter()
                .find(|g| g.metric == metric && g.trial == cell["data-trial"])
                .with_context(|| format!("no grid cell for {cell:?}"))?;
            ensure!(cell["data-value"].parse::<f64>()? == from_grid.mean);
            ensure!(cell["data-row"].parse::<f64>()? == from_grid.gamma.unwrap_or(f64::NAN));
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
