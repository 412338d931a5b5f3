//! The evaluate stage (docs/protocol.md §6, the LangSplat LERF protocol): render the features of
//! every annotated test view at the label's size, three levels, compute each query's
//! relevancy against the canonical negatives, and score segmentation (IoU) and localization
//! (hit) with the reference's filters and level choice; write one metrics row per (frame,
//! query), the scene figures and a heatmap per (frame, query).
//!
//! Rules where the reference is silent (each tested):
//! - a label of another size than its camera is evaluated on the camera rescaled to the
//!   label's size (field of view kept) when the aspect ratios agree within 1 %, and refused
//!   otherwise; test views without a label file are skipped and counted;
//! - a query without an embedding, a missing canonical negative, an empty GT mask: errors
//!   naming the file;
//! - a pixel that no Gaussian covers has φ = 0 and relevancy 0.5, with or without
//!   `pixel_norm` (φ / max(‖φ‖, 1e-12));
//! - `query_index` is the query's position among the label file's categories (order of first
//!   appearance, the order LangSplat iterates); levels are reported as g ∈ {1, 2, 3};
//!   `max_relevancy` is max r' (the blended map) at the segmentation level.
//!
//! Speed: see `evaluate/render.rs` (projections without `pixel_norm`, 512 channels reduced
//! per pixel with it) and `evaluate/subspace.rs` (with `pixel_norm`, features that span few
//! dimensions, as regularized ones do, render their coordinates in that span instead of 512
//! channels); all queries of a frame share one render per level.

mod inputs;
mod render;
mod results;
mod subspace;
#[cfg(test)]
mod synth_tests;
#[cfg(test)]
pub(crate) mod test_support;
#[cfg(test)]
mod tests;

pub use inputs::{
    ASPECT_TOLERANCE, Frame, camera_for_label, load_frames, load_text_embeddings, query_directions,
    read_feature_level, read_feature_rows, read_pruned,
};
pub use render::{direction_dots, normalize_rows, render_dots, render_dots_and_norms};
pub use results::{MetricsRow, SceneEvaluation, metrics_batch, scene_evaluation};
pub use subspace::{SUBSPACE_TOLERANCE, Subspace, feature_subspace};

use super::ingest::load_gaussians;
use super::pipeline::{PipelineStage, StageJob, run_stage_with};
use super::{StageContext, StageError};
use crate::eval::heatmap::{heatmap_rgb, quantize};
use crate::eval::metrics::{
    LevelOutcome, ProtocolConstants, choose, evaluate_level, scene_figures,
};
use crate::eval::relevancy::PixelDots;
use crate::formats::npy::{write_npy_f32, write_npy_u8};
use crate::formats::png_mask::write_png_rgb8;
use crate::gaussians::Gaussians;
use crate::splat::{Camera, Projection, project};
use bytes::Bytes;
use nrgs_schemas::Stage;
use nrgs_schemas::api::{InputRole, MetricRow, StageParams};
use nrgs_schemas::arrow::metrics_schema;
use nrgs_schemas::artifact::Manifest;
use nrgs_schemas::stage::{EvaluateParams, LEVELS};
use nrgs_store::artifact::{ArtifactWriter, CommitDetails};
use rayon::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

/// The shard set of the metrics artifact.
pub const METRICS_SET: &str = "metrics";
/// The trial name of the lift-only baseline.
pub const BASELINE_TRIAL: &str = "baseline";

/// Options that change what the stage writes besides its artifact, not its results.
#[derive(Debug, Clone, Default)]
pub struct EvaluateOptions {
    /// Write `relevancy_<frame>_<query index>_<level>.npy` (raw H × W f32 before any
    /// filter), `gt_<frame>_<query index>.npy` (H × W u8) and `results.json` here; the scene
    /// is evaluated even when its artifact is committed already.
    pub dump_dir: Option<PathBuf>,
    /// Render all feature channels with `pixel_norm` even where the features span few
    /// dimensions (for checks and the benchmark's before/after ratio; the figures agree).
    pub full_render: bool,
}

