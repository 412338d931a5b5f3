//! The job graph of a scene, planned in one place: the coordinator's scheduler, its synth
//! endpoint and the worker's `stage` command all take their jobs from here, so the chain of
//! stages, their inputs and their artifact locations cannot drift apart
//! (docs/architecture.md §Data flow).
//!
//! Per scene: one `ingest` and one `lift`, shared by every trial; per regularized trial one
//! `regularize`; per trial one `evaluate` (the baseline's reads the lift directly). A synthetic
//! dataset adds one `synth` job per scene and one for the dataset's text embeddings
//! ([`synth_jobs`]); the jobs that read those files name them in [`PlannedJob::reads`].
//!
//! # Adding a stage
//! 1. `stage.rs`: a [`Stage`] variant (name, code version) and its params struct;
//!    `api.rs`: a [`StageParams`] variant; `artifact.rs`: its [`ArtifactKind`] and its key
//!    in `keys`; [`output`] below: one arm.
//! 2. Here: where it sits in [`scene_jobs`] (its inputs and dependencies).
//! 3. The worker: one file in `worker/src/stages/` implementing `PipelineStage`, and one arm in
//!    `stages::dispatch::run_job`.
//!
//! The coordinator needs no change: it stores stages and params as text and schedules what
//! this plan returns.

use crate::api::{InputRole, JobInputs, JobSpec, StageParams};
use crate::artifact::{ArtifactKind, ArtifactLocation, CacheKey, keys};
use crate::ids::{DatasetName, SceneName};
use crate::stage::{EvaluateParams, IngestParams, LiftParams, RegularizeParams, Stage};
use crate::synth::{SynthParams, SynthTarget, SynthTask, scene_name as synth_scene_name};

/// The job id of a cache key: the stage and the key's first 16 hex digits.
pub fn job_id(stage: Stage, cache_key: &CacheKey) -> String {
    format!("{}-{}", stage.as_str(), cache_key.short())
}

/// Where the artifact of a stage with these params and inputs is committed: the one rule,
/// used when jobs are planned and again by the worker before it runs one. Fails when an input
/// the stage reads is missing.
pub fn output(
    dataset: &DatasetName,
    scene: &SceneName,
    params: &StageParams,
    inputs: &JobInputs,
    files: Option<&str>,
) -> Result<ArtifactLocation, String> {
    let key = |role: InputRole| -> Result<&CacheKey, String> {
        inputs.get(role).map(|l| &l.cache_key).ok_or_else(|| {
            format!(
                "a {} job of {dataset}/{scene} needs a {} input",
                params.stage(),
                role.as_str()
            )
        })
    };
    let cache_key = match params {
        StageParams::Synth(task) => keys::synth(dataset, scene, task),
        StageParams::Ingest(params) => keys::ingest(dataset, scene, params, files),
        StageParams::Lift(params) => keys::lift(key(InputRole::Gaussians)?, params, files),
        StageParams::Regularize(params) => {
            keys::regularize(key(InputRole::Gaussians)?, key(InputRole::Lifted)?, params)
        }
        StageParams::Evaluate(params) => keys::evaluate(
            dataset,
            scene,
            key(InputRole::Gaussians)?,
            key(InputRole::Lifted)?,
            key(InputRole::Features)?,
            params,
            files,
        ),
    };
    Ok(ArtifactLocation {
        dataset: dataset.clone(),
        scene: scene.clone(),
        kind: ArtifactKind::of_stage(params.stage()),
        cache_key,
    })
}

/// The digests of the dataset files each stage of a scene reads directly, as the store lists
/// them (key, size and ETag; `nrgs_store::dataset_files`): they enter the stages' cache keys,
/// so a replaced PLY, feature file or label is a new artifact, never a stale cache hit. All
/// `None` on a synthetic dataset, whose files are a function of its synth params.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SceneFiles {
    /// `point_cloud.ply`, `cameras.json`, `sparse/`, `test.txt` and the rest of the scene's
    /// folder but its features and labels.
    pub ingest: Option<String>,
    /// `language_features/`.
    pub lift: Option<String>,
    /// `label/` and the dataset's `text_embeddings.parquet`.
    pub evaluate: Option<String>,
}

impl SceneFiles {
    /// The digest of the files a stage reads; `None` for a stage that reads none.
    pub fn of_stage(&self, stage: Stage) -> Option<&str> {
        match stage {
            Stage::Ingest => self.ingest.as_deref(),
            Stage::Lift => self.lift.as_deref(),
            Stage::Evaluate => self.evaluate.as_deref(),
            Stage::Synth | Stage::Regularize => None,
        }
    }
}

/// Files of a dataset that a job reads directly, beyond its input artifacts: on a synthetic
/// dataset the scheduler makes the job wait for the synth job that writes them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DatasetFiles {
    /// The scene's own files (PLY, cameras, features, labels).
    Scene,
    /// The dataset's `text_embeddings.parquet`.
    TextEmbeddings,
}

