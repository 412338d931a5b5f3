//! Object storage from a URL, Parquet shards and the artifact commit protocol
//! (docs/store.md).
//!
//! - [`Store`] opens `file://`, `s3://` and `memory://` URLs (or a plain folder path) through
//!   the `object_store` crate and maps its errors to [`StoreError`], which names the key.
//! - [`shards`] writes and reads fixed-row-range zstd Parquet shards, streaming.
//! - [`artifact`] is the commit protocol: attempt prefix, checksummed shards and files, the
//!   manifest written last with create-if-absent.

pub mod artifact;
pub mod columns;
pub mod dataset_files;
pub mod faults;
mod half_pages;
pub mod shards;

use bytes::Bytes;
use futures::TryStreamExt;
use object_store::path::Path;
use object_store::prefix::PrefixStore;
use object_store::{ObjectMeta, ObjectStore, ObjectStoreExt, PutMode, PutOptions, PutPayload};
use std::sync::Arc;

/// An error of the object store or of the data found in it.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum StoreError {
    #[error("store url {url:?} is not usable: {reason}")]
    InvalidUrl { url: String, reason: String },
    #[error("{key}: not found in the store")]
    NotFound { key: String },
    #[error("{key}: already exists")]
    AlreadyExists { key: String },
    #[error("{key}: {problem}")]
    Corrupt { key: String, problem: String },
    #[error("{key}: {source}")]
    Backend {
        key: String,
        #[source]
        source: object_store::Error,
    },
    #[error("{key}: parquet: {source}")]
    Parquet {
        key: String,
        #[source]
        source: parquet::errors::ParquetError,
    },
    #[error("{key}: arrow: {source}")]
    Arrow {
        key: String,
        #[source]
        source: arrow_schema::ArrowError,
    },
}

impl StoreError {
    /// Whether trying again can help: backend hiccups can, corrupt or missing data cannot.
    /// A Parquet or Arrow error is retryable when the backend failed under it (a shard's
    /// upload, say), not when the data is bad.
    pub fn is_retryable(&self) -> bool {
        let backend_retryable = |source: &object_store::Error| {
            !matches!(
                source,
                object_store::Error::NotSupported { .. }
                    | object_store::Error::InvalidPath { .. }
                    | object_store::Error::NotImplemented { .. }
                    | object_store::Error::UnknownConfigurationKey { .. }
            )
        };
        match self {
            StoreError::Backend { source, .. } => backend_retryable(source),
            StoreError::Parquet { source, .. } => {
                backend_under(source).is_some_and(backend_retryable)
            }
            StoreError::Arrow { source, .. } => {
                backend_under(source).is_some_and(backend_retryable)
            }
            _ => false,
        }
    }

    fn from_backend(key: &str, source: object_store::Error) -> StoreError {
        match source {
            object_store::Error::NotFound { .. } => StoreError::NotFound {
                key: key.to_string(),
            },
            object_store::Error::AlreadyExists { .. } => StoreError::AlreadyExists {
                key: key.to_string(),
            },
            source => StoreError::Backend {
                key: key.to_string(),
                source,
            },
        }
    }
}

/// The object-store error somewhere under `error` (wrapped by parquet or arrow, directly or
/// through an `io::Error`), if any.
fn backend_under<'a>(
    error: &'a (dyn std::error::Error + 'static),
) -> Option<&'a object_store::Error> {
    let mut current: Option<&'a (dyn std::error::Error + 'static)> = Some(error);
    while let Some(error) = current {
        if let Some(backend) = error.downcast_ref::<object_store::Error>() {
            return Some(backend);
        }
        if let Some(io) = error.downcast_ref::<std::io::Error>()
            && let Some(inner) = io.get_ref()
            && let Some(backend) = inner.downcast_ref::<object_store::Error>()
        {
            return Some(backend);
        }
        if let Some(parquet::errors::ParquetError::External(inner)) =
            error.downcast_ref::<parquet::errors::ParquetError>()
        {
            current = Some(inner.as_ref());
            continue;
        }
        if let Some(arrow_schema::ArrowError::ExternalError(inner)) =
            error.downcast_ref::<arrow_schema::ArrowError>()
        {
            current = Some(inner.as_ref());
            continue;
        }
        current = error.source();
    }
    None
}

/// A handle on one object store, rooted at the URL's path. Cheap to clone.
#[derive(Clone)]
pub struct Store {
    inner: Arc<dyn ObjectStore>,
    url: String,
    /// The folder of a local store.
    local_root: Option<std::path::PathBuf>,
}

