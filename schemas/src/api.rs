//! The REST bodies the coordinator and the workers exchange (docs/architecture.md §Coordinator).
//! Requests refuse unknown fields so that a misspelt option is an error, never silently ignored.

use crate::artifact::ArtifactLocation;
use crate::ids::{DatasetName, SceneName};
use crate::stage::{
    EvaluateParams, IngestParams, LiftParams, Protocol, RegularizeParams, Stage, Variant,
};
use crate::state::{JobState, RunState};
use crate::synth::{SynthParams, SynthTask};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use utoipa::ToSchema;

/// The name of the lift-only baseline trial (evaluate of the lifted features).
pub const BASELINE_TRIAL: &str = "baseline";

/// `POST /api/datasets`: register a dataset and its scenes (already in the store).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RegisterDataset {
    pub name: DatasetName,
    #[schema(min_items = 1)]
    pub scenes: Vec<SceneName>,
    /// Which views the lift sees and which are scored (default `nrgs`, the paper's). Fixed at
    /// the first registration: registering again with another protocol is refused (409).
    #[serde(default)]
    pub protocol: Protocol,
}

/// `POST /api/datasets/synth`: generate a synthetic dataset as coordinator jobs. Registers the
/// dataset with its scenes (`scene_000`, …) and enqueues one synth job per scene plus one for
/// the text embeddings. The same request twice creates nothing new.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SynthDatasetRequest {
    pub name: DatasetName,
    /// Generator params (`SynthParams`); their `num_scenes` is replaced by `scenes`.
    #[serde(default)]
    pub params: SynthParams,
    /// Number of scenes, 1..=1000.
    #[schema(minimum = 1, maximum = 1000)]
    pub scenes: u32,
    /// Higher runs first.
    #[serde(default)]
    pub priority: i64,
}

/// The reply to a synth request.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SynthDatasetCreated {
    pub dataset: String,
    pub scenes: Vec<String>,
    /// The synth jobs: one per scene, in scene order, then the text-embeddings job.
    pub jobs: Vec<String>,
    /// False when the same request had been submitted before.
    pub created: bool,
}

/// A dataset and its scenes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct DatasetInfo {
    pub name: String,
    pub scenes: Vec<String>,
    pub protocol: Protocol,
}

/// Which scenes a run covers.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum SceneSelection {
    /// Every registered scene of the dataset.
    #[default]
    All,
    /// The named scenes.
    Only(Vec<SceneName>),
}

/// One explicit trial: a setting of the regularize params.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TrialSpec {
    /// Defaults to a name made of the params (`g3_l1_shared_s0`).
    #[serde(default)]
    #[schema(
        min_length = 1,
        max_length = 128,
        pattern = "^[A-Za-z0-9_-][A-Za-z0-9._-]*$"
    )]
    pub name: Option<String>,
    #[serde(default)]
    pub params: RegularizeParams,
}

/// A sweep grid: every combination of the listed values, over `base`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SweepGrid {
    /// Each ≥ 0 and ≤ 1e6 (`MAX_LOSS_WEIGHT`).
    #[schema(min_items = 1, max_items = 100)]
    pub gamma: Vec<f64>,
    /// Each ≥ 0 and ≤ 1e6 (`MAX_LOSS_WEIGHT`).
    #[schema(min_items = 1, max_items = 100)]
    pub lambda_cos: Vec<f64>,
    /// Defaults to `[shared]`.
    #[serde(default = "default_variants")]
    #[schema(min_items = 1, max_items = 100)]
    pub variants: Vec<Variant>,
    /// Defaults to `[true]`.
    #[serde(default = "default_variance_weighted")]
    #[schema(min_items = 1, max_items = 100)]
    pub variance_weighted: Vec<bool>,
    /// Training epochs per setting; empty: `base`'s (not swept).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    #[schema(max_items = 100)]
    pub epochs: Vec<u32>,
    /// Hidden widths; empty: `base`'s.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    #[schema(max_items = 100)]
    pub hidden_width: Vec<u32>,
    /// Residual block counts; empty: `base`'s.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    #[schema(max_items = 100)]
    pub num_blocks: Vec<u32>,
    /// Positional-encoding frequency counts; empty: `base`'s.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    #[schema(max_items = 100)]
    pub pe_frequencies: Vec<u32>,
    /// Batch sizes; empty: `base`'s.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    #[schema(max_items = 100)]
    pub batch_size: Vec<u32>,
    /// Learning rates; empty: `base`'s.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    #[schema(max_items = 100)]
    pub learning_rate: Vec<f64>,
    /// Weight decays; empty: `base`'s.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    #[schema(max_items = 100)]
    pub weight_decay: Vec<f64>,
    /// The params not swept.
    #[serde(default)]
    pub base: RegularizeParams,
}

