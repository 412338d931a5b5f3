//! One abstraction for every stage: a [`PipelineStage`] says what the stage is (its
//! [`Stage`] id, params and input roles) and how it produces its artifact; [`run_stage`] does
//! what every stage shares, once: where the artifact goes (`nrgs_schemas::plan::output`, the
//! rule the scheduler used), the cache check, and the check that the committed artifact is
//! the one that was asked for.
//!
//! # Adding a stage
//! The contract side is listed in `nrgs_schemas::plan` (stage id, params, key, plan line).
//! Here: one file in `stages/` with a unit type implementing [`PipelineStage`], and one arm in
//! [`dispatch::run_job`](super::dispatch::run_job). Nothing in the coordinator changes.

use super::{StageContext, StageError};
use nrgs_schemas::api::{InputRole, JobInputs, JobSpec, MetricRow, StageParams};
use nrgs_schemas::artifact::{ArtifactLocation, DatasetFile};
use nrgs_schemas::evaluation::summary_metrics;
use nrgs_schemas::{DatasetName, Manifest, SceneName, Stage};
use nrgs_store::artifact::{read_manifest, require_manifest};
use nrgs_store::dataset_files::scene_listing;
use std::future::Future;

/// A stage of the pipeline as a worker runs it.
pub trait PipelineStage {
    /// Which stage this is.
    const STAGE: Stage;
    /// The input artifacts it reads, by role; each must be committed before it runs.
    const INPUTS: &'static [InputRole];
    /// Its params.
    type Params: Clone + Send + Sync;

    /// Its params inside a job's, or `None` when the job is of another stage.
    fn params(params: &StageParams) -> Option<&Self::Params>;

    /// The job params of these stage params.
    fn job_params(params: &Self::Params) -> StageParams;

    /// Refuses params the stage cannot run with, before anything is read; by default none.
    fn check(params: &Self::Params) -> Result<(), StageError> {
        let _ = params;
        Ok(())
    }

    /// Computes the artifact and commits it at `job.output`. [`run_stage`] calls it only when
    /// no artifact is committed there yet.
    fn produce(
        ctx: &StageContext,
        job: &StageJob<'_, Self::Params>,
    ) -> impl Future<Output = Result<Manifest, StageError>>;

    /// The metric rows a completion reports: by default the numbers of the summary.
    fn metrics(manifest: &Manifest) -> Result<Vec<MetricRow>, StageError> {
        Ok(summary_metrics(manifest))
    }
}

/// One run of a stage: the scene, the params, the committed inputs and where the artifact
/// goes.
#[derive(Debug, Clone)]
pub struct StageJob<'a, P> {
    pub dataset: &'a DatasetName,
    pub scene: &'a SceneName,
    pub params: &'a P,
    /// The trial an evaluation scores; none for other stages.
    pub trial: Option<&'a str>,
    /// Where the artifact is committed.
    pub output: ArtifactLocation,
    /// The dataset files the stage reads, as the store listed them when the job started
    /// (recorded in the manifest); empty for a job planned without their digest.
    pub dataset_files: Vec<DatasetFile>,
    inputs: Vec<(InputRole, Manifest)>,
}

impl<'a, P> StageJob<'a, P> {
    /// A job of stage `S` over committed inputs; its output is where the plan puts it, for
    /// dataset files of no recorded digest (a local run's).
    pub fn new<S: PipelineStage<Params = P>>(
        dataset: &'a DatasetName,
        scene: &'a SceneName,
        params: &'a P,
        inputs: Vec<(InputRole, Manifest)>,
        trial: Option<&'a str>,
    ) -> Result<StageJob<'a, P>, StageError> {
        Self::planned::<S>(dataset, scene, params, inputs, trial, None, Vec::new())
    }

    /// [`StageJob::new`] for dataset files of the given digest (`nrgs_schemas::plan::SceneFiles`),
    /// listed in `dataset_files` (the files whose digest it is).
    pub fn planned<S: PipelineStage<Params = P>>(
        dataset: &'a DatasetName,
        scene: &'a SceneName,
        params: &'a P,
        inputs: Vec<(InputRole, Manifest)>,
        trial: Option<&'a str>,
        files: Option<&str>,
        dataset_files: Vec<DatasetFile>,
    ) -> Result<StageJob<'a, P>, StageError> {
        let locations = inputs
            .iter()
            .fold(JobInputs::default(), |all, (role, manifest)| {
                all.with(*role, manifest.location.clone())
            });
        let output =
            nrgs_schemas::plan::output(dataset, scene, &S::job_params(params), &locations, files)
                .map_err(StageError::bad_input)?;
        Ok(StageJob {
            dataset,
            scene,
            params,
            trial,
            output,
            dataset_files,
            inputs,
        })
    }

    /// The committed input of a role. The stage declared it in
    /// [`PipelineStage::INPUTS`], so [`StageJob::new`]'s callers supplied it.
    pub fn input(&self, role: InputRole) -> Result<&Manifest, StageError> {
        self.inputs
            .iter()
            .find(|(r, _)| *r == role)
            .map(|(_, manifest)| manifest)
            .ok_or_else(|| {
                StageError::internal(format!(
                    "the {} job of {}/{} was started without its {} input",
                    self.output.kind.as_str(),
                    self.dataset,
                    self.scene,
                    role.as_str()
                ))
            })
    }
}

