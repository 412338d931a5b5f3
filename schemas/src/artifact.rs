//! Artifacts: what a stage writes, where it lives in the store, how it is committed, and the
//! content-addressed cache key that decides whether a stage must run at all.
//!
//! Layout in the store (docs/store.md §Artifacts, §Commit protocol):
//! ```text
//! artifacts/<dataset>/<scene>/<kind>/<cache key>/attempts/<attempt id>/<files and shards>
//! artifacts/<dataset>/<scene>/<kind>/<cache key>/manifest.json     written last, the only
//!                                                                   thing readers trust
//! ```

use crate::ids::{DatasetName, SceneName};
use crate::stage::Stage;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::fmt;

/// Version of the manifest layout; readers refuse versions they do not know.
pub const MANIFEST_SCHEMA_VERSION: u32 = 1;

/// The kinds of artifact the stages write.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ArtifactKind {
    /// What a synth job wrote into `datasets/` (the files stay there; the manifest records
    /// the scene's summary) (synth).
    Synth,
    /// Per-Gaussian raw and activated attributes, plus the scene's cameras (ingest).
    Gaussians,
    /// Per Gaussian and level: lifted feature, variance norm, S0, view count, pruned (lift).
    Lifted,
    /// Per Gaussian and level: the MLP's feature, plus weights and training log (regularize).
    Regularized,
    /// Per (frame, query) evaluation rows and the scene figures (evaluate).
    Metrics,
}

impl ArtifactKind {
    pub fn as_str(self) -> &'static str {
        match self {
            ArtifactKind::Synth => "synth",
            ArtifactKind::Gaussians => "gaussians",
            ArtifactKind::Lifted => "lifted",
            ArtifactKind::Regularized => "regularized",
            ArtifactKind::Metrics => "metrics",
        }
    }

    /// The artifact kind a stage writes.
    pub fn of_stage(stage: Stage) -> ArtifactKind {
        match stage {
            Stage::Synth => ArtifactKind::Synth,
            Stage::Ingest => ArtifactKind::Gaussians,
            Stage::Lift => ArtifactKind::Lifted,
            Stage::Regularize => ArtifactKind::Regularized,
            Stage::Evaluate => ArtifactKind::Metrics,
        }
    }
}

impl fmt::Display for ArtifactKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A content-addressed cache key: lowercase hex SHA-256, 64 characters.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct CacheKey(String);

impl CacheKey {
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The first 16 hex digits, for logs and paths shown to people.
    pub fn short(&self) -> &str {
        &self.0[..16]
    }
}

impl TryFrom<String> for CacheKey {
    type Error = String;
    fn try_from(text: String) -> Result<Self, String> {
        if text.len() == 64 && text.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f')) {
            Ok(CacheKey(text))
        } else {
            Err(format!(
                "a cache key is 64 lowercase hex digits, got {text:?}"
            ))
        }
    }
}

impl From<CacheKey> for String {
    fn from(key: CacheKey) -> String {
        key.0
    }
}

impl fmt::Display for CacheKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// Writes `value` as JSON with object keys sorted at every depth and no whitespace, so that
/// the same value always gives the same bytes whatever the field order of the struct or the
/// features of serde_json.
pub fn canonical_json(value: &serde_json::Value) -> String {
    fn write(value: &serde_json::Value, out: &mut String) {
        match value {
            serde_json::Value::Object(map) => {
                let mut entries: Vec<_> = map.iter().collect();
                entries.sort_by(|a, b| a.0.cmp(b.0));
                out.push('{');
                for (index, (key, item)) in entries.into_iter().enumerate() {
                    if index > 0 {
                        out.push(',');
                    }
                    out.push_str(&serde_json::Value::String(key.clone()).to_string());
                    out.push(':');
                    write(item, out);
                }
                out.push('}');
            }
            serde_json::Value::Array(items) => {
                out.push('[');
                for (index, item) in items.iter().enumerate() {
                    if index > 0 {
                        out.push(',');
                    }
                    write(item, out);
                }
                out.push(']');
            }
            other => out.push_str(&other.to_string()),
        }
    }
    let mut out = String::new();
    write(value, &mut out);
    out
}

/// The cache key of a stage run: SHA-256 of the canonical JSON of
/// `{stage, code_version, scope, params, inputs}`.
///
/// `scope` names what the stage reads from outside the artifact graph (for ingest the dataset
/// and scene; empty for stages whose inputs are all artifacts). `params` must be exactly the
/// params the stage reads; `inputs` are the cache keys of its input artifacts, in the stage's
/// fixed order.
pub fn cache_key<P: Serialize>(
    stage: Stage,
    scope: &[&str],
    params: &P,
    inputs: &[&CacheKey],
) -> CacheKey {
    let document = serde_json::json!({
        "stage": stage.as_str(),
        "code_version": stage.code_version(),
        "scope": scope,
        "params": serde_json::to_value(params).expect("params serialize to JSON"),
        "inputs": inputs.iter().map(|key| key.as_str()).collect::<Vec<_>>(),
    });
    let digest = Sha256::digest(canonical_json(&document).as_bytes());
    CacheKey(hex::encode(digest))
}

