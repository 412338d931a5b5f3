//! The contracts that other processes and stored data depend on, pinned to their bytes: the
//! cache keys of every stage, the Arrow and Parquet schemas of every shard kind, and one REST
//! response of each kind. A refactor must leave every one of them unchanged; a deliberate
//! change of a contract re-blesses the golden files (`NRGS_BLESS=1 cargo test -p nrgs-tests
//! --test contracts`) and says so in its commit.
//!
//! The golden files are in `tests/golden/`. Values that differ between runs by design (clock
//! readings, random lease tokens and worker ids) are replaced by a placeholder before the
//! comparison; everything else is compared as text.

use axum::body::Body;
use axum::http::Request;
use http_body_util::BodyExt;
use nrgs_coordinator::app::app;
use nrgs_coordinator::config::Timings;
use nrgs_coordinator::state::AppState;
use nrgs_schemas::artifact::keys;
use nrgs_schemas::stage::{
    EvaluateParams, FeaturePrecision, IngestParams, LiftParams, RegularizeParams,
};
use nrgs_schemas::synth::{SynthParams, SynthTarget, SynthTask};
use nrgs_schemas::{DatasetName, SceneName};
use serde_json::{Value, json};
use std::path::PathBuf;
use tower::ServiceExt;

fn golden_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("golden")
        .join(name)
}

/// Compares `actual` with the golden file `name`, or writes it under `NRGS_BLESS=1`.
fn check_golden(name: &str, actual: &str) {
    let path = golden_path(name);
    if std::env::var_os("NRGS_BLESS").is_some() {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, actual).unwrap();
        return;
    }
    let expected = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!(
            "{}: {e} (bless with NRGS_BLESS=1 on a known-good tree)",
            path.display()
        )
    });
    if expected != actual {
        let first = expected
            .lines()
            .zip(actual.lines())
            .position(|(e, a)| e != a)
            .unwrap_or(expected.lines().count().min(actual.lines().count()));
        panic!(
            "{} changed at line {}:\n  golden: {:?}\n  now:    {:?}\n(a contract changed: \
             if on purpose, re-bless with NRGS_BLESS=1 and say so in the commit)",
            path.display(),
            first + 1,
            expected.lines().nth(first),
            actual.lines().nth(first)
        );
    }
}

#[test]
fn cache_keys_are_pinned() {
    let dataset = DatasetName::new("pin-dataset").unwrap();
    let scene = SceneName::new("scene_000").unwrap();
    let synth_scene = keys::synth(
        &dataset,
        &scene,
        &SynthTask {
            params: SynthParams::default(),
            target: SynthTarget::Scene(0),
        },
    );
    let synth_text = keys::synth(
        &dataset,
        &scene,
        &SynthTask {
            params: SynthParams::default(),
            target: SynthTarget::TextEmbeddings,
        },
    );
    let ingest = keys::ingest(&dataset, &scene, &IngestParams::default(), None);
    let lift = keys::lift(&ingest, &LiftParams::default(), None);
    // A registered dataset's keys carry the digest of the files each stage reads.
    let digest = "0123456789abcdef".repeat(4);
    let ingest_files = keys::ingest(&dataset, &scene, &IngestParams::default(), Some(&digest));
    let lift_files = keys::lift(&ingest_files, &LiftParams::default(), Some(&digest));
    let regularize = keys::regularize(&ingest, &lift, &RegularizeParams::default());
    let tuned = RegularizeParams {
        gamma: 0.5,
        lambda_cos: 2.0,
        seed: 7,
        ..Default::default()
    };
    let regularize_tuned = keys::regularize(&ingest, &lift, &tuned);
    let evaluate_baseline = keys::evaluate(
        &dataset,
        &scene,
        &ingest,
        &lift,
        &lift,
        &EvaluateParams::default(),
        None,
    );
    let evaluate_files = keys::evaluate(
        &dataset,
        &scene,
        &ingest_files,
        &lift_files,
        &lift_files,
        &EvaluateParams::default(),
        Some(&digest),
    );
    let evaluate_trial = keys::evaluate(
        &dataset,
        &scene,
        &ingest,
        &lift,
        &regularize,
        &EvaluateParams::default(),
        None,
    );
    let pinned = json!({
        "synth_scene": synth_scene.as_str(),
        "synth_text_embeddings": synth_text.as_str(),
        "ingest": ingest.as_str(),
        "lift": lift.as_str(),
        "ingest_with_files": ingest_files.as_str(),
        "lift_with_files": lift_files.as_str(),
        "evaluate_baseline_with_files": evaluate_files.as_str(),
        "regularize_default": regularize.as_str(),
        "regularize_tuned": regularize_tuned.as_str(),
        "regularize_tuned_trial_name": tuned.trial_name(),
        "evaluate_baseline": evaluate_baseline.as_str(),
        "evaluate_trial": evaluate_trial.as_str(),
    });
    check_golden(
        "cache_keys.json",
        &(serde_json::to_string_pretty(&pinned).unwrap() + "\n"),
    );
}