/// One job of a plan.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedJob {
    /// The job, with its id, inputs and output location.
    pub spec: JobSpec,
    /// Its distance from the scene's first stage (the claim order runs deep jobs first).
    pub depth: i64,
    /// The ids of the jobs of this plan it waits for, in plan order.
    pub depends_on: Vec<String>,
    /// The dataset files it reads that no input artifact orders it after.
    pub reads: Vec<DatasetFiles>,
}

/// A trial of a run: a setting of the regularize params, or the lift-only baseline (`None`).
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedTrial {
    pub name: String,
    pub params: Option<RegularizeParams>,
}

/// The params of the shared stages of a scene.
#[derive(Debug, Clone, Copy)]
pub struct SceneParams<'a> {
    pub ingest: &'a IngestParams,
    pub lift: &'a LiftParams,
    pub evaluate: &'a EvaluateParams,
}

/// The jobs of one scene for the given trials, each after the jobs it depends on; a job two
/// trials share appears once.
pub fn scene_jobs(
    dataset: &DatasetName,
    scene: &SceneName,
    params: SceneParams<'_>,
    trials: &[PlannedTrial],
    scene_files: &SceneFiles,
) -> Vec<PlannedJob> {
    let mut jobs: Vec<PlannedJob> = Vec::new();
    let mut add = |params: StageParams,
                   inputs: JobInputs,
                   depth: i64,
                   depends_on: Vec<String>,
                   reads: Vec<DatasetFiles>,
                   trial: Option<String>|
     -> (ArtifactLocation, String) {
        let files = scene_files.of_stage(params.stage());
        let output = output(dataset, scene, &params, &inputs, files)
            .expect("the plan names every input its stages read");
        let id = job_id(params.stage(), &output.cache_key);
        let is_new = !jobs
            .iter()
            .any(|j| j.spec.job_id == id && j.spec.trial == trial);
        if is_new {
            jobs.push(PlannedJob {
                spec: JobSpec {
                    job_id: id.clone(),
                    stage: params.stage(),
                    dataset: dataset.clone(),
                    scene: scene.clone(),
                    params,
                    inputs,
                    output: output.clone(),
                    trial,
                    files: files.map(str::to_string),
                },
                depth,
                depends_on,
                reads,
            });
        }
        (output, id)
    };
    let (gaussians, ingest) = add(
        StageParams::Ingest(params.ingest.clone()),
        JobInputs::default(),
        0,
        Vec::new(),
        vec![DatasetFiles::Scene],
        None,
    );
    let (lifted, lift) = add(
        StageParams::Lift(params.lift.clone()),
        JobInputs::default().with(InputRole::Gaussians, gaussians.clone()),
        1,
        vec![ingest.clone()],
        Vec::new(),
        None,
    );
    for trial in trials {
        let (features, features_job) = match &trial.params {
            None => (lifted.clone(), lift.clone()),
            Some(regularize) => add(
                StageParams::Regularize(regularize.clone()),
                JobInputs::default()
                    .with(InputRole::Gaussians, gaussians.clone())
                    .with(InputRole::Lifted, lifted.clone()),
                2,
                vec![ingest.clone(), lift.clone()],
                Vec::new(),
                None,
            ),
        };
        add(
            StageParams::Evaluate(params.evaluate.clone()),
            JobInputs::default()
                .with(InputRole::Gaussians, gaussians.clone())
                .with(InputRole::Lifted, lifted.clone())
                .with(InputRole::Features, features),
            3,
            vec![ingest.clone(), lift.clone(), features_job],
            vec![DatasetFiles::TextEmbeddings],
            Some(trial.name.clone()),
        );
    }
    jobs
}

