//! Stage dispatch: runs the stage a [`JobSpec`] names, with the artifacts the coordinator
//! located for it, and checks the artifact lands where the coordinator expects (so a cache-key
//! drift between scheduler and stage is an error, not a silent miss). One match arm per stage.

use super::{StageContext, StageError, evaluate, ingest, lift, regularize, synth};
use crate::store::artifact::require_manifest;
use nrgs_schemas::api::{JobSpec, MetricRow, StageParams};
use nrgs_schemas::artifact::ArtifactLocation;
use nrgs_schemas::{Manifest, Stage};

/// The stages this build can run; the worker registers with them, and the coordinator only
/// leases it jobs of these. Add a stage here when its arm below lands.
pub const SUPPORTED_STAGES: &[Stage] = &[
    Stage::Synth,
    Stage::Ingest,
    Stage::Lift,
    Stage::Regularize,
    Stage::Evaluate,
];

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
        StageParams::Synth(task) => {
            synth::job::run_synth_job(ctx, &spec.dataset, &spec.scene, task).await?
        }
        StageParams::Ingest(params) => {
            ingest::run_ingest(ctx, &spec.dataset, &spec.scene, params).await?
        }
        StageParams::Lift(params) => {
            let gaussians = input(ctx, &spec.inputs.gaussians, "gaussians", spec).await?;
            lift::run_lift(ctx, &gaussians, params).await?
        }
        StageParams::Regularize(params) => {
            let gaussians = input(ctx, &spec.inputs.gaussians, "gaussians", spec).await?;
            let lifted = input(ctx, &spec.inputs.lifted, "lifted", spec).await?;
            regularize::run_regularize(ctx, &gaussians, &lifted, params).await?
        }
        StageParams::Evaluate(params) => {
            let gaussians = input(ctx, &spec.inputs.gaussians, "gaussians", spec).await?;
            let lifted = input(ctx, &spec.inputs.lifted, "lifted", spec).await?;
            let features = input(ctx, &spec.inputs.features, "features", spec).await?;
            let trial = spec.trial.as_deref().unwrap_or(evaluate::BASELINE_TRIAL);
            let manifest =
                evaluate::run_evaluate(ctx, &gaussians, &lifted, &features, trial, params).await?;
            check_output(spec, &manifest)?;
            let metrics = evaluation_metrics(&manifest)?;
            return Ok(JobOutput { manifest, metrics });
        }
    };
    check_output(spec, &manifest)?;
    let metrics = summary_metrics(&manifest);
    Ok(JobOutput { manifest, metrics })
}

/// The committed artifact must be the one the coordinator scheduled.
fn check_output(spec: &JobSpec, manifest: &Manifest) -> Result<(), StageError> {
    if manifest.location != spec.output {
        return Err(StageError::bad_input(format!(
            "job {} committed {} but the coordinator expects {}: the stage and the scheduler \
             disagree on the cache key",
            spec.job_id,
            manifest.location.prefix(),
            spec.output.prefix()
        )));
    }
    Ok(())
}

/// An evaluation's metric rows: the scene figures (`miou`, `localization_accuracy`,
/// `num_pairs`) and per (frame, query) `iou` and `hit`.
pub fn evaluation_metrics(manifest: &Manifest) -> Result<Vec<MetricRow>, StageError> {
    let evaluation = evaluate::scene_evaluation(manifest)?;
    let scene = |metric: &str, value: f64| MetricRow {
        frame: None,
        query: None,
        metric: metric.to_string(),
        value,
    };
    let mut rows = vec![
        scene("miou", evaluation.figures.miou),
        scene(
            "localization_accuracy",
            evaluation.figures.localization_accuracy,
        ),
        scene("num_pairs", evaluation.figures.num_pairs as f64),
        scene("evaluate_seconds", evaluation.seconds),
    ];
    for row in &evaluation.rows {
        for (metric, value) in [("iou", row.iou), ("hit", if row.hit { 1.0 } else { 0.0 })] {
            rows.push(MetricRow {
                frame: Some(row.frame.clone()),
                query: Some(row.query.clone()),
                metric: metric.to_string(),
                value,
            });
        }
    }
    Ok(rows)
}
