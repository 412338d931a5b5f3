//! Page tests over a database filled by hand (results inserted directly, one evaluate artifact
//! committed into a folder store): the tables against the stored values, the best/second
//! marks, the heatmap cells, the exports, escaping of user strings, filters and errors.

use crate::db::{self};
use crate::state::AppState;
use crate::test_support::{EVIL, fixture, get, value};
use axum::http::StatusCode;
use bytes::Bytes;
use nrgs_schemas::Stage;
use nrgs_schemas::api::JobSpec;
use nrgs_schemas::evaluation::{MetricsRow, SceneEvaluation, SceneFigures};
use nrgs_store::artifact::{ArtifactWriter, CommitDetails};

async fn page(state: &AppState, uri: &str) -> String {
    let (status, content_type, bytes) = get(state, uri).await;
    let text = String::from_utf8(bytes).unwrap();
    assert_eq!(status, StatusCode::OK, "{uri}: {text}");
    assert!(
        content_type.starts_with("text/html"),
        "{uri}: {content_type}"
    );
    text
}

/// The `data-value` of the figure cell of (trial, column) in the table with `id`.
fn cell_of<'a>(
    html: &'a str,
    table: &str,
    trial: &str,
    column: &str,
) -> Option<(&'a str, &'a str)> {
    let start = html.find(&format!("id=\"{table}\""))?;
    let end = html[start..].find("</table>")? + start;
    let body = &html[start..end];
    let needle = format!("data-trial=\"{trial}\" data-column=\"{column}\"");
    let at = body.find(&needle)?;
    let before = &body[..at];
    let class_at = before.rfind("class=\"")? + 7;
    let class = &body[class_at..class_at + body[class_at..].find('"')?];
    let rest = &body[at + needle.len()..];
    let value_at = rest.find("data-value=\"")? + 12;
    let value = &rest[value_at..value_at + rest[value_at..].find('"')?];
    Some((class, value))
}

#[tokio::test]
async fn the_run_page_shows_the_stored_figures_in_the_papers_layout() {
    let f = fixture().await;
    let html = page(&f.state, &format!("/runs/{}", f.run_id)).await;
    let trials = db::runs::trials(&f.state.pool, &f.run_id).await.unwrap();
    assert_eq!(trials.len(), 6, "baseline + 4 grid cells + 1");
    let mut means = Vec::new();
    for trial in &trials {
        // One seed: each setting is one trial, its row named without the seed.
        let setting = trial.name.strip_suffix("_s0").unwrap_or(&trial.name);
        for scene in ["scene_a", "scene_b"] {
            let (_, shown) = cell_of(&html, "table-miou", setting, scene)
                .unwrap_or_else(|| panic!("no cell for {} {scene}", trial.name));
            assert_eq!(shown.parse::<f64>().unwrap(), value(&trial.name, scene));
            let (_, shown) = cell_of(&html, "table-localization_accuracy", setting, scene).unwrap();
            assert_eq!(
                shown.parse::<f64>().unwrap(),
                1.0 - value(&trial.name, scene)
            );
        }
        let mean = (value(&trial.name, "scene_a") + value(&trial.name, "scene_b")) / 2.0;
        let (_, shown) = cell_of(&html, "table-miou", setting, "mean").unwrap();
        assert!((shown.parse::<f64>().unwrap() - mean).abs() < 1e-12);
        means.push((mean, setting.to_string()));
    }
    // Best bold, second underlined (in the mean column).
    means.sort_by(|a, b| b.0.total_cmp(&a.0));
    assert_eq!(
        cell_of(&html, "table-miou", &means[0].1, "mean").unwrap().0,
        "best"
    );
    assert_eq!(
        cell_of(&html, "table-miou", &means[1].1, "mean").unwrap().0,
        "second"
    );
    assert_eq!(
        cell_of(&html, "table-miou", &means[2].1, "mean").unwrap().0,
        ""
    );
    // The ablation compares the weighted and the equal-weights trial at γ = 3, λ = 1.
    assert!(html.contains("id=\"table-ablation\""), "{html}");
    assert!(html.contains("equal weights · shared MLP"));
    // Progress bars per stage, and the heatmap.
    for stage in ["ingest", "lift", "regularize", "evaluate"] {
        assert!(html.contains(&format!("data-stage=\"{stage}\"")), "{stage}");
    }
    assert!(html.contains("<svg"), "the sweep heatmap is inlined");
}

