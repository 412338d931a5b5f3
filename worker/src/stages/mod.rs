//! The per-scene stages: ingest, lift, regularize, evaluate.
