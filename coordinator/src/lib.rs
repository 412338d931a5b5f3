//! The NRGS coordinator (docs/architecture.md §Coordinator): SQLite state through sqlx, the
//! scheduler that expands runs into jobs keyed by cache key, leases, and the REST API.

pub mod api;
pub mod app;
pub mod bench;
pub mod charts;
pub mod cli;
pub mod config;
pub mod dashboard;
pub mod db;
pub mod enqueue;
pub mod leases;
pub mod manifests;
pub mod progress;
pub mod report;
pub mod rest;
pub mod runs;
pub mod scheduler;
pub mod server;
pub mod slurm;
pub mod state;
pub mod summary;
pub mod synth;
#[cfg(test)]
pub(crate) mod test_support;
pub mod training;
pub mod wakeups;