#[tokio::test]
async fn heatmap_cells_equal_the_sweep_grid_of_the_api() {
    let f = fixture().await;
    let html = page(&f.state, &format!("/runs/{}/sweep", f.run_id)).await;
    let (_, _, body) = get(&f.state, &format!("/api/sweeps/{}/grid", f.run_id)).await;
    let grid: Vec<nrgs_schemas::api::GridCell> = serde_json::from_slice(&body).unwrap();
    let mut checked = 0;
    for cell in grid
        .iter()
        .filter(|c| c.metric == "miou" && c.trial != "baseline")
    {
        let Some(gamma) = cell.gamma else { continue };
        if cell.trial.contains("unweighted") {
            continue;
        }
        let needle = format!(
            "data-row=\"{gamma}\" data-column=\"{}\" data-trial=\"{}\" data-value=\"{}\"",
            cell.lambda_cos.unwrap(),
            cell.trial,
            cell.mean
        );
        assert!(html.contains(&needle), "missing {needle} in {html}");
        checked += 1;
    }
    assert_eq!(checked, 4);
    assert_eq!(
        html.matches("data-best=\"true\"").count(),
        2,
        "one best cell per metric"
    );
    // Per-scene heatmaps on demand, and an unknown scene is a 404.
    let one = page(&f.state, &format!("/runs/{}/sweep?scene=scene_b", f.run_id)).await;
    assert!(one.contains("mIoU on scene_b"));
    let (status, _, _) = get(&f.state, &format!("/runs/{}/sweep?scene=nope", f.run_id)).await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    // Axes: γ × λ_cos is offered; an unknown or repeated axis, or metric, is a 400.
    assert!(html.contains("data-rows-axis=\"gamma\" data-columns-axis=\"lambda_cos\""));
    assert!(
        html.contains("class=\"parallel\""),
        "the parallel-coordinates chart"
    );
    for bad in ["rows=bogus", "rows=gamma&columns=gamma", "metric=nope"] {
        let (status, _, _) = get(&f.state, &format!("/runs/{}/sweep?{bad}", f.run_id)).await;
        assert_eq!(status, StatusCode::BAD_REQUEST, "{bad}");
    }
    let flipped = page(
        &f.state,
        &format!("/runs/{}/sweep?rows=lambda_cos&columns=gamma", f.run_id),
    )
    .await;
    assert!(flipped.contains("data-rows-axis=\"lambda_cos\" data-columns-axis=\"gamma\""));
}

