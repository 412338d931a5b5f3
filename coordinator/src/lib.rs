//! The NRGS coordinator (DESIGN.md §Coordinator): SQLite state through sqlx, the scheduler
//! that expands runs into jobs keyed by cache key, leases, and the REST API.

pub mod api;
pub mod config;
pub mod db;
pub mod leases;
pub mod scheduler;
pub mod server;

/// What `nrgs-coordinator demo` runs once every stage is in: the README's main command.
pub const DEMO_PLAN: &str = "\
nrgs demo: the orchestration is in; the demo sweep waits for the regularize, evaluate and
synth stages. When they land it will, on a fresh clone:
  1. generate the synthetic `tiny` suite into ./nrgs-data/store (2 scenes),
  2. start the coordinator (SQLite at ./nrgs-data/nrgs.db) and two workers,
  3. sweep gamma {0, 3} x lambda_cos {0.5, 1} plus the lift-only baseline,
  4. print the per-scene table (mIoU, localization accuracy) and the dashboard URL.
What works today: `nrgs-coordinator serve`, `submit`, `status`, `nrgs-worker run`,
`nrgs-worker stage ingest|lift` (see README.md).";
