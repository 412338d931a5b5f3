//! The regularize stage (paper §Neural Regularization; docs/protocol.md §5): train the
//! variance-weighted, granularity-conditioned residual MLP on the lifted features of the
//! Gaussians with S0 > 0, predict every Gaussian at every level, and write the
//! regularized-features artifact with the model weights (safetensors) and the training log.

use super::ingest::load_gaussians;
use super::lift::{level_set, read_lifted_level};
use super::pipeline::{PipelineStage, StageJob, run_stage};
use super::{StageContext, StageError, run_cpu};
use crate::nrgs::encoding::Encoding;
use crate::nrgs::loss::variance_weights;
use crate::nrgs::model::{ResidualMlp, to_safetensors};
use crate::nrgs::train::{EpochLog, Sample, TrainConfig, TrainingSet, predict, train_model};
use arrow_array::{ArrayRef, RecordBatch, UInt8Array, UInt32Array};
use bytes::Bytes;
use half::f16;
use nrgs_schemas::api::{InputRole, StageParams};
use nrgs_schemas::arrow::regularized_schema;
use nrgs_schemas::artifact::{ArtifactLocation, Manifest};
use nrgs_schemas::stage::{LEVELS, RegularizeParams, Variant};
use nrgs_schemas::{ArtifactKind as Kind, Stage};
use nrgs_store::artifact::{ArtifactWriter, CommitDetails};
use nrgs_store::columns::feature_array;
use std::sync::Arc;
use std::time::Instant;

/// Gaussians predicted and written per batch.
const PREDICT_BATCH_ROWS: usize = 8_192;

/// The model weights file of the artifact.
pub const WEIGHTS_FILE: &str = "model.safetensors";

/// The regularize stage: reads the gaussians and the lifted artifacts.
pub struct Regularize;

impl PipelineStage for Regularize {
    const STAGE: Stage = Stage::Regularize;
    const INPUTS: &'static [InputRole] = &[InputRole::Gaussians, InputRole::Lifted];
    type Params = RegularizeParams;

    fn params(params: &StageParams) -> Option<&RegularizeParams> {
        match params {
            StageParams::Regularize(params) => Some(params),
            _ => None,
        }
    }

    fn job_params(params: &RegularizeParams) -> StageParams {
        StageParams::Regularize(params.clone())
    }

    fn check(params: &RegularizeParams) -> Result<(), StageError> {
        params.validate().map_err(StageError::BadInput)
    }

    async fn produce(
        ctx: &StageContext,
        job: &StageJob<'_, RegularizeParams>,
    ) -> Result<Manifest, StageError> {
        produce_regularized(
            ctx,
            job.input(InputRole::Gaussians)?,
            job.input(InputRole::Lifted)?,
            job.params,
            job.output.clone(),
        )
        .await
    }
}