impl std::fmt::Debug for Store {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Store").field("url", &self.url).finish()
    }
}

/// The variable that turns fault injection on in every store a process opens (tests only;
/// the syntax is [`faults::FaultPlan::parse`]'s).
pub const FAULTS_ENV: &str = "NRGS_STORE_FAULTS";

/// Tries of a store call whose error is retryable ([`StoreError::is_retryable`]).
pub const STORE_TRIES: u32 = 5;

/// `call` again while it fails with a retryable error, up to [`STORE_TRIES`] tries, after a
/// jittered exponential pause (25 ms × 2^try × a factor in [0.5, 1.5)); the last error as it
/// came otherwise.
async fn retrying<T, F, Fut>(mut call: F) -> Result<T, StoreError>
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Result<T, StoreError>>,
{
    let mut tries = 0;
    loop {
        match call().await {
            Err(error) if error.is_retryable() && tries + 1 < STORE_TRIES => {
                tries += 1;
                let jitter = 0.5 + (uuid::Uuid::new_v4().as_u128() % 1_000) as f64 / 1_000.0;
                let pause = 25.0 * f64::from(1u32 << tries) * jitter;
                tokio::time::sleep(std::time::Duration::from_secs_f64(pause / 1_000.0)).await;
            }
            other => return other,
        }
    }
}

/// The default store of a local installation.
pub const DEFAULT_STORE_PATH: &str = "./nrgs-data/store";

impl Store {
    /// Opens a store from a URL:
    /// - `file:///abs/path` or a plain path (`./nrgs-data/store`): a local folder, created if
    ///   missing;
    /// - `s3://bucket[/prefix]`: an S3-compatible bucket; endpoint, region and credentials from
    ///   the standard `AWS_*` variables (`AWS_ENDPOINT`, `AWS_ALLOW_HTTP=true` for a local
    ///   server);
    /// - `memory://`: a fresh in-memory store (tests).
    pub fn open(url: &str) -> Result<Store, StoreError> {
        let invalid = |reason: String| StoreError::InvalidUrl {
            url: url.to_string(),
            reason,
        };
        let mut local_root = None;
        let inner: Arc<dyn ObjectStore> = if url.starts_with("memory://") {
            Arc::new(object_store::memory::InMemory::new())
        } else if url.starts_with("s3://") {
            let parsed = url::Url::parse(url).map_err(|error| invalid(error.to_string()))?;
            let bucket = parsed
                .host_str()
                .filter(|b| !b.is_empty())
                .ok_or_else(|| invalid("no bucket name".into()))?;
            let s3 = object_store::aws::AmazonS3Builder::from_env()
                .with_bucket_name(bucket)
                .build()
                .map_err(|error| {
                    invalid(format!(
                        "{error} (is AWS_ALLOW_HTTP=true set for an http endpoint?)"
                    ))
                })?;
            let prefix = parsed.path().trim_matches('/');
            if prefix.is_empty() {
                Arc::new(s3)
            } else {
                Arc::new(PrefixStore::new(s3, prefix))
            }
        } else if url.contains("://") && !url.starts_with("file://") {
            return Err(invalid(
                "expected a file://, s3:// or memory:// url, or a folder path".into(),
            ));
        } else {
            let path = match url.strip_prefix("file://") {
                Some(rest) => {
                    let parsed =
                        url::Url::parse(url).map_err(|error| invalid(error.to_string()))?;
                    if rest.starts_with('/') {
                        parsed
                            .to_file_path()
                            .map_err(|()| invalid("not an absolute file path".into()))?
                    } else {
                        std::path::PathBuf::from(rest)
                    }
                }
                None => std::path::PathBuf::from(url),
            };
            std::fs::create_dir_all(&path)
                .map_err(|error| invalid(format!("cannot create {}: {error}", path.display())))?;
            let local = object_store::local::LocalFileSystem::new_with_prefix(&path)
                .map_err(|error| invalid(error.to_string()))?;
            local_root = Some(path);
            Arc::new(local)
        };
        let inner = match std::env::var(FAULTS_ENV) {
            Ok(text) if !text.trim().is_empty() => {
                let plan = faults::FaultPlan::parse(&text).map_err(invalid)?;
                Arc::new(faults::FaultyObjectStore::new(inner, plan)) as Arc<dyn ObjectStore>
            }
            _ => inner,
        };
        Ok(Store {
            inner,
            url: url.to_string(),
            local_root,
        })
    }

