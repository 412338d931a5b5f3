//! The per-scene stages: ingest, lift, regularize, evaluate. Each is a library function over
//! a [`StageContext`] (store, progress callback, cancellation flag) so that the CLI, the
//! worker loop and tests run the same code.

pub mod dispatch;
pub mod evaluate;
pub mod ingest;
#[cfg(test)]
mod ingest_tests;
pub mod lift;
pub mod pipeline;
pub mod regularize;
#[cfg(test)]
mod regularize_tests;
pub mod synth;

use crate::formats::FormatError;
use nrgs_schemas::Stage;
use nrgs_store::{Store, StoreError};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Runs CPU-heavy work from async code: on a multi-threaded runtime the worker thread is
/// handed over (`block_in_place`) so other tasks, such as heartbeats, keep running.
pub fn run_cpu<T>(work: impl FnOnce() -> T) -> T {
    match tokio::runtime::Handle::try_current() {
        Ok(handle) if handle.runtime_flavor() == tokio::runtime::RuntimeFlavor::MultiThread => {
            tokio::task::block_in_place(work)
        }
        _ => work(),
    }
}

/// How far a stage has come; the worker's heartbeat carries the latest one.
#[derive(Debug, Clone, PartialEq)]
pub struct Progress {
    pub stage: Stage,
    pub done: u64,
    pub total: u64,
    pub message: String,
}

/// Receives progress reports; must be cheap (it is called from hot loops at coarse steps).
pub type ProgressCallback = Arc<dyn Fn(&Progress) + Send + Sync>;

/// What every stage runs with.
#[derive(Clone)]
pub struct StageContext {
    pub store: Store,
    pub progress: ProgressCallback,
    /// Set by the worker when the coordinator cancels the job; stages check it between steps.
    pub cancelled: Arc<AtomicBool>,
    /// The coordinator's job id, recorded in the manifest.
    pub producing_job: Option<String>,
}

impl StageContext {
    /// A context that logs progress through `tracing` and is never cancelled.
    pub fn new(store: Store) -> StageContext {
        StageContext {
            store,
            progress: Arc::new(|progress: &Progress| {
                tracing::info!(stage = %progress.stage, done = progress.done, total = progress.total, "{}", progress.message);
            }),
            cancelled: Arc::new(AtomicBool::new(false)),
            producing_job: None,
        }
    }

    /// The same context reporting progress to `progress` instead.
    pub fn with_progress(mut self, progress: ProgressCallback) -> StageContext {
        self.progress = progress;
        self
    }

    pub fn report(&self, stage: Stage, done: u64, total: u64, message: impl Into<String>) {
        (self.progress)(&Progress {
            stage,
            done,
            total,
            message: message.into(),
        });
    }

    /// `Err(Cancelled)` once the job was cancelled.
    pub fn check_cancelled(&self) -> Result<(), StageError> {
        if self.cancelled.load(Ordering::Relaxed) {
            Err(StageError::Cancelled)
        } else {
            Ok(())
        }
    }
}

/// Why a stage failed, and whether trying again can help.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// The input is wrong (bad file, missing view, wrong size, NaN): retrying cannot help.
    #[error("bad input: {0}")]
    BadInput(String),
    /// The store failed; retrying may help.
    #[error("storage: {0}")]
    Storage(#[source] StoreError),
    /// The worker itself failed (a panic, a tensor-library error, a broken invariant): not
    /// the input's fault. Retried, since another attempt (or another worker) may not meet
    /// it; the message says it is ours.
    #[error("internal error: {0}")]
    Internal(String),
    /// The job was cancelled.
    #[error("cancelled")]
    Cancelled,
}

impl StageError {
    pub fn is_retryable(&self) -> bool {
        match self {
            StageError::BadInput(_) | StageError::Cancelled => false,
            StageError::Storage(error) => error.is_retryable(),
            StageError::Internal(_) => true,
        }
    }

    pub fn bad_input(message: impl Into<String>) -> StageError {
        StageError::BadInput(message.into())
    }

    pub fn internal(message: impl Into<String>) -> StageError {
        StageError::Internal(message.into())
    }
}

/// The candle computations build their own shapes, so a candle error is a bug of ours,
/// reported with its text.
impl From<candle_core::Error> for StageError {
    fn from(error: candle_core::Error) -> StageError {
        StageError::Internal(format!("candle: {error}"))
    }
}

impl From<FormatError> for StageError {
    fn from(error: FormatError) -> StageError {
        StageError::BadInput(error.to_string())
    }
}

impl From<StoreError> for StageError {
    fn from(error: StoreError) -> StageError {
        match error {
            StoreError::NotFound { .. } | StoreError::Corrupt { .. } => {
                StageError::BadInput(error.to_string())
            }
            other => StageError::Storage(other),
        }
    }
}
