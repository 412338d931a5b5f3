//! The lift stage (paper §Semantic Feature Lifting, Eq. 4-5; docs/protocol.md §4): for each
//! training view, read its LangSplat features, rasterize once for the significance weights, and
//! accumulate per Gaussian and level; then write f, v, S0, the view count and the pruned flag
//! as one shard set per level.
//!
//! Memory: the activated Gaussians (~60 B each), one view's feature maps (and the next one's,
//! prefetched), the views' `_f.npy` tables (n × 512 f32 per view), and 12 B per (Gaussian,
//! view, level) contribution; the dense S1/S2 accumulators are never built (see
//! [`accumulate`]). Output is finalized and written 8,192 Gaussians at a time.

pub mod accumulate;
#[cfg(test)]
mod tests;

use super::ingest::load_gaussians;
use super::pipeline::{PipelineStage, StageJob, run_stage};
use super::{StageContext, StageError};
use crate::formats::langsplat::{LanguageFeatures, feature_file_names, read_language_features};
use crate::splat::{Camera, project, rasterize};
use accumulate::{LiftAccumulator, LiftResult, NUM_LEVELS};
use arrow_array::{ArrayRef, BooleanArray, Float32Array, RecordBatch, UInt8Array, UInt32Array};
use bytes::Bytes;
use futures::StreamExt;
use nrgs_schemas::api::{InputRole, StageParams};
use nrgs_schemas::arrow::lifted_schema;
use nrgs_schemas::artifact::ShardEntry;
use nrgs_schemas::artifact::{ArtifactLocation, DatasetFile, Manifest, dataset_file_key};
use nrgs_schemas::stage::{LEVELS, LiftParams};
use nrgs_schemas::{CameraRecord, DatasetName, SceneName, Split, Stage};
use nrgs_store::Store;
use nrgs_store::artifact::{ArtifactWriter, CommitDetails};
use nrgs_store::columns::feature_array;
use nrgs_store::shards::ShardSetWriter;
use std::sync::Arc;
use std::time::Instant;

/// Gaussians finalized and written per batch.
const WRITE_BATCH_ROWS: usize = 8_192;

/// The shard set of a level g ∈ {1, 2, 3}: `level_<g>`.
pub fn level_set(level: u8) -> String {
    format!("level_{level}")
}

/// The lift stage: reads the gaussians artifact and the scene's LangSplat features.
pub struct Lift;

impl PipelineStage for Lift {
    const STAGE: Stage = Stage::Lift;
    const INPUTS: &'static [InputRole] = &[InputRole::Gaussians];
    type Params = LiftParams;

    fn params(params: &StageParams) -> Option<&LiftParams> {
        match params {
            StageParams::Lift(params) => Some(params),
            _ => None,
        }
    }

    fn job_params(params: &LiftParams) -> StageParams {
        StageParams::Lift(params.clone())
    }

    fn check(params: &LiftParams) -> Result<(), StageError> {
        params.validate().map_err(StageError::BadInput)
    }

    async fn produce(
        ctx: &StageContext,
        job: &StageJob<'_, LiftParams>,
    ) -> Result<Manifest, StageError> {
        produce_lift(
            ctx,
            job.input(InputRole::Gaussians)?,
            job.params,
            job.output.clone(),
            job.dataset_files.clone(),
        )
        .await
    }
}

/// The store keys of a view's LangSplat files.
pub fn feature_keys(dataset: &DatasetName, scene: &SceneName, stem: &str) -> (String, String) {
    let (features, segments) = feature_file_names(stem);
    (
        dataset_file_key(dataset, scene, &format!("language_features/{features}")),
        dataset_file_key(dataset, scene, &format!("language_features/{segments}")),
    )
}

