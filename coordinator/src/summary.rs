//! A run's results summarized the way the paper lays them out: the per-scene table (trials as
//! rows, scenes and the mean as columns, best and second marked), the ablation table, the
//! `gamma × lambda_cos` grids and the runtime per stage and scene. The dashboard and the report
//! both draw from here, so the two always show the same numbers.
//!
//! Seeds are replicates. The unit of every table, grid and best is a [`Setting`]: the trials
//! of the run that differ only in their seed. A setting's figure on a scene is the mean over
//! its seeds; its figure over scenes is, per seed, the mean over the scenes that seed has,
//! then the mean over seeds, with the sample standard deviation and the count of seeds beside
//! it ([`Stat`]). `/api/sweeps/{id}/grid` serves exactly these numbers.

use crate::db::Pool;
use crate::db::{self, DbError};
use nrgs_schemas::Stage;
use nrgs_schemas::api::{BestCell, GridCell, ResultRow, RunInfo, RunRequest, SceneStat, SeedStat};
use nrgs_schemas::evaluation::metric;
use nrgs_schemas::stage::RegularizeParams;
use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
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

/// A figure over a setting's seeds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stat {
    pub mean: f64,
    /// The sample standard deviation (divided by n − 1); `None` below two values.
    pub std: Option<f64>,
    /// How many seeds have the figure.
    pub n: usize,
    /// How many seeds the setting has.
    pub of: usize,
}

impl Stat {
    /// The statistics of `values` (one per seed) of a setting with `of` seeds; `None` when
    /// there are no values.
    pub fn of(values: &[f64], of: usize) -> Option<Stat> {
        let n = values.len();
        let mean = mean(values.iter().copied())?;
        let std = (n >= 2).then(|| {
            let squares: f64 = values.iter().map(|v| (v - mean) * (v - mean)).sum();
            (squares / (n - 1) as f64).sqrt()
        });
        Some(Stat { mean, std, n, of })
    }

    /// Whether fewer seeds than the setting has are in the figure.
    pub fn short(&self) -> bool {
        self.n < self.of
    }

    /// As REST serves it.
    pub fn to_api(self) -> SeedStat {
        SeedStat {
            mean: self.mean,
            std: self.std,
            n: self.n as u64,
            num_seeds: self.of as u64,
        }
    }

    /// `0.512 ± 0.010` (the std only with two seeds or more), `digits` decimals, and
    /// ` (n 1/2)` when seeds are missing.
    pub fn text(&self, digits: usize) -> String {
        let mut text = format!("{:.digits$}", self.mean);
        if let Some(std) = self.std {
            text.push_str(&format!(" ± {std:.digits$}"));
        }
        if self.short() {
            text.push_str(&format!(" (n {}/{})", self.n, self.of));
        }
        text
    }
}

/// The trials of a run that differ only in their seed: the replicates of one setting.
#[derive(Debug, Clone, PartialEq)]
pub struct Setting {
    /// The trial name without its `_s<seed>`, or the trial name where there is none.
    pub name: String,
    pub baseline: bool,
    /// The first seed's params; `None` for the baseline.
    pub params: Option<RegularizeParams>,
    /// `(seed, trial name)`, by seed.
    pub replicates: Vec<(u64, String)>,
}

impl Setting {
    /// `(variance_weighted, variant)` of a regularized setting.
    pub fn configuration(&self) -> Option<(bool, &'static str)> {
        self.params
            .as_ref()
            .map(|p| (p.variance_weighted, p.variant.as_str()))
    }

    /// The trial names of the replicates.
    pub fn trials(&self) -> impl Iterator<Item = &str> {
        self.replicates.iter().map(|(_, t)| t.as_str())
    }
}