impl SweepGrid {
    /// A grid over γ × λ_cos only (one shared, variance-weighted configuration) on `base`.
    pub fn over(gamma: Vec<f64>, lambda_cos: Vec<f64>, base: RegularizeParams) -> SweepGrid {
        SweepGrid {
            gamma,
            lambda_cos,
            variants: default_variants(),
            variance_weighted: default_variance_weighted(),
            epochs: Vec::new(),
            hidden_width: Vec::new(),
            num_blocks: Vec::new(),
            pe_frequencies: Vec::new(),
            batch_size: Vec::new(),
            learning_rate: Vec::new(),
            weight_decay: Vec::new(),
            base,
        }
    }

    /// The axes beyond γ, λ_cos, variant and weighting that the grid sweeps (non-empty), in
    /// [`crate::stage::TRIAL_NAME_AXES`] order, their values as numbers.
    pub fn extra_axes(&self) -> Vec<(&'static str, Vec<f64>)> {
        let whole = |v: &[u32]| v.iter().map(|&x| f64::from(x)).collect::<Vec<f64>>();
        let axes = [
            ("epochs", whole(&self.epochs)),
            ("hidden_width", whole(&self.hidden_width)),
            ("num_blocks", whole(&self.num_blocks)),
            ("pe_frequencies", whole(&self.pe_frequencies)),
            ("batch_size", whole(&self.batch_size)),
            ("learning_rate", self.learning_rate.clone()),
            ("weight_decay", self.weight_decay.clone()),
        ];
        axes.into_iter().filter(|(_, v)| !v.is_empty()).collect()
    }
}

fn default_variants() -> Vec<Variant> {
    vec![Variant::Shared]
}

fn default_variance_weighted() -> Vec<bool> {
    vec![true]
}

fn default_true() -> bool {
    true
}

fn default_seeds() -> Vec<u64> {
    vec![0]
}

/// `POST /api/runs` (and `/api/sweeps`): a run over a dataset. Submitting the same request
/// twice returns the first run and creates no new work.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RunRequest {
    pub dataset: DatasetName,
    /// `"all"` or `{"only": [scene, ...]}`.
    #[serde(default)]
    pub scenes: SceneSelection,
    /// Explicit trials.
    #[serde(default)]
    pub trials: Vec<TrialSpec>,
    /// A grid of trials, added to the explicit ones.
    #[serde(default)]
    pub grid: Option<SweepGrid>,
    /// Every trial runs once per seed (the seed replaces the params' seed). Defaults to `[0]`.
    #[serde(default = "default_seeds")]
    #[schema(min_items = 1, max_items = 100)]
    pub seeds: Vec<u64>,
    /// Also evaluate the lifted features (the lift-only baseline). Defaults to on.
    #[serde(default = "default_true")]
    pub baseline: bool,
    #[serde(default)]
    pub ingest: IngestParams,
    #[serde(default)]
    pub lift: LiftParams,
    #[serde(default)]
    pub evaluate: EvaluateParams,
    /// Higher runs first.
    #[serde(default)]
    pub priority: i64,
}

/// The reply to a run submission.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RunCreated {
    pub run_id: String,
    /// False when the same request had been submitted before.
    pub created: bool,
    pub num_jobs: u64,
    pub num_trials: u64,
}

/// Job counts by state.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct JobCounts {
    pub blocked: u64,
    pub queued: u64,
    pub leased: u64,
    pub succeeded: u64,
    pub failed: u64,
    pub cancelled: u64,
}

impl JobCounts {
    pub fn total(&self) -> u64 {
        self.blocked + self.queued + self.leased + self.succeeded + self.failed + self.cancelled
    }

    /// No job can still run.
    pub fn is_finished(&self) -> bool {
        self.blocked + self.queued + self.leased == 0
    }
}

/// A run as `GET /api/runs/{id}` shows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RunInfo {
    pub id: String,
    pub dataset: String,
    /// The dataset's protocol: which views were lifted and which scored.
    #[serde(default)]
    pub protocol: Protocol,
    /// `active`, `succeeded`, `failed` or `cancelled`.
    pub state: RunState,
    pub created_at_ms: i64,
    pub scenes: Vec<String>,
    pub trials: Vec<String>,
    pub jobs: JobCounts,
    /// Per stage, the counts of its jobs.
    pub stages: Vec<StageCounts>,
    #[schema(value_type = Object)]
    pub request: serde_json::Value,
}

