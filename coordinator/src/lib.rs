//! The NRGS coordinator: REST API, dashboard, scheduler and SQLite state (DESIGN.md
//! §Coordinator). The orchestration issue builds it; this crate holds the demo's plan today.

/// What `nrgs-coordinator demo` runs once the orchestration lands: the README's main command.
pub const DEMO_PLAN: &str = "\
nrgs demo: not available yet. When the coordinator lands it will, on a fresh clone:
  1. generate the synthetic `tiny` suite into ./nrgs-data/store (2 scenes),
  2. start the coordinator (SQLite at ./nrgs-data/nrgs.db) and two workers,
  3. sweep gamma {0, 3} x lambda_cos {0.5, 1} plus the lift-only baseline,
  4. print the per-scene table (mIoU, localization accuracy) and the dashboard URL.
What works today: `nrgs-worker inspect FILE` and `nrgs-worker stage ingest` (see README.md).";