/// The settings of some trials: trials with equal params but for the seed and equal names
/// but for a trailing `_s<seed>` are one setting. The baseline first, then by name.
pub fn settings_of(trials: &[TrialInfo]) -> Vec<Setting> {
    let mut groups: BTreeMap<(String, String), Setting> = BTreeMap::new();
    for trial in trials {
        let (name, key, seed) = match &trial.params {
            None => (trial.name.clone(), String::new(), 0),
            Some(p) => {
                let suffix = format!("_s{}", p.seed);
                let name = trial
                    .name
                    .strip_suffix(&suffix)
                    .filter(|stem| !stem.is_empty())
                    .unwrap_or(&trial.name)
                    .to_string();
                let unseeded = RegularizeParams {
                    seed: 0,
                    ..p.clone()
                };
                (
                    name,
                    serde_json::to_string(&unseeded).unwrap_or_default(),
                    p.seed,
                )
            }
        };
        let setting = groups
            .entry((name.clone(), key))
            .or_insert_with(|| Setting {
                name,
                baseline: trial.baseline,
                params: trial.params.clone(),
                replicates: Vec::new(),
            });
        setting.replicates.push((seed, trial.name.clone()));
    }
    let mut settings: Vec<Setting> = groups.into_values().collect();
    // Two settings of one name (equal stems, other params): each keeps its trial names.
    let mut seen: HashMap<String, usize> = HashMap::new();
    for setting in &settings {
        *seen.entry(setting.name.clone()).or_default() += 1;
    }
    for setting in &mut settings {
        if seen[&setting.name] > 1 {
            setting.name = setting.replicates[0].1.clone();
        }
        setting.replicates.sort();
        if let Some((_, first)) = setting.replicates.first()
            && let Some(trial) = trials.iter().find(|t| &t.name == first)
        {
            setting.params = trial.params.clone();
        }
    }
    settings.sort_by(|a, b| b.baseline.cmp(&a.baseline).then(a.name.cmp(&b.name)));
    settings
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
    /// The trials grouped by seed ([`settings_of`]).
    pub settings: Vec<Setting>,
    /// `(trial, scene, metric) → value` of the scene-level figures.
    pub figures: BTreeMap<(String, String, String), f64>,
    /// `(trial, metric) → ` the mean of its figures over the run's scenes that have it, and
    /// how many scenes that is (derived in [`RunSummary::new`]; every table and grid asks for it
    /// many times).
    pub trial_means: HashMap<(String, String), (f64, usize)>,
    /// `trial → metric → scene → value`: the figures again, for lookups by `&str` without
    /// building a key (a table asks once per cell).
    by_trial: HashMap<String, HashMap<String, HashMap<String, f64>>>,
    pub runtimes: Vec<StageRuntime>,
    /// First lease and last completion of the run's jobs (ms), when any ran.
    pub started_ms: Option<i64>,
    pub last_completed_ms: Option<i64>,
}

impl RunSummary {
    /// Loads a run's summary; `None` for an unknown run.
    pub async fn load(pool: &Pool, run_id: &str) -> Result<Option<RunSummary>, DbError> {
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
        Ok(Some(RunSummary::new(
            info,
            trials,
            figures,
            runtimes,
            (started_ms, last_completed_ms),
        )))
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
        Ok(RunSummary::new(
            info,
            trials,
            figures,
            Vec::new(),
            (None, None),
        ))
    }

    /// A scene-level figure.
    pub fn value(&self, trial: &str, scene: &str, metric: &str) -> Option<f64> {
        self.by_trial.get(trial)?.get(metric)?.get(scene).copied()
    }

    /// The mean of a figure over the scenes that have it.
    pub fn mean(&self, trial: &str, metric: &str) -> Option<f64> {
        self.trial_means
            .get(&(trial.to_string(), metric.to_string()))
            .map(|(mean, _)| *mean)
    }

    /// A summary of these trials and figures, with everything derived from them: the
    /// settings, each trial's mean over the run's scenes and the lookup index. `times` is the
    /// first lease and the last completion.
    pub fn new(
        info: RunInfo,
        trials: Vec<TrialInfo>,
        figures: BTreeMap<(String, String, String), f64>,
        runtimes: Vec<StageRuntime>,
        times: (Option<i64>, Option<i64>),
    ) -> RunSummary {
        RunSummary {
            info,
            settings: settings_of(&trials),
            trials,
            figures,
            trial_means: HashMap::new(),
            by_trial: HashMap::new(),
            runtimes,
            started_ms: times.0,
            last_completed_ms: times.1,
        }
        .with_means()
    }

    /// Fills [`RunSummary::trial_means`] (from the figures of the run's scenes) and the
    /// lookup index from the figures.
    fn with_means(mut self) -> Self {
        let scenes: std::collections::HashSet<&str> =
            self.info.scenes.iter().map(String::as_str).collect();
        let mut sums: HashMap<(String, String), (f64, usize)> = HashMap::new();
        self.by_trial.clear();
        for ((trial, scene, metric), value) in &self.figures {
            self.by_trial
                .entry(trial.clone())
                .or_default()
                .entry(metric.clone())
                .or_default()
                .insert(scene.clone(), *value);
            if scenes.contains(scene.as_str()) {
                let entry = sums.entry((trial.clone(), metric.clone())).or_default();
                entry.0 += value;
                entry.1 += 1;
            }
        }
        self.trial_means = sums
            .into_iter()
            .map(|(key, (sum, count))| (key, (sum / count as f64, count)))
            .collect();
        self
    }