#[tokio::test]
async fn user_strings_are_escaped_on_every_page() {
    let f = fixture().await;
    // A worker and a job error carrying markup.
    db::workers::insert(
        &f.state.pool,
        &db::workers::WorkerRow {
            id: "w1".into(),
            name: EVIL.into(),
            threads: 1,
            stages_json: "[]".into(),
            registered_at_ms: 0,
            last_seen_at_ms: 0,
            left_at_ms: None,
        },
    )
    .await
    .unwrap();
    // A job error and a progress message (both a worker's free text) carrying markup.
    sqlx::query("UPDATE jobs SET error = $1, progress_message = $2 WHERE stage = 'ingest'")
        .bind(format!("bad input {EVIL}"))
        .bind(format!("reading {EVIL}"))
        .execute(f.state.pool.writes())
        .await
        .unwrap();
    // The baseline's evaluation of scene_a committed with a query named EVIL.
    let job_id = db::runs::trial_job(&f.state.pool, &f.run_id, "baseline", "scene_a")
        .await
        .unwrap()
        .unwrap();
    let job = db::jobs::get(&f.state.pool, &job_id)
        .await
        .unwrap()
        .unwrap();
    let spec: JobSpec = serde_json::from_str(&job.spec_json).unwrap();
    let store = f.state.store.clone();
    let mut writer = ArtifactWriter::begin(&store, spec.output.clone());
    let png = png_rgb8(2, 2);
    writer
        .put_file("relevancy/frame_00001_0.png", Bytes::from(png.clone()))
        .await
        .unwrap();
    let evaluation = SceneEvaluation {
        protocol: Default::default(),
        scene: "scene_a".into(),
        trial: "baseline".into(),
        figures: SceneFigures {
            miou: 0.25,
            localization_accuracy: 1.0,
            num_pairs: 1,
        },
        pixel_norm: false,
        include_pruned: false,
        num_frames: 1,
        num_unlabelled_test_views: 0,
        num_rescaled_frames: 0,
        num_gaussians_rendered: 10,
        seconds: 0.1,
        render_seconds: 0.05,
        subspace_ranks: [None; 3],
        rows: vec![MetricsRow {
            scene: "scene_a".into(),
            trial: "baseline".into(),
            frame: "frame_00001".into(),
            query: EVIL.into(),
            query_index: 0,
            seg_level: 1,
            iou: 0.25,
            loc_level: 2,
            hit: true,
            max_relevancy: 0.9,
        }],
    };
    writer
        .commit(CommitDetails {
            stage: Stage::Evaluate,
            params: serde_json::json!({}),
            inputs: vec![],
            dataset_files: vec![],
            producing_job: Some(job_id.clone()),
            summary: serde_json::to_value(&evaluation).unwrap(),
        })
        .await
        .unwrap();
    sqlx::query("UPDATE jobs SET state = 'succeeded' WHERE id = $1")
        .bind(&job_id)
        .execute(f.state.pool.writes())
        .await
        .unwrap();

    let escaped = "&lt;script&gt;alert(1)&lt;/script&gt;";
    for uri in [
        "/".to_string(),
        format!("/runs/{}", f.run_id),
        format!("/runs/{}/sweep", f.run_id),
        format!("/runs/{}/relevancy?scene=scene_a&trial=baseline", f.run_id),
        "/jobs?stage=ingest".to_string(),
        "/workers".to_string(),
    ] {
        let html = page(&f.state, &uri).await;
        assert!(!html.contains(EVIL), "{uri} shows raw markup");
        if uri.contains("relevancy") || uri.starts_with("/jobs") || uri == "/workers" {
            assert!(
                html.contains(escaped),
                "{uri} lacks the escaped text: {html}"
            );
        }
    }
    // The picture is served from the artifact, checksum checked.
    let (status, content_type, bytes) = get(
        &f.state,
        &format!("/jobs/{job_id}/files/relevancy/frame_00001_0.png"),
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(content_type, "image/png");
    assert_eq!(bytes, png);
    for bad in [
        format!("/jobs/{job_id}/files/manifest.json"),
        format!("/jobs/{job_id}/files/relevancy/../x.png"),
    ] {
        let (status, _, _) = get(&f.state, &bad).await;
        assert_eq!(status, StatusCode::BAD_REQUEST, "{bad}");
    }
    let (status, _, _) = get(&f.state, "/jobs/nope/files/relevancy/a.png").await;
    assert_eq!(status, StatusCode::NOT_FOUND);
}

#[tokio::test]
async fn the_workers_page_says_which_workers_left() {
    let f = fixture().await;
    let now = crate::db::now_ms();
    for (id, leaves) in [("w-stays", false), ("w-left", true)] {
        db::workers::insert(
            &f.state.pool,
            &db::workers::WorkerRow {
                id: id.into(),
                name: id.into(),
                threads: 1,
                stages_json: "[]".into(),
                registered_at_ms: now - 120_000,
                last_seen_at_ms: now - 100_000,
                left_at_ms: None,
            },
        )
        .await
        .unwrap();
        if leaves {
            db::workers::leave(&f.state.pool, id, now - 90_000)
                .await
                .unwrap()
                .unwrap();
        }
    }
    let html = page(&f.state, "/workers").await;
    assert_eq!(html.matches("left ").count(), 1, "{html}");
    let row = &html[html.find("data-worker=\"w-left\"").unwrap()..];
    assert!(
        row[..row.find("</tr>").unwrap()].contains("left 1m"),
        "{html}"
    );
}

#[tokio::test]
async fn filters_errors_and_auth() {
    let f = fixture().await;
    let html = page(&f.state, &format!("/jobs?run={}&stage=lift", f.run_id)).await;
    assert_eq!(html.matches("data-job=").count(), 2, "one lift per scene");
    let html = page(&f.state, "/jobs?state=&stage=&scene=scene_b").await;
    assert!(html.matches("data-job=").count() > 2);
    assert!(!html.contains("scene_a</td>"));
    let (status, _, body) = get(&f.state, "/jobs?state=bogus").await;
    assert_eq!(status, StatusCode::BAD_REQUEST);
    assert!(String::from_utf8(body).unwrap().contains("unknown state"));
    let (status, _, _) = get(&f.state, "/runs/run-nope").await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    // Without loopback, pages need the token like every other read.
    let mut closed = f.state.clone();
    closed.open_reads = false;
    let (status, _, _) = get(&closed, "/").await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);
}