#[test]
fn arrow_and_parquet_schemas_are_pinned() {
    use nrgs_schemas::arrow;
    let schemas = [
        ("gaussians", arrow::gaussians_schema()),
        (
            "lifted_f16",
            arrow::lifted_schema(512, FeaturePrecision::F16),
        ),
        (
            "lifted_f32",
            arrow::lifted_schema(512, FeaturePrecision::F32),
        ),
        (
            "regularized_f16",
            arrow::regularized_schema(512, FeaturePrecision::F16),
        ),
        ("metrics", arrow::metrics_schema()),
        ("text_embeddings", arrow::text_embeddings_schema(512)),
    ];
    let mut arrow_json = serde_json::Map::new();
    let mut parquet_text = String::new();
    for (name, schema) in &schemas {
        arrow_json.insert(name.to_string(), serde_json::to_value(schema).unwrap());
        let descriptor = parquet::arrow::ArrowSchemaConverter::new()
            .convert(schema)
            .unwrap();
        let mut printed = Vec::new();
        parquet::schema::printer::print_schema(&mut printed, descriptor.root_schema());
        parquet_text += &format!("# {name}\n{}\n", String::from_utf8(printed).unwrap());
    }
    check_golden(
        "arrow_schemas.json",
        &(serde_json::to_string_pretty(&Value::Object(arrow_json)).unwrap() + "\n"),
    );
    check_golden("parquet_schemas.txt", &parquet_text);
}

const TOKEN: &str = "pin-token-0123456789";

/// Keys whose values are clock readings or random by design.
fn is_volatile(key: &str) -> bool {
    key.ends_with("_ms") && key != "lease_ms" && key != "heartbeat_ms"
        || key == "lease_token"
        || key == "worker_id"
        || key == "committed_at"
        || key == "age_seconds"
}

/// A worker id: `worker-` and 16 random hex digits.
fn is_worker_id(text: &str) -> bool {
    text.strip_prefix("worker-")
        .is_some_and(|rest| rest.len() == 16 && rest.bytes().all(|b| b.is_ascii_hexdigit()))
}

/// The response with its volatile values replaced by a placeholder.
fn mask(value: &mut Value, volatile_strings: &[String]) {
    match value {
        Value::Object(map) => {
            for (key, item) in map.iter_mut() {
                if is_volatile(key) && !item.is_null() {
                    *item = Value::String("<volatile>".into());
                } else {
                    mask(item, volatile_strings);
                }
            }
        }
        Value::Array(items) => items.iter_mut().for_each(|i| mask(i, volatile_strings)),
        Value::String(text) if is_worker_id(text) => *text = "<volatile>".into(),
        Value::String(text) => {
            for volatile in volatile_strings {
                if text.contains(volatile.as_str()) {
                    *text = text.replace(volatile.as_str(), "<volatile>");
                }
            }
        }
        _ => {}
    }
}

struct Recorder {
    state: AppState,
    transcript: String,
    volatile: Vec<String>,
    /// Whether answers go into the transcript.
    recording: bool,
}

impl Recorder {
    async fn call(&mut self, method: &str, uri: &str, body: Option<Value>) -> Value {
        self.call_as(method, uri, body, Some(TOKEN)).await
    }

    /// Sends one request in-process and appends the masked answer to the transcript.
    async fn call_as(
        &mut self,
        method: &str,
        uri: &str,
        body: Option<Value>,
        token: Option<&str>,
    ) -> Value {
        let mut request = Request::builder()
            .method(method)
            .uri(uri)
            .header("content-type", "application/json");
        if let Some(token) = token {
            request = request.header("authorization", format!("Bearer {token}"));
        }
        let body_text = body.as_ref().map(|b| b.to_string()).unwrap_or_default();
        let response = app(self.state.clone())
            .oneshot(request.body(Body::from(body_text)).unwrap())
            .await
            .unwrap();
        let status = response.status().as_u16();
        let content_type = response
            .headers()
            .get("content-type")
            .map(|v| v.to_str().unwrap().to_string())
            .unwrap_or_default();
        let bytes = response.into_body().collect().await.unwrap().to_bytes();
        let text = String::from_utf8_lossy(&bytes).into_owned();
        let parsed: Value = serde_json::from_str(&text).unwrap_or(Value::Null);
        let shown = if parsed.is_null() {
            let mut text = text.clone();
            for volatile in &self.volatile {
                text = text.replace(volatile.as_str(), "<volatile>");
            }
            text
        } else {
            let mut masked = parsed.clone();
            mask(&mut masked, &self.volatile);
            serde_json::to_string_pretty(&masked).unwrap()
        };
        if self.recording {
            self.transcript += &format!("## {method} {uri}\n{status} {content_type}\n{shown}\n\n");
        }
        parsed
    }
}

