//! The NRGS worker: object-store shards, readers of the real input formats, the CPU Gaussian
//! rasterizer, and the ingest, lift, regularize and evaluate stages.

pub mod bench;
pub mod calibrate;
pub mod cli;
pub mod client;
pub mod eval;
pub mod formats;
pub mod gaussians;
pub mod import;
pub mod machine;
pub mod nrgs;
pub mod runner;
pub mod splat;
pub mod stages;
