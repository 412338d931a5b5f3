//! The synth stage as coordinator jobs: one job per scene plus the text-embeddings job give
//! the same bytes as `nrgs-worker synth`, in any order, and the scene reads back through
//! ingest.

use super::*;
use crate::stages::StageContext;
use crate::stages::dispatch::run_job;
use crate::stages::synth::job::run_synth_job;
use nrgs_schemas::api::{JobInputs, JobSpec, StageParams};
use nrgs_schemas::stage::IngestParams;
use nrgs_schemas::synth::{SynthTarget, SynthTask};

/// Where the synth job of `task` commits, by the plan's rule.
fn synth_location(
    dataset: &DatasetName,
    scene: &SceneName,
    task: &SynthTask,
) -> nrgs_schemas::ArtifactLocation {
    nrgs_schemas::plan::output(
        dataset,
        scene,
        &StageParams::Synth(Box::new(task.clone())),
        &JobInputs::default(),
        None,
    )
    .unwrap()
}

fn two_scenes() -> SynthParams {
    SynthParams {
        num_scenes: 2,
        num_gaussians: Some(3000),
        num_train_views: Some(4),
        num_test_views: Some(2),
        width: Some(64),
        height: Some(48),
        ..small_params(5)
    }
}

fn task(params: &SynthParams, target: SynthTarget) -> SynthTask {
    SynthTask {
        params: params.clone(),
        target,
    }
}

#[test]
fn scene_jobs_and_the_embeddings_job_equal_the_cli_output() {
    let params = two_scenes();
    let (cli_store, _) = generate(&params);
    let cli = files(&cli_store);

    let store = Store::open("memory://").unwrap();
    let ctx = StageContext::new(store.clone());
    let dataset = dataset();
    // One scene alone: exactly the CLI's files of that scene, nothing else.
    let second = task(&params, SynthTarget::Scene(1));
    let manifest = block_on(run_synth_job(&ctx, &dataset, &scene_name(1), &second)).unwrap();
    assert_eq!(
        manifest.location,
        synth_location(&dataset, &scene_name(1), &second)
    );
    let prefix = "datasets/synth-test/scene_001/";
    let expected: BTreeMap<_, _> = cli
        .iter()
        .filter(|(key, _)| key.starts_with(prefix))
        .map(|(key, bytes)| (key.clone(), bytes.clone()))
        .collect();
    assert!(!expected.is_empty());
    assert_eq!(files(&store), expected, "scene 1 alone");
    assert_eq!(manifest.summary["scene"], "scene_001");
    assert!(manifest.summary["num_files"].as_u64().unwrap() as usize == expected.len());

    // The rest, embeddings before scene 0, and the embeddings job twice (put-if-absent).
    let embeddings = task(&params, SynthTarget::TextEmbeddings);
    for _ in 0..2 {
        let manifest =
            block_on(run_synth_job(&ctx, &dataset, &scene_name(0), &embeddings)).unwrap();
        assert!(manifest.summary["num_queries"].as_u64().unwrap() > 0);
    }
    let first = task(&params, SynthTarget::Scene(0));
    block_on(run_synth_job(&ctx, &dataset, &scene_name(0), &first)).unwrap();
    assert_eq!(files(&store), cli, "the whole dataset");

    // A scene job naming the wrong scene is refused.
    let error = block_on(run_synth_job(&ctx, &dataset, &scene_name(0), &second)).unwrap_err();
    assert!(error.to_string().contains("expected scene_001"), "{error}");
}

#[test]
fn embeddings_of_other_params_are_refused() {
    let params = two_scenes();
    let (store, _) = generate(&params);
    let other = SynthParams {
        seed: 6,
        ..params.clone()
    };
    let ctx = StageContext::new(store);
    let error = block_on(run_synth_job(
        &ctx,
        &dataset(),
        &scene_name(0),
        &task(&other, SynthTarget::TextEmbeddings),
    ))
    .unwrap_err();
    assert!(error.to_string().contains("other contents"), "{error}");
}

#[test]
fn a_dispatched_synth_job_writes_a_scene_ingest_reads() {
    let params = SynthParams {
        num_scenes: 1,
        ..two_scenes()
    };
    let store = Store::open("memory://").unwrap();
    let ctx = StageContext::new(store.clone());
    let dataset = dataset();
    let scene = scene_name(0);
    let synth = task(&params, SynthTarget::Scene(0));
    let spec = JobSpec {
        job_id: "synth-test".into(),
        stage: nrgs_schemas::Stage::Synth,
        dataset: dataset.clone(),
        scene: scene.clone(),
        params: StageParams::Synth(Box::new(synth.clone())),
        inputs: JobInputs::default(),
        output: synth_location(&dataset, &scene, &synth),
        trial: None,
        files: None,
    };
    let output = block_on(run_job(&ctx, &spec)).unwrap();
    assert_eq!(output.manifest.stage, nrgs_schemas::Stage::Synth);
    assert!(
        output
            .metrics
            .iter()
            .any(|row| row.metric == "num_gaussians" && row.value == 3000.0),
        "{:?}",
        output.metrics
    );
    let keys: Vec<String> = files(&store).into_keys().collect();
    for file in [
        "point_cloud.ply",
        "sparse/0/cameras.bin",
        "sparse/0/images.bin",
        "test.txt",
    ] {
        let key = format!("datasets/synth-test/scene_000/{file}");
        assert!(keys.contains(&key), "{key}");
    }
    assert!(
        keys.iter()
            .any(|k| k.contains("/language_features/") && k.ends_with("_f.npy"))
    );
    assert!(
        keys.iter()
            .any(|k| k.contains("/label/") && k.ends_with(".json"))
    );
    let gaussians = block_on(crate::stages::ingest::run_ingest(
        &ctx,
        &dataset,
        &scene,
        &IngestParams::default(),
    ))
    .unwrap();
    assert_eq!(gaussians.summary["num_gaussians"], 3000);
    assert_eq!(gaussians.summary["num_test_views"], 2);
}
