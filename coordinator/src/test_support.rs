//! Fixtures the coordinator's tests share: a registered dataset, a run request from JSON, and
//! a database holding a finished sweep with made-up figures, with a way to GET a page of it.

use crate::app::app;
use crate::config::Timings;
use crate::db::Pool;
use crate::db::{self, open_temp};
use crate::scheduler;
use crate::state::AppState;
use axum::body::Body;
use axum::http::{Request, StatusCode};
use http_body_util::BodyExt;
use nrgs_schemas::api::{MetricRow, RunRequest};
use tower::ServiceExt;

/// Registers `dataset` with `scenes`.
pub(crate) async fn register(pool: &Pool, dataset: &str, scenes: &[&str]) {
    let mut tx = crate::db::begin_write(pool).await.unwrap();
    db::datasets::insert_dataset(&mut tx, dataset, Default::default(), 0)
        .await
        .unwrap();
    for scene in scenes {
        db::datasets::insert_scene(&mut tx, dataset, scene)
            .await
            .unwrap();
    }
    tx.commit().await.unwrap();
}

pub(crate) fn request(json: serde_json::Value) -> RunRequest {
    serde_json::from_value(json).unwrap()
}

pub(crate) const TOKEN: &str = "test-token-123";
pub(crate) const EVIL: &str = "<script>alert(1)</script>";

pub(crate) struct Fixture {
    pub(crate) _dir: tempfile::TempDir,
    pub(crate) state: AppState,
    pub(crate) run_id: String,
}

/// A run over two scenes: the baseline, a 2 × 2 grid and one equal-weights trial, with
/// made-up scene figures `value(trial, scene)` and per-pair rows whose query is [`EVIL`].
pub(crate) async fn fixture() -> Fixture {
    fixture_with(&[0]).await
}

/// [`fixture`] with each setting run under `seeds` (each seed its own trial and figures).
pub(crate) async fn fixture_with(seeds: &[u64]) -> Fixture {
    let (dir, pool) = open_temp().await;
    let store_dir = dir.path().join("store");
    std::fs::create_dir_all(&store_dir).unwrap();
    let mut state = AppState::new(
        pool.clone(),
        Timings::for_tests(60_000),
        TOKEN,
        nrgs_store::Store::open(store_dir.to_str().unwrap()).unwrap(),
    );
    state.open_reads = true;
    register(&pool, "synth", &["scene_a", "scene_b"]).await;
    let created = scheduler::submit(
        &pool,
        &state.store,
        &request(serde_json::json!({
            "dataset": "synth",
            "grid": {"gamma": [0, 3], "lambda_cos": [0.5, 1]},
            "trials": [{"params": {"gamma": 3, "lambda_cos": 1, "variance_weighted": false}}],
            "seeds": seeds,
        })),
        3,
    )
    .await
    .unwrap();
    let mut tx = crate::db::begin_write(&pool).await.unwrap();
    let trial_jobs: Vec<(String, String, String)> =
        sqlx::query_as("SELECT trial, scene, job_id FROM trial_jobs WHERE run_id = $1")
            .bind(&created.run_id)
            .fetch_all(&mut **tx)
            .await
            .unwrap();
    for (trial, scene, job) in &trial_jobs {
        let rows = vec![
            MetricRow {
                frame: None,
                query: None,
                metric: "miou".into(),
                value: value(trial, scene),
            },
            MetricRow {
                frame: None,
                query: None,
                metric: "localization_accuracy".into(),
                value: 1.0 - value(trial, scene),
            },
            MetricRow {
                frame: Some("frame_00001".into()),
                query: Some(EVIL.into()),
                metric: "iou".into(),
                value: 0.25,
            },
        ];
        db::results::insert_metrics(&mut tx, job, scene, &rows)
            .await
            .unwrap();
    }
    tx.commit().await.unwrap();
    Fixture {
        _dir: dir,
        state,
        run_id: created.run_id,
    }
}

/// A made-up figure per (trial, scene), distinct across trials.
pub(crate) fn value(trial: &str, scene: &str) -> f64 {
    let t = trial.bytes().map(u64::from).sum::<u64>() % 97;
    let s = if scene == "scene_a" { 0.0 } else { 0.01 };
    0.3 + t as f64 / 200.0 + s
}

pub(crate) async fn get(state: &AppState, uri: &str) -> (StatusCode, String, Vec<u8>) {
    let response = app(state.clone())
        .oneshot(Request::get(uri).body(Body::empty()).unwrap())
        .await
        .unwrap();
    let status = response.status();
    let content_type = response
        .headers()
        .get("content-type")
        .map(|v| v.to_str().unwrap().to_string())
        .unwrap_or_default();
    let bytes = response
        .into_body()
        .collect()
        .await
        .unwrap()
        .to_bytes()
        .to_vec();
    (status, content_type, bytes)
}
