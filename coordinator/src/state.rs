//! What every handler of the API and the dashboard shares: the database pool, the timings,
//! the token, the store the workers use, the long-poll notifier, the counters of `/metrics`,
//! the cache of run summaries and the manifest keys of the jobs leased.

use crate::config::Timings;
use crate::db::Pool;
use std::sync::Arc;
use std::sync::atomic::AtomicU64;

/// Counters shown by `/metrics`.
#[derive(Debug, Default)]
pub struct Counters {
    pub leases_granted: AtomicU64,
    pub heartbeats: AtomicU64,
    pub completions: AtomicU64,
    pub failures: AtomicU64,
    pub conflicts: AtomicU64,
}

/// What every handler shares.
#[derive(Clone)]
pub struct AppState {
    pub pool: Pool,
    pub timings: Timings,
    /// The bearer token workers and mutating calls must send.
    pub token: Arc<str>,
    /// Whether GET requests may come without a token (only when listening on loopback).
    pub open_reads: bool,
    /// The object store the workers share (its URL is shown to clients): a completion is
    /// accepted only once its manifest is in it, and the dashboard reads pictures from it.
    pub store: nrgs_store::Store,
    pub max_body_bytes: usize,
    /// Wakes waiting lease requests when work may have become runnable (over PostgreSQL, in
    /// every coordinator of the database).
    pub wakeups: crate::wakeups::Wakeups,
    pub counters: Arc<Counters>,
    /// Run summaries the dashboard reuses while nothing changed.
    pub summaries: Arc<crate::summary::SummaryCache>,
    /// Training curves of regularize jobs already read from the store.
    pub training: Arc<crate::training::TrainingCache>,
    /// The manifest key of each job leased here, for its completion.
    pub manifests: Arc<crate::manifests::ManifestKeys>,
}

impl AppState {
    /// State over a pool with the given timings, token and store; reads need the token too.
    pub fn new(pool: Pool, timings: Timings, token: &str, store: nrgs_store::Store) -> AppState {
        AppState {
            pool,
            timings,
            token: Arc::from(token),
            open_reads: false,
            store,
            max_body_bytes: crate::config::DEFAULT_MAX_BODY_BYTES,
            wakeups: crate::wakeups::Wakeups::local(),
            counters: Arc::new(Counters::default()),
            summaries: Arc::default(),
            training: Arc::default(),
            manifests: Arc::default(),
        }
    }
}
