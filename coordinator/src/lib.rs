//! The NRGS coordinator (docs/architecture.md §Coordinator): SQLite state through sqlx, the
//! scheduler that expands runs into jobs keyed by cache key, leases, and the REST API.

pub mod api;
pub mod charts;
pub mod config;
pub mod dashboard;
pub mod db;
pub mod leases;
pub mod progress;
pub mod report;
pub mod rest;
pub mod scheduler;
pub mod server;
pub mod summary;
pub mod synth;