/// Where one artifact lives: dataset, scene, kind and cache key.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct ArtifactLocation {
    pub dataset: DatasetName,
    pub scene: SceneName,
    pub kind: ArtifactKind,
    pub cache_key: CacheKey,
}

impl ArtifactLocation {
    /// `artifacts/<dataset>/<scene>/<kind>/<cache key>`
    pub fn prefix(&self) -> String {
        format!(
            "artifacts/{}/{}/{}/{}",
            self.dataset,
            self.scene,
            self.kind.as_str(),
            self.cache_key
        )
    }

    /// The manifest's key: written last, the only thing readers trust.
    pub fn manifest_key(&self) -> String {
        format!("{}/manifest.json", self.prefix())
    }

    /// The prefix under which one attempt writes its files.
    pub fn attempt_prefix(&self, attempt_id: &str) -> String {
        format!("{}/attempts/{attempt_id}", self.prefix())
    }
}

/// The key of a dataset's text embeddings: `datasets/<dataset>/text_embeddings.parquet`.
pub fn text_embeddings_key(dataset: &DatasetName) -> String {
    format!("datasets/{dataset}/text_embeddings.parquet")
}

/// The key of the params a synthetic dataset was generated with (`SynthParams` as JSON):
/// `datasets/<dataset>/synth_params.json`. `nrgs-worker calibrate` regenerates the ground
/// truth from it.
pub fn synth_params_key(dataset: &DatasetName) -> String {
    format!("datasets/{dataset}/synth_params.json")
}

/// The key of a raw dataset file: `datasets/<dataset>/<scene>/<relative path>`.
pub fn dataset_file_key(dataset: &DatasetName, scene: &SceneName, relative: &str) -> String {
    format!("datasets/{dataset}/{scene}/{relative}")
}

/// One Parquet shard of an artifact: a fixed row range of Gaussians (or result rows).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShardEntry {
    /// Which shard set it belongs to, e.g. `gaussians`, `level_1`.
    pub set: String,
    /// Full key in the store.
    pub key: String,
    /// First row (Gaussian id for per-Gaussian shards) of the range.
    pub row_start: u64,
    pub num_rows: u64,
    pub size_bytes: u64,
    /// Lowercase hex SHA-256 of the shard's bytes.
    pub sha256: String,
}

/// Any other file of an artifact (cameras JSON, model weights, pictures).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileEntry {
    /// Name within the artifact, e.g. `cameras.json`.
    pub name: String,
    pub key: String,
    pub size_bytes: u64,
    pub sha256: String,
}

/// The artifact file (in the manifest's `files`) that lists the dataset files the stage read
/// directly, a JSON array of [`DatasetFile`]: ingest the scene's folder but its features and
/// labels, lift the feature files, evaluate the labels and the text embeddings. Absent where
/// the stage read none and for a synthetic dataset (its files follow from its synth params).
/// A file rather than a manifest field, so that readers of earlier versions, which refuse
/// unknown manifest fields, still read these manifests.
pub const DATASET_FILES_NAME: &str = "dataset_files.json";

/// A file of the dataset that a stage read directly, as the store listed it when the stage
/// ran: the stage's files' digest in the cache key (`nrgs_schemas::plan::SceneFiles`) is the
/// hash of these, one `path \t size \t version` line each.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetFile {
    /// The path relative to the scene's folder (`point_cloud.ply`, `label/frame_00001.json`;
    /// `../text_embeddings.parquet` for the dataset's embeddings).
    pub path: String,
    pub size_bytes: u64,
    /// The store's ETag of the object, or its modification time in Unix milliseconds where
    /// the store has no ETag.
    pub version: String,
}

impl DatasetFile {
    /// Its line in the digest of its stage's files.
    pub fn digest_line(&self) -> String {
        format!("{}\t{}\t{}\n", self.path, self.size_bytes, self.version)
    }
}

/// The digest of a stage's dataset files (the value a cache key holds), over their lines in
/// the order the store listed them.
pub fn dataset_files_digest(files: &[DatasetFile]) -> String {
    let mut hasher = Sha256::new();
    for file in files {
        hasher.update(file.digest_line().as_bytes());
    }
    hex::encode(hasher.finalize())
}

