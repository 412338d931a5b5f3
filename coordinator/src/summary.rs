//! A run's results summarized the way the paper lays them out: the per-scene table (trials as
//! rows, scenes and the mean as columns, best and second marked), the ablation table, the
//! `gamma × lambda_cos` grids and the runtime per stage and scene. The dashboard and the report
//! both draw from here, so the two always show the same numbers.
//!
//! Every mean is the mean over the scenes that have the figure, exactly as
//! `/api/sweeps/{id}/grid` computes it.

use crate::db::{self, DbError};
use nrgs_schemas::Stage;
use nrgs_schemas::api::{ResultRow, RunInfo, RunRequest};
use nrgs_schemas::evaluation::metric;
use nrgs_schemas::stage::RegularizeParams;
use sqlx::SqlitePool;
use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};

/// The trial name of the lift-only baseline.
pub use nrgs_schemas::api::BASELINE_TRIAL;

/// The scene-level metrics the tables show, with their labels.
pub const METRICS: [(&str, &str); 2] = [
    (metric::MIOU, "mIoU"),
    (metric::LOCALIZATION_ACCURACY, "Localization accuracy"),
];

/// A trial of the run, with the params that tell trials apart.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialInfo {
    pub name: String,
    pub baseline: bool,
    /// `None` for the baseline.
    pub params: Option<RegularizeParams>,
}

impl TrialInfo {
    /// `(variance_weighted, variant)` of a regularized trial.
    pub fn configuration(&self) -> Option<(bool, &'static str)> {
        self.params
            .as_ref()
            .map(|p| (p.variance_weighted, p.variant.as_str()))
    }
}

/// How long the run's succeeded jobs of one stage took on one scene.
#[derive(Debug, Clone, PartialEq)]
pub struct StageRuntime {
    pub stage: String,
    pub scene: String,
    /// Jobs that ran (cache hits excluded).
    pub jobs: u64,
    /// Sum over those jobs of lease → completion.
    pub seconds: f64,
}

/// Everything the pages and the report show about one run.
#[derive(Debug, Clone)]
pub struct RunSummary {
    pub info: RunInfo,
    pub trials: Vec<TrialInfo>,
    /// `(trial, scene, metric) → value` of the scene-level figures.
    pub figures: BTreeMap<(String, String, String), f64>,
    pub runtimes: Vec<StageRuntime>,
    /// First lease and last completion of the run's jobs (ms), when any ran.
    pub started_ms: Option<i64>,
    pub last_completed_ms: Option<i64>,
}

impl RunSummary {
    /// Loads a run's summary; `None` for an unknown run.
    pub async fn load(pool: &SqlitePool, run_id: &str) -> Result<Option<RunSummary>, DbError> {
        let Some(info) = crate::runs::run_info_by_id(pool, run_id).await? else {
            return Ok(None);
        };
        let mut trials = Vec::new();
        for row in db::runs::trials(pool, run_id).await? {
            let params = match &row.params_json {
                Some(json) => Some(serde_json::from_str(json).map_err(DbError::Json)?),
                None => None,
            };
            trials.push(TrialInfo {
                name: row.name,
                baseline: row.baseline,
                params,
            });
        }
        sort_trials(&mut trials);
        let figures = db::results::scene_figures(pool, run_id)
            .await?
            .into_iter()
            .map(|r| ((r.trial, r.scene, r.metric), r.value))
            .collect();
        let times = db::jobs::run_stage_times(pool, run_id).await?;
        let started_ms = times.iter().map(|t| t.first_leased_ms).min();
        let last_completed_ms = times.iter().map(|t| t.last_succeeded_ms).max();
        let mut runtimes: Vec<StageRuntime> = times
            .into_iter()
            .map(|t| StageRuntime {
                stage: t.stage.as_str().to_string(),
                scene: t.scene,
                jobs: t.jobs as u64,
                seconds: t.total_ms.max(0) as f64 / 1000.0,
            })
            .collect();
        let stage_order = |name: &str| Stage::ALL.iter().position(|s| s.as_str() == name);
        runtimes.sort_by(|a, b| {
            stage_order(&a.stage)
                .cmp(&stage_order(&b.stage))
                .then(a.scene.cmp(&b.scene))
        });
        Ok(Some(RunSummary {
            info,
            trials,
            figures,
            runtimes,
            started_ms,
            last_completed_ms,
        }))
    }