async fn fetch_view(store: Store, keys: (String, String)) -> Result<(Bytes, Bytes), StageError> {
    let missing = |key: &str| {
        StageError::bad_input(format!(
            "{key}: missing; every training view needs its LangSplat features"
        ))
    };
    let features = match store.get(&keys.0).await {
        Err(nrgs_store::StoreError::NotFound { .. }) => return Err(missing(&keys.0)),
        other => other?,
    };
    let segments = match store.get(&keys.1).await {
        Err(nrgs_store::StoreError::NotFound { .. }) => return Err(missing(&keys.1)),
        other => other?,
    };
    Ok((features, segments))
}

/// Parses and checks one view's features against its camera.
fn parse_view(
    camera: &CameraRecord,
    keys: &(String, String),
    bytes: &(Bytes, Bytes),
    dim: usize,
) -> Result<LanguageFeatures, StageError> {
    let features = read_language_features(&bytes.0, &keys.0, &bytes.1, &keys.1, dim)?;
    features.expect_size(camera.width, camera.height)?;
    Ok(features)
}

/// Runs the lift of one scene from its gaussians artifact; returns the committed manifest
/// (or the one already there).
pub async fn run_lift(
    ctx: &StageContext,
    gaussians_manifest: &Manifest,
    params: &LiftParams,
) -> Result<Manifest, StageError> {
    let location = &gaussians_manifest.location;
    let job = StageJob::new::<Lift>(
        &location.dataset,
        &location.scene,
        params,
        vec![(InputRole::Gaussians, gaussians_manifest.clone())],
        None,
    )?;
    run_stage::<Lift>(ctx, &job).await
}

/// Computes a lift and commits it at `location`.
async fn produce_lift(
    ctx: &StageContext,
    gaussians_manifest: &Manifest,
    params: &LiftParams,
    location: ArtifactLocation,
    dataset_files: Vec<DatasetFile>,
) -> Result<Manifest, StageError> {
    let started = Instant::now();
    let (dataset, scene) = (&location.dataset, &location.scene);
    let (cloud, cameras) = load_gaussians(&ctx.store, gaussians_manifest).await?;
    let gaussians = cloud.activate();
    drop(cloud);
    let train: Vec<&CameraRecord> = cameras.iter().filter(|c| c.split == Split::Train).collect();
    if train.is_empty() {
        return Err(StageError::bad_input(format!(
            "scene {dataset}/{scene} has no training views to lift from"
        )));
    }
    let dim = params.feature_dim as usize;
    let total = train.len() as u64;
    let mut accumulator = LiftAccumulator::new(gaussians.len(), dim);
    let keys: Vec<(String, String)> = train
        .iter()
        .map(|c| feature_keys(dataset, scene, &c.name))
        .collect();
    let mut next = Some(tokio::spawn(fetch_view(ctx.store.clone(), keys[0].clone())));
    let (mut raster_seconds, mut read_seconds) = (0.0, 0.0);
    for (index, camera_record) in train.iter().enumerate() {
        ctx.check_cancelled()?;
        let waited = Instant::now();
        let bytes = next
            .take()
            .expect("a fetch is in flight")
            .await
            .map_err(|e| StageError::internal(format!("view fetch task failed: {e}")))??;
        // Prefetch the next view while this one is parsed and rasterized.
        next = keys
            .get(index + 1)
            .map(|k| tokio::spawn(fetch_view(ctx.store.clone(), k.clone())));
        let features = parse_view(camera_record, &keys[index], &bytes, dim)?;
        drop(bytes);
        read_seconds += waited.elapsed().as_secs_f64();
        let camera = Camera::from_record(camera_record).map_err(|e| {
            StageError::bad_input(format!(
                "camera {:?} of scene {dataset}/{scene}: {e}",
                camera_record.name
            ))
        })?;
        let rasterized = Instant::now();
        let projection = project(&gaussians, &camera, &params.raster)
            .map_err(|e| StageError::bad_input(e.to_string()))?;
        let output = rasterize(&projection, &camera, &params.raster, None, &[], true)
            .map_err(|e| StageError::bad_input(e.to_string()))?;
        let significance = output.significance.expect("significance was requested");
        raster_seconds += rasterized.elapsed().as_secs_f64();
        accumulator.add_view(&projection, &camera, &significance, &features);
        ctx.report(
            Stage::Lift,
            index as u64 + 1,
            total,
            format!("lifted view {} ({}/{total})", camera_record.name, index + 1),
        );
    }
    let contributions = accumulator.num_contributions();
    let accumulator_bytes = accumulator.memory_bytes();
    let result = Arc::new(accumulator.finish());
    ctx.check_cancelled()?;

    let mut writer = ArtifactWriter::begin(&ctx.store, location);
    let written = write_levels(&mut writer, result.clone(), params, gaussians.len()).await;
    if let Err(error) = written {
        let _ = writer.abort().await;
        return Err(error);
    }
    let summary = serde_json::json!({
        "num_gaussians": gaussians.len(),
        "num_pruned": result.num_pruned(),
        "num_train_views": train.len(),
        "num_seen_per_level": (0..NUM_LEVELS).map(|level| result.num_seen_at(level)).collect::<Vec<_>>(),
        "num_contributions_per_level": contributions,
        "accumulator_bytes": accumulator_bytes,
        "seconds": started.elapsed().as_secs_f64(),
        "raster_seconds": raster_seconds,
        "read_seconds": read_seconds,
    });
    let outcome = writer
        .commit(CommitDetails {
            stage: Stage::Lift,
            params: serde_json::to_value(params).expect("params serialize"),
            inputs: vec![gaussians_manifest.location.cache_key.clone()],
            dataset_files,
            producing_job: ctx.producing_job.clone(),
            summary,
        })
        .await?;
    Ok(outcome.manifest().clone())
}

