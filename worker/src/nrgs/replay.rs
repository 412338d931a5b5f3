//! Exports what one regularize run trains on, so that an independent implementation
//! (`tests/python/nrgs_reference.py`, PyTorch) can train the same model from the same initial
//! weights on the same batches and be compared epoch by epoch (docs/benchmarks.md §Reference).
//!
//! Set `NRGS_TRAINING_EXPORT=DIR` for a regularize job; it writes, before training:
//! - `config.json`: the optimizer and schedule settings, dimensions and the groups (one model
//!   for the shared variant, one per level for the independent one);
//! - `inputs.npy`: N × base_dim float32, the encoded Gaussians (the level one-hot, for the
//!   shared variant, is appended per sample: 1 at index g − 1);
//! - `weights.npy`: 3 × N float32, the p_i of each level (Eq. 7);
//! - `<group>/init.safetensors`: the initial weights (`input.weight`, `block0.a.bias`, …);
//! - `<group>/order.npy`: epochs × samples × 2 float32 (Gaussian, level) in training order;
//!   the batches are consecutive chunks of the batch size.

use super::model::{ResidualMlp, to_safetensors};
use super::train::{EpochOrders, FINAL_LEARNING_RATE_FRACTION, Sample, TrainConfig, TrainingSet};
use crate::formats::npy::write_npy_f32;
use anyhow::{Context, Result};
use std::path::Path;

/// The environment variable that turns the export on.
pub const EXPORT_ENV: &str = "NRGS_TRAINING_EXPORT";

/// Writes the export of one regularize run into `dir` (see the module doc).
pub fn export_training(
    dir: &Path,
    set: &TrainingSet,
    groups: &[(String, Vec<Sample>, u64)],
    config: &TrainConfig,
) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| dir.display().to_string())?;
    let write = |name: &str, bytes: Vec<u8>| -> Result<()> {
        let path = dir.join(name);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent)?;
        }
        std::fs::write(&path, bytes).with_context(|| path.display().to_string())
    };
    let base_dim = set.encoding.base_dim();
    write(
        "inputs.npy",
        write_npy_f32(&[set.num_gaussians, base_dim], &set.encoded)?,
    )?;
    write(
        "weights.npy",
        write_npy_f32(&[3, set.num_gaussians], &set.weights.concat())?,
    )?;
    let mut group_entries = Vec::new();
    for (name, samples, seed) in groups {
        let model = ResidualMlp::new(
            set.encoding.input_dim(),
            config.hidden_width,
            config.num_blocks,
            set.dim,
            *seed,
        )?;
        write(
            &format!("{name}/init.safetensors"),
            to_safetensors(&model.named_tensors(""))?,
        )?;
        let mut orders = EpochOrders::new(samples, *seed);
        let mut values = Vec::with_capacity(config.epochs * samples.len() * 2);
        for _ in 0..config.epochs {
            for &(gaussian, level) in orders.next_epoch() {
                values.push(gaussian as f32);
                values.push(f32::from(level));
            }
        }
        write(
            &format!("{name}/order.npy"),
            write_npy_f32(&[config.epochs, samples.len(), 2], &values)?,
        )?;
        group_entries.push(serde_json::json!({
            "name": name, "seed": seed, "num_samples": samples.len(),
        }));
    }
    let config_json = serde_json::json!({
        "hidden_width": config.hidden_width,
        "num_blocks": config.num_blocks,
        "epochs": config.epochs,
        "batch_size": config.batch_size,
        "learning_rate": config.learning_rate,
        "weight_decay": config.weight_decay,
        "lambda_cos": config.lambda_cos,
        "final_learning_rate_fraction": FINAL_LEARNING_RATE_FRACTION,
        "adamw": {"beta1": 0.9, "beta2": 0.999, "eps": 1e-8},
        "cosine_epsilon": super::loss::COSINE_EPSILON,
        "num_gaussians": set.num_gaussians,
        "dim": set.dim,
        "base_dim": base_dim,
        "with_level": set.encoding.with_level,
        "groups": group_entries,
    });
    write("config.json", serde_json::to_vec_pretty(&config_json)?)?;
    Ok(())
}
