//! Stage dispatch: runs the stage a [`JobSpec`] names, with the artifacts the coordinator
//! located for it, and checks the artifact lands where the coordinator expects (so a cache-key
//! drift between scheduler and stage is an error, not a silent miss). One match arm per stage.

use super::{StageContext, StageError, ingest, lift};
use crate::store::artifact::require_manifest;
use nrgs_schemas::api::{JobSpec, MetricRow, StageParams};
use nrgs_schemas::artifact::ArtifactLocation;
use nrgs_schemas::{Manifest, Stage};

/// The stages this build can run; the worker registers with them, and the coordinator only
/// leases it jobs of these. Add a stage here when its arm below lands.
pub const SUPPORTED_STAGES: &[Stage] = &[Stage::Ingest, Stage::Lift];

/// What a finished job hands back: its committed manifest and its metric rows.
#[derive(Debug, Clone, PartialEq)]
pub struct JobOutput {
    pub manifest: Manifest,
    pub metrics: Vec<MetricRow>,
}

/// Reads a committed input artifact the spec names for `role`.
async fn input(
    ctx: &StageContext,
    location: &Option<ArtifactLocation>,
    role: &str,
    spec: &JobSpec,
) -> Result<Manifest, StageError> {
    let location = location.as_ref().ok_or_else(|| {
        StageError::bad_input(format!(
            "job {} ({}) names no {role} input",
            spec.job_id, spec.stage
        ))
    })?;
    Ok(require_manifest(&ctx.store, location).await?)
}

/// The numbers of a manifest's summary, as scene-level metric rows.
pub fn summary_metrics(manifest: &Manifest) -> Vec<MetricRow> {
    let Some(summary) = manifest.summary.as_object() else {
        return Vec::new();
    };
    summary
        .iter()
        .filter_map(|(name, value)| {
            value.as_f64().map(|value| MetricRow {
                frame: None,
                query: None,
                metric: name.clone(),
                value,
            })
        })
        .collect()
}

/// Runs one job's stage.
pub async fn run_job(ctx: &StageContext, spec: &JobSpec) -> Result<JobOutput, StageError> {
    let manifest = match &spec.params {
        StageParams::Ingest(params) => {
            ingest::run_ingest(ctx, &spec.dataset, &spec.scene, params).await?
        }
        StageParams::Lift(params) => {
            let gaussians = input(ctx, &spec.inputs.gaussians, "gaussians", spec).await?;
            lift::run_lift(ctx, &gaussians, params).await?
        }
        // regularize: when `stages::regularize` lands in main, call
        // `regularize::run_regularize(ctx, &gaussians, &lifted, params)` here (inputs
        // `gaussians` and `lifted`) and add Stage::Regularize to SUPPORTED_STAGES.
        StageParams::Regularize(_)
        // evaluate: call `evaluate::run_evaluate(ctx, &gaussians, &lifted, &features,
        // spec.trial, params)` (inputs `gaussians`, `lifted`, `features`), return its metric
        // rows, and add Stage::Evaluate to SUPPORTED_STAGES.
        // synth: when a `Stage::Synth` (generate a synthetic scene into the store) joins
        // `StageParams`, its arm goes here, calling `synth::run_synth(ctx, ..)`.
        | StageParams::Evaluate(_) => {
            return Err(StageError::bad_input(format!(
                "this worker build has no {} stage (it runs {:?})",
                spec.params.stage(),
                SUPPORTED_STAGES
            )));
        }
    };
    if manifest.location != spec.output {
        return Err(StageError::bad_input(format!(
            "job {} committed {} but the coordinator expects {}: the stage and the scheduler \
             disagree on the cache key",
            spec.job_id,
            manifest.location.prefix(),
            spec.output.prefix()
        )));
    }
    let metrics = summary_metrics(&manifest);
    Ok(JobOutput { manifest, metrics })
}
