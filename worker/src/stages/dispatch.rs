//! Stage dispatch: runs the stage a [`JobSpec`] names through the generic runner of
//! [`pipeline`](super::pipeline), which reads the inputs, checks that the artifact lands where
//! the coordinator expects (a cache-key drift between scheduler and stage is an error, not a
//! silent miss) and skips what is committed. One arm per stage.

use super::evaluate::Evaluate;
use super::ingest::Ingest;
use super::lift::Lift;
use super::pipeline::run_spec;
use super::regularize::Regularize;
use super::synth::job::Synth;
use super::{StageContext, StageError};
use nrgs_schemas::api::{JobSpec, MetricRow};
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

/// Runs one job's stage.
pub async fn run_job(ctx: &StageContext, spec: &JobSpec) -> Result<JobOutput, StageError> {
    let (manifest, metrics) = match spec.stage {
        Stage::Synth => run_spec::<Synth>(ctx, spec).await?,
        Stage::Ingest => run_spec::<Ingest>(ctx, spec).await?,
        Stage::Lift => run_spec::<Lift>(ctx, spec).await?,
        Stage::Regularize => run_spec::<Regularize>(ctx, spec).await?,
        Stage::Evaluate => run_spec::<Evaluate>(ctx, spec).await?,
    };
    Ok(JobOutput { manifest, metrics })
}