/// A completion is accepted once its manifest is in the store; the transcript is of the
/// protocol, not of a worker, so a placeholder manifest stands for the committed artifact.
async fn put_manifest(state: &AppState, key: &str) {
    state
        .store
        .put(key, bytes::Bytes::from_static(b"{}"))
        .await
        .unwrap();
}

#[tokio::test]
async fn rest_responses_are_pinned() {
    let dir = tempfile::tempdir().unwrap();
    let pool = nrgs_coordinator::db::open(&dir.path().join("pin.db").display().to_string())
        .await
        .unwrap();
    let state = AppState::new(
        pool,
        Timings::for_tests(60_000),
        TOKEN,
        nrgs_store::Store::open("memory://").unwrap(),
    );
    let mut rec = Recorder {
        state,
        transcript: String::new(),
        volatile: Vec::new(),
        recording: true,
    };

    // Datasets.
    rec.call(
        "POST",
        "/api/datasets",
        Some(json!({"name": "pin", "scenes": ["scene_a", "scene_b"]})),
    )
    .await;
    rec.call("GET", "/api/datasets", None).await;
    rec.call("GET", "/api/datasets/pin/scenes", None).await;
    rec.call(
        "POST",
        "/api/datasets/synth",
        Some(json!({"name": "pin-synth", "scenes": 1, "params": {"preset": "tiny"}})),
    )
    .await;

    // A sweep over 2 gamma values plus the baseline.
    let created = rec
        .call(
            "POST",
            "/api/sweeps",
            Some(json!({"dataset": "pin", "grid": {"gamma": [0, 3], "lambda_cos": [1]}})),
        )
        .await;
    let run = created["run_id"].as_str().unwrap().to_string();
    rec.call("GET", "/api/runs", None).await;
    rec.call("GET", &format!("/api/runs/{run}"), None).await;
    rec.call("GET", "/api/jobs?stage=ingest", None).await;

    // A worker leases, heartbeats and completes the ingest of scene_a, then fails the other.
    let worker = rec
        .call(
            "POST",
            "/api/workers",
            Some(json!({"name": "pin-worker", "threads": 1,
                        "stages": ["ingest", "lift", "regularize", "evaluate"]})),
        )
        .await;
    let worker_id = worker["id"].as_str().unwrap().to_string();
    rec.volatile.push(worker_id.clone());
    rec.call("GET", "/api/workers", None).await;
    let lease = rec
        .call(
            "POST",
            "/api/leases",
            Some(json!({"worker_id": worker_id, "wait_ms": 0})),
        )
        .await;
    let job = lease["lease"]["job"]["job_id"]
        .as_str()
        .unwrap()
        .to_string();
    let token = lease["lease"]["lease_token"].as_str().unwrap().to_string();
    rec.volatile.push(token.clone());
    let manifest_key = format!(
        "artifacts/pin/{}/gaussians/{}/manifest.json",
        lease["lease"]["job"]["scene"].as_str().unwrap(),
        lease["lease"]["job"]["output"]["cache_key"]
            .as_str()
            .unwrap()
    );
    rec.call(
        "POST",
        &format!("/api/jobs/{job}/heartbeat"),
        Some(json!({"lease_token": token, "done": 1, "total": 4, "message": "reading"})),
    )
    .await;
    put_manifest(&rec.state, &manifest_key).await;
    rec.call(
        "POST",
        &format!("/api/jobs/{job}/complete"),
        Some(json!({"lease_token": token, "manifest_key": manifest_key,
                    "metrics": [{"metric": "num_gaussians", "value": 1000.0}]})),
    )
    .await;
    rec.call("GET", &format!("/api/jobs/{job}"), None).await;
    let second = rec
        .call(
            "POST",
            "/api/leases",
            Some(json!({"worker_id": worker_id, "wait_ms": 0})),
        )
        .await;
    let second_job = second["lease"]["job"]["job_id"]
        .as_str()
        .unwrap()
        .to_string();
    let second_token = second["lease"]["lease_token"].as_str().unwrap().to_string();
    rec.volatile.push(second_token.clone());
    rec.call(
        "POST",
        &format!("/api/jobs/{second_job}/release"),
        Some(json!({"lease_token": second_token})),
    )
    .await;
    let third = rec
        .call(
            "POST",
            "/api/leases",
            Some(json!({"worker_id": worker_id, "wait_ms": 0})),
        )
        .await;
    let third_job = third["lease"]["job"]["job_id"]
        .as_str()
        .unwrap()
        .to_string();
    let third_token = third["lease"]["lease_token"].as_str().unwrap().to_string();
    rec.volatile.push(third_token.clone());
    rec.call(
        "POST",
        &format!("/api/jobs/{third_job}/fail"),
        Some(json!({"lease_token": third_token, "error": "bad input: pinned", "retryable": false})),
    )
    .await;

    rec.call("POST", &format!("/api/jobs/{third_job}/retry"), None)
        .await;

    // The worker runs every job of the run; evaluations report figures that differ by trial.
    rec.recording = false;
    let mut num_evaluations = 0;
    loop {
        let lease = rec
            .call(
                "POST",
                "/api/leases",
                Some(json!({"worker_id": worker_id, "wait_ms": 0})),
            )
            .await;
        if lease["lease"].is_null() {
            break;
        }
        let job = &lease["lease"]["job"];
        let id = job["job_id"].as_str().unwrap().to_string();
        let token = lease["lease"]["lease_token"].as_str().unwrap().to_string();
        let manifest_key = format!(
            "artifacts/pin/{}/{}/{}/manifest.json",
            job["scene"].as_str().unwrap(),
            job["output"]["kind"].as_str().unwrap(),
            job["output"]["cache_key"].as_str().unwrap()
        );
        let metrics = if job["stage"] == "evaluate" {
            num_evaluations += 1;
            let figure = 0.125 * f64::from(num_evaluations);
            json!([
                {"metric": "miou", "value": figure},
                {"metric": "localization_accuracy", "value": 1.0 - figure},
                {"metric": "num_pairs", "value": 2.0},
                {"frame": "frame_00001", "query": "mug", "metric": "iou", "value": figure},
                {"frame": "frame_00001", "query": "mug", "metric": "hit", "value": 1.0},
            ])
        } else {
            json!([{"metric": "num_gaussians", "value": 1000.0}])
        };
        put_manifest(&rec.state, &manifest_key).await;
        rec.call(
            "POST",
            &format!("/api/jobs/{id}/complete"),
            Some(json!({"lease_token": token, "manifest_key": manifest_key, "metrics": metrics})),
        )
        .await;
    }
    rec.recording = true;
    assert_eq!(num_evaluations, 6, "3 trials x 2 scenes");

    // Results, sweeps and exports.
    rec.call("GET", &format!("/api/runs/{run}"), None).await;
    rec.call("GET", &format!("/api/runs/{run}/results"), None)
        .await;
    rec.call(
        "GET",
        &format!("/api/results?run={run}&scene=scene_a&metric=miou"),
        None,
    )
    .await;
    rec.call("GET", &format!("/api/runs/{run}/results.csv"), None)
        .await;
    rec.call(
        "GET",
        &format!("/api/results.csv?run={run}&metric=miou"),
        None,
    )
    .await;
    rec.call("GET", &format!("/api/sweeps/{run}/grid"), None)
        .await;
    rec.call("GET", &format!("/api/sweeps/{run}/best"), None)
        .await;
    rec.call(
        "GET",
        &format!("/api/sweeps/{run}/best?metric=localization_accuracy"),
        None,
    )
    .await;
    rec.call("GET", "/api/jobs?state=succeeded&stage=evaluate", None)
        .await;

    // A second run, cancelled while it waits.
    let second_run = rec
        .call(
            "POST",
            "/api/runs",
            Some(json!({"dataset": "pin", "trials": [{"params": {"gamma": 1}}]})),
        )
        .await;
    let second_run = second_run["run_id"].as_str().unwrap().to_string();
    rec.call("POST", &format!("/api/runs/{second_run}/cancel"), None)
        .await;
    rec.call("GET", &format!("/api/runs/{second_run}"), None)
        .await;
    rec.call("GET", "/metrics", None).await;

    // Errors of each kind.
    rec.call_as("GET", "/api/runs", None, None).await;
    rec.call_as("GET", "/api/runs", None, Some("wrong-token-0123456789"))
        .await;
    rec.call("GET", "/api/runs/no-such-run", None).await;
    rec.call(
        "POST",
        "/api/runs",
        Some(json!({"dataset": "pin", "sceens": "all"})),
    )
    .await;
    rec.call(
        "POST",
        "/api/datasets/synth",
        Some(json!({"name": "pin", "scenes": 1})),
    )
    .await;
    rec.call(
        "POST",
        &format!("/api/jobs/{job}/heartbeat"),
        Some(json!({"lease_token": "stale-token"})),
    )
    .await;
    rec.call("GET", "/healthz", None).await;

    check_golden("rest_responses.txt", &rec.transcript);

    // The OpenAPI document is the contract of every route.
    let mut openapi = Recorder {
        state: rec.state.clone(),
        transcript: String::new(),
        volatile: Vec::new(),
        recording: true,
    };
    openapi.call("GET", "/api/openapi.json", None).await;
    check_golden("openapi.txt", &openapi.transcript);
}