/// The manifest of a committed artifact.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub schema_version: u32,
    pub location: ArtifactLocation,
    pub stage: Stage,
    pub code_version: u32,
    /// The params the stage read, as JSON.
    pub params: serde_json::Value,
    /// Cache keys of the input artifacts.
    pub inputs: Vec<CacheKey>,
    /// The job that produced it, when a coordinator scheduled it.
    pub producing_job: Option<String>,
    pub attempt_id: String,
    /// RFC 3339 time of the commit.
    pub committed_at: String,
    pub shards: Vec<ShardEntry>,
    pub files: Vec<FileEntry>,
    /// Stage-specific facts: counts, training log, scene figures.
    pub summary: serde_json::Value,
}

impl Manifest {
    /// Shards of one set, in row order.
    pub fn shards_of<'a>(&'a self, set: &'a str) -> impl Iterator<Item = &'a ShardEntry> + 'a {
        self.shards.iter().filter(move |shard| shard.set == set)
    }

    /// Total rows of one shard set.
    pub fn num_rows_of(&self, set: &str) -> u64 {
        self.shards_of(set).map(|shard| shard.num_rows).sum()
    }

    pub fn file(&self, name: &str) -> Option<&FileEntry> {
        self.files.iter().find(|file| file.name == name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stage::{LiftParams, RegularizeParams};

    #[test]
    fn canonical_json_sorts_keys_at_every_depth() {
        let value = serde_json::json!({"b": 1, "a": {"d": [1, {"z": 0, "y": 2.5}], "c": "x"}});
        assert_eq!(
            canonical_json(&value),
            r#"{"a":{"c":"x","d":[1,{"y":2.5,"z":0}]},"b":1}"#
        );
    }

    /// Pinned so that an accidental change of the hash (a renamed field, a new default, a
    /// different serializer) is caught: every cached artifact would silently stop matching.
    #[test]
    fn pinned_cache_keys() {
        let lift = cache_key(Stage::Lift, &[], &LiftParams::default(), &[]);
        assert_eq!(lift.as_str(), PINNED_LIFT);
        let inputs = [&lift];
        let regularize = cache_key(
            Stage::Regularize,
            &[],
            &RegularizeParams::default(),
            &inputs,
        );
        assert_eq!(regularize.as_str(), PINNED_REGULARIZE);
    }
    const PINNED_LIFT: &str = "56e721761b277d51bde7395100ecc307dbfea70d6bedde7a3a7a025715f7b567";
    const PINNED_REGULARIZE: &str =
        "11f427037dae934466057d5f3c7a54d49140519410723bee06ddc7579d4ad9bf";

    #[test]
    fn cache_key_depends_on_what_it_should() {
        let base = cache_key(Stage::Lift, &["d", "s"], &LiftParams::default(), &[]);
        let other_scope = cache_key(Stage::Lift, &["d", "t"], &LiftParams::default(), &[]);
        let other_params = cache_key(
            Stage::Lift,
            &["d", "s"],
            &LiftParams {
                feature_dim: 256,
                ..Default::default()
            },
            &[],
        );
        let with_input = cache_key(Stage::Lift, &["d", "s"], &LiftParams::default(), &[&base]);
        let again = cache_key(Stage::Lift, &["d", "s"], &LiftParams::default(), &[]);
        assert_eq!(base, again);
        for other in [&other_scope, &other_params, &with_input] {
            assert_ne!(&base, other);
        }
    }

    #[test]
    fn cache_key_text_is_validated() {
        assert!(CacheKey::try_from("ab".to_string()).is_err());
        assert!(CacheKey::try_from("A".repeat(64)).is_err());
        assert!(CacheKey::try_from("a".repeat(64)).is_ok());
    }

    #[test]
    fn manifest_round_trip_and_keys() {
        let location = ArtifactLocation {
            dataset: DatasetName::new("synth").unwrap(),
            scene: SceneName::new("scene_000").unwrap(),
            kind: ArtifactKind::Lifted,
            cache_key: CacheKey::try_from("0".repeat(64)).unwrap(),
        };
        assert_eq!(
            location.manifest_key(),
            format!(
                "artifacts/synth/scene_000/lifted/{}/manifest.json",
                "0".repeat(64)
            )
        );
        let manifest = Manifest {
            schema_version: MANIFEST_SCHEMA_VERSION,
            location: location.clone(),
            stage: Stage::Lift,
            code_version: 1,
            params: serde_json::to_value(LiftParams::default()).unwrap(),
            inputs: vec![],
            producing_job: Some("job-1".into()),
            attempt_id: "a1".into(),
            committed_at: "2026-12-12T00:00:00Z".into(),
            shards: vec![ShardEntry {
                set: "level_1".into(),
                key: format!("{}/level_1-00000.parquet", location.attempt_prefix("a1")),
                row_start: 0,
                num_rows: 10,
                size_bytes: 100,
                sha256: "f".repeat(64),
            }],
            files: vec![],
            summary: serde_json::json!({"num_gaussians": 10}),
        };
        let text = serde_json::to_string_pretty(&manifest).unwrap();
        assert_eq!(serde_json::from_str::<Manifest>(&text).unwrap(), manifest);
        assert_eq!(manifest.num_rows_of("level_1"), 10);
        assert_eq!(manifest.num_rows_of("level_2"), 0);
    }

    /// The digest of a stage's dataset files is the one its cache keys have held since files
    /// entered them: SHA-256 over one `path \t size \t version` line per file, in order.
    #[test]
    fn the_dataset_files_digest_hashes_one_line_per_file_in_order() {
        let files = [
            DatasetFile {
                path: "point_cloud.ply".into(),
                size_bytes: 12,
                version: "e1".into(),
            },
            DatasetFile {
                path: "test.txt".into(),
                size_bytes: 3,
                version: "1700000000000".into(),
            },
        ];
        let expected = hex::encode(Sha256::digest(
            b"point_cloud.ply\t12\te1\ntest.txt\t3\t1700000000000\n",
        ));
        assert_eq!(dataset_files_digest(&files), expected);
        let reversed = [files[1].clone(), files[0].clone()];
        assert_ne!(dataset_files_digest(&reversed), expected);
        assert_eq!(dataset_files_digest(&[]), hex::encode(Sha256::digest(b"")));
    }
}

/// The cache keys of the pipeline's stages, in one place so that the coordinator (which
/// schedules by them) and the workers (which write under them) always agree.
pub mod keys {
    use super::{CacheKey, cache_key};
    use crate::ids::{DatasetName, SceneName};
    use crate::stage::{EvaluateParams, IngestParams, LiftParams, RegularizeParams, Stage};
    use crate::synth::SynthTask;

    /// A synth job writes one scene's files (or the dataset's text embeddings): its scope is
    /// the dataset and scene names, its params the whole task.
    pub fn synth(dataset: &DatasetName, scene: &SceneName, task: &SynthTask) -> CacheKey {
        cache_key(Stage::Synth, &[dataset.as_str(), scene.as_str()], task, &[])
    }

    /// The scope of a stage that reads dataset files: the names, and the digest of the files
    /// when the plan knows it (`None` on a synthetic dataset, whose files are a function of
    /// its synth params and cannot change under the same name).
    fn file_scope<'a>(names: &[&'a str], files: Option<&'a str>) -> Vec<&'a str> {
        names.iter().copied().chain(files).collect()
    }

    /// Ingest reads the scene's files (PLY, cameras, test list): its scope is the dataset and
    /// scene names and the digest of those files, so a replaced file is a new artifact.
    pub fn ingest(
        dataset: &DatasetName,
        scene: &SceneName,
        params: &IngestParams,
        files: Option<&str>,
    ) -> CacheKey {
        cache_key(
            Stage::Ingest,
            &file_scope(&[dataset.as_str(), scene.as_str()], files),
            params,
            &[],
        )
    }

    /// The lift reads the gaussians artifact and the scene's LangSplat features, whose digest
    /// is its scope.
    pub fn lift(gaussians: &CacheKey, params: &LiftParams, files: Option<&str>) -> CacheKey {
        cache_key(Stage::Lift, &file_scope(&[], files), params, &[gaussians])
    }

    /// Regularize reads the gaussians and the lifted artifacts.
    pub fn regularize(
        gaussians: &CacheKey,
        lifted: &CacheKey,
        params: &RegularizeParams,
    ) -> CacheKey {
        cache_key(Stage::Regularize, &[], params, &[gaussians, lifted])
    }

    /// Evaluate reads the gaussians, the lifted artifact (which Gaussians were pruned) and the
    /// features it renders (the lifted artifact again for the baseline, or a regularized
    /// one), plus the scene's labels and the dataset's text embeddings, named by its scope
    /// with their digest.
    pub fn evaluate(
        dataset: &DatasetName,
        scene: &SceneName,
        gaussians: &CacheKey,
        lifted: &CacheKey,
        features: &CacheKey,
        params: &EvaluateParams,
        files: Option<&str>,
    ) -> CacheKey {
        cache_key(
            Stage::Evaluate,
            &file_scope(&[dataset.as_str(), scene.as_str()], files),
            params,
            &[gaussians, lifted, features],
        )
    }
}
