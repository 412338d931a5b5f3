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
    pub fn is_retryable(&self) -> bool {
        match self {
            StoreError::Backend { source, .. } => !matches!(
                source,
                object_store::Error::NotSupported { .. }
                    | object_store::Error::InvalidPath { .. }
                    | object_store::Error::NotImplemented { .. }
                    | object_store::Error::UnknownConfigurationKey { .. }
            ),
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

/// A handle on one object store, rooted at the URL's path. Cheap to clone.
#[derive(Clone)]
pub struct Store {
    inner: Arc<dyn ObjectStore>,
    url: String,
}

impl std::fmt::Debug for Store {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Store").field("url", &self.url).finish()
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
            Arc::new(local)
        };
        Ok(Store {
            inner,
            url: url.to_string(),
        })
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

    /// Reads a whole object.
    pub async fn get(&self, key: &str) -> Result<Bytes, StoreError> {
        let path = Self::path(key)?;
        let result = self
            .inner
            .get(&path)
            .await
            .map_err(|e| StoreError::from_backend(key, e))?;
        result
            .bytes()
            .await
            .map_err(|e| StoreError::from_backend(key, e))
    }

    /// Writes a whole object, replacing any previous one.
    pub async fn put(&self, key: &str, bytes: Bytes) -> Result<(), StoreError> {
        let path = Self::path(key)?;
        self.inner
            .put(&path, PutPayload::from_bytes(bytes))
            .await
            .map_err(|e| StoreError::from_backend(key, e))?;
        Ok(())
    }

    /// Writes an object only if none exists at `key`; `Ok(false)` when one already does.
    pub async fn put_if_absent(&self, key: &str, bytes: Bytes) -> Result<bool, StoreError> {
        let path = Self::path(key)?;
        let options = PutOptions {
            mode: PutMode::Create,
            ..Default::default()
        };
        match self
            .inner
            .put_opts(&path, PutPayload::from_bytes(bytes), options)
            .await
        {
            Ok(_) => Ok(true),
            Err(object_store::Error::AlreadyExists { .. }) => Ok(false),
            Err(error) => Err(StoreError::from_backend(key, error)),
        }
    }

    /// Size and modification time of an object, `None` when absent.
    pub async fn head(&self, key: &str) -> Result<Option<ObjectMeta>, StoreError> {
        let path = Self::path(key)?;
        match self.inner.head(&path).await {
            Ok(meta) => Ok(Some(meta)),
            Err(object_store::Error::NotFound { .. }) => Ok(None),
            Err(error) => Err(StoreError::from_backend(key, error)),
        }
    }

    /// Every object under a prefix (recursively), sorted by key.
    pub async fn list(&self, prefix: &str) -> Result<Vec<ObjectMeta>, StoreError> {
        let path = Self::path(prefix)?;
        let mut objects: Vec<ObjectMeta> = self
            .inner
            .list(Some(&path))
            .try_collect()
            .await
            .map_err(|e| StoreError::from_backend(prefix, e))?;
        objects.sort_by(|a, b| a.location.cmp(&b.location));
        Ok(objects)
    }

    /// Deletes one object; absent objects are fine.
    pub async fn delete(&self, key: &str) -> Result<(), StoreError> {
        let path = Self::path(key)?;
        match self.inner.delete(&path).await {
            Ok(()) | Err(object_store::Error::NotFound { .. }) => Ok(()),
            Err(error) => Err(StoreError::from_backend(key, error)),
        }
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