/// Runs a stage: the committed artifact when there is one (a cache hit), else the stage's
/// [`PipelineStage::produce`], whose manifest must be at `job.output`.
pub async fn run_stage<S: PipelineStage>(
    ctx: &StageContext,
    job: &StageJob<'_, S::Params>,
) -> Result<Manifest, StageError> {
    run_stage_with::<S, _>(ctx, job, S::produce(ctx, job)).await
}

/// [`run_stage`] with another way of producing the artifact (a stage's variant with options,
/// such as an evaluation that also writes dumps); `produce` runs only on a cache miss.
pub async fn run_stage_with<S: PipelineStage, F>(
    ctx: &StageContext,
    job: &StageJob<'_, S::Params>,
    produce: F,
) -> Result<Manifest, StageError>
where
    F: Future<Output = Result<Manifest, StageError>>,
{
    S::check(job.params)?;
    if let Some(manifest) = read_manifest(&ctx.store, &job.output).await? {
        ctx.report(S::STAGE, 1, 1, "already committed (cache hit)");
        return Ok(manifest);
    }
    let manifest = produce.await?;
    if manifest.location != job.output {
        return Err(StageError::internal(format!(
            "the {} stage committed {} instead of {}",
            S::STAGE,
            manifest.location.prefix(),
            job.output.prefix()
        )));
    }
    Ok(manifest)
}

/// Runs the job a coordinator leased: reads the inputs the spec names, checks that the plan's
/// rule puts the artifact where the coordinator expects (a cache-key drift between the
/// scheduler and this worker is an error, not a silent miss), runs the stage and returns the
/// manifest with the metric rows of the completion.
pub async fn run_spec<S: PipelineStage>(
    ctx: &StageContext,
    spec: &JobSpec,
) -> Result<(Manifest, Vec<MetricRow>), StageError> {
    let params = S::params(&spec.params).ok_or_else(|| {
        StageError::bad_input(format!(
            "job {} is a {} job with {} params",
            spec.job_id,
            spec.stage,
            spec.params.stage()
        ))
    })?;
    let mut inputs = Vec::new();
    for &role in S::INPUTS {
        let location = spec.inputs.get(role).ok_or_else(|| {
            StageError::bad_input(format!(
                "job {} ({}) names no {} input",
                spec.job_id,
                spec.stage,
                role.as_str()
            ))
        })?;
        inputs.push((role, require_manifest(&ctx.store, location).await?));
    }
    let mut dataset_files = Vec::new();
    if let Some(planned) = &spec.files {
        let listing = scene_listing(&ctx.store, &spec.dataset, &spec.scene).await?;
        if listing.digests().of_stage(S::STAGE) != Some(planned.as_str()) {
            return Err(StageError::bad_input(format!(
                "job {}: the dataset files of {}/{} that the {} stage reads changed after the \
                 run was planned; submit the run again (the changed files make new artifacts)",
                spec.job_id,
                spec.dataset,
                spec.scene,
                S::STAGE
            )));
        }
        dataset_files = listing.of_stage(S::STAGE).to_vec();
    }
    let job = StageJob::planned::<S>(
        &spec.dataset,
        &spec.scene,
        params,
        inputs,
        spec.trial.as_deref(),
        spec.files.as_deref(),
        dataset_files,
    )?;
    if job.output != spec.output {
        return Err(StageError::internal(format!(
            "job {} would commit {} but the coordinator expects {}: the stage and the \
             scheduler disagree on the cache key",
            spec.job_id,
            job.output.prefix(),
            spec.output.prefix()
        )));
    }
    let manifest = run_stage::<S>(ctx, &job).await?;
    let metrics = S::metrics(&manifest)?;
    Ok((manifest, metrics))
}
