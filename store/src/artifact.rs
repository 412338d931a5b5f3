//! The commit protocol (docs/store.md §Commit protocol): an attempt writes its shards and files
//! under its own attempt prefix, then writes the manifest with create-if-absent. The manifest is
//! the only thing readers trust; an attempt without one is invisible and can be garbage-collected.
//! Two attempts of one artifact (a zombie and its retry) cannot clobber each other: the first
//! manifest wins, and since artifacts are content-addressed either one is a valid result.

use super::shards::ShardSetWriter;
use super::{Store, StoreError, sha256_hex};
use arrow_schema::SchemaRef;
use bytes::Bytes;
use nrgs_schemas::artifact::{
    ArtifactLocation, CacheKey, DATASET_FILES_NAME, DatasetFile, FileEntry,
    MANIFEST_SCHEMA_VERSION, Manifest, ShardEntry,
};
use nrgs_schemas::stage::Stage;

/// What a stage says about its output when it commits.
#[derive(Debug, Clone)]
pub struct CommitDetails {
    pub stage: Stage,
    pub params: serde_json::Value,
    pub inputs: Vec<CacheKey>,
    /// The dataset files the stage read, written as the artifact's
    /// [`DATASET_FILES_NAME`] file when there are any.
    pub dataset_files: Vec<DatasetFile>,
    pub producing_job: Option<String>,
    pub summary: serde_json::Value,
}

/// How a commit ended.
#[derive(Debug, Clone)]
pub enum CommitOutcome {
    /// Our manifest is the artifact's.
    Committed(Manifest),
    /// Another attempt committed first; ours was deleted and theirs is returned.
    AlreadyCommitted(Manifest),
}

impl CommitOutcome {
    pub fn manifest(&self) -> &Manifest {
        match self {
            CommitOutcome::Committed(manifest) | CommitOutcome::AlreadyCommitted(manifest) => {
                manifest
            }
        }
    }
}

/// One attempt at writing an artifact.
pub struct ArtifactWriter {
    store: Store,
    location: ArtifactLocation,
    attempt_id: String,
    shards: Vec<ShardEntry>,
    files: Vec<FileEntry>,
}

impl ArtifactWriter {
    /// Starts an attempt with a fresh random id.
    pub fn begin(store: &Store, location: ArtifactLocation) -> ArtifactWriter {
        ArtifactWriter {
            store: store.clone(),
            location,
            attempt_id: uuid::Uuid::new_v4().simple().to_string(),
            shards: Vec::new(),
            files: Vec::new(),
        }
    }

    pub fn location(&self) -> &ArtifactLocation {
        &self.location
    }

    pub fn attempt_id(&self) -> &str {
        &self.attempt_id
    }

    /// A writer for one shard set of this attempt; hand its entries back with
    /// [`ArtifactWriter::add_shards`].
    pub fn shard_set(&self, set: &str, schema: SchemaRef, rows_per_shard: u64) -> ShardSetWriter {
        ShardSetWriter::new(
            &self.store,
            &self.location.attempt_prefix(&self.attempt_id),
            set,
            schema,
            rows_per_shard,
        )
    }

    pub fn add_shards(&mut self, entries: Vec<ShardEntry>) {
        self.shards.extend(entries);
    }

    /// Writes a whole file of this attempt (cameras JSON, model weights, pictures).
    pub async fn put_file(&mut self, name: &str, bytes: Bytes) -> Result<(), StoreError> {
        let key = format!(
            "{}/files/{name}",
            self.location.attempt_prefix(&self.attempt_id)
        );
        let entry = FileEntry {
            name: name.to_string(),
            key: key.clone(),
            size_bytes: bytes.len() as u64,
            sha256: sha256_hex(&bytes),
        };
        self.store.put(&key, bytes).await?;
        self.files.retain(|file| file.name != name);
        self.files.push(entry);
        Ok(())
    }

    /// Writes the manifest, last. If another attempt committed first, this attempt's objects
    /// are deleted and the existing manifest is returned.
    pub async fn commit(mut self, details: CommitDetails) -> Result<CommitOutcome, StoreError> {
        if !details.dataset_files.is_empty() {
            let listing =
                serde_json::to_vec_pretty(&details.dataset_files).expect("listings serialize");
            self.put_file(DATASET_FILES_NAME, Bytes::from(listing))
                .await?;
        }
        let manifest = Manifest {
            schema_version: MANIFEST_SCHEMA_VERSION,
            location: self.location.clone(),
            stage: details.stage,
            code_version: details.stage.code_version(),
            params: details.params,
            inputs: details.inputs,
            producing_job: details.producing_job,
            attempt_id: self.attempt_id.clone(),
            committed_at: humantime::format_rfc3339_seconds(std::time::SystemTime::now())
                .to_string(),
            shards: self.shards,
            files: self.files,
            summary: details.summary,
        };
        let bytes = serde_json::to_vec_pretty(&manifest).expect("manifests serialize");
        let key = self.location.manifest_key();
        if self.store.put_if_absent(&key, Bytes::from(bytes)).await? {
            return Ok(CommitOutcome::Committed(manifest));
        }
        let existing = read_manifest(&self.store, &self.location)
            .await?
            .ok_or_else(|| StoreError::Corrupt {
                key: key.clone(),
                problem: "the manifest existed at commit time and vanished".to_string(),
            })?;
        // Our own write, landed on a try that reported an error: it is committed, and its
        // shards must stay.
        if existing.attempt_id == self.attempt_id {
            return Ok(CommitOutcome::Committed(existing));
        }
        self.store
            .delete_prefix(&self.location.attempt_prefix(&self.attempt_id))
            .await?;
        Ok(CommitOutcome::AlreadyCommitted(existing))
    }