    /// This store with faults injected as `plan` says (tests: `faults`).
    pub fn with_faults(&self, plan: faults::FaultPlan) -> (Store, Arc<faults::FaultCounts>) {
        let faulty = faults::FaultyObjectStore::new(self.inner.clone(), plan);
        let counts = faulty.counts.clone();
        (
            Store {
                inner: Arc::new(faulty),
                url: self.url.clone(),
                local_root: self.local_root.clone(),
            },
            counts,
        )
    }

    /// The store URL as another process on this machine or elsewhere can open it: a local
    /// folder as its absolute, canonical path (created if missing, symlinks resolved), so that
    /// `./nrgs-data/store` names the same folder whatever the reader's working directory; an
    /// `s3://` URL without a trailing `/`; anything else as given.
    pub fn shareable_url(url: &str) -> Result<String, StoreError> {
        if url.contains("://") && !url.starts_with("file://") {
            // `s3://bucket/prefix/` loses its trailing `/`; `memory://` keeps its `//` (as
            // `memory:` it would name a folder of that name in the working directory).
            let trimmed = url.trim_end_matches('/');
            return Ok(if trimmed.ends_with(':') { url } else { trimmed }.to_string());
        }
        let path = std::path::PathBuf::from(url.strip_prefix("file://").unwrap_or(url));
        let invalid = |reason: String| StoreError::InvalidUrl {
            url: url.to_string(),
            reason,
        };
        std::fs::create_dir_all(&path)
            .map_err(|error| invalid(format!("cannot create {}: {error}", path.display())))?;
        let canonical = std::fs::canonicalize(&path)
            .map_err(|error| invalid(format!("cannot resolve {}: {error}", path.display())))?;
        Ok(canonical.to_string_lossy().into_owned())
    }

    /// The URL this store was opened from.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// The underlying `object_store` handle, for readers that stream from it.
    pub fn object_store(&self) -> &Arc<dyn ObjectStore> {
        &self.inner
    }

    fn path(key: &str) -> Result<Path, StoreError> {
        Path::parse(key).map_err(|error| StoreError::Corrupt {
            key: key.to_string(),
            problem: format!("not a valid store key: {error}"),
        })
    }

    /// Reads a whole object (retried while the backend's error is retryable).
    pub async fn get(&self, key: &str) -> Result<Bytes, StoreError> {
        let path = Self::path(key)?;
        retrying(|| async {
            let result = self
                .inner
                .get(&path)
                .await
                .map_err(|e| StoreError::from_backend(key, e))?;
            result
                .bytes()
                .await
                .map_err(|e| StoreError::from_backend(key, e))
        })
        .await
    }

    /// Writes a whole object, replacing any previous one (retried like [`Store::get`]).
    pub async fn put(&self, key: &str, bytes: Bytes) -> Result<(), StoreError> {
        let path = Self::path(key)?;
        retrying(|| async {
            self.inner
                .put(&path, PutPayload::from_bytes(bytes.clone()))
                .await
                .map_err(|e| StoreError::from_backend(key, e))?;
            Ok(())
        })
        .await
    }

    /// Writes an object only if none exists at `key`; `Ok(false)` when one already does.
    /// Retried like [`Store::get`]: a retry after a write that landed but reported an error
    /// answers `Ok(false)`, so a caller that must know whose object it is reads it back
    /// (the artifact commit does).
    pub async fn put_if_absent(&self, key: &str, bytes: Bytes) -> Result<bool, StoreError> {
        let path = Self::path(key)?;
        retrying(|| async {
            let options = PutOptions {
                mode: PutMode::Create,
                ..Default::default()
            };
            match self
                .inner
                .put_opts(&path, PutPayload::from_bytes(bytes.clone()), options)
                .await
            {
                Ok(_) => Ok(true),
                Err(object_store::Error::AlreadyExists { .. }) => Ok(false),
                Err(error) => Err(StoreError::from_backend(key, error)),
            }
        })
        .await
    }

    /// Size and modification time of an object, `None` when absent.
    pub async fn head(&self, key: &str) -> Result<Option<ObjectMeta>, StoreError> {
        let path = Self::path(key)?;
        retrying(|| async {
            match self.inner.head(&path).await {
                Ok(meta) => Ok(Some(meta)),
                Err(object_store::Error::NotFound { .. }) => Ok(None),
                Err(error) => Err(StoreError::from_backend(key, error)),
            }
        })
        .await
    }

