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
fn cell<'a>(html: &'a str, table: &str, trial: &str, column: &str) -> Option<(&'a str, &'a str)> {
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
        for scene in ["scene_a", "scene_b"] {
            let (_, shown) = cell(&html, "table-miou", &trial.name, scene)
                .unwrap_or_else(|| panic!("no cell for {} {scene}", trial.name));
            assert_eq!(shown.parse::<f64>().unwrap(), value(&trial.name, scene));
            let (_, shown) =
                cell(&html, "table-localization_accuracy", &trial.name, scene).unwrap();
            assert_eq!(
                shown.parse::<f64>().unwrap(),
                1.0 - value(&trial.name, scene)
            );
        }
        let mean = (value(&trial.name, "scene_a") + value(&trial.name, "scene_b")) / 2.0;
        let (_, shown) = cell(&html, "table-miou", &trial.name, "mean").unwrap();
        assert!((shown.parse::<f64>().unwrap() - mean).abs() < 1e-12);
        means.push((mean, trial.name.clone()));
    }
    // Best bold, second underlined (in the mean column).
    means.sort_by(|a, b| b.0.total_cmp(&a.0));
    assert_eq!(
        cell(&html, "table-miou", &means[0].1, "mean").unwrap().0,
        "best"
    );
    assert_eq!(
        cell(&html, "table-miou", &means[1].1, "mean").unwrap().0,
        "second"
    );
    assert_eq!(
        cell(&html, "table-miou", &means[2].1, "mean").unwrap().0,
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
    let grid = db::results::grid(&f.state.pool, &f.run_id).await.unwrap();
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
            "data-gamma=\"{gamma}\" data-lambda-cos=\"{}\" data-trial=\"{}\" data-value=\"{}\"",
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
        },
    )
    .await
    .unwrap();
    // A job error and a progress message (both a worker's free text) carrying markup.
    sqlx::query("UPDATE jobs SET error = ?, progress_message = ? WHERE stage = 'ingest'")
        .bind(format!("bad input {EVIL}"))
        .bind(format!("reading {EVIL}"))
        .execute(&f.state.pool)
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
            producing_job: Some(job_id.clone()),
            summary: serde_json::to_value(&evaluation).unwrap(),
        })
        .await
        .unwrap();
    sqlx::query("UPDATE jobs SET state = 'succeeded' WHERE id = ?")
        .bind(&job_id)
        .execute(&f.state.pool)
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
    assert_eq!(
        lines.next().unwrap(),
        "run_id,trial,scene,frame,query,iou,localization_accuracy,miou"
    );
    // 6 trials × 2 scenes × (scene row + one pair row).
    assert_eq!(lines.clone().count(), 24);
    let baseline_a = lines
        .find(|l| l.contains(",baseline,scene_a,,,"))
        .unwrap()
        .to_string();
    let v = value("baseline", "scene_a");
    assert_eq!(
        baseline_a,
        format!("{},baseline,scene_a,,,,{},{}", f.run_id, 1.0 - v, v)
    );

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
    assert_eq!(
        names,
        [
            "run_id",
            "trial",
            "scene",
            "frame",
            "query",
            "iou",
            "localization_accuracy",
            "miou"
        ]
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