/// Job counts of one stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct StageCounts {
    pub stage: Stage,
    pub jobs: JobCounts,
}

/// The params of one job's stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "stage", content = "params")]
pub enum StageParams {
    Synth(Box<SynthTask>),
    Ingest(IngestParams),
    Lift(LiftParams),
    Regularize(RegularizeParams),
    Evaluate(EvaluateParams),
}

impl StageParams {
    pub fn stage(&self) -> Stage {
        match self {
            StageParams::Synth(_) => Stage::Synth,
            StageParams::Ingest(_) => Stage::Ingest,
            StageParams::Lift(_) => Stage::Lift,
            StageParams::Regularize(_) => Stage::Regularize,
            StageParams::Evaluate(_) => Stage::Evaluate,
        }
    }
}

/// The role an input artifact plays for the job that reads it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InputRole {
    /// The ingest's gaussians artifact (lift, regularize, evaluate).
    Gaussians,
    /// The lift's artifact (regularize, evaluate).
    Lifted,
    /// The features evaluate renders: the lifted artifact (baseline) or a regularized one.
    Features,
}

impl InputRole {
    /// Every role, in the order the JSON form lists them.
    pub const ALL: [InputRole; 3] = [InputRole::Gaussians, InputRole::Lifted, InputRole::Features];

    pub fn as_str(self) -> &'static str {
        match self {
            InputRole::Gaussians => "gaussians",
            InputRole::Lifted => "lifted",
            InputRole::Features => "features",
        }
    }
}

/// The artifacts a job reads, by role. Its JSON form names every role, `null` where the job
/// has none (`{"gaussians": {..}, "lifted": null, "features": null}`); an unknown role is an
/// error.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct JobInputs(BTreeMap<InputRole, ArtifactLocation>);

impl JobInputs {
    /// The input of a role, if the job has one.
    pub fn get(&self, role: InputRole) -> Option<&ArtifactLocation> {
        self.0.get(&role)
    }

    /// These inputs with `location` as the `role` input.
    pub fn with(mut self, role: InputRole, location: ArtifactLocation) -> JobInputs {
        self.0.insert(role, location);
        self
    }
}

impl Serialize for JobInputs {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut map = serializer.serialize_map(Some(InputRole::ALL.len()))?;
        for role in InputRole::ALL {
            map.serialize_entry(&role, &self.0.get(&role))?;
        }
        map.end()
    }
}

impl<'de> Deserialize<'de> for JobInputs {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let roles = BTreeMap::<InputRole, Option<ArtifactLocation>>::deserialize(deserializer)?;
        Ok(JobInputs(
            roles
                .into_iter()
                .filter_map(|(role, location)| location.map(|l| (role, l)))
                .collect(),
        ))
    }
}

/// Everything a worker needs to run one job.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct JobSpec {
    pub job_id: String,
    pub stage: Stage,
    pub dataset: DatasetName,
    pub scene: SceneName,
    #[schema(value_type = Object)]
    pub params: StageParams,
    #[schema(value_type = Object)]
    pub inputs: JobInputs,
    /// Where the job's artifact is committed; its cache key is the job's identity.
    #[schema(value_type = Object)]
    pub output: ArtifactLocation,
    /// The trial an evaluate job scores (`baseline` or a trial name); none for other stages.
    pub trial: Option<String>,
    /// The digest of the dataset files the job reads when it was planned
    /// ([`crate::plan::SceneFiles`]); the worker refuses to run on files that changed since.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub files: Option<String>,
}

/// `POST /api/workers`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RegisterWorker {
    #[schema(min_length = 1, max_length = 200)]
    pub name: String,
    /// Compute threads it runs stages with (a 32-bit unsigned count).
    #[schema(maximum = 4_294_967_295_u64)]
    pub threads: u32,
    /// The stages this worker can run; it is only given jobs of these.
    #[schema(min_items = 1)]
    pub stages: Vec<Stage>,
}

/// A registered worker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct WorkerInfo {
    pub id: String,
    pub name: String,
    pub threads: u32,
    pub stages: Vec<Stage>,
    pub registered_at_ms: i64,
    pub last_seen_at_ms: i64,
    /// When the worker deregistered (`DELETE /api/workers/{id}`, sent as it exits); null while
    /// it is registered. A worker that has left is given no more leases.
    #[serde(default)]
    pub left_at_ms: Option<i64>,
    /// The object store of the coordinator, which every worker must use: a worker started
    /// without `--store` takes it from here, one with a different store is refused.
    pub store: String,
}