    /// Every object under a prefix (recursively), sorted by key.
    pub async fn list(&self, prefix: &str) -> Result<Vec<ObjectMeta>, StoreError> {
        let path = Self::path(prefix)?;
        retrying(|| async {
            let mut objects: Vec<ObjectMeta> = self
                .inner
                .list(Some(&path))
                .try_collect()
                .await
                .map_err(|e| StoreError::from_backend(prefix, e))?;
            objects.sort_by(|a, b| a.location.cmp(&b.location));
            Ok(objects)
        })
        .await
    }

    /// Streams a local file into the store at `key`: a multipart upload on S3 for a file larger
    /// than one part (5 MiB parts, a few in flight), so its size is not bounded by memory.
    /// `progress` is called with the bytes sent so far. Returns the file's size. Not retried
    /// as a whole: a failed upload is aborted and the error returned (nothing is left at
    /// `key`); the caller stages under a temporary key and [`Store::rename`]s.
    pub async fn put_file(
        &self,
        key: &str,
        file: &std::path::Path,
        mut progress: impl FnMut(u64),
    ) -> Result<u64, StoreError> {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        let path = Self::path(key)?;
        let io = |error: std::io::Error| StoreError::Corrupt {
            key: key.to_string(),
            problem: format!("copying {}: {error}", file.display()),
        };
        let mut source = tokio::fs::File::open(file).await.map_err(io)?;
        let mut writer = object_store::buffered::BufWriter::with_capacity(
            self.inner.clone(),
            path,
            5 * 1024 * 1024,
        )
        .with_max_concurrency(4);
        let mut buffer = vec![0u8; 1 << 20];
        let mut sent = 0u64;
        loop {
            let read = match source.read(&mut buffer).await {
                Ok(read) => read,
                Err(error) => {
                    let _ = writer.abort().await;
                    return Err(io(error));
                }
            };
            if read == 0 {
                break;
            }
            if let Err(error) = writer.write_all(&buffer[..read]).await {
                let _ = writer.abort().await;
                return Err(StoreError::Corrupt {
                    key: key.to_string(),
                    problem: format!("uploading {}: {error}", file.display()),
                });
            }
            sent += read as u64;
            progress(sent);
        }
        writer
            .shutdown()
            .await
            .map_err(|error| StoreError::Corrupt {
                key: key.to_string(),
                problem: format!("completing the upload of {}: {error}", file.display()),
            })?;
        Ok(sent)
    }

    /// Moves an object to another key, replacing what is there: a rename on a local store, a
    /// copy and a delete on S3 (retried like [`Store::get`]).
    pub async fn rename(&self, from: &str, to: &str) -> Result<(), StoreError> {
        let (source, target) = (Self::path(from)?, Self::path(to)?);
        retrying(|| async {
            self.inner
                .rename(&source, &target)
                .await
                .map_err(|e| StoreError::from_backend(from, e))
        })
        .await
    }

    /// On a local store, removes the empty folders under `prefix` (and `prefix` itself when it
    /// ends empty), which a local store keeps after its objects are deleted or moved; other
    /// stores have no folders. Folders that still hold a file stay.
    pub fn remove_empty_folders(&self, prefix: &str) {
        fn prune(folder: &std::path::Path) -> bool {
            let Ok(entries) = std::fs::read_dir(folder) else {
                return false;
            };
            let mut empty = true;
            for entry in entries.flatten() {
                let path = entry.path();
                empty &= path.is_dir() && prune(&path);
            }
            empty && std::fs::remove_dir(folder).is_ok()
        }
        if let Some(root) = &self.local_root {
            prune(&root.join(prefix));
        }
    }

    /// Deletes one object; absent objects are fine.
    pub async fn delete(&self, key: &str) -> Result<(), StoreError> {
        let path = Self::path(key)?;
        retrying(|| async {
            match self.inner.delete(&path).await {
                Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(()),
                Err(error) => Err(StoreError::from_backend(key, error)),
            }
        })
        .await
    }

    /// Deletes every object under a prefix; returns how many.
    pub async fn delete_prefix(&self, prefix: &str) -> Result<usize, StoreError> {
        let objects = self.list(prefix).await?;
        for object in &objects {
            self.delete(object.location.as_ref()).await?;
        }
        Ok(objects.len())
    }
}

/// Lowercase hex SHA-256 of bytes.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    hex::encode(sha2::Sha256::digest(bytes))
}

#[cfg(test)]
mod tests;