    /// Gives the attempt up and deletes what it wrote.
    pub async fn abort(self) -> Result<(), StoreError> {
        self.store
            .delete_prefix(&self.location.attempt_prefix(&self.attempt_id))
            .await?;
        Ok(())
    }
}

/// Reads and validates the manifest of an artifact; `None` when it is not committed.
pub async fn read_manifest(
    store: &Store,
    location: &ArtifactLocation,
) -> Result<Option<Manifest>, StoreError> {
    let key = location.manifest_key();
    let bytes = match store.get(&key).await {
        Ok(bytes) => bytes,
        Err(StoreError::NotFound { .. }) => return Ok(None),
        Err(error) => return Err(error),
    };
    let corrupt = |problem: String| StoreError::Corrupt {
        key: key.clone(),
        problem,
    };
    let manifest: Manifest = serde_json::from_slice(&bytes)
        .map_err(|error| corrupt(format!("not a valid manifest: {error}")))?;
    if manifest.schema_version != MANIFEST_SCHEMA_VERSION {
        return Err(corrupt(format!(
            "manifest schema version {} is not supported (expected {MANIFEST_SCHEMA_VERSION})",
            manifest.schema_version
        )));
    }
    if &manifest.location != location {
        return Err(corrupt(format!(
            "the manifest describes {} instead of {}",
            manifest.location.prefix(),
            location.prefix()
        )));
    }
    let attempt_prefix = format!("{}/", location.attempt_prefix(&manifest.attempt_id));
    for key in manifest
        .shards
        .iter()
        .map(|s| &s.key)
        .chain(manifest.files.iter().map(|f| &f.key))
    {
        if !key.starts_with(&attempt_prefix) {
            return Err(corrupt(format!(
                "object {key} lies outside the committed attempt {attempt_prefix}"
            )));
        }
    }
    Ok(Some(manifest))
}

/// Reads the manifest of an artifact that must exist.
pub async fn require_manifest(
    store: &Store,
    location: &ArtifactLocation,
) -> Result<Manifest, StoreError> {
    read_manifest(store, location)
        .await?
        .ok_or_else(|| StoreError::NotFound {
            key: location.manifest_key(),
        })
}

/// Reads a named file of a committed artifact, checking its size and checksum.
pub async fn read_artifact_file(
    store: &Store,
    manifest: &Manifest,
    name: &str,
) -> Result<Bytes, StoreError> {
    let entry = manifest.file(name).ok_or_else(|| StoreError::NotFound {
        key: format!("{}/files/{name}", manifest.location.prefix()),
    })?;
    let bytes = store.get(&entry.key).await?;
    let checksum = sha256_hex(&bytes);
    if bytes.len() as u64 != entry.size_bytes || checksum != entry.sha256 {
        return Err(StoreError::Corrupt {
            key: entry.key.clone(),
            problem: format!(
                "checksum mismatch: the manifest says {} bytes with sha256 {}, the file has {} bytes with sha256 {checksum}",
                entry.size_bytes,
                entry.sha256,
                bytes.len()
            ),
        });
    }
    Ok(bytes)
}

/// The dataset files the artifact's stage read ([`DATASET_FILES_NAME`]), checksum checked;
/// empty when it has no such file (a stage that reads none, a synthetic dataset's, an
/// artifact of an earlier version).
pub async fn read_dataset_files(
    store: &Store,
    manifest: &Manifest,
) -> Result<Vec<DatasetFile>, StoreError> {
    let Some(entry) = manifest.file(DATASET_FILES_NAME) else {
        return Ok(Vec::new());
    };
    let bytes = read_artifact_file(store, manifest, DATASET_FILES_NAME).await?;
    serde_json::from_slice(&bytes).map_err(|error| StoreError::Corrupt {
        key: entry.key.clone(),
        problem: format!("not a list of dataset files: {error}"),
    })
}

/// Deletes the attempts of an artifact that its manifest does not name, except those in
/// `keep` (attempts still running). Without a manifest every attempt not kept is deleted.
/// Returns the number of objects deleted.
pub async fn collect_garbage(
    store: &Store,
    location: &ArtifactLocation,
    keep: &[&str],
) -> Result<usize, StoreError> {
    let committed = read_manifest(store, location).await?.map(|m| m.attempt_id);
    let attempts_prefix = format!("{}/attempts/", location.prefix());
    let mut deleted = 0;
    for object in store.list(&attempts_prefix).await? {
        let key = object.location.as_ref();
        let attempt = key
            .strip_prefix(&attempts_prefix)
            .and_then(|rest| rest.split('/').next())
            .unwrap_or_default();
        if Some(attempt) == committed.as_deref() || keep.contains(&attempt) {
            continue;
        }
        store.delete(key).await?;
        deleted += 1;
    }
    Ok(deleted)
}