    /// The summary of a run as REST shows it: the run (`GET /api/runs/{id}`) and its result
    /// rows (`GET /api/runs/{id}/results`). The trials come from the run's request, planned as
    /// the scheduler plans them; the figures are the scene-level rows (no frame, no query),
    /// so every table equals the one [`RunSummary::load`] gives the dashboard. REST does not
    /// carry job times: `runtimes` is empty.
    pub fn from_results(info: RunInfo, rows: &[ResultRow]) -> Result<RunSummary, String> {
        let request: RunRequest = serde_json::from_value(info.request.clone())
            .map_err(|e| format!("run {}: its request does not parse: {e}", info.id))?;
        let plan = crate::scheduler::normalize(&request, &info.scenes)
            .map_err(|e| format!("run {}: its request does not plan: {e}", info.id))?;
        let mut trials: Vec<TrialInfo> = plan
            .trials
            .into_iter()
            .map(|trial| TrialInfo {
                name: trial.name,
                baseline: trial.params.is_none(),
                params: trial.params,
            })
            .collect();
        sort_trials(&mut trials);
        let figures = rows
            .iter()
            .filter(|r| r.run_id == info.id && r.frame.is_none() && r.query.is_none())
            .map(|r| {
                (
                    (r.trial.clone(), r.scene.clone(), r.metric.clone()),
                    r.value,
                )
            })
            .collect();
        Ok(RunSummary {
            info,
            trials,
            figures,
            runtimes: Vec::new(),
            started_ms: None,
            last_completed_ms: None,
        })
    }

    /// A scene-level figure.
    pub fn value(&self, trial: &str, scene: &str, metric: &str) -> Option<f64> {
        self.figures
            .get(&(trial.to_string(), scene.to_string(), metric.to_string()))
            .copied()
    }

    /// The mean of a figure over the scenes that have it.
    pub fn mean(&self, trial: &str, metric: &str) -> Option<f64> {
        mean(
            self.info
                .scenes
                .iter()
                .filter_map(|scene| self.value(trial, scene, metric)),
        )
    }

    /// The per-scene table of a metric: the baseline and each trial as rows.
    pub fn scene_table(&self, metric: &str) -> SceneTable {
        let rows = self
            .trials
            .iter()
            .map(|trial| {
                let mut values: Vec<Option<f64>> = self
                    .info
                    .scenes
                    .iter()
                    .map(|scene| self.value(&trial.name, scene, metric))
                    .collect();
                values.push(self.mean(&trial.name, metric));
                TableRow {
                    trial: trial.name.clone(),
                    label: trial_label(trial),
                    values,
                }
            })
            .collect();
        let mut columns = self.info.scenes.clone();
        columns.push("mean".into());
        SceneTable::new(metric, columns, rows)
    }

    /// The ablation (the paper's Table 4): at the `(gamma, lambda_cos)` with the most
    /// configurations of (variance-weighted, variant), one row per configuration with the
    /// mean of each metric, and the baseline. `None` when no two configurations share a
    /// setting.
    pub fn ablation(&self) -> Option<SceneTable> {
        let mut groups: BTreeMap<(u64, u64), Vec<&TrialInfo>> = BTreeMap::new();
        for trial in &self.trials {
            if let Some(p) = &trial.params {
                groups
                    .entry((p.gamma.to_bits(), p.lambda_cos.to_bits()))
                    .or_default()
                    .push(trial);
            }
        }
        let (_, members) = groups.into_iter().max_by_key(|(key, members)| {
            let mut configurations: Vec<_> =
                members.iter().filter_map(|t| t.configuration()).collect();
            configurations.sort();
            configurations.dedup();
            // More configurations first; on ties the larger gamma (the method's setting).
            (configurations.len(), f64::from_bits(key.0) as i64)
        })?;
        let mut configurations: Vec<_> = members.iter().filter_map(|t| t.configuration()).collect();
        configurations.sort();
        configurations.dedup();
        if configurations.len() < 2 {
            return None;
        }
        // Method first: variance-weighted + shared, then shared only, then independent.
        let mut members = members;
        members.sort_by_key(|t| {
            let (weighted, variant) = t.configuration().unwrap_or((false, ""));
            (variant != "shared", !weighted, t.name.clone())
        });
        let metric_values = |trial: &str| -> Vec<Option<f64>> {
            METRICS
                .iter()
                .map(|(metric, _)| self.mean(trial, metric))
                .collect()
        };
        let mut rows = Vec::new();
        if let Some(baseline) = self.trials.iter().find(|t| t.baseline) {
            rows.push(TableRow {
                trial: baseline.name.clone(),
                label: "lift only (baseline)".into(),
                values: metric_values(&baseline.name),
            });
        }
        for trial in members {
            let (weighted, variant) = trial.configuration().unwrap_or((false, ""));
            rows.push(TableRow {
                trial: trial.name.clone(),
                label: format!(
                    "{} · {} MLP",
                    if weighted {
                        "variance-weighted"
                    } else {
                        "equal weights"
                    },
                    variant
                ),
                values: metric_values(&trial.name),
            });
        }
        Some(SceneTable::new(
            "ablation",
            METRICS.iter().map(|(_, label)| label.to_string()).collect(),
            rows,
        ))
    }