/// Builds the training set: the encoded Gaussians, the lifted targets of the three levels, the
/// weights p_i, and the training samples (Gaussian, level) with S0 > 0.
async fn training_set(
    ctx: &StageContext,
    gaussians: &Manifest,
    lifted: &Manifest,
    params: &RegularizeParams,
) -> Result<(TrainingSet, [Vec<Sample>; 3]), StageError> {
    if lifted.location.kind != Kind::Lifted
        || lifted.inputs.first() != Some(&gaussians.location.cache_key)
    {
        return Err(StageError::bad_input(format!(
            "{} was not lifted from {}: the lifted artifact belongs to another scene or ingest",
            lifted.location.prefix(),
            gaussians.location.prefix()
        )));
    }
    let (cloud, _) = load_gaussians(&ctx.store, gaussians).await?;
    let activated = cloud.activate();
    drop(cloud);
    let encoding = Encoding {
        pe_frequencies: params.pe_frequencies as usize,
        with_level: params.variant == Variant::Shared,
    };
    let n = activated.len();
    let encoded = encoding.encode(&activated);
    let mut targets: [Vec<f16>; 3] = Default::default();
    let mut weights: [Vec<f32>; 3] = Default::default();
    let mut samples: [Vec<Sample>; 3] = Default::default();
    let mut dim = 0;
    for (index, level) in LEVELS.into_iter().enumerate() {
        let rows = read_lifted_level(&ctx.store, lifted, level).await?;
        let source = format!("{} {}", lifted.location.prefix(), level_set(level));
        if rows.weight_sums.len() != n {
            return Err(StageError::bad_input(format!(
                "{source}: {} rows, but the gaussians artifact has {n} Gaussians (ids do not match)",
                rows.weight_sums.len()
            )));
        }
        if let Some(bad) = rows.features.iter().position(|v| !v.is_finite()) {
            return Err(StageError::bad_input(format!(
                "{source}: Gaussian {} has a non-finite target feature",
                bad / rows.dim.max(1)
            )));
        }
        dim = rows.dim;
        let level_samples: Vec<Sample> = (0..n)
            .filter(|&g| rows.weight_sums[g] > 0.0)
            .map(|g| (g as u32, level))
            .collect();
        if level_samples.is_empty() {
            return Err(StageError::bad_input(format!(
                "{source}: no Gaussian has a lifted feature (S0 > 0) at level {level}; nothing to train on"
            )));
        }
        let p = if params.variance_weighted && params.gamma > 0.0 {
            let train_v: Vec<f32> = level_samples
                .iter()
                .map(|&(g, _)| rows.variance_norms[g as usize])
                .collect();
            let train_p = variance_weights(&train_v, params.gamma);
            let mut p = vec![1.0f32; n];
            for (&(g, _), w) in level_samples.iter().zip(train_p) {
                p[g as usize] = w;
            }
            p
        } else {
            vec![1.0; n]
        };
        targets[index] = rows.features.iter().map(|&v| f16::from_f32(v)).collect();
        weights[index] = p;
        samples[index] = level_samples;
    }
    Ok((
        TrainingSet {
            encoding,
            encoded,
            num_gaussians: n,
            dim,
            targets,
            weights,
        },
        samples,
    ))
}

/// Runs the regularization of one scene's lift; returns the committed manifest (or the one
/// already there).
pub async fn run_regularize(
    ctx: &StageContext,
    gaussians: &Manifest,
    lifted: &Manifest,
    params: &RegularizeParams,
) -> Result<Manifest, StageError> {
    let location = &lifted.location;
    let job = StageJob::new::<Regularize>(
        &location.dataset,
        &location.scene,
        params,
        vec![
            (InputRole::Gaussians, gaussians.clone()),
            (InputRole::Lifted, lifted.clone()),
        ],
        None,
    )?;
    run_stage::<Regularize>(ctx, &job).await
}