/// The synth jobs of a synthetic dataset with `params.num_scenes` scenes: one per scene, in
/// scene order, then the one that writes the dataset's text embeddings (recorded under the
/// first scene). None reads another's output.
pub fn synth_jobs(dataset: &DatasetName, params: &SynthParams) -> Vec<JobSpec> {
    let targets = (0..params.num_scenes)
        .map(|index| (synth_scene_name(index), SynthTarget::Scene(index)))
        .chain(std::iter::once((
            synth_scene_name(0),
            SynthTarget::TextEmbeddings,
        )));
    targets
        .map(|(scene, target)| {
            let params = StageParams::Synth(Box::new(SynthTask {
                params: params.clone(),
                target,
            }));
            let inputs = JobInputs::default();
            let output = output(dataset, &scene, &params, &inputs, None)
                .expect("synth jobs read no artifact");
            JobSpec {
                job_id: job_id(Stage::Synth, &output.cache_key),
                stage: Stage::Synth,
                dataset: dataset.clone(),
                scene,
                params,
                inputs,
                output,
                trial: None,
                files: None,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names() -> (DatasetName, SceneName) {
        (
            DatasetName::new("d").unwrap(),
            SceneName::new("scene_000").unwrap(),
        )
    }

    #[test]
    fn a_scene_plan_chains_the_stages_and_shares_ingest_and_lift() {
        let (dataset, scene) = names();
        let (ingest, lift, evaluate) = Default::default();
        let params = SceneParams {
            ingest: &ingest,
            lift: &lift,
            evaluate: &evaluate,
        };
        let trials = [
            PlannedTrial {
                name: "baseline".into(),
                params: None,
            },
            PlannedTrial {
                name: "g3_l1_shared_s0".into(),
                params: Some(RegularizeParams::default()),
            },
        ];
        let jobs = scene_jobs(&dataset, &scene, params, &trials, &SceneFiles::default());
        let stages: Vec<Stage> = jobs.iter().map(|j| j.spec.stage).collect();
        assert_eq!(
            stages,
            [
                Stage::Ingest,
                Stage::Lift,
                Stage::Evaluate,
                Stage::Regularize,
                Stage::Evaluate
            ]
        );
        let (ingest_job, lift_job) = (&jobs[0], &jobs[1]);
        assert_eq!(
            lift_job.spec.inputs.get(InputRole::Gaussians),
            Some(&ingest_job.spec.output)
        );
        // The baseline evaluates the lift; the trial its regularization.
        assert_eq!(
            jobs[2].spec.inputs.get(InputRole::Features),
            Some(&lift_job.spec.output)
        );
        assert_eq!(
            jobs[4].spec.inputs.get(InputRole::Features),
            Some(&jobs[3].spec.output)
        );
        assert_eq!(jobs[4].depends_on[2], jobs[3].spec.job_id);
        assert_eq!(jobs[4].spec.trial.as_deref(), Some("g3_l1_shared_s0"));
        // Every output is where `output` puts it, and job ids follow the keys.
        for job in &jobs {
            let again = output(&dataset, &scene, &job.spec.params, &job.spec.inputs, None).unwrap();
            assert_eq!(again, job.spec.output);
            assert_eq!(job.spec.job_id, job_id(job.spec.stage, &again.cache_key));
        }
        // A changed file of a stage is a new artifact of that stage and of all after it, and
        // of nothing before it.
        let with_files = |ingest: &str, lift: &str, evaluate: &str| {
            let files = SceneFiles {
                ingest: Some(ingest.into()),
                lift: Some(lift.into()),
                evaluate: Some(evaluate.into()),
            };
            scene_jobs(&dataset, &scene, params, &trials, &files)
                .into_iter()
                .map(|job| {
                    assert_eq!(job.spec.files.as_deref(), files.of_stage(job.spec.stage));
                    job.spec.output.cache_key
                })
                .collect::<Vec<_>>()
        };
        let first = with_files("a", "b", "c");
        assert!(
            first
                .iter()
                .zip(&jobs)
                .all(|(key, job)| key != &job.spec.output.cache_key)
        );
        let changed = |one: &[CacheKey], two: &[CacheKey]| -> Vec<bool> {
            one.iter().zip(two).map(|(a, b)| a != b).collect()
        };
        // Order: ingest, lift, evaluate (baseline), regularize, evaluate (trial).
        assert_eq!(
            changed(&first, &with_files("A", "b", "c")),
            [true, true, true, true, true]
        );
        assert_eq!(
            changed(&first, &with_files("a", "B", "c")),
            [false, true, true, true, true]
        );
        assert_eq!(
            changed(&first, &with_files("a", "b", "C")),
            [false, false, true, false, true]
        );
    }

    #[test]
    fn a_missing_input_is_named() {
        let (dataset, scene) = names();
        let error = output(
            &dataset,
            &scene,
            &StageParams::Lift(LiftParams::default()),
            &JobInputs::default(),
            None,
        )
        .unwrap_err();
        assert_eq!(error, "a lift job of d/scene_000 needs a gaussians input");
    }

    #[test]
    fn synth_jobs_are_one_per_scene_then_the_text_embeddings() {
        let (dataset, _) = names();
        let params = SynthParams {
            num_scenes: 2,
            ..Default::default()
        };
        let jobs = synth_jobs(&dataset, &params);
        let scenes: Vec<(&str, SynthTarget)> = jobs
            .iter()
            .map(|spec| match &spec.params {
                StageParams::Synth(task) => (spec.scene.as_str(), task.target),
                other => panic!("a synth job with {other:?}"),
            })
            .collect();
        assert_eq!(
            scenes,
            [
                ("scene_000", SynthTarget::Scene(0)),
                ("scene_001", SynthTarget::Scene(1)),
                ("scene_000", SynthTarget::TextEmbeddings),
            ]
        );
    }
}