    /// The `gamma × lambda_cos` grids of a metric, one per (variance-weighted, variant) that
    /// has at least two settings; the mean over scenes, or one scene's figure.
    pub fn heatmaps(&self, metric: &str, scene: Option<&str>) -> Vec<Heatmap> {
        let mut groups: BTreeMap<(bool, &'static str), Vec<&TrialInfo>> = BTreeMap::new();
        for trial in &self.trials {
            if let Some(configuration) = trial.configuration() {
                groups.entry(configuration).or_default().push(trial);
            }
        }
        let mut out = Vec::new();
        // The method's configuration (weighted, shared) first.
        for ((weighted, variant), members) in groups.into_iter().rev() {
            let params = |t: &TrialInfo| t.params.clone().unwrap_or_default();
            let mut gammas: Vec<f64> = members.iter().map(|t| params(t).gamma).collect();
            let mut lambdas: Vec<f64> = members.iter().map(|t| params(t).lambda_cos).collect();
            for axis in [&mut gammas, &mut lambdas] {
                axis.sort_by(f64::total_cmp);
                axis.dedup();
            }
            if gammas.len() * lambdas.len() < 2 {
                continue;
            }
            let mut cells = Vec::new();
            for trial in &members {
                let p = params(trial);
                let value = match scene {
                    Some(scene) => self.value(&trial.name, scene, metric),
                    None => self.mean(&trial.name, metric),
                };
                cells.push(HeatmapCell {
                    gamma: p.gamma,
                    lambda_cos: p.lambda_cos,
                    trial: trial.name.clone(),
                    value,
                });
            }
            out.push(Heatmap {
                title: format!(
                    "{} · {} MLP",
                    if weighted {
                        "variance-weighted"
                    } else {
                        "equal weights"
                    },
                    variant
                ),
                metric: metric.to_string(),
                gammas,
                lambdas,
                cells,
                baseline: self
                    .trials
                    .iter()
                    .find(|t| t.baseline)
                    .and_then(|t| match scene {
                        Some(scene) => self.value(&t.name, scene, metric),
                        None => self.mean(&t.name, metric),
                    }),
            });
        }
        out
    }

    /// Seconds per stage (rows) and scene (columns, then the total).
    pub fn runtime_table(&self) -> SceneTable {
        let mut rows = Vec::new();
        for stage in Stage::ALL {
            let of_stage: Vec<&StageRuntime> = self
                .runtimes
                .iter()
                .filter(|r| r.stage == stage.as_str())
                .collect();
            if of_stage.is_empty() {
                continue;
            }
            let mut values: Vec<Option<f64>> = self
                .info
                .scenes
                .iter()
                .map(|scene| {
                    of_stage
                        .iter()
                        .find(|r| &r.scene == scene)
                        .map(|r| r.seconds)
                })
                .collect();
            values.push(Some(of_stage.iter().map(|r| r.seconds).sum()));
            let jobs: u64 = of_stage.iter().map(|r| r.jobs).sum();
            rows.push(TableRow {
                trial: stage.as_str().to_string(),
                label: format!("{} ({jobs} jobs)", stage.as_str()),
                values,
            });
        }
        let mut columns = self.info.scenes.clone();
        columns.push("total".into());
        SceneTable {
            metric: "seconds".into(),
            columns,
            rows,
            ranked: false,
            leaders: Vec::new(),
        }
    }
}

/// Loaded summaries, reused while the database's [change stamp](db::events::change_stamp)
/// stays the same: a finished run's pages then cost two index lookups and the rendering.
#[derive(Debug, Default)]
pub struct SummaryCache {
    entries: Mutex<HashMap<String, CacheEntry>>,
}

/// A cached summary with the change stamp it was loaded under.
type CacheEntry = ((i64, i64), Arc<RunSummary>);

/// How many runs' summaries the cache keeps (it is emptied when full).
const CACHED_RUNS: usize = 256;

impl SummaryCache {
    /// The summary of a run, from the cache when nothing changed since it was loaded.
    pub async fn get(
        &self,
        pool: &SqlitePool,
        run_id: &str,
    ) -> Result<Option<Arc<RunSummary>>, DbError> {
        // The stamp is read before loading: a change committed during the load leaves the
        // entry with the older stamp, so the next request loads again.
        let stamp = db::events::change_stamp(pool).await?;
        if let Some((cached, summary)) = self.entries.lock().expect("not poisoned").get(run_id)
            && *cached == stamp
        {
            return Ok(Some(summary.clone()));
        }
        let Some(summary) = RunSummary::load(pool, run_id).await? else {
            return Ok(None);
        };
        let summary = Arc::new(summary);
        let mut entries = self.entries.lock().expect("not poisoned");
        if entries.len() >= CACHED_RUNS {
            entries.clear();
        }
        entries.insert(run_id.to_string(), (stamp, summary.clone()));
        Ok(Some(summary))
    }
}

/// The baseline first, then the trials by name (the paper's row order).
fn sort_trials(trials: &mut [TrialInfo]) {
    trials.sort_by(|a, b| b.baseline.cmp(&a.baseline).then(a.name.cmp(&b.name)));
}

/// The mean of some values; `None` when there are none.
pub fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, count) = values.fold((0.0, 0usize), |(s, c), v| (s + v, c + 1));
    (count > 0).then(|| sum / count as f64)
}