    /// A setting's figure on one scene, over its seeds.
    pub fn scene_stat(&self, setting: &Setting, scene: &str, metric: &str) -> Option<Stat> {
        let values: Vec<f64> = setting
            .trials()
            .filter_map(|trial| self.value(trial, scene, metric))
            .collect();
        Stat::of(&values, setting.replicates.len())
    }

    /// A setting's figure over scenes: per seed the mean over the scenes that seed has, then
    /// the statistics over seeds.
    pub fn stat(&self, setting: &Setting, metric: &str) -> Option<Stat> {
        let values: Vec<f64> = setting
            .trials()
            .filter_map(|trial| self.mean(trial, metric))
            .collect();
        Stat::of(&values, setting.replicates.len())
    }

    /// Whether some (seed, scene) of a setting lacks the figure.
    pub fn incomplete(&self, setting: &Setting, metric: &str) -> bool {
        setting.trials().any(|trial| {
            self.trial_means
                .get(&(trial.to_string(), metric.to_string()))
                .is_none_or(|(_, count)| *count < self.info.scenes.len())
        })
    }

    /// The setting of that name.
    pub fn setting(&self, name: &str) -> Option<&Setting> {
        self.settings.iter().find(|s| s.name == name)
    }

    /// The per-scene table of a metric: the baseline and each setting as rows, each cell the
    /// mean over seeds with its spread.
    pub fn scene_table(&self, metric: &str) -> SceneTable {
        let rows = self
            .settings
            .iter()
            .map(|setting| {
                let mut stats: Vec<Option<Stat>> = self
                    .info
                    .scenes
                    .iter()
                    .map(|scene| self.scene_stat(setting, scene, metric))
                    .collect();
                stats.push(self.stat(setting, metric));
                TableRow::of_stats(
                    &setting.name,
                    setting_label(setting),
                    stats,
                    self.incomplete(setting, metric),
                )
            })
            .collect();
        let mut columns = self.info.scenes.clone();
        columns.push("mean".into());
        SceneTable::new(metric, columns, rows)
    }