/// The evaluate stage: reads the gaussians, the lifted artifact (which Gaussians were
/// pruned) and the features it renders, plus the dataset's labels and text embeddings.
pub struct Evaluate;

impl PipelineStage for Evaluate {
    const STAGE: Stage = Stage::Evaluate;
    const INPUTS: &'static [InputRole] =
        &[InputRole::Gaussians, InputRole::Lifted, InputRole::Features];
    type Params = EvaluateParams;

    fn params(params: &StageParams) -> Option<&EvaluateParams> {
        match params {
            StageParams::Evaluate(params) => Some(params),
            _ => None,
        }
    }

    fn job_params(params: &EvaluateParams) -> StageParams {
        StageParams::Evaluate(params.clone())
    }

    fn check(params: &EvaluateParams) -> Result<(), StageError> {
        params.validate().map_err(StageError::BadInput)
    }

    async fn produce(
        ctx: &StageContext,
        job: &StageJob<'_, EvaluateParams>,
    ) -> Result<Manifest, StageError> {
        produce_evaluation(ctx, job, &EvaluateOptions::default()).await
    }

    /// The scene figures and per (frame, query) `iou` and `hit`.
    fn metrics(manifest: &Manifest) -> Result<Vec<MetricRow>, StageError> {
        Ok(scene_evaluation(manifest)?.metric_rows())
    }
}

/// Runs the evaluation of one scene and trial; returns the committed metrics manifest (or
/// the one already there). `features` is `lifted` for the baseline. `trial` is recorded in the
/// rows and summary but is not part of the cache key: the key already names the features.
pub async fn run_evaluate(
    ctx: &StageContext,
    gaussians: &Manifest,
    lifted: &Manifest,
    features: &Manifest,
    trial: &str,
    params: &EvaluateParams,
) -> Result<Manifest, StageError> {
    run_evaluate_with(
        ctx,
        gaussians,
        lifted,
        features,
        trial,
        params,
        &EvaluateOptions::default(),
    )
    .await
}

/// [`run_evaluate`] with options (the CLI's `--dump-relevancy`).
pub async fn run_evaluate_with(
    ctx: &StageContext,
    gaussians: &Manifest,
    lifted: &Manifest,
    features: &Manifest,
    trial: &str,
    params: &EvaluateParams,
    options: &EvaluateOptions,
) -> Result<Manifest, StageError> {
    let location = &gaussians.location;
    let job = StageJob::new::<Evaluate>(
        &location.dataset,
        &location.scene,
        params,
        vec![
            (InputRole::Gaussians, gaussians.clone()),
            (InputRole::Lifted, lifted.clone()),
            (InputRole::Features, features.clone()),
        ],
        Some(trial),
    )?;
    let produce = produce_evaluation(ctx, &job, options);
    if options.dump_dir.is_some() {
        // The dumps are what is asked for: evaluate even when the evaluation is committed.
        return produce.await;
    }
    run_stage_with::<Evaluate, _>(ctx, &job, produce).await
}