/// How a trial is named in a table.
pub fn trial_label(trial: &TrialInfo) -> String {
    match &trial.params {
        None => "lift only (baseline)".into(),
        Some(p) => format!(
            "NRGS γ={} λ_cos={} {}{}",
            p.gamma,
            p.lambda_cos,
            p.variant.as_str(),
            if p.variance_weighted {
                ""
            } else {
                " equal-weights"
            }
        ),
    }
}

/// One row of a table.
#[derive(Debug, Clone, PartialEq)]
pub struct TableRow {
    /// The trial (or stage) the row is about.
    pub trial: String,
    pub label: String,
    /// One value per column.
    pub values: Vec<Option<f64>>,
}

/// How a value ranks within its column.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rank {
    Best,
    Second,
    Other,
}

/// A table of values with the best and second-best of each column known.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneTable {
    pub metric: String,
    pub columns: Vec<String>,
    pub rows: Vec<TableRow>,
    /// Whether higher is better and best/second are marked.
    pub ranked: bool,
    /// Per column, the best and second values (see [`SceneTable::rank`]).
    leaders: Vec<(Option<f64>, Option<f64>)>,
}

impl SceneTable {
    fn new(metric: &str, columns: Vec<String>, rows: Vec<TableRow>) -> SceneTable {
        SceneTable {
            leaders: leaders(columns.len(), &rows),
            metric: metric.to_string(),
            columns,
            rows,
            ranked: true,
        }
    }

    /// The rank of row `row`'s value in column `column`: the highest value of the column is
    /// best (ties all best), the next distinct value second. Nothing is ranked in a column
    /// with fewer than two values.
    pub fn rank(&self, row: usize, column: usize) -> Rank {
        let Some(value) = self.rows[row].values[column] else {
            return Rank::Other;
        };
        if !self.ranked {
            return Rank::Other;
        }
        match self.leaders.get(column) {
            Some((Some(best), _)) if value == *best => Rank::Best,
            Some((_, Some(second))) if value == *second => Rank::Second,
            _ => Rank::Other,
        }
    }
}