#[tokio::test]
async fn exports_have_one_row_per_trial_scene_frame_and_query() {
    let f = fixture().await;
    let (status, content_type, bytes) =
        get(&f.state, &format!("/api/runs/{}/results.csv", f.run_id)).await;
    assert_eq!(status, StatusCode::OK);
    assert!(content_type.starts_with("text/csv"));
    let text = String::from_utf8(bytes).unwrap();
    let mut lines = text.lines();
    let params: Vec<String> = crate::api::export::param_columns()
        .into_iter()
        .map(|(name, _)| name)
        .collect();
    assert_eq!(params.len(), 13, "every regularize param: {params:?}");
    for name in [
        "gamma",
        "lambda_cos",
        "variant",
        "variance_weighted",
        "seed",
        "epochs",
    ] {
        assert!(params.iter().any(|p| p == name), "{name}");
    }
    let header = format!(
        "run_id,dataset,protocol,trial,setting,baseline,scene,frame,query,{},iou,localization_accuracy,miou",
        params.join(",")
    );
    assert_eq!(lines.next().unwrap(), header);
    // 6 trials × 2 scenes × (scene row + one pair row).
    assert_eq!(lines.clone().count(), 24);
    let baseline_a = lines
        .clone()
        .find(|l| l.contains(",baseline,baseline,true,scene_a,,,"))
        .unwrap()
        .to_string();
    let v = value("baseline", "scene_a");
    assert_eq!(
        baseline_a,
        format!(
            "{},synth,nrgs,baseline,baseline,true,scene_a,,,{},,{},{}",
            f.run_id,
            ",".repeat(params.len() - 1),
            1.0 - v,
            v
        )
    );
    // A regularized trial's row carries its params.
    let column = |name: &str| header.split(',').position(|c| c == name).unwrap();
    let trial = lines
        .find(|l| l.contains(",g0_l0.5_shared_s0,g0_l0.5_shared,false,scene_b,,,"))
        .unwrap();
    let fields: Vec<&str> = trial.split(',').collect();
    assert_eq!(fields[column("gamma")], "0.0");
    assert_eq!(fields[column("lambda_cos")], "0.5");
    assert_eq!(fields[column("variant")], "shared");
    assert_eq!(fields[column("variance_weighted")], "true");
    assert_eq!(fields[column("seed")], "0");
    assert_eq!(fields[column("epochs")], "30");

    let (status, _, bytes) =
        get(&f.state, &format!("/api/runs/{}/results.parquet", f.run_id)).await;
    assert_eq!(status, StatusCode::OK);
    let reader =
        parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(Bytes::from(bytes))
            .unwrap()
            .build()
            .unwrap();
    let batches: Vec<_> = reader.map(|b| b.unwrap()).collect();
    let rows: usize = batches.iter().map(|b| b.num_rows()).sum();
    assert_eq!(rows, 24);
    let schema = batches[0].schema();
    let names: Vec<&str> = schema.fields().iter().map(|f| f.name().as_str()).collect();
    assert_eq!(names.join(","), header);
    use arrow_schema::DataType;
    assert_eq!(
        schema.field_with_name("gamma").unwrap().data_type(),
        &DataType::Float64
    );
    assert_eq!(
        schema.field_with_name("seed").unwrap().data_type(),
        &DataType::Int64
    );
    assert_eq!(
        schema
            .field_with_name("variance_weighted")
            .unwrap()
            .data_type(),
        &DataType::Boolean
    );
    assert_eq!(
        schema.field_with_name("variant").unwrap().data_type(),
        &DataType::Utf8
    );

    // The job metrics: every job of the run once, runtimes only for jobs that ran.
    let (status, _, bytes) = get(&f.state, &format!("/api/runs/{}/jobs.csv", f.run_id)).await;
    assert_eq!(status, StatusCode::OK);
    let text = String::from_utf8(bytes).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next().unwrap(),
        "job_id,stage,scene,state,trials,num_leases,worker,runtime_seconds,cache_hit"
    );
    let jobs: Vec<&str> = lines.collect();
    let (_, _, body) = get(&f.state, &format!("/api/runs/{}", f.run_id)).await;
    let info: nrgs_schemas::api::RunInfo = serde_json::from_slice(&body).unwrap();
    assert_eq!(jobs.len() as u64, info.jobs.total());
    let evaluate = jobs
        .iter()
        .find(|l| l.contains(",evaluate,scene_a,") && l.contains("g3_l1_shared_s0"))
        .unwrap();
    assert!(
        !evaluate.contains(';'),
        "one trial per evaluate job: {evaluate}"
    );
    let regularize = jobs
        .iter()
        .find(|l| l.contains(",regularize,scene_a,") && l.contains("g3_l1_shared_s0"))
        .unwrap();
    assert!(
        regularize.ends_with(",0,,,false"),
        "never leased: {regularize}"
    );
    let (status, _, _) = get(&f.state, "/api/runs/run-nope/results.parquet").await;
    assert_eq!(status, StatusCode::NOT_FOUND);
}