/// Trains, predicts and commits a regularization at `location`.
async fn produce_regularized(
    ctx: &StageContext,
    gaussians: &Manifest,
    lifted: &Manifest,
    params: &RegularizeParams,
    location: ArtifactLocation,
) -> Result<Manifest, StageError> {
    let started = Instant::now();
    let (set, samples) = training_set(ctx, gaussians, lifted, params).await?;
    let config = TrainConfig {
        hidden_width: params.hidden_width as usize,
        num_blocks: params.num_blocks as usize,
        epochs: params.epochs as usize,
        batch_size: params.batch_size as usize,
        learning_rate: params.learning_rate,
        weight_decay: params.weight_decay,
        lambda_cos: params.lambda_cos,
        seed: params.seed,
    };
    // The shared variant trains one model on the samples of all levels; the independent one a
    // model per level, each with its own seed.
    let groups: Vec<(String, Vec<Sample>, u64)> = match params.variant {
        Variant::Shared => vec![("shared".into(), samples.concat(), params.seed)],
        Variant::Independent => LEVELS
            .iter()
            .zip(samples)
            .map(|(&level, s)| {
                (
                    level_set(level),
                    s,
                    params.seed.wrapping_add(u64::from(level)),
                )
            })
            .collect(),
    };
    if let Some(dir) = std::env::var_os(crate::nrgs::replay::EXPORT_ENV) {
        crate::nrgs::replay::export_training(std::path::Path::new(&dir), &set, &groups, &config)
            .map_err(|error| {
                StageError::bad_input(format!("{}: {error:#}", crate::nrgs::replay::EXPORT_ENV))
            })?;
    }
    let total_epochs = (config.epochs * groups.len()) as u64;
    let mut models: Vec<(String, ResidualMlp)> = Vec::new();
    let mut logs: Vec<(String, Vec<EpochLog>)> = Vec::new();
    for (name, group_samples, seed) in &groups {
        let group_config = TrainConfig {
            seed: *seed,
            ..config.clone()
        };
        let done_before = (models.len() * config.epochs) as u64;
        let (model, log) = run_cpu(|| {
            train_model(&set, group_samples, &group_config, |entry: &EpochLog| {
                ctx.check_cancelled()?;
                ctx.report(
                    Stage::Regularize,
                    done_before + entry.epoch as u64 + 1,
                    total_epochs,
                    format!(
                        "{name} epoch {} loss {:.5} ({:.0} samples/s)",
                        entry.epoch + 1,
                        entry.loss,
                        entry.samples_per_second
                    ),
                );
                Ok::<(), StageError>(())
            })
        })?;
        models.push((name.clone(), model));
        logs.push((name.clone(), log));
    }
    let training_seconds = started.elapsed().as_secs_f64();
    let model_for = |level: u8| match params.variant {
        Variant::Shared => &models[0].1,
        Variant::Independent => &models[usize::from(level - 1)].1,
    };

    let mut writer = ArtifactWriter::begin(&ctx.store, location);
    let schema = Arc::new(regularized_schema(set.dim as u32, params.precision));
    let written = async {
        for level in LEVELS {
            let mut shards = writer.shard_set(
                &level_set(level),
                schema.clone(),
                nrgs_schemas::stage::LiftParams::default()
                    .rows_per_shard
                    .into(),
            );
            for start in (0..set.num_gaussians).step_by(PREDICT_BATCH_ROWS) {
                let end = (start + PREDICT_BATCH_ROWS).min(set.num_gaussians);
                let predicted = run_cpu(|| predict(model_for(level), &set, level, start..end))
                    .map_err(StageError::from)?;
                let columns: Vec<ArrayRef> = vec![
                    Arc::new(UInt32Array::from_iter_values(start as u32..end as u32)),
                    Arc::new(UInt8Array::from(vec![level; end - start])),
                    Arc::new(feature_array(&predicted, set.dim, params.precision)),
                ];
                shards
                    .write(&RecordBatch::try_new(schema.clone(), columns).expect("columns match"))
                    .await?;
            }
            writer.add_shards(shards.finish().await?);
        }
        let mut named = std::collections::BTreeMap::new();
        for (name, model) in &models {
            named.extend(model.named_tensors(&format!("{name}.")));
        }
        writer
            .put_file(
                WEIGHTS_FILE,
                Bytes::from(to_safetensors(&named).map_err(StageError::from)?),
            )
            .await?;
        Ok::<_, StageError>(())
    }
    .await;
    if let Err(error) = written {
        let _ = writer.abort().await;
        return Err(error);
    }
    let num_samples: usize = groups.iter().map(|g| g.1.len()).sum();
    let training_log: serde_json::Map<String, serde_json::Value> = logs
        .iter()
        .map(|(name, log)| {
            (
                name.clone(),
                serde_json::to_value(log).expect("logs serialize"),
            )
        })
        .collect();
    let final_loss: Vec<f64> = logs
        .iter()
        .filter_map(|(_, log)| log.last().map(|e| e.loss))
        .collect();
    let summary = serde_json::json!({
        "num_gaussians": set.num_gaussians,
        "num_training_samples": num_samples,
        "variant": params.variant.as_str(),
        "final_loss": final_loss,
        "training_seconds": training_seconds,
        "seconds": started.elapsed().as_secs_f64(),
        "threads": rayon::current_num_threads(),
        "training_log": training_log,
    });
    let outcome = writer
        .commit(CommitDetails {
            stage: Stage::Regularize,
            params: serde_json::to_value(params).expect("params serialize"),
            inputs: vec![
                gaussians.location.cache_key.clone(),
                lifted.location.cache_key.clone(),
            ],
            dataset_files: vec![],
            producing_job: ctx.producing_job.clone(),
            summary,
        })
        .await?;
    Ok(outcome.manifest().clone())
}