impl SceneTable {
    /// Whether the value at (row, column) is a mean over only some of the scenes (the
    /// `mean` column of a row that lacks a scene's figure): a run still in progress.
    pub fn is_partial_mean(&self, row: usize, column: usize) -> bool {
        let values = &self.rows[row].values;
        column + 1 == self.columns.len()
            && self.columns[column] == "mean"
            && values[column].is_some()
            && values[..column].iter().any(Option::is_none)
    }
}

/// The best and second-best distinct values of each column (`None` where a column has fewer
/// than two values, or only one distinct value for the second).
fn leaders(columns: usize, rows: &[TableRow]) -> Vec<(Option<f64>, Option<f64>)> {
    (0..columns)
        .map(|c| {
            let values: Vec<f64> = rows.iter().filter_map(|r| r.values[c]).collect();
            if values.len() < 2 {
                return (None, None);
            }
            let best = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let second = values
                .iter()
                .copied()
                .filter(|v| *v < best)
                .fold(None, |acc: Option<f64>, v| {
                    Some(acc.map_or(v, |a| a.max(v)))
                });
            (Some(best), second)
        })
        .collect()
}

/// One cell of a heatmap.
#[derive(Debug, Clone, PartialEq)]
pub struct HeatmapCell {
    pub gamma: f64,
    pub lambda_cos: f64,
    pub trial: String,
    pub value: Option<f64>,
}

/// A `gamma × lambda_cos` grid of one metric.
#[derive(Debug, Clone, PartialEq)]
pub struct Heatmap {
    pub title: String,
    pub metric: String,
    pub gammas: Vec<f64>,
    pub lambdas: Vec<f64>,
    pub cells: Vec<HeatmapCell>,
    /// The baseline's figure, for reference.
    pub baseline: Option<f64>,
}

impl Heatmap {
    /// The cell at `(gamma, lambda_cos)`.
    pub fn cell(&self, gamma: f64, lambda_cos: f64) -> Option<&HeatmapCell> {
        self.cells
            .iter()
            .find(|c| c.gamma == gamma && c.lambda_cos == lambda_cos)
    }

    /// The cell with the highest value.
    pub fn best(&self) -> Option<&HeatmapCell> {
        self.cells
            .iter()
            .filter(|c| c.value.is_some())
            .max_by(|a, b| a.value.unwrap_or(0.0).total_cmp(&b.value.unwrap_or(0.0)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(values: &[&[Option<f64>]]) -> SceneTable {
        SceneTable::new(
            "miou",
            vec!["a".into(), "b".into()],
            values
                .iter()
                .enumerate()
                .map(|(i, v)| TableRow {
                    trial: format!("t{i}"),
                    label: format!("t{i}"),
                    values: v.to_vec(),
                })
                .collect(),
        )
    }

    #[test]
    fn best_and_second_per_column_with_ties_and_gaps() {
        let t = table(&[
            &[Some(0.5), Some(0.1)],
            &[Some(0.7), None],
            &[Some(0.7), Some(0.3)],
            &[Some(0.6), Some(0.2)],
        ]);
        assert_eq!(t.rank(1, 0), Rank::Best);
        assert_eq!(t.rank(2, 0), Rank::Best);
        assert_eq!(t.rank(3, 0), Rank::Second);
        assert_eq!(t.rank(0, 0), Rank::Other);
        assert_eq!(t.rank(2, 1), Rank::Best);
        assert_eq!(t.rank(3, 1), Rank::Second);
        assert_eq!(t.rank(1, 1), Rank::Other);
        // A lone value is not ranked.
        let lone = table(&[&[Some(0.5), None], &[None, None]]);
        assert_eq!(lone.rank(0, 0), Rank::Other);
    }

    #[test]
    fn mean_of_nothing_is_none() {
        assert_eq!(mean([].into_iter()), None);
        assert_eq!(mean([1.0, 2.0, 4.5].into_iter()), Some(2.5));
    }
}