/// Evaluates a job's scene with `options` and commits the metrics artifact at its output.
async fn produce_evaluation(
    ctx: &StageContext,
    job: &StageJob<'_, EvaluateParams>,
    options: &EvaluateOptions,
) -> Result<Manifest, StageError> {
    let (gaussians, lifted, features) = (
        job.input(InputRole::Gaussians)?,
        job.input(InputRole::Lifted)?,
        job.input(InputRole::Features)?,
    );
    let (trial, params, location) = (
        job.trial.unwrap_or(BASELINE_TRIAL),
        job.params,
        job.output.clone(),
    );
    let (evaluation, heatmaps) =
        evaluate_scene(ctx, gaussians, lifted, features, trial, params, options).await?;
    let mut writer = ArtifactWriter::begin(&ctx.store, location);
    let written = async {
        let mut shards = writer.shard_set(METRICS_SET, Arc::new(metrics_schema()), 1 << 20);
        shards.write(&metrics_batch(&evaluation.rows)).await?;
        writer.add_shards(shards.finish().await?);
        for (name, png) in heatmaps {
            writer.put_file(&name, Bytes::from(png)).await?;
        }
        Ok::<_, StageError>(())
    }
    .await;
    if let Err(error) = written {
        let _ = writer.abort().await;
        return Err(error);
    }
    let outcome = writer
        .commit(CommitDetails {
            stage: Stage::Evaluate,
            params: serde_json::to_value(params).expect("params serialize"),
            inputs: vec![
                gaussians.location.cache_key.clone(),
                lifted.location.cache_key.clone(),
                features.location.cache_key.clone(),
            ],
            dataset_files: job.dataset_files.clone(),
            producing_job: ctx.producing_job.clone(),
            summary: serde_json::to_value(&evaluation).expect("evaluation serializes"),
        })
        .await?;
    Ok(outcome.manifest().clone())
}

fn check_params(params: &EvaluateParams) -> Result<ProtocolConstants, StageError> {
    params
        .validate()
        .map_err(|message| StageError::bad_input(format!("evaluate params: {message}")))?;
    Ok(ProtocolConstants {
        box_filter_size: params.box_filter_size as usize,
        blend: params.blend,
        threshold: params.threshold,
        majority_filter_size: params.majority_filter_size as usize,
    })
}

/// The Gaussians at `keep`, in that order.
fn select(gaussians: &Gaussians, keep: &[usize]) -> Gaussians {
    Gaussians {
        positions: keep.iter().map(|&i| gaussians.positions[i]).collect(),
        scales: keep.iter().map(|&i| gaussians.scales[i]).collect(),
        rotations: keep.iter().map(|&i| gaussians.rotations[i]).collect(),
        opacities: keep.iter().map(|&i| gaussians.opacities[i]).collect(),
        rgb: keep.iter().map(|&i| gaussians.rgb[i]).collect(),
    }
}

fn dump(dir: &Path, name: &str, bytes: &[u8]) -> Result<(), StageError> {
    std::fs::create_dir_all(dir)
        .and_then(|()| std::fs::write(dir.join(name), bytes))
        .map_err(|e| {
            StageError::bad_input(format!("{}: cannot write: {e}", dir.join(name).display()))
        })
}

/// The heatmap PNGs of an evaluation: (file name in the artifact, bytes).
pub type Heatmaps = Vec<(String, Vec<u8>)>;

/// What a level renders from: per-Gaussian projections onto the scene's directions (N × K,
/// `pixel_norm` off), the unit features themselves (`pixel_norm` on), or with `pixel_norm`
/// the projections plus the features' coordinates in their span when it is small.
enum LevelFeatures {
    Projected(Vec<f32>),
    Rendered(Vec<f32>),
    LowRank {
        projected: Vec<f32>,
        /// N × rank.
        coordinates: Vec<f32>,
        rank: usize,
    },
}

/// The largest span rank worth rendering instead of all channels: its channels plus the
/// projections must stay below half of them.
fn max_subspace_rank(dim: usize, num_directions: usize) -> usize {
    (dim / 2).saturating_sub(num_directions)
}

/// Seconds per phase of [`evaluate_scene`] besides rendering, logged at the end: loading the
/// Gaussians, pruned flags and frames; projecting the views; reading the feature levels (with
/// the text embeddings, and keeping and normalizing the rendered rows); taking their span or
/// their projections on the queries; the per-query relevancy, filters and metrics; the
/// heatmap PNGs.
#[derive(Debug, Default)]
struct Phases {
    setup: f64,
    project: f64,
    read: f64,
    features: f64,
    queries: f64,
    heatmaps: f64,
}