/// `POST /api/leases`: ask for a job, waiting up to `wait_ms` for one (long poll).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct LeaseRequest {
    pub worker_id: String,
    #[serde(default)]
    pub wait_ms: u64,
}

/// A granted lease: the job, the token every later call must carry, and the timings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Lease {
    pub job: JobSpec,
    pub lease_token: String,
    /// The attempt number, from 0.
    pub attempt: u32,
    pub lease_ms: u64,
    /// How often the worker should heartbeat (lease / 3).
    pub heartbeat_ms: u64,
}

/// `POST /api/leases` answers a lease, or none when the wait ran out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct LeaseResponse {
    pub lease: Option<Lease>,
}

/// `POST /api/jobs/{id}/heartbeat`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Heartbeat {
    pub lease_token: String,
    #[serde(default)]
    #[schema(maximum = 9_223_372_036_854_775_807_u64)]
    pub done: u64,
    /// At least `done`.
    #[serde(default)]
    #[schema(maximum = 9_223_372_036_854_775_807_u64)]
    pub total: u64,
    #[serde(default)]
    pub message: String,
}

/// What the coordinator wants the worker to do after a heartbeat.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum HeartbeatAction {
    Continue,
    /// The job was cancelled: stop and drop the work.
    Cancel,
}

/// The reply to a heartbeat.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct HeartbeatResponse {
    pub action: HeartbeatAction,
    pub lease_expires_at_ms: i64,
}

/// One metric of an evaluate (or any) job: a scene figure when `frame` and `query` are empty.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct MetricRow {
    #[serde(default)]
    pub frame: Option<String>,
    #[serde(default)]
    pub query: Option<String>,
    pub metric: String,
    pub value: f64,
}

/// `POST /api/jobs/{id}/complete`: the committed artifact and its metrics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Completion {
    pub lease_token: String,
    pub manifest_key: String,
    #[serde(default)]
    pub metrics: Vec<MetricRow>,
}

/// `POST /api/jobs/{id}/fail`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Failure {
    pub lease_token: String,
    pub error: String,
    /// Whether another attempt can help (an I/O hiccup) or not (bad input).
    pub retryable: bool,
}

/// `POST /api/jobs/{id}/release`: give the job back unfinished (e.g. on SIGTERM); no attempt
/// is counted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Release {
    pub lease_token: String,
}

/// A job as the API lists it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct JobInfo {
    pub id: String,
    pub stage: Stage,
    pub dataset: String,
    pub scene: String,
    pub state: JobState,
    pub cache_key: String,
    pub attempt: u32,
    pub max_attempts: u32,
    pub worker_id: Option<String>,
    pub lease_expires_at_ms: Option<i64>,
    pub progress_done: u64,
    pub progress_total: u64,
    pub progress_message: String,
    pub error: Option<String>,
    pub manifest_key: Option<String>,
    /// How many times it was leased (1 for a job that ran without a fault).
    pub num_leases: u32,
    /// How many times a worker completed it (1 for a job that ran; never more).
    pub num_completions: u32,
    pub created_at_ms: i64,
    pub updated_at_ms: i64,
}

/// One result row, with the run's trial names that share it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ResultRow {
    pub run_id: String,
    pub trial: String,
    pub scene: String,
    pub job_id: String,
    pub frame: Option<String>,
    pub query: Option<String>,
    pub metric: String,
    pub value: f64,
}

/// One figure over a setting's seeds: the mean, the sample standard deviation (`None` below
/// two seeds) and how many of the setting's seeds have it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SeedStat {
    pub mean: f64,
    pub std: Option<f64>,
    /// Seeds that have the figure.
    pub n: u64,
    /// Seeds the setting has (planned): `n < num_seeds` while a run is in progress or after
    /// a failure.
    pub num_seeds: u64,
}

/// One scene's figure over a setting's seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SceneStat {
    pub scene: String,
    #[serde(flatten)]
    pub stat: SeedStat,
}

