//! The scheduler: a run request becomes a normalized plan (its identity), and the plan a DAG of
//! jobs keyed by cache key (docs/architecture.md §Data flow). Per scene one ingest and one lift,
//! shared by every trial and every other run; per trial one regularize and one evaluate; the
//! baseline evaluates the lifted features. A job whose key has a committed artifact starts
//! succeeded.

use crate::db::Pool;
use crate::db::{self, DbError, Tx, events, now_ms, runs};
use crate::enqueue::{EnqueueContext, JobNeed, ensure_job};
use nrgs_schemas::api::{BASELINE_TRIAL, RunCreated, RunRequest, SceneSelection};
use nrgs_schemas::artifact::canonical_json;
use nrgs_schemas::ids::validate_segment;
use nrgs_schemas::plan::{self, DatasetFiles, SceneFiles, SceneParams};
use nrgs_schemas::stage::RegularizeParams;
use nrgs_schemas::{DatasetName, RunState, SceneName};
use nrgs_store::Store;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;

/// Why a run was refused.
#[derive(Debug, thiserror::Error)]
pub enum ScheduleError {
    /// The request is wrong; the message says how.
    #[error("{0}")]
    Invalid(String),
    #[error("unknown dataset {0:?}: register it first with POST /api/datasets")]
    UnknownDataset(String),
    /// The request contradicts what exists; the message says what.
    #[error("{0}")]
    Conflict(String),
    /// The object store did not answer; retry later.
    #[error("{0}")]
    Unavailable(String),
    #[error(transparent)]
    Db(#[from] DbError),
}

impl From<sqlx::Error> for ScheduleError {
    fn from(error: sqlx::Error) -> Self {
        ScheduleError::Db(DbError::Sqlx(error))
    }
}

pub use nrgs_schemas::plan::PlannedTrial;

/// A normalized run: what it computes, independent of how the request spelt it.
#[derive(Debug, Clone)]
pub struct Plan {
    pub request: RunRequest,
    pub scenes: Vec<SceneName>,
    pub trials: Vec<PlannedTrial>,
    /// SHA-256 of the canonical JSON of the normalized request (and, once [`submit`] read
    /// them, of the scenes' file digests): the run's identity.
    pub request_hash: String,
    /// The digests of the files each scene's stages read; empty until [`submit`] lists them.
    pub files: BTreeMap<SceneName, SceneFiles>,
}

impl Plan {
    /// `run-` and the first 16 hex digits of the request hash.
    pub fn run_id(&self) -> String {
        format!("run-{}", &self.request_hash[..16])
    }
}

/// Expands trials and grid over the seeds, resolves the scenes and validates everything.
pub fn normalize(
    request: &RunRequest,
    registered_scenes: &[String],
) -> Result<Plan, ScheduleError> {
    let scenes: Vec<SceneName> = match &request.scenes {
        SceneSelection::All => registered_scenes
            .iter()
            .map(|scene| SceneName::new(scene.clone()))
            .collect::<Result<_, _>>()
            .map_err(|e| ScheduleError::Invalid(e.to_string()))?,
        SceneSelection::Only(scenes) => {
            for scene in scenes {
                if !registered_scenes
                    .iter()
                    .any(|known| known == scene.as_str())
                {
                    return Err(ScheduleError::Invalid(format!(
                        "unknown scene {:?} of dataset {:?}",
                        scene.as_str(),
                        request.dataset.as_str()
                    )));
                }
            }
            scenes.clone()
        }
    };
    let mut scenes = scenes;
    scenes.sort();
    scenes.dedup();
    if scenes.is_empty() {
        return Err(ScheduleError::Invalid(format!(
            "dataset {:?} has no scenes to run",
            request.dataset.as_str()
        )));
    }
    if request.seeds.is_empty() {
        return Err(ScheduleError::Invalid("seeds must not be empty".into()));
    }
    check_size(request, scenes.len())?;
    for (stage, checked) in [
        ("ingest", request.ingest.validate()),
        ("lift", request.lift.validate()),
        ("evaluate", request.evaluate.validate()),
    ] {
        checked.map_err(|message| ScheduleError::Invalid(format!("{stage} params: {message}")))?;
    }
    // (explicit name, params, the extra axes the name carries)
    let mut candidates: Vec<(Option<String>, RegularizeParams, Vec<&str>)> = request
        .trials
        .iter()
        .map(|trial| (trial.name.clone(), trial.params.clone(), Vec::new()))
        .collect();
    if let Some(grid) = &request.grid {
        if grid.gamma.is_empty()
            || grid.lambda_cos.is_empty()
            || grid.variants.is_empty()
            || grid.variance_weighted.is_empty()
        {
            return Err(ScheduleError::Invalid(
                "a grid needs at least one gamma, lambda_cos, variant and variance_weighted".into(),
            ));
        }
        let extra = grid.extra_axes();
        let swept: Vec<&str> = extra.iter().map(|(axis, _)| *axis).collect();
        // Every combination of the extra axes' values (one empty combination without any).
        let mut combinations: Vec<Vec<(&str, f64)>> = vec![Vec::new()];
        for (axis, values) in &extra {
            combinations = combinations
                .into_iter()
                .flat_map(|combination| {
                    values.iter().map(move |&value| {
                        let mut next = combination.clone();
                        next.push((*axis, value));
                        next
                    })
                })
                .collect();
        }
        for &gamma in &grid.gamma {
            for &lambda_cos in &grid.lambda_cos {
                for &variant in &grid.variants {
                    for &variance_weighted in &grid.variance_weighted {
                        for combination in &combinations {
                            let mut params = RegularizeParams {
                                gamma,
                                lambda_cos,
                                variant,
                                variance_weighted,
                                ..grid.base.clone()
                            };
                            for &(axis, value) in combination {
                                params.set_axis(axis, value).map_err(|message| {
                                    ScheduleError::Invalid(format!("grid.{axis}: {message}"))
                                })?;
                            }
                            candidates.push((None, params, swept.clone()));
                        }
                    }
                }
            }
        }
    }
    let mut trials: BTreeMap<String, RegularizeParams> = BTreeMap::new();
    for (given_name, params, swept) in candidates {
        for &seed in &request.seeds {
            let params = RegularizeParams {
                seed,
                ..params.clone()
            };
            params
                .validate()
                .map_err(|message| ScheduleError::Invalid(format!("trial: {message}")))?;
            let name = match &given_name {
                Some(name) if request.seeds.len() > 1 => format!("{name}_s{seed}"),
                Some(name) => name.clone(),
                None => params.trial_name_swept(&swept),
            };
            validate_segment("trial name", &name)
                .map_err(|e| ScheduleError::Invalid(e.to_string()))?;
            if name == BASELINE_TRIAL {
                return Err(ScheduleError::Invalid(format!(
                    "the trial name {BASELINE_TRIAL:?} is reserved for the lift-only baseline"
                )));
            }
            match trials.get(&name) {
                Some(existing) if existing != &params => {
                    return Err(ScheduleError::Invalid(format!(
                        "two different trials are both named {name:?}{}",
                        if given_name.is_some() {
                            ""
                        } else {
                            ": a name made from the params carries only gamma, lambda_cos, \
                             the variant, the weighting, the grid's other axes and the seed, \
                             so give each explicit trial its own \"name\" or sweep the field \
                             that differs on the grid"
                        }
                    )));
                }
                _ => {
                    trials.insert(name, params);
                }
            }
        }
    }
    let mut planned: Vec<PlannedTrial> = trials
        .into_iter()
        .map(|(name, params)| PlannedTrial {
            name,
            params: Some(params),
        })
        .collect();
    if request.baseline {
        planned.insert(
            0,
            PlannedTrial {
                name: BASELINE_TRIAL.into(),
                params: None,
            },
        );
    }
    let document = serde_json::json!({
        "dataset": request.dataset,
        "scenes": scenes,
        "trials": planned.iter().map(|t| serde_json::json!({"name": t.name, "params": t.params})).collect::<Vec<_>>(),
        "ingest": request.ingest,
        "lift": request.lift,
        "evaluate": request.evaluate,
    });
    let request_hash = hex::encode(Sha256::digest(canonical_json(&document).as_bytes()));
    Ok(Plan {
        request: request.clone(),
        scenes,
        trials: planned,
        request_hash,
        files: BTreeMap::new(),
    })
}

/// Refuses a request whose expansion would pass the limits of `nrgs_schemas::limits`, before
/// anything is expanded: trials (grid cells and explicit trials, times the seeds) and jobs.
fn check_size(request: &RunRequest, num_scenes: usize) -> Result<(), ScheduleError> {
    use nrgs_schemas::limits::{
        MAX_GRID_AXIS_VALUES, MAX_JOBS_PER_RUN, MAX_SCENES_PER_DATASET, MAX_SEEDS_PER_RUN,
        MAX_TRIALS_PER_RUN,
    };
    let too_many = |what: &str, count: u64, max: u64, limit: &str| {
        ScheduleError::Invalid(format!(
            "the run would have {count} {what}, more than {max} ({limit}); split it into \
             smaller runs"
        ))
    };
    if request.seeds.len() > MAX_SEEDS_PER_RUN {
        return Err(too_many(
            "seeds",
            request.seeds.len() as u64,
            MAX_SEEDS_PER_RUN as u64,
            "MAX_SEEDS_PER_RUN",
        ));
    }
    if num_scenes > MAX_SCENES_PER_DATASET {
        return Err(too_many(
            "scenes",
            num_scenes as u64,
            MAX_SCENES_PER_DATASET as u64,
            "MAX_SCENES_PER_DATASET",
        ));
    }
    let mut cells: u64 = 0;
    if let Some(grid) = &request.grid {
        let extra = grid.extra_axes();
        let mut axes = vec![
            ("gamma", grid.gamma.len()),
            ("lambda_cos", grid.lambda_cos.len()),
            ("variants", grid.variants.len()),
            ("variance_weighted", grid.variance_weighted.len()),
        ];
        axes.extend(extra.iter().map(|(axis, values)| (*axis, values.len())));
        for &(axis, len) in &axes {
            if len > MAX_GRID_AXIS_VALUES {
                return Err(ScheduleError::Invalid(format!(
                    "grid.{axis} has {len} values, more than {MAX_GRID_AXIS_VALUES} \
                     (MAX_GRID_AXIS_VALUES)"
                )));
            }
        }
        cells = axes.iter().fold(1u64, |product, (_, len)| {
            product.saturating_mul(*len as u64)
        });
    }
    let trials = (cells + request.trials.len() as u64).saturating_mul(request.seeds.len() as u64);
    if trials > MAX_TRIALS_PER_RUN {
        return Err(too_many(
            "trials",
            trials,
            MAX_TRIALS_PER_RUN,
            "MAX_TRIALS_PER_RUN",
        ));
    }
    let per_scene = 2 + 2 * trials + u64::from(request.baseline);
    let jobs = per_scene.saturating_mul(num_scenes as u64);
    if jobs > MAX_JOBS_PER_RUN {
        return Err(too_many("jobs", jobs, MAX_JOBS_PER_RUN, "MAX_JOBS_PER_RUN"));
    }
    Ok(())
}

/// The digests of the files each scene's stages read, from the store as it is now; none on
/// a synthetic dataset (its files are a function of its synth params). They enter the cache
/// keys and the run's identity: the same request over changed files is a new run whose
/// changed stages are new artifacts.
pub async fn scene_files(
    pool: &Pool,
    store: &Store,
    dataset: &DatasetName,
    scenes: &[SceneName],
) -> Result<BTreeMap<SceneName, SceneFiles>, ScheduleError> {
    let mut tx = pool.begin().await?;
    let synthetic = crate::synth::synth_jobs(&mut tx, dataset.as_str())
        .await?
        .params
        .is_some();
    tx.rollback().await?;
    let mut files = BTreeMap::new();
    for scene in scenes {
        let digests = if synthetic {
            SceneFiles::default()
        } else {
            nrgs_store::dataset_files::scene_files(store, dataset, scene)
                .await
                .map_err(|error| {
                    ScheduleError::Unavailable(format!(
                        "cannot list the files of {dataset}/{scene} in the store {}: {error}",
                        store.url()
                    ))
                })?
        };
        files.insert(scene.clone(), digests);
    }
    Ok(files)
}

/// Submits a run: creates it and its jobs, or returns the existing run of the same request
/// over the same files.
pub async fn submit(
    pool: &Pool,
    store: &Store,
    request: &RunRequest,
    max_attempts: u32,
) -> Result<RunCreated, ScheduleError> {
    let dataset = request.dataset.as_str();
    if !db::datasets::exists(pool, dataset).await? {
        return Err(ScheduleError::UnknownDataset(dataset.to_string()));
    }
    let registered = db::datasets::scenes(pool, dataset).await?;
    let protocol = db::datasets::protocol(pool, dataset)
        .await?
        .unwrap_or_default();
    if !request.evaluate.protocol.is_default() && request.evaluate.protocol != protocol {
        return Err(ScheduleError::Invalid(format!(
            "evaluate.protocol {} contradicts dataset {dataset:?}'s protocol {protocol}; leave \
             it out (the dataset's is used)",
            request.evaluate.protocol
        )));
    }
    let mut plan = normalize(request, &registered)?;
    plan.request.evaluate.protocol = protocol;
    plan.files = scene_files(pool, store, &request.dataset, &plan.scenes).await?;
    if plan
        .files
        .values()
        .any(|files| files != &SceneFiles::default())
    {
        let digests: BTreeMap<&str, [Option<&str>; 3]> = plan
            .files
            .iter()
            .map(|(scene, f)| {
                let digests = [
                    f.ingest.as_deref(),
                    f.lift.as_deref(),
                    f.evaluate.as_deref(),
                ];
                (scene.as_str(), digests)
            })
            .collect();
        let document = serde_json::json!({"request": plan.request_hash, "files": digests});
        plan.request_hash = hex::encode(Sha256::digest(canonical_json(&document).as_bytes()));
    }
    let run_id = plan.run_id();
    let now = now_ms();
    let mut tx = crate::db::begin_write(pool).await?;
    let created = runs::insert_if_absent(
        &mut tx,
        &runs::RunRow {
            id: run_id.clone(),
            request_hash: plan.request_hash.clone(),
            dataset: dataset.to_string(),
            request_json: serde_json::to_string(request).map_err(DbError::Json)?,
            state: RunState::Active,
            priority: request.priority,
            created_at_ms: now,
        },
    )
    .await?;
    if created {
        expand(&mut tx, &plan, &run_id, max_attempts, now).await?;
        events::insert(
            &mut tx,
            &events::NewEvent {
                kind: "run_created",
                run_id: Some(&run_id),
                ..Default::default()
            },
            now,
        )
        .await?;
    }
    let num_jobs = runs::num_jobs(&mut tx, &run_id).await? as u64;
    let num_trials = runs::num_trials(&mut tx, &run_id).await? as u64;
    tx.commit().await?;
    Ok(RunCreated {
        run_id,
        created,
        num_jobs,
        num_trials,
    })
}

/// Inserts the plan's trials and the jobs of every scene, as `nrgs_schemas::plan` plans them.
async fn expand(
    tx: &mut Tx<'_>,
    plan: &Plan,
    run_id: &str,
    max_attempts: u32,
    now: i64,
) -> Result<(), ScheduleError> {
    let request = &plan.request;
    for trial in &plan.trials {
        runs::insert_trial(
            tx,
            &runs::TrialRow {
                run_id: run_id.to_string(),
                name: trial.name.clone(),
                baseline: trial.params.is_none(),
                params_json: trial
                    .params
                    .as_ref()
                    .map(|p| serde_json::to_string(p).map_err(DbError::Json))
                    .transpose()?,
                gamma: trial.params.as_ref().map(|p| p.gamma),
                lambda_cos: trial.params.as_ref().map(|p| p.lambda_cos),
                variant: trial
                    .params
                    .as_ref()
                    .map(|p| p.variant.as_str().to_string()),
            },
        )
        .await?;
    }
    let context = EnqueueContext {
        run_id: Some(run_id),
        priority: request.priority,
        max_attempts: i64::from(max_attempts),
        now,
    };
    let dataset = &request.dataset;
    // A synthetic dataset's files exist once its synth jobs succeed (crate::synth).
    let synth = crate::synth::synth_jobs(tx, dataset.as_str()).await?;
    let params = SceneParams {
        ingest: &request.ingest,
        lift: &request.lift,
        evaluate: &request.evaluate,
    };
    let no_files = SceneFiles::default();
    for scene in &plan.scenes {
        let files = plan.files.get(scene).unwrap_or(&no_files);
        for job in plan::scene_jobs(dataset, scene, params, &plan.trials, files) {
            let mut depends_on: Vec<&str> = job.depends_on.iter().map(String::as_str).collect();
            for files in &job.reads {
                depends_on.extend(match files {
                    DatasetFiles::Scene => synth.scenes.get(scene.as_str()).map(String::as_str),
                    DatasetFiles::TextEmbeddings => synth.text_embeddings.as_deref(),
                });
            }
            let trial = job.spec.trial.clone();
            let id = ensure_job(
                tx,
                &context,
                JobNeed {
                    spec: job.spec,
                    depth: job.depth,
                    depends_on: &depends_on,
                },
            )
            .await?;
            if let Some(trial) = trial {
                runs::link_trial_job(tx, run_id, &trial, scene.as_str(), &id).await?;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
#[path = "scheduler_tests.rs"]
mod tests;