    /// The per-scene table of a metric with one row per trial (each seed its own row): the
    /// dashboard's per-seed toggle.
    pub fn scene_table_per_seed(&self, metric: &str) -> SceneTable {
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
                let label = match &trial.params {
                    Some(p) => format!("{} · seed {}", trial_label(trial), p.seed),
                    None => trial_label(trial),
                };
                TableRow::of_stats(
                    &trial.name,
                    label,
                    values
                        .iter()
                        .map(|v| v.and_then(|v| Stat::of(&[v], 1)))
                        .collect(),
                    false,
                )
            })
            .collect();
        let mut columns = self.info.scenes.clone();
        columns.push("mean".into());
        SceneTable::new(metric, columns, rows)
    }

    /// The ablation (the paper's Table 4): at the `(gamma, lambda_cos)` with the most
    /// configurations of (variance-weighted, variant), one row per configuration with the
    /// mean of each metric over scenes and seeds, and the baseline. `None` when no two
    /// configurations share a setting.
    pub fn ablation(&self) -> Option<SceneTable> {
        let mut groups: BTreeMap<(u64, u64), Vec<&Setting>> = BTreeMap::new();
        for setting in &self.settings {
            if let Some(p) = &setting.params {
                groups
                    .entry((p.gamma.to_bits(), p.lambda_cos.to_bits()))
                    .or_default()
                    .push(setting);
            }
        }
        let configurations_of = |members: &[&Setting]| {
            let mut configurations: Vec<_> =
                members.iter().filter_map(|s| s.configuration()).collect();
            configurations.sort();
            configurations.dedup();
            configurations.len()
        };
        let (_, mut members) = groups.into_iter().max_by_key(|(key, members)| {
            // More configurations first; on ties the larger gamma (the method's setting).
            (configurations_of(members), f64::from_bits(key.0) as i64)
        })?;
        if configurations_of(&members) < 2 {
            return None;
        }
        // Method first: variance-weighted + shared, then shared only, then independent.
        members.sort_by_key(|s| {
            let (weighted, variant) = s.configuration().unwrap_or((false, ""));
            (variant != "shared", !weighted, s.name.clone())
        });
        let row = |setting: &Setting, label: String| {
            let stats = METRICS
                .iter()
                .map(|(metric, _)| self.stat(setting, metric))
                .collect();
            let partial = METRICS
                .iter()
                .any(|(metric, _)| self.incomplete(setting, metric));
            TableRow::of_stats(&setting.name, label, stats, partial)
        };
        let mut rows = Vec::new();
        if let Some(baseline) = self.settings.iter().find(|s| s.baseline) {
            rows.push(row(baseline, "lift only (baseline)".into()));
        }
        for setting in members {
            let (weighted, variant) = setting.configuration().unwrap_or((false, ""));
            rows.push(row(setting, configuration_label(weighted, variant)));
        }
        Some(SceneTable::new(
            "ablation",
            METRICS.iter().map(|(_, label)| label.to_string()).collect(),
            rows,
        ))
    }

    /// The `gamma × lambda_cos` grids of a metric, one per (variance-weighted, variant) that
    /// has at least two settings; each cell the mean over seeds of the mean over scenes, or
    /// of one scene's figure.
    pub fn heatmaps(&self, metric: &str, scene: Option<&str>) -> Vec<Heatmap> {
        self.heatmaps_on(metric, scene, "gamma", "lambda_cos")
    }

    /// The numeric regularize fields whose value differs between the run's settings (the
    /// axes a heatmap can take), in [`NUMERIC_AXES`] order.
    pub fn swept_axes(&self) -> Vec<&'static str> {
        NUMERIC_AXES
            .iter()
            .copied()
            .filter(|axis| {
                let mut values: Vec<f64> = self
                    .settings
                    .iter()
                    .filter_map(|s| s.params.as_ref()?.numeric_field(axis))
                    .collect();
                values.sort_by(f64::total_cmp);
                values.dedup();
                values.len() > 1
            })
            .collect()
    }

    /// The `rows × columns` grids of a metric (two numeric fields of [`NUMERIC_AXES`]), one
    /// per (variance-weighted, variant) with at least two cells. A cell holds the settings
    /// with that pair of values: its figure pools their seeds, so it is the mean over the
    /// other axes (and the seeds) when the grid is full.
    pub fn heatmaps_on(
        &self,
        metric: &str,
        scene: Option<&str>,
        rows_axis: &str,
        columns_axis: &str,
    ) -> Vec<Heatmap> {
        let mut groups: BTreeMap<(bool, &'static str), Vec<&Setting>> = BTreeMap::new();
        for setting in &self.settings {
            if let Some(configuration) = setting.configuration() {
                groups.entry(configuration).or_default().push(setting);
            }
        }
        // One value per seed of a setting: its scene's figure or its mean over scenes.
        let seed_values = |setting: &Setting| -> Vec<f64> {
            setting
                .trials()
                .filter_map(|trial| match scene {
                    Some(scene) => self.value(trial, scene, metric),
                    None => self.mean(trial, metric),
                })
                .collect()
        };
        let axis = |s: &Setting, axis: &str| {
            s.params
                .as_ref()
                .and_then(|p| p.numeric_field(axis))
                .unwrap_or(f64::NAN)
        };
        let mut out = Vec::new();
        // The method's configuration (weighted, shared) first.
        for ((weighted, variant), members) in groups.into_iter().rev() {
            let mut rows: Vec<f64> = members.iter().map(|s| axis(s, rows_axis)).collect();
            let mut columns: Vec<f64> = members.iter().map(|s| axis(s, columns_axis)).collect();
            for values in [&mut rows, &mut columns] {
                values.sort_by(f64::total_cmp);
                values.dedup();
            }
            if rows.len() * columns.len() < 2 || rows.iter().chain(&columns).any(|v| v.is_nan()) {
                continue;
            }
            let mut cells = Vec::new();
            for &row in &rows {
                for &column in &columns {
                    let inside: Vec<&&Setting> = members
                        .iter()
                        .filter(|s| axis(s, rows_axis) == row && axis(s, columns_axis) == column)
                        .collect();
                    if inside.is_empty() {
                        continue;
                    }
                    let values: Vec<f64> = inside.iter().flat_map(|s| seed_values(s)).collect();
                    let planned = inside.iter().map(|s| s.replicates.len()).sum();
                    let stat = Stat::of(&values, planned);
                    cells.push(HeatmapCell {
                        row,
                        column,
                        trial: inside
                            .iter()
                            .map(|s| s.name.as_str())
                            .collect::<Vec<_>>()
                            .join(" "),
                        settings: inside.len(),
                        value: stat.map(|s| s.mean),
                        stat,
                    });
                }
            }
            out.push(Heatmap {
                title: configuration_label(weighted, variant),
                metric: metric.to_string(),
                rows_axis: rows_axis.to_string(),
                columns_axis: columns_axis.to_string(),
                rows,
                columns,
                cells,
                baseline: self
                    .settings
                    .iter()
                    .find(|s| s.baseline)
                    .and_then(|s| Stat::of(&seed_values(s), s.replicates.len()))
                    .map(|s| s.mean),
            });
        }
        out
    }

    /// The sweep grid as `/api/sweeps/{id}/grid` serves it: per setting and scene-level
    /// metric, the statistics over seeds (over scenes and per scene).
    pub fn grid_cells(&self) -> Vec<GridCell> {
        let mut out = Vec::new();
        let mut metrics_of: HashMap<&str, Vec<&str>> = HashMap::new();
        for (trial, metric) in self.trial_means.keys() {
            metrics_of.entry(trial).or_default().push(metric);
        }
        for setting in &self.settings {
            let mut metrics: Vec<&str> = setting
                .trials()
                .flat_map(|trial| metrics_of.get(trial).into_iter().flatten().copied())
                .collect();
            metrics.sort_unstable();
            metrics.dedup();
            for metric in metrics {
                let Some(stat) = self.stat(setting, metric) else {
                    continue;
                };
                let per_scene: Vec<SceneStat> = self
                    .info
                    .scenes
                    .iter()
                    .filter_map(|scene| {
                        self.scene_stat(setting, scene, metric)
                            .map(|stat| SceneStat {
                                scene: scene.clone(),
                                stat: stat.to_api(),
                            })
                    })
                    .collect();
                let p = setting.params.as_ref();
                out.push(GridCell {
                    trial: setting.name.clone(),
                    gamma: p.map(|p| p.gamma),
                    lambda_cos: p.map(|p| p.lambda_cos),
                    variant: p.map(|p| p.variant.as_str().to_string()),
                    variance_weighted: p.map(|p| p.variance_weighted),
                    metric: metric.to_string(),
                    mean: stat.mean,
                    std: stat.std,
                    n: stat.n as u64,
                    num_seeds: stat.of as u64,
                    num_scenes: per_scene.len() as u64,
                    trials: setting.replicates.clone(),
                    params: setting.params.clone(),
                    per_scene,
                });
            }
        }
        out
    }

    /// The best regularized setting of a metric by its mean over seeds, the second, and
    /// whether the two are within one standard deviation; `None` before any result.
    pub fn best(&self, metric: &str) -> Option<BestCell> {
        let mut cells: Vec<GridCell> = self
            .grid_cells()
            .into_iter()
            .filter(|c| c.metric == metric && c.params.is_some())
            .collect();
        cells.sort_by(|a, b| b.mean.total_cmp(&a.mean).then(a.trial.cmp(&b.trial)));
        let mut cells = cells.into_iter();
        let best = cells.next()?;
        let second = cells.next();
        let within_one_std = second
            .as_ref()
            .is_some_and(|second| within_one_std(&best, second));
        Some(BestCell {
            best,
            second,
            within_one_std,
        })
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
            rows.push(TableRow::of_values(
                stage.as_str(),
                format!("{} ({jobs} jobs)", stage.as_str()),
                values,
            ));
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
    pub async fn get(&self, pool: &Pool, run_id: &str) -> Result<Option<Arc<RunSummary>>, DbError> {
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

/// How a (variance weighting, variant) configuration is named: `variance-weighted · shared
/// MLP`.
pub fn configuration_label(weighted: bool, variant: &str) -> String {
    let weighting = if weighted {
        "variance-weighted"
    } else {
        "equal weights"
    };
    format!("{weighting} · {variant} MLP")
}

/// How a trial is named in a table.
pub fn trial_label(trial: &TrialInfo) -> String {
    params_label(trial.params.as_ref())
}

/// How a setting is named in a table (its seeds are its replicates, not part of the name).
pub fn setting_label(setting: &Setting) -> String {
    params_label(setting.params.as_ref())
}

fn params_label(params: Option<&RegularizeParams>) -> String {
    let Some(p) = params else {
        return "lift only (baseline)".into();
    };
    let mut label = format!(
        "NRGS γ={} λ_cos={} {}{}",
        p.gamma,
        p.lambda_cos,
        p.variant.as_str(),
        if p.variance_weighted {
            ""
        } else {
            " equal-weights"
        }
    );
    // Every other field that is not the default, so that settings that differ only there
    // (a grid over epochs, a capacity probe) never share a label. Two settings that differ in
    // a field differ from the default in it at least once.
    let defaults = RegularizeParams::default();
    for (field, _) in nrgs_schemas::stage::TRIAL_NAME_AXES {
        let value = p.numeric_field(field);
        if value != defaults.numeric_field(field) {
            let _ = write!(label, " {field}={}", value.unwrap_or(f64::NAN));
        }
    }
    if p.precision != defaults.precision {
        let precision = serde_json::to_value(p.precision).unwrap_or_default();
        let _ = write!(label, " precision={}", precision.as_str().unwrap_or("?"));
    }
    label
}

/// Whether two settings' figures are within one standard deviation (the larger of the two)
/// of each other. Without a spread (one seed) they never are.
pub fn within_one_std(a: &GridCell, b: &GridCell) -> bool {
    let spread = a.std.unwrap_or(0.0).max(b.std.unwrap_or(0.0));
    spread > 0.0 && (a.mean - b.mean).abs() <= spread
}

/// One row of a table.
#[derive(Debug, Clone, PartialEq)]
pub struct TableRow {
    /// The setting (or trial, or stage) the row is about.
    pub trial: String,
    pub label: String,
    /// One value per column: the mean over seeds.
    pub values: Vec<Option<f64>>,
    /// One per column: the mean with its spread and count of seeds.
    pub stats: Vec<Option<Stat>>,
    /// Whether some (seed, scene) of the row has no figure yet: its means are partial.
    pub partial: bool,
}

impl TableRow {
    /// A row of statistics.
    pub fn of_stats(trial: &str, label: String, stats: Vec<Option<Stat>>, partial: bool) -> Self {
        TableRow {
            trial: trial.to_string(),
            label,
            values: stats.iter().map(|s| s.map(|s| s.mean)).collect(),
            stats,
            partial,
        }
    }

    /// A row of single values (no seeds).
    pub fn of_values(trial: &str, label: String, values: Vec<Option<f64>>) -> Self {
        let stats = values
            .iter()
            .map(|v| v.and_then(|v| Stat::of(&[v], 1)))
            .collect();
        TableRow::of_stats(trial, label, stats, false)
    }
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
        let row = &self.rows[row];
        column + 1 == self.columns.len()
            && self.columns[column] == "mean"
            && row.values[column].is_some()
            && (row.partial || row.values[..column].iter().any(Option::is_none))
    }

    /// The columns whose best and second rows are within one standard deviation (the larger
    /// of the two) of each other, with the two rows' labels: a ranking these seeds do not
    /// decide.
    pub fn close_calls(&self) -> Vec<(usize, String, String)> {
        if !self.ranked {
            return Vec::new();
        }
        let mut out = Vec::new();
        for column in 0..self.columns.len() {
            let find = |rank: Rank| (0..self.rows.len()).find(|&r| self.rank(r, column) == rank);
            let (Some(best), Some(second)) = (find(Rank::Best), find(Rank::Second)) else {
                continue;
            };
            let (Some(a), Some(b)) = (
                self.rows[best].stats[column],
                self.rows[second].stats[column],
            ) else {
                continue;
            };
            let spread = a.std.unwrap_or(0.0).max(b.std.unwrap_or(0.0));
            if spread > 0.0 && (a.mean - b.mean).abs() <= spread {
                out.push((
                    column,
                    self.rows[best].label.clone(),
                    self.rows[second].label.clone(),
                ));
            }
        }
        out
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

/// The numeric regularize fields a heatmap can take as an axis, in the order they are
/// offered.
pub const NUMERIC_AXES: [&str; 9] = [
    "gamma",
    "lambda_cos",
    "epochs",
    "hidden_width",
    "num_blocks",
    "pe_frequencies",
    "batch_size",
    "learning_rate",
    "weight_decay",
];

/// How an axis is labelled on a chart.
pub fn axis_label(axis: &str) -> &str {
    match axis {
        "gamma" => "γ",
        "lambda_cos" => "λ_cos",
        other => other,
    }
}

/// One cell of a heatmap: the settings with its pair of axis values.
#[derive(Debug, Clone, PartialEq)]
pub struct HeatmapCell {
    /// The rows axis' value.
    pub row: f64,
    /// The columns axis' value.
    pub column: f64,
    /// The settings' names, space-separated (one name where the grid has no other axis).
    pub trial: String,
    /// How many settings the cell pools.
    pub settings: usize,
    /// The mean over the settings' seeds.
    pub value: Option<f64>,
    /// The mean with its spread and count of seeds.
    pub stat: Option<Stat>,
}

/// A `rows_axis × columns_axis` grid of one metric.
#[derive(Debug, Clone, PartialEq)]
pub struct Heatmap {
    pub title: String,
    pub metric: String,
    /// A field of [`NUMERIC_AXES`] (`gamma` by default).
    pub rows_axis: String,
    /// A field of [`NUMERIC_AXES`] (`lambda_cos` by default).
    pub columns_axis: String,
    pub rows: Vec<f64>,
    pub columns: Vec<f64>,
    pub cells: Vec<HeatmapCell>,
    /// The baseline's figure, for reference.
    pub baseline: Option<f64>,
}

impl Heatmap {
    /// The cell at `(row, column)`.
    pub fn cell(&self, row: f64, column: f64) -> Option<&HeatmapCell> {
        self.cells
            .iter()
            .find(|c| c.row == row && c.column == column)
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
                .map(|(i, v)| TableRow::of_values(&format!("t{i}"), format!("t{i}"), v.to_vec()))
                .collect(),
        )
    }

    #[test]
    fn labels_name_every_field_that_is_not_the_default() {
        let defaults = RegularizeParams::default();
        assert_eq!(
            params_label(Some(&defaults)),
            "NRGS γ=3 λ_cos=1 shared",
            "the defaults add nothing"
        );
        assert_eq!(params_label(None), "lift only (baseline)");
        let probe = RegularizeParams {
            epochs: 60,
            pe_frequencies: 10,
            learning_rate: 0.0005,
            variance_weighted: false,
            precision: nrgs_schemas::stage::FeaturePrecision::F32,
            seed: 7,
            ..defaults.clone()
        };
        assert_eq!(
            params_label(Some(&probe)),
            "NRGS γ=3 λ_cos=1 shared equal-weights epochs=60 pe_frequencies=10 \
             learning_rate=0.0005 precision=f32",
            "the seed is a replicate, not part of a setting's label"
        );
        // Settings that differ in one field only never share a label.
        let mut labels = std::collections::BTreeSet::new();
        for (field, _) in nrgs_schemas::stage::TRIAL_NAME_AXES {
            let mut params = defaults.clone();
            let value = params.numeric_field(field).unwrap();
            let changed = if field == "learning_rate" || field == "weight_decay" {
                value + 0.25
            } else {
                value + 1.0
            };
            params.set_axis(field, changed).unwrap();
            assert!(labels.insert(params_label(Some(&params))), "{field}");
        }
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
    fn stat_is_the_mean_the_sample_std_and_the_count() {
        // 0.5 and 0.7: mean 0.6, std sqrt((0.01 + 0.01) / 1) = 0.141421…
        let two = Stat::of(&[0.5, 0.7], 2).unwrap();
        assert!((two.mean - 0.6).abs() < 1e-15);
        assert!((two.std.unwrap() - 0.02f64.sqrt()).abs() < 1e-15);
        assert_eq!((two.n, two.of, two.short()), (2, 2, false));
        assert_eq!(two.text(3), "0.600 ± 0.141");
        // 1, 2, 4: mean 7/3, squares 16/9 + 1/9 + 25/9 = 42/9, / 2 = 7/3.
        let three = Stat::of(&[1.0, 2.0, 4.0], 3).unwrap();
        assert!((three.std.unwrap() - (7.0f64 / 3.0).sqrt()).abs() < 1e-12);
        // One of two seeds: no spread, and it says so.
        let one = Stat::of(&[0.25], 2).unwrap();
        assert_eq!((one.std, one.short()), (None, true));
        assert_eq!(one.text(2), "0.25 (n 1/2)");
        assert_eq!(Stat::of(&[], 2), None);
    }

    fn trial(name: &str, params: Option<RegularizeParams>) -> TrialInfo {
        TrialInfo {
            name: name.into(),
            baseline: params.is_none(),
            params,
        }
    }

    #[test]
    fn trials_that_differ_only_in_their_seed_are_one_setting() {
        let seeded = |gamma: f64, seed: u64| RegularizeParams {
            gamma,
            seed,
            ..Default::default()
        };
        let trials = [
            trial("g3_l1_shared_s1", Some(seeded(3.0, 1))),
            trial("baseline", None),
            trial("g3_l1_shared_s0", Some(seeded(3.0, 0))),
            trial("g0_l1_shared_s0", Some(seeded(0.0, 0))),
            // Named trials: `mine_s<seed>` per seed, and a single-seed name kept whole.
            trial("mine_s4", Some(seeded(1.0, 4))),
            trial("mine_s5", Some(seeded(1.0, 5))),
            trial("solo", Some(seeded(2.0, 9))),
        ];
        let settings = settings_of(&trials);
        let names: Vec<(&str, Vec<u64>)> = settings
            .iter()
            .map(|s| {
                (
                    s.name.as_str(),
                    s.replicates.iter().map(|(seed, _)| *seed).collect(),
                )
            })
            .collect();
        assert_eq!(
            names,
            [
                ("baseline", vec![0]),
                ("g0_l1_shared", vec![0]),
                ("g3_l1_shared", vec![0, 1]),
                ("mine", vec![4, 5]),
                ("solo", vec![9]),
            ]
        );
        assert_eq!(
            settings[2].params.as_ref().unwrap().seed,
            0,
            "the first seed's"
        );
        // Equal stems with other params stay apart, each under its trial name.
        let clash = settings_of(&[
            trial("x_s0", Some(seeded(1.0, 0))),
            trial("x_s1", Some(seeded(2.0, 1))),
        ]);
        let names: Vec<&str> = clash.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["x_s0", "x_s1"]);
    }

    #[test]
    fn a_heatmap_over_two_other_axes_pools_the_settings_of_each_cell() {
        // epochs × hidden_width with γ ∈ {0, 3} averaged: each cell pools two settings.
        let mut trials = Vec::new();
        let mut figures = BTreeMap::new();
        for gamma in [0.0, 3.0] {
            for epochs in [10, 20] {
                for hidden_width in [64, 128] {
                    let params = RegularizeParams {
                        gamma,
                        epochs,
                        hidden_width,
                        ..Default::default()
                    };
                    let name = params.trial_name_swept(&["epochs", "hidden_width"]);
                    let value =
                        gamma / 10.0 + f64::from(epochs) / 100.0 + f64::from(hidden_width) / 1000.0;
                    figures.insert((name.clone(), "a".to_string(), "miou".to_string()), value);
                    trials.push(trial(&name, Some(params)));
                }
            }
        }
        let summary = RunSummary::new(
            RunInfo {
                id: "run-x".into(),
                dataset: "d".into(),
                protocol: Default::default(),
                state: nrgs_schemas::RunState::Succeeded,
                created_at_ms: 0,
                scenes: vec!["a".into()],
                trials: trials.iter().map(|t| t.name.clone()).collect(),
                jobs: Default::default(),
                stages: Vec::new(),
                request: serde_json::Value::Null,
            },
            trials,
            figures,
            Vec::new(),
            (None, None),
        );
        assert_eq!(summary.swept_axes(), ["gamma", "epochs", "hidden_width"]);
        let maps = summary.heatmaps_on("miou", None, "epochs", "hidden_width");
        assert_eq!(maps.len(), 1);
        let map = &maps[0];
        assert_eq!(
            (map.rows.clone(), map.columns.clone()),
            (vec![10.0, 20.0], vec![64.0, 128.0])
        );
        let cell = map.cell(20.0, 64.0).unwrap();
        assert_eq!(cell.settings, 2);
        // Mean over γ = 0 and γ = 3: 0.15 + 0.2 + 0.064.
        assert!((cell.value.unwrap() - 0.414).abs() < 1e-12, "{cell:?}");
        assert_eq!(map.best().map(|c| (c.row, c.column)), Some((20.0, 128.0)));
        // γ × λ_cos: one λ_cos, two γ; each cell pools the four (epochs, width) settings.
        let default = summary.heatmaps("miou", None);
        assert_eq!(default[0].cells.len(), 2);
        assert_eq!(default[0].cells[0].settings, 4);
    }

    #[test]
    fn mean_of_nothing_is_none() {
        assert_eq!(mean([].into_iter()), None);
        assert_eq!(mean([1.0, 2.0, 4.5].into_iter()), Some(2.5));
    }
}