/// One cell of a sweep grid: a **setting** (the trials of the run that differ only in their
/// seed) and a metric. Each seed's figure is its mean over the scenes it has; `mean`, `std`
/// and `n` are over the seeds. With one seed a cell is one trial.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct GridCell {
    /// The setting's name: the trial name without its `_s<seed>` (`g3_l1_shared`), or
    /// `baseline`.
    pub trial: String,
    pub gamma: Option<f64>,
    pub lambda_cos: Option<f64>,
    pub variant: Option<String>,
    pub variance_weighted: Option<bool>,
    pub metric: String,
    /// Mean over seeds of each seed's mean over scenes.
    pub mean: f64,
    /// Sample standard deviation over seeds; `None` below two seeds.
    pub std: Option<f64>,
    /// Seeds that have the figure.
    pub n: u64,
    /// Seeds the setting has.
    pub num_seeds: u64,
    /// Scenes with the figure (in any seed).
    pub num_scenes: u64,
    /// The per-seed trials, by seed: `(seed, trial)`.
    pub trials: Vec<(u64, String)>,
    /// The setting's regularize params (the first seed's); `None` for the baseline.
    pub params: Option<RegularizeParams>,
    /// Per scene, over the seeds.
    pub per_scene: Vec<SceneStat>,
}

/// The best setting of a sweep by the mean over seeds, and the second.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct BestCell {
    #[serde(flatten)]
    pub best: GridCell,
    /// The setting with the next lower mean, if any.
    pub second: Option<GridCell>,
    /// Whether best and second are within one standard deviation (the larger of the two) of
    /// each other: the ranking is then not decided by these seeds.
    pub within_one_std: bool,
}

/// One epoch of a model's training: the mean batch loss (Eq. 9 of the paper).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct EpochLoss {
    /// From 0.
    pub epoch: u32,
    pub loss: f64,
}

/// A regularize job's training curves, read from its manifest's `training_log`: one per
/// model it trained (`shared`, or one per level set for the independent variant).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TrainingCurves {
    pub job_id: String,
    pub scene: String,
    pub models: BTreeMap<String, Vec<EpochLoss>>,
}

impl TrainingCurves {
    /// The curves in a regularize manifest's summary (`training_log`: per model a list of
    /// `{epoch, loss, …}`).
    pub fn from_summary(
        job_id: &str,
        scene: &str,
        summary: &serde_json::Value,
    ) -> Result<TrainingCurves, String> {
        let log = summary
            .get("training_log")
            .and_then(|log| log.as_object())
            .ok_or("the manifest's summary has no training_log object")?;
        let mut models = BTreeMap::new();
        for (model, epochs) in log {
            let epochs: Vec<EpochLoss> = serde_json::from_value(epochs.clone())
                .map_err(|e| format!("training_log.{model}: {e}"))?;
            models.insert(model.clone(), epochs);
        }
        Ok(TrainingCurves {
            job_id: job_id.to_string(),
            scene: scene.to_string(),
            models,
        })
    }

    /// Per epoch the mean loss over the models (the epochs every model has).
    pub fn mean_curve(&self) -> Vec<f64> {
        let epochs = self.models.values().map(Vec::len).min().unwrap_or(0);
        (0..epochs)
            .map(|e| {
                self.models.values().map(|m| m[e].loss).sum::<f64>() / self.models.len() as f64
            })
            .collect()
    }
}

/// `POST /api/runs/{id}/retry-failed`: the jobs retried (those that failed of their own,
/// upstream first) and how many failed only because of them and came back too.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RetriedJobs {
    pub retried: Vec<String>,
    pub downstream: u64,
}

/// An error body: what went wrong, said for a person.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ErrorBody {
    /// A short machine word: `bad_request`, `unauthorized`, `not_found`, `conflict`, …
    pub error: String,
    pub message: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_request_fills_defaults_and_refuses_unknown_fields() {
        let request: RunRequest = serde_json::from_str(r#"{"dataset": "synth"}"#).unwrap();
        assert_eq!(request.scenes, SceneSelection::All);
        assert_eq!(request.seeds, vec![0]);
        assert!(request.baseline);
        let only: RunRequest =
            serde_json::from_str(r#"{"dataset": "synth", "scenes": {"only": ["a"]}}"#).unwrap();
        assert!(matches!(only.scenes, SceneSelection::Only(ref s) if s.len() == 1));
        assert!(
            serde_json::from_str::<RunRequest>(r#"{"dataset": "s", "sceens": "all"}"#).is_err()
        );
        assert!(
            serde_json::from_str::<RunRequest>(r#"{"dataset": "s", "scenes": {"only": ["../x"]}}"#)
                .is_err()
        );
    }

    #[test]
    fn job_spec_round_trips() {
        let params = StageParams::Lift(LiftParams::default());
        let text = serde_json::to_string(&params).unwrap();
        assert!(text.starts_with(r#"{"stage":"lift","params":"#));
        assert_eq!(serde_json::from_str::<StageParams>(&text).unwrap(), params);
        assert_eq!(params.stage(), Stage::Lift);
    }
}
