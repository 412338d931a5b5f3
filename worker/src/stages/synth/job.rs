//! The synth stage: a coordinator job that generates one scene of a synthetic dataset (or the
//! dataset's text embeddings) into `datasets/`, then commits a manifest-only artifact that
//! records what it wrote. The scene's files are exactly those `nrgs-worker synth` writes.

use super::{run_synth_scene, run_synth_text_embeddings, scene_name};
use crate::stages::pipeline::{PipelineStage, StageJob, run_stage};
use crate::stages::{StageContext, StageError};
use nrgs_schemas::api::{InputRole, StageParams};
use nrgs_schemas::artifact::ArtifactLocation;
use nrgs_schemas::synth::{SynthTarget, SynthTask};
use nrgs_schemas::{DatasetName, Manifest, SceneName, Stage};
use nrgs_store::artifact::{ArtifactWriter, CommitDetails};

/// The synth stage: writes dataset files, reads no artifact.
pub struct Synth;

impl PipelineStage for Synth {
    const STAGE: Stage = Stage::Synth;
    const INPUTS: &'static [InputRole] = &[];
    type Params = SynthTask;

    fn params(params: &StageParams) -> Option<&SynthTask> {
        match params {
            StageParams::Synth(task) => Some(task.as_ref()),
            _ => None,
        }
    }

    fn job_params(task: &SynthTask) -> StageParams {
        StageParams::Synth(Box::new(task.clone()))
    }

    async fn produce(
        ctx: &StageContext,
        job: &StageJob<'_, SynthTask>,
    ) -> Result<Manifest, StageError> {
        produce_synth(ctx, job.dataset, job.scene, job.params, job.output.clone()).await
    }
}

/// Runs one synth job. A scene job must name its own scene (`scene_{index:03}`); the
/// text-embeddings job may name any scene of the dataset (the coordinator uses the first).
pub async fn run_synth_job(
    ctx: &StageContext,
    dataset: &DatasetName,
    scene: &SceneName,
    task: &SynthTask,
) -> Result<Manifest, StageError> {
    let job = StageJob::new::<Synth>(dataset, scene, task, Vec::new(), None)?;
    run_stage::<Synth>(ctx, &job).await
}

/// Generates what `task` names and commits the record of it at `location`.
async fn produce_synth(
    ctx: &StageContext,
    dataset: &DatasetName,
    scene: &SceneName,
    task: &SynthTask,
    location: ArtifactLocation,
) -> Result<Manifest, StageError> {
    let progress = |done: u64, total: u64, message: &str| {
        ctx.report(Stage::Synth, done, total, message);
    };
    ctx.check_cancelled()?;
    let summary = match task.target {
        SynthTarget::Scene(index) => {
            let expected = scene_name(index);
            if *scene != expected {
                return Err(StageError::bad_input(format!(
                    "synth job for scene index {index} names scene {scene}, expected {expected}"
                )));
            }
            let output =
                run_synth_scene(&ctx.store, dataset, &task.params, index, progress).await?;
            let mut summary = serde_json::to_value(&output.summary).expect("summary serializes");
            summary["num_files"] = output.num_files.into();
            summary["num_bytes"] = output.num_bytes.into();
            summary
        }
        SynthTarget::TextEmbeddings => {
            let num_queries =
                run_synth_text_embeddings(&ctx.store, dataset, &task.params, progress).await?;
            serde_json::json!({
                "text_embeddings": super::text_embeddings_key(dataset),
                "num_queries": num_queries,
            })
        }
    };
    ctx.check_cancelled()?;
    let outcome = ArtifactWriter::begin(&ctx.store, location)
        .commit(CommitDetails {
            stage: Stage::Synth,
            params: serde_json::to_value(task).expect("params serialize"),
            inputs: vec![],
            dataset_files: vec![],
            producing_job: ctx.producing_job.clone(),
            summary,
        })
        .await?;
    Ok(outcome.manifest().clone())
}
