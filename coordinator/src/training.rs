//! Training curves: the per-epoch loss each regularize job recorded in its manifest, served
//! per job (`/api/jobs/{id}/training`) and summarized per setting for the run page and the
//! report: per seed the mean over scenes (and over the models of the independent variant),
//! then over seeds the mean as a line and the lowest and highest seed as a band.
//!
//! Manifests are immutable once committed, so each job's curves are read from the store once
//! and kept ([`TrainingCache`]).

use crate::db::Pool;
use crate::db::{self, DbError};
use crate::summary::{RunSummary, setting_label};
use nrgs_schemas::api::{JobSpec, TrainingCurves};
use nrgs_schemas::{JobState, Stage};
use nrgs_store::Store;
use nrgs_store::artifact::read_manifest;
use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};

/// Why a job's curves could not be had.
#[derive(Debug, thiserror::Error)]
pub enum TrainingError {
    #[error("{0}")]
    NotFound(String),
    #[error("reading the store: {0}")]
    Store(String),
    #[error("{0}")]
    Db(#[from] DbError),
}

impl From<sqlx::Error> for TrainingError {
    fn from(error: sqlx::Error) -> Self {
        TrainingError::Db(DbError::from(error))
    }
}

/// The curves of jobs already read (by job id).
#[derive(Debug, Default)]
pub struct TrainingCache {
    entries: Mutex<HashMap<String, Arc<TrainingCurves>>>,
}

/// How many jobs' curves the cache keeps (it is emptied when full).
const CACHED_JOBS: usize = 20_000;

impl TrainingCache {
    /// The curves of a succeeded regularize job, from its committed manifest.
    pub async fn get(
        &self,
        pool: &Pool,
        store: &Store,
        job_id: &str,
    ) -> Result<Arc<TrainingCurves>, TrainingError> {
        if let Some(curves) = self.entries.lock().expect("not poisoned").get(job_id) {
            return Ok(curves.clone());
        }
        let job = db::jobs::get(pool, job_id)
            .await?
            .ok_or_else(|| TrainingError::NotFound(format!("unknown job {job_id:?}")))?;
        if job.stage != Stage::Regularize || job.state != JobState::Succeeded {
            return Err(TrainingError::NotFound(format!(
                "job {job_id} is a {} job in state {}: training curves come from succeeded \
                 regularize jobs",
                job.stage, job.state
            )));
        }
        let spec: JobSpec = serde_json::from_str(&job.spec_json).map_err(DbError::Json)?;
        let manifest = read_manifest(store, &spec.output)
            .await
            .map_err(|e| TrainingError::Store(e.to_string()))?
            .ok_or_else(|| {
                TrainingError::NotFound(format!(
                    "the store {} has no manifest at {} (was the store moved?)",
                    store.url(),
                    spec.output.manifest_key()
                ))
            })?;
        let curves = TrainingCurves::from_summary(job_id, &job.scene, &manifest.summary)
            .map_err(|e| TrainingError::NotFound(format!("{}: {e}", spec.output.manifest_key())))?;
        let curves = Arc::new(curves);
        let mut entries = self.entries.lock().expect("not poisoned");
        if entries.len() >= CACHED_JOBS {
            entries.clear();
        }
        entries.insert(job_id.to_string(), curves.clone());
        Ok(curves)
    }
}

/// One point of a setting's curve: the mean over seeds and the band of the seeds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurvePoint {
    pub epoch: usize,
    pub mean: f64,
    pub low: f64,
    pub high: f64,
}

/// A setting's training curve.
#[derive(Debug, Clone, PartialEq)]
pub struct SettingCurve {
    pub setting: String,
    pub label: String,
    /// Seeds in the curve (those with every scene's curve).
    pub seeds: usize,
    pub points: Vec<CurvePoint>,
}

/// `(trial, scene) → regularize job` of a run's succeeded regularize jobs.
async fn regularize_jobs(
    pool: &Pool,
    run_id: &str,
) -> Result<Vec<(String, String, String)>, sqlx::Error> {
    sqlx::query_as(
        "SELECT tj.trial, tj.scene, j.id FROM trial_jobs tj \
         JOIN job_dependencies d ON d.job_id = tj.job_id \
         JOIN jobs j ON j.id = d.depends_on \
         WHERE tj.run_id = $1 AND j.stage = 'regularize' AND j.state = 'succeeded' \
         ORDER BY tj.trial, tj.scene",
    )
    .bind(run_id)
    .fetch_all(pool)
    .await
}

/// How many regularize jobs a run's page reads curves of at most (the run page then links
/// to the curves instead of drawing them).
pub const MAX_JOBS_DRAWN: usize = 400;

/// The run's training curves per setting, or `None` when the run has more than `max_jobs`
/// succeeded regularize jobs. A trial's curve is, per epoch, the mean over its scenes (each
/// the mean over its models); a trial is left out until every scene's job succeeded.
pub async fn setting_curves(
    pool: &Pool,
    store: &Store,
    cache: &TrainingCache,
    summary: &RunSummary,
    max_jobs: usize,
) -> Result<Option<Vec<SettingCurve>>, TrainingError> {
    let succeeded = summary
        .info
        .stages
        .iter()
        .find(|s| s.stage == Stage::Regularize)
        .map_or(0, |s| s.jobs.succeeded);
    if succeeded == 0 {
        // Nothing trained yet: no query (the run page of a fresh sweep stays cheap).
        return Ok(Some(Vec::new()));
    }
    let jobs = regularize_jobs(pool, &summary.info.id).await?;
    if jobs.len() > max_jobs {
        return Ok(None);
    }
    let mut per_trial: BTreeMap<String, Vec<Vec<f64>>> = BTreeMap::new();
    for (trial, _scene, job) in &jobs {
        let curves = cache.get(pool, store, job).await?;
        per_trial
            .entry(trial.clone())
            .or_default()
            .push(curves.mean_curve());
    }
    let scenes = summary.info.scenes.len();
    let mut out = Vec::new();
    for setting in &summary.settings {
        let trial_curves: Vec<Vec<f64>> = setting
            .trials()
            .filter_map(|trial| per_trial.get(trial))
            .filter(|scene_curves| scene_curves.len() == scenes)
            .map(|scene_curves| {
                let epochs = scene_curves.iter().map(Vec::len).min().unwrap_or(0);
                (0..epochs)
                    .map(|e| scene_curves.iter().map(|c| c[e]).sum::<f64>() / scenes as f64)
                    .collect()
            })
            .collect();
        let epochs = trial_curves.iter().map(Vec::len).min().unwrap_or(0);
        if trial_curves.is_empty() || epochs == 0 {
            continue;
        }
        let points = (0..epochs)
            .map(|e| {
                let values: Vec<f64> = trial_curves.iter().map(|c| c[e]).collect();
                CurvePoint {
                    epoch: e,
                    mean: values.iter().sum::<f64>() / values.len() as f64,
                    low: values.iter().copied().fold(f64::INFINITY, f64::min),
                    high: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                }
            })
            .collect();
        out.push(SettingCurve {
            setting: setting.name.clone(),
            label: setting_label(setting),
            seeds: trial_curves.len(),
            points,
        });
    }
    Ok(Some(out))
}
