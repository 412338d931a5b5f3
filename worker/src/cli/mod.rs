//! The `nrgs-worker` command line: one file per command.

pub mod args;
pub mod evaluate;
pub mod inspect;
pub mod progress;
pub mod render;
pub mod run;
pub mod stage;