/// Evaluates the scene: the rows, figures and heatmap PNGs (`relevancy/<frame>_<query
/// index>.png`), writing the dumps of `options`; commits nothing ([`run_evaluate_with`] does).
pub async fn evaluate_scene(
    ctx: &StageContext,
    gaussians_manifest: &Manifest,
    lifted: &Manifest,
    features_manifest: &Manifest,
    trial: &str,
    params: &EvaluateParams,
    options: &EvaluateOptions,
) -> Result<(SceneEvaluation, Heatmaps), StageError> {
    let started = Instant::now();
    let constants = check_params(params)?;
    let (dataset, scene) = (
        &gaussians_manifest.location.dataset,
        &gaussians_manifest.location.scene,
    );
    let (cloud, cameras) = load_gaussians(&ctx.store, gaussians_manifest).await?;
    let gaussians = cloud.activate();
    drop(cloud);
    let n = gaussians.len();
    let pruned = read_pruned(&ctx.store, lifted, n).await?;
    let keep: Vec<usize> = (0..n)
        .filter(|&i| params.include_pruned || !pruned[i])
        .collect();
    if keep.is_empty() {
        return Err(StageError::bad_input(format!(
            "scene {dataset}/{scene}: the lift pruned every gaussian; nothing to render"
        )));
    }
    let subset = select(&gaussians, &keep);
    drop(gaussians);
    let (frames, num_unlabelled) =
        load_frames(&ctx.store, dataset, scene, &cameras, params.protocol).await?;
    let cameras: Vec<Camera> = frames
        .iter()
        .map(|f| {
            Camera::from_record(&f.camera)
                .map_err(|e| StageError::bad_input(format!("{}: {e}", f.label_key)))
        })
        .collect::<Result<_, _>>()?;
    let mut phases = Phases {
        setup: started.elapsed().as_secs_f64(),
        ..Phases::default()
    };
    let clock = Instant::now();
    let mut projections: Vec<Projection> = Vec::with_capacity(frames.len());
    for camera in &cameras {
        projections.push(
            project(&subset, camera, &params.raster)
                .map_err(|e| StageError::bad_input(e.to_string()))?,
        );
    }
    phases.project = clock.elapsed().as_secs_f64();
    // outcomes[frame][query][level] and the quantized blended maps for the heatmaps.
    let mut outcomes: Vec<Vec<Vec<LevelOutcome>>> = frames
        .iter()
        .map(|f| vec![Vec::new(); f.queries.len()])
        .collect();
    let mut blended_maps: Vec<Vec<Vec<Vec<u8>>>> = frames
        .iter()
        .map(|f| vec![Vec::new(); f.queries.len()])
        .collect();
    let mut directions_of = None;
    let mut render_seconds = 0.0;
    let mut subspace_ranks: [Option<usize>; 3] = [None; 3];
    let total = (LEVELS.len() * frames.len()) as u64;
    for (level_index, &level) in LEVELS.iter().enumerate() {
        ctx.check_cancelled()?;
        let clock = Instant::now();
        let (mut selected, dim) =
            read_feature_rows(&ctx.store, features_manifest, level, n, Some(&keep)).await?;
        if directions_of.is_none() {
            let embeddings = inputs::load_text_embeddings(&ctx.store, dataset, dim).await?;
            directions_of = Some(query_directions(&embeddings, &frames, dim)?);
        }
        let (directions, per_frame) = directions_of.as_ref().expect("set above");
        if directions[0].len() != dim {
            return Err(StageError::bad_input(format!(
                "{}: level {level} has {dim} feature values, level 1 had {}",
                features_manifest.location.prefix(),
                directions[0].len()
            )));
        }
        normalize_rows(&mut selected, dim);
        phases.read += clock.elapsed().as_secs_f64();
        let clock = Instant::now();
        let refs: Vec<&[f32]> = directions.iter().map(Vec::as_slice).collect();
        // pixel_norm off: K projection channels; on: the features, reduced per pixel, or
        // their coordinates in a small span.
        let source = if params.pixel_norm {
            let subspace = if options.full_render {
                None
            } else {
                let most_directions = per_frame.iter().map(Vec::len).max().unwrap_or(0)
                    + nrgs_schemas::stage::CANONICAL_NEGATIVES.len();
                feature_subspace(&selected, dim, max_subspace_rank(dim, most_directions))?
            };
            match subspace {
                Some(subspace) => {
                    subspace_ranks[level_index] = Some(subspace.rank);
                    LevelFeatures::LowRank {
                        projected: direction_dots(&selected, dim, &refs),
                        coordinates: subspace.coefficients,
                        rank: subspace.rank,
                    }
                }
                None => LevelFeatures::Rendered(selected),
            }
        } else {
            LevelFeatures::Projected(direction_dots(&selected, dim, &refs))
        };
        phases.features += clock.elapsed().as_secs_f64();
        let num_all = directions.len();
        let negatives = num_all - nrgs_schemas::stage::CANONICAL_NEGATIVES.len()..num_all;
        for (f, frame) in frames.iter().enumerate() {
            ctx.check_cancelled()?;
            let columns: Vec<usize> = per_frame[f]
                .iter()
                .copied()
                .chain(negatives.clone())
                .collect();
            let k = columns.len();
            let rendering = Instant::now();
            let camera = &cameras[f];
            let frame_dots = |all_dots: &[f32]| -> Vec<f32> {
                all_dots
                    .chunks_exact(num_all)
                    .flat_map(|row| columns.iter().map(move |&c| row[c]))
                    .collect()
            };
            let (dots, norms) = match &source {
                LevelFeatures::Projected(all_dots) => {
                    let frame_dots = frame_dots(all_dots);
                    let dots =
                        render_dots(&projections[f], camera, &params.raster, &frame_dots, k)?;
                    (dots, None)
                }
                LevelFeatures::LowRank {
                    projected,
                    coordinates,
                    rank,
                } => {
                    let frame_dots = frame_dots(projected);
                    let dots =
                        render_dots(&projections[f], camera, &params.raster, &frame_dots, k)?;
                    let (_, norms) = render_dots_and_norms(
                        &projections[f],
                        camera,
                        &params.raster,
                        coordinates,
                        *rank,
                        &[],
                    )?;
                    (dots, Some(norms))
                }
                LevelFeatures::Rendered(features) => {
                    let frame_refs: Vec<&[f32]> = columns.iter().map(|&c| refs[c]).collect();
                    let (dots, norms) = render_dots_and_norms(
                        &projections[f],
                        camera,
                        &params.raster,
                        features,
                        dim,
                        &frame_refs,
                    )?;
                    (dots, Some(norms))
                }
            };
            render_seconds += rendering.elapsed().as_secs_f64();
            let (width, height) = (camera.width() as usize, camera.height() as usize);
            let pixel_dots = PixelDots {
                width,
                height,
                num_directions: k,
                num_queries: frame.queries.len(),
                dots,
                norms,
            };
            // The queries are independent: one task each (the filters' serial passes, the
            // quantization), in query order.
            let clock = Instant::now();
            let per_query = (0..frame.queries.len())
                .into_par_iter()
                .map(|q| -> Result<_, StageError> {
                    let raw = pixel_dots.relevancy_map(q, params.relevancy_temperature);
                    if let Some(dir) = &options.dump_dir {
                        let name = &frame.camera.name;
                        let npy = write_npy_f32(&[height, width], &raw)?;
                        dump(dir, &format!("relevancy_{name}_{q}_{level}.npy"), &npy)?;
                        if level_index == 0 {
                            let npy = write_npy_u8(&[height, width], &frame.gt_masks[q])?;
                            dump(dir, &format!("gt_{name}_{q}.npy"), &npy)?;
                        }
                    }
                    let (outcome, blended) = evaluate_level(
                        &raw,
                        width,
                        height,
                        &frame.gt_masks[q],
                        &frame.gt_boxes[q],
                        &constants,
                    );
                    Ok((outcome, quantize(&blended)))
                })
                .collect::<Result<Vec<_>, StageError>>()?;
            phases.queries += clock.elapsed().as_secs_f64();
            for (q, (outcome, blended)) in per_query.into_iter().enumerate() {
                outcomes[f][q].push(outcome);
                blended_maps[f][q].push(blended);
            }
            let done = (level_index * frames.len() + f + 1) as u64;
            ctx.report(
                Stage::Evaluate,
                done,
                total,
                format!("level {level}, view {}", frame.camera.name),
            );
        }
    }
    let mut rows = Vec::new();
    let mut chosen = Vec::new();
    let mut pairs = Vec::new();
    for (f, frame) in frames.iter().enumerate() {
        for (q, query) in frame.queries.iter().enumerate() {
            let outcome = choose(&outcomes[f][q]);
            chosen.push(outcome);
            pairs.push((f, q));
            rows.push(MetricsRow {
                scene: scene.to_string(),
                trial: trial.to_string(),
                frame: frame.camera.name.clone(),
                query: query.clone(),
                query_index: q as u32,
                seg_level: LEVELS[outcome.seg_level],
                iou: outcome.iou,
                loc_level: LEVELS[outcome.loc_level],
                hit: outcome.hit,
                max_relevancy: outcome.max_relevancy,
            });
        }
    }
    // PNG deflate is serial per image: one task per heatmap, in row order.
    let clock = Instant::now();
    let heatmaps = pairs
        .into_par_iter()
        .zip(chosen.par_iter())
        .map(|((f, q), outcome)| -> Result<_, StageError> {
            let camera = &frames[f].camera;
            let rgb = heatmap_rgb(
                &blended_maps[f][q][outcome.seg_level],
                &frames[f].gt_masks[q],
                camera.width as usize,
                camera.height as usize,
            );
            let png = write_png_rgb8(camera.width, camera.height, &rgb)?;
            Ok((format!("relevancy/{}_{q}.png", camera.name), png))
        })
        .collect::<Result<Vec<_>, StageError>>()?;
    if let Some(dir) = &options.dump_dir {
        let results: Vec<serde_json::Value> = rows
            .iter()
            .map(|r| {
                serde_json::json!({"frame": r.frame, "query": r.query, "query_index": r.query_index,
                    "seg_level": r.seg_level, "iou": r.iou, "loc_level": r.loc_level, "hit": r.hit})
            })
            .collect();
        let text = serde_json::to_vec_pretty(&results).expect("results serialize");
        dump(dir, "results.json", &text)?;
    }
    phases.heatmaps = clock.elapsed().as_secs_f64();
    tracing::info!(
        "evaluate {dataset}/{scene} {trial}: {:.1} s = setup {:.1} + project {:.1} + read {:.1} + features {:.1} + render {render_seconds:.1} + queries {:.1} + heatmaps {:.1} s",
        started.elapsed().as_secs_f64(),
        phases.setup,
        phases.project,
        phases.read,
        phases.features,
        phases.queries,
        phases.heatmaps
    );
    let evaluation = SceneEvaluation {
        scene: scene.to_string(),
        trial: trial.to_string(),
        figures: scene_figures(&chosen),
        pixel_norm: params.pixel_norm,
        include_pruned: params.include_pruned,
        protocol: params.protocol,
        num_frames: frames.len(),
        num_unlabelled_test_views: num_unlabelled,
        num_rescaled_frames: frames.iter().filter(|f| f.rescaled).count(),
        num_gaussians_rendered: keep.len(),
        seconds: started.elapsed().as_secs_f64(),
        render_seconds,
        subspace_ranks,
        rows,
    };
    Ok((evaluation, heatmaps))
}