/// Writes the three levels' shard sets, each on its own task: one Parquet file's encoding and
/// zstd run on one thread, so levels in parallel use the cores the rasterizer used (at most the
/// stage's rayon thread count at a time). Every level's bytes are those of a sequential write;
/// the manifest lists the sets in level order. On an error the other levels still finish (or
/// fail) before it is returned, so that nothing writes into the attempt after its abort.
async fn write_levels(
    writer: &mut ArtifactWriter,
    result: Arc<LiftResult>,
    params: &LiftParams,
    num_gaussians: usize,
) -> Result<(), StageError> {
    let schema = Arc::new(lifted_schema(params.feature_dim, params.precision));
    let parallel = rayon::current_num_threads().clamp(1, NUM_LEVELS);
    let tasks: Vec<_> = LEVELS
        .iter()
        .copied()
        .enumerate()
        .take(NUM_LEVELS)
        .map(|(level_index, level)| {
            let shards = writer.shard_set(
                &level_set(level),
                schema.clone(),
                u64::from(params.rows_per_shard),
            );
            let job = LevelWrite {
                result: result.clone(),
                schema: schema.clone(),
                dim: params.feature_dim as usize,
                precision: params.precision,
                level_index,
                num_gaussians,
            };
            async move {
                tokio::spawn(job.run(shards)).await.map_err(|e| {
                    StageError::internal(format!("the level {level} write task failed: {e}"))
                })?
            }
        })
        .collect();
    let written: Vec<Result<Vec<ShardEntry>, StageError>> = futures::stream::iter(tasks)
        .buffered(parallel)
        .collect()
        .await;
    for entries in written {
        writer.add_shards(entries?);
    }
    Ok(())
}

/// One level's shard set, finalized and written [`WRITE_BATCH_ROWS`] Gaussians at a time.
struct LevelWrite {
    result: Arc<LiftResult>,
    schema: Arc<arrow_schema::Schema>,
    dim: usize,
    precision: nrgs_schemas::stage::FeaturePrecision,
    /// Index into [`LEVELS`].
    level_index: usize,
    num_gaussians: usize,
}