/// A black `width` × `height` RGB PNG.
fn png_rgb8(width: u32, height: u32) -> Vec<u8> {
    let mut bytes = Vec::new();
    let mut encoder = png::Encoder::new(&mut bytes, width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().unwrap();
    writer
        .write_image_data(&vec![0u8; (width * height * 3) as usize])
        .unwrap();
    writer.finish().unwrap();
    bytes
}

/// Two seeds per setting: every grid cell, table cell, heatmap cell and the best are the
/// statistics over seeds recomputed here from the long results.
#[tokio::test]
async fn seeds_are_replicates_in_the_grid_the_best_the_tables_and_the_heatmaps() {
    use crate::test_support::fixture_with;
    use nrgs_schemas::api::{BestCell, GridCell, ResultRow};
    let f = fixture_with(&[0, 1]).await;
    let (_, _, body) = get(
        &f.state,
        &format!("/api/runs/{}/results?limit=100000", f.run_id),
    )
    .await;
    let rows: Vec<ResultRow> = serde_json::from_slice(&body).unwrap();
    let (_, _, body) = get(&f.state, &format!("/api/sweeps/{}/grid", f.run_id)).await;
    let grid: Vec<GridCell> = serde_json::from_slice(&body).unwrap();
    // baseline + 5 settings, each with miou and localization_accuracy.
    assert_eq!(grid.len(), 6 * 2, "{grid:#?}");
    let scene_value = |trial: &str, scene: &str, metric: &str| {
        rows.iter()
            .find(|r| {
                r.trial == trial && r.scene == scene && r.metric == metric && r.frame.is_none()
            })
            .map(|r| r.value)
            .unwrap()
    };
    let html = page(&f.state, &format!("/runs/{}", f.run_id)).await;
    for cell in &grid {
        if cell.trial == "baseline" {
            assert_eq!((cell.n, cell.num_seeds, cell.std), (1, 1, None));
            continue;
        }
        assert_eq!(cell.trials.len(), 2, "{cell:?}");
        assert_eq!(
            cell.trials.iter().map(|(s, _)| *s).collect::<Vec<_>>(),
            [0, 1]
        );
        // Per seed the mean over both scenes; then mean and sample std over the seeds.
        let per_seed: Vec<f64> = cell
            .trials
            .iter()
            .map(|(_, t)| {
                (scene_value(t, "scene_a", &cell.metric) + scene_value(t, "scene_b", &cell.metric))
                    / 2.0
            })
            .collect();
        let mean = (per_seed[0] + per_seed[1]) / 2.0;
        let std = ((per_seed[0] - mean).powi(2) + (per_seed[1] - mean).powi(2)).sqrt();
        assert!((cell.mean - mean).abs() < 1e-12, "{cell:?}");
        assert!((cell.std.unwrap() - std).abs() < 1e-12, "{cell:?}");
        assert_eq!((cell.n, cell.num_seeds, cell.num_scenes), (2, 2, 2));
        for scene in &cell.per_scene {
            let values: Vec<f64> = cell
                .trials
                .iter()
                .map(|(_, t)| scene_value(t, &scene.scene, &cell.metric))
                .collect();
            assert!((scene.stat.mean - (values[0] + values[1]) / 2.0).abs() < 1e-12);
        }
        // The run page's table shows the same mean in the setting's row.
        let table = format!("table-{}", cell.metric);
        let (_, shown) = cell_of(&html, &table, &cell.trial, "mean")
            .unwrap_or_else(|| panic!("no row {} in {table}", cell.trial));
        assert!((shown.parse::<f64>().unwrap() - mean).abs() < 1e-12);
    }
    // A row per setting, not per seed; the per-seed toggle has one per trial.
    assert!(cell_of(&html, "table-miou", "g3_l1_shared_s0", "mean").is_none());
    assert!(html.contains(" ± "), "the spread is shown");
    let each = page(&f.state, &format!("/runs/{}?seeds=each", f.run_id)).await;
    for trial in ["g3_l1_shared_s0", "g3_l1_shared_s1"] {
        let (_, shown) = cell_of(&each, "table-miou", trial, "scene_a").unwrap();
        assert_eq!(
            shown.parse::<f64>().unwrap(),
            scene_value(trial, "scene_a", "miou")
        );
    }
    let (status, _, _) = get(&f.state, &format!("/runs/{}?seeds=some", f.run_id)).await;
    assert_eq!(status, StatusCode::BAD_REQUEST);

    // The best by the mean over seeds; the second is the next mean.
    for metric in ["miou", "localization_accuracy"] {
        let (_, _, body) = get(
            &f.state,
            &format!("/api/sweeps/{}/best?metric={metric}", f.run_id),
        )
        .await;
        let best: BestCell = serde_json::from_slice(&body).unwrap();
        let mut ranked: Vec<&GridCell> = grid
            .iter()
            .filter(|c| c.metric == metric && c.trial != "baseline")
            .collect();
        ranked.sort_by(|a, b| b.mean.total_cmp(&a.mean));
        assert_eq!(best.best.trial, ranked[0].trial);
        assert_eq!(best.second.as_ref().unwrap().trial, ranked[1].trial);
        let spread = ranked[0].std.unwrap().max(ranked[1].std.unwrap());
        assert_eq!(
            best.within_one_std,
            (ranked[0].mean - ranked[1].mean).abs() <= spread
        );
    }

    // Heatmap cells: the setting's mean over seeds, its std and n.
    let sweep = page(&f.state, &format!("/runs/{}/sweep", f.run_id)).await;
    for cell in grid
        .iter()
        .filter(|c| c.variance_weighted == Some(true) && c.variant.as_deref() == Some("shared"))
    {
        let needle = format!(
            "data-trial=\"{}\" data-value=\"{}\" data-best=",
            cell.trial, cell.mean
        );
        assert!(sweep.contains(&needle), "missing {needle}");
        let needle = format!(
            "data-std=\"{}\" data-n=\"2\" data-seeds=\"2\" data-short=\"false\"",
            cell.std.unwrap()
        );
        assert!(sweep.contains(&needle), "missing {needle}");
    }
}

/// A seed missing a figure: the cell says n 1/2 and its mean is over the seed that has it.
#[tokio::test]
async fn a_setting_missing_a_seed_says_so() {
    use crate::test_support::fixture_with;
    use nrgs_schemas::api::GridCell;
    let f = fixture_with(&[0, 1]).await;
    sqlx::query(
        "DELETE FROM results WHERE job_id IN (SELECT job_id FROM trial_jobs \
         WHERE run_id = $1 AND trial = 'g0_l1_shared_s1')",
    )
    .bind(&f.run_id)
    .execute(f.state.pool.writes())
    .await
    .unwrap();
    let (_, _, body) = get(&f.state, &format!("/api/sweeps/{}/grid", f.run_id)).await;
    let grid: Vec<GridCell> = serde_json::from_slice(&body).unwrap();
    let cell = grid
        .iter()
        .find(|c| c.trial == "g0_l1_shared" && c.metric == "miou")
        .unwrap();
    assert_eq!((cell.n, cell.num_seeds, cell.std), (1, 2, None));
    let only = (value("g0_l1_shared_s0", "scene_a") + value("g0_l1_shared_s0", "scene_b")) / 2.0;
    assert!((cell.mean - only).abs() < 1e-12);
    let html = page(&f.state, &format!("/runs/{}", f.run_id)).await;
    assert!(html.contains("(n 1/2)"), "the short cell is marked");
    let sweep = page(&f.state, &format!("/runs/{}/sweep", f.run_id)).await;
    assert!(sweep.contains("data-short=\"true\""));
}

/// A made-up loss of (trial, scene, epoch): distinct per trial and scene, falling by epoch.
fn loss(trial: &str, scene: &str, epoch: u32) -> f64 {
    value(trial, scene) / f64::from(epoch + 1)
}

/// Every regularize job of the fixture's run committed with a 3-epoch training log.
async fn commit_training_logs(f: &crate::test_support::Fixture) {
    let jobs: Vec<(String, String, String)> = sqlx::query_as(
        "SELECT tj.trial, tj.scene, d.depends_on FROM trial_jobs tj \
         JOIN job_dependencies d ON d.job_id = tj.job_id JOIN jobs j ON j.id = d.depends_on \
         WHERE tj.run_id = $1 AND j.stage = 'regularize'",
    )
    .bind(&f.run_id)
    .fetch_all(&f.state.pool)
    .await
    .unwrap();
    assert!(!jobs.is_empty());
    for (trial, scene, job_id) in &jobs {
        let job = db::jobs::get(&f.state.pool, job_id).await.unwrap().unwrap();
        let spec: JobSpec = serde_json::from_str(&job.spec_json).unwrap();
        let log: Vec<serde_json::Value> = (0..3)
            .map(|epoch| {
                serde_json::json!({"epoch": epoch, "loss": loss(trial, scene, epoch),
                    "seconds": 0.1, "samples_per_second": 1000.0})
            })
            .collect();
        ArtifactWriter::begin(&f.state.store, spec.output.clone())
            .commit(CommitDetails {
                stage: Stage::Regularize,
                params: serde_json::json!({}),
                inputs: vec![],
                dataset_files: vec![],
                producing_job: Some(job_id.clone()),
                summary: serde_json::json!({"training_log": {"shared": log}}),
            })
            .await
            .unwrap();
        sqlx::query("UPDATE jobs SET state = 'succeeded' WHERE id = $1")
            .bind(job_id)
            .execute(f.state.pool.writes())
            .await
            .unwrap();
    }
}

#[tokio::test]
async fn training_curves_equal_the_manifests_logs() {
    use crate::test_support::fixture_with;
    use nrgs_schemas::api::TrainingCurves;
    let f = fixture_with(&[0, 1]).await;
    commit_training_logs(&f).await;
    // One job's curves over REST, exactly as its manifest has them.
    let job_id = db::runs::trial_job(&f.state.pool, &f.run_id, "g3_l1_shared_s1", "scene_b")
        .await
        .unwrap()
        .unwrap();
    let regularize: String = sqlx::query_scalar(
        "SELECT d.depends_on FROM job_dependencies d JOIN jobs j ON j.id = d.depends_on \
         WHERE d.job_id = $1 AND j.stage = 'regularize'",
    )
    .bind(&job_id)
    .fetch_one(&f.state.pool)
    .await
    .unwrap();
    let (status, _, body) = get(&f.state, &format!("/api/jobs/{regularize}/training")).await;
    assert_eq!(status, StatusCode::OK, "{}", String::from_utf8_lossy(&body));
    let curves: TrainingCurves = serde_json::from_slice(&body).unwrap();
    assert_eq!(curves.scene, "scene_b");
    let shared = &curves.models["shared"];
    assert_eq!(shared.len(), 3);
    for (epoch, point) in shared.iter().enumerate() {
        assert_eq!(point.epoch, epoch as u32);
        assert_eq!(point.loss, loss("g3_l1_shared_s1", "scene_b", epoch as u32));
    }
    // Not a regularize job, or not finished: 404 with the reason.
    let (status, _, body) = get(&f.state, &format!("/api/jobs/{job_id}/training")).await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    assert!(String::from_utf8_lossy(&body).contains("succeeded regularize jobs"));

    // The run page and the training page: per setting, per epoch the mean over seeds of the
    // mean over scenes, the band spanning the seeds.
    let summary = crate::summary::RunSummary::load(&f.state.pool, &f.run_id)
        .await
        .unwrap()
        .unwrap();
    let curves = crate::training::setting_curves(
        &f.state.pool,
        &f.state.store,
        &f.state.training,
        &summary,
        usize::MAX,
    )
    .await
    .unwrap()
    .unwrap();
    assert_eq!(curves.len(), 5, "every regularized setting");
    let curve = curves.iter().find(|c| c.setting == "g3_l1_shared").unwrap();
    assert_eq!(curve.seeds, 2);
    for point in &curve.points {
        let e = point.epoch as u32;
        let per_seed: Vec<f64> = ["g3_l1_shared_s0", "g3_l1_shared_s1"]
            .iter()
            .map(|t| (loss(t, "scene_a", e) + loss(t, "scene_b", e)) / 2.0)
            .collect();
        assert!((point.mean - (per_seed[0] + per_seed[1]) / 2.0).abs() < 1e-12);
        assert_eq!(point.low, per_seed[0].min(per_seed[1]));
        assert_eq!(point.high, per_seed[0].max(per_seed[1]));
    }
    for uri in [
        format!("/runs/{}", f.run_id),
        format!("/runs/{}/training", f.run_id),
    ] {
        let html = page(&f.state, &uri).await;
        let expected: Vec<String> = curve.points.iter().map(|p| p.mean.to_string()).collect();
        let needle = format!(
            "data-setting=\"g3_l1_shared\" data-seeds=\"2\" data-loss=\"{}\"",
            expected.join(" ")
        );
        assert!(html.contains(&needle), "{uri}: missing {needle}");
        assert!(html.contains("<polygon"), "{uri}: the seeds' band");
    }
    // The report has the figure and the table.
    let report = crate::report::Report::load(&f.state.pool, &f.state.store, &f.run_id, &[])
        .await
        .unwrap();
    let (md, figures) = report.render();
    assert!(md.contains("![training loss per epoch"), "{md}");
    let svg = &figures
        .iter()
        .find(|(name, _)| name == "training.svg")
        .unwrap()
        .1;
    assert!(svg.contains("data-setting=\"g3_l1_shared\""));
}