impl LevelWrite {
    async fn run(self, mut shards: ShardSetWriter) -> Result<Vec<ShardEntry>, StageError> {
        let result = &self.result;
        let level = LEVELS[self.level_index];
        for start in (0..self.num_gaussians).step_by(WRITE_BATCH_ROWS) {
            let end = (start + WRITE_BATCH_ROWS).min(self.num_gaussians);
            let rows = result.finalize(self.level_index, start..end);
            let count = end - start;
            let columns: Vec<ArrayRef> = vec![
                Arc::new(UInt32Array::from_iter_values(start as u32..end as u32)),
                Arc::new(UInt8Array::from(vec![level; count])),
                Arc::new(feature_array(&rows.features, self.dim, self.precision)),
                Arc::new(Float32Array::from(rows.variance_norms)),
                Arc::new(Float32Array::from(rows.weight_sums)),
                Arc::new(UInt32Array::from(rows.num_views)),
                Arc::new(BooleanArray::from(
                    (start..end)
                        .map(|g| result.is_pruned(g))
                        .collect::<Vec<bool>>(),
                )),
            ];
            let batch = RecordBatch::try_new(self.schema.clone(), columns)
                .expect("columns match the lifted schema");
            shards.write(&batch).await?;
        }
        Ok(shards.finish().await?)
    }
}

/// One level of a lifted artifact, read back whole (regularize and evaluate read it).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LiftedLevel {
    pub level: u8,
    pub dim: usize,
    /// N × dim.
    pub features: Vec<f32>,
    pub variance_norms: Vec<f32>,
    pub weight_sums: Vec<f32>,
    pub num_views: Vec<u32>,
    pub pruned: Vec<bool>,
}

/// Reads one level (g ∈ {1, 2, 3}) of a committed lifted artifact, checking ids are 0..N in
/// order.
pub async fn read_lifted_level(
    store: &Store,
    manifest: &Manifest,
    level: u8,
) -> Result<LiftedLevel, StageError> {
    let params: LiftParams = serde_json::from_value(manifest.params.clone()).map_err(|e| {
        StageError::bad_input(format!(
            "{}: params are not lift params: {e}",
            manifest.location.manifest_key()
        ))
    })?;
    let dim = params.feature_dim as usize;
    let schema = lifted_schema(params.feature_dim, params.precision);
    let set = level_set(level);
    let mut out = LiftedLevel {
        level,
        dim,
        ..Default::default()
    };
    let corrupt = |problem: String| nrgs_store::StoreError::Corrupt {
        key: format!("{} set {set}", manifest.location.prefix()),
        problem,
    };
    nrgs_store::shards::for_each_batch(
        store,
        manifest.shards_of(&set),
        Some(&schema),
        |first_row, batch| {
            let ids = batch
                .column(0)
                .as_any()
                .downcast_ref::<UInt32Array>()
                .expect("schema checked");
            if ids
                .values()
                .iter()
                .enumerate()
                .any(|(i, &id)| u64::from(id) != first_row + i as u64)
            {
                return Err(corrupt(format!(
                    "ids are not consecutive from row {first_row}"
                )));
            }
            if out.features.capacity() == 0 {
                // One allocation of the whole level (the manifest's row count) instead of
                // doubling and copying as it grows; a count no allocation can hold (a damaged
                // manifest) falls back to growing.
                let rows = manifest.num_rows_of(&set) as usize;
                let _ = out.features.try_reserve_exact(rows.saturating_mul(dim));
            }
            nrgs_store::columns::extend_fixed_list_f32(
                batch.column(2).as_ref(),
                Some(dim),
                None,
                &mut out.features,
            )
            .map_err(corrupt)?;
            let floats = |index: usize| {
                batch
                    .column(index)
                    .as_any()
                    .downcast_ref::<Float32Array>()
                    .expect("schema checked")
                    .values()
                    .to_vec()
            };
            out.variance_norms.extend(floats(3));
            out.weight_sums.extend(floats(4));
            let views = batch
                .column(5)
                .as_any()
                .downcast_ref::<UInt32Array>()
                .expect("schema checked");
            out.num_views.extend(views.values().iter().copied());
            let pruned = batch
                .column(6)
                .as_any()
                .downcast_ref::<BooleanArray>()
                .expect("schema checked");
            out.pruned.extend(pruned.values().iter());
            Ok(())
        },
    )
    .await?;
    Ok(out)
}
