//! The synthetic dataset generator (docs/benchmarks.md §Synthetic dataset generator): tabletop
//! scenes with known ground truth, written in the on-disk layout of a real LangSplat-prepared
//! dataset so that ingest, lift, regularize and evaluate run the same code on both:
//!
//! ```text
//! datasets/<dataset>/<scene>/point_cloud.ply                 3DGS PLY (pre-activation)
//! datasets/<dataset>/<scene>/sparse/0/{cameras,images}.bin   COLMAP, one PINHOLE camera
//! datasets/<dataset>/<scene>/test.txt                        test stems, one per line
//! datasets/<dataset>/<scene>/language_features/<stem>_f.npy  training views: (n, 512) rows
//! datasets/<dataset>/<scene>/language_features/<stem>_s.npy  (4, H, W) row index, −1 none
//! datasets/<dataset>/<scene>/label/<stem>.json               test views: LERF-OVS labels
//! datasets/<dataset>/<scene>/previews/<stem>_{rgb,labels}.png
//! datasets/<dataset>/text_embeddings.parquet                 queries + 4 negatives
//! ```
//!
//! `_s.npy` channels: 1 = subpart, 2 = part, 3 = whole (docs/protocol.md §4); channel 0, the
//! "default" masks of LangSplat that no stage reads, repeats channel 3 (same rows).
//! The scene model is in `scene`, the embedding model in `embedding`, the 2D noise model in
//! `noise`, the test labels in `labels`, the labelled-scene mode in `labelled`.

pub mod cameras;
pub mod cli;
pub mod embedding;
pub mod geometry;
pub mod job;
pub mod labelled;
pub mod labels;
pub mod masks;
pub mod noise;
pub mod random;
pub mod render;
pub mod scene;
pub mod templates;

#[cfg(test)]
mod tests;

use super::StageError;
use crate::formats::langsplat::feature_file_names;
use crate::formats::npy::write_npy_f32;
use crate::formats::ply::write_gaussian_ply;
use crate::formats::text_embeddings::{TextEmbeddings, write_text_embeddings};
use bytes::Bytes;
use embedding::{EmbeddingSpace, NodeEmbeddings};
use noise::{Hierarchy, noisy_masks};
use nrgs_schemas::artifact::{dataset_file_key, synth_params_key};
use nrgs_schemas::stage::CANONICAL_NEGATIVES;
use nrgs_schemas::synth::{NoiseCounts, SynthParams, SynthSceneSummary, SynthSummary};
use nrgs_schemas::{CameraRecord, DatasetName, SceneName, Split};
use nrgs_store::Store;
use random::{purpose, stream};
use rayon::prelude::*;
use render::{GroundTruthRenderer, ViewTruth};
use scene::Scene;

/// The granularity note of synthetic datasets.
pub const SYNTHETIC_GRANULARITY: &str = "three levels from the scene hierarchy: 1 = subpart (the part itself where it has none), 2 = part, 3 = whole";

pub use nrgs_schemas::artifact::text_embeddings_key;
pub use nrgs_schemas::synth::scene_name;

/// Counts what is written.
struct Output<'a> {
    store: &'a Store,
    num_files: u64,
    num_bytes: u64,
}

impl Output<'_> {
    async fn put(&mut self, key: String, bytes: Vec<u8>) -> Result<(), StageError> {
        self.num_files += 1;
        self.num_bytes += bytes.len() as u64;
        self.store.put(&key, Bytes::from(bytes)).await?;
        Ok(())
    }
}

fn splat_error(error: crate::splat::SplatError) -> StageError {
    StageError::bad_input(format!("synth render: {error}"))
}

/// Generates a synthetic dataset: `params.num_scenes` scenes `scene_000`, … and the dataset's
/// `text_embeddings.parquet`. The work runs on the calling thread and the global rayon pool;
/// `progress(done, total, message)` is called after each step.
pub async fn run_synth(
    store: &Store,
    dataset: &DatasetName,
    params: &SynthParams,
    progress: impl Fn(u64, u64, &str),
) -> Result<SynthSummary, StageError> {
    params
        .validate()
        .map_err(|problem| StageError::bad_input(format!("synth params: {problem}")))?;
    let sizes = params.sizes();
    let space = EmbeddingSpace::new(params.seed, &params.embedding);
    let mut output = Output {
        store,
        num_files: 0,
        num_bytes: 0,
    };
    let steps_per_scene = u64::from(sizes.num_train_views + sizes.num_test_views) + 1;
    let total = steps_per_scene * u64::from(params.num_scenes) + 1;
    let mut scenes = Vec::new();
    let mut queries: Vec<(String, Vec<f32>)> = Vec::new();
    for index in 0..params.num_scenes {
        let name = scene_name(index);
        let scene = scene::synthetic_scene(params, &sizes, u64::from(index));
        let cameras = cameras::scene_cameras(&scene.layout, &sizes, params.seed, u64::from(index));
        let done = steps_per_scene * u64::from(index);
        let report = |step: u64, message: &str| progress(done + step, total, message);
        let (summary, scene_queries) = write_scene(
            &mut output,
            (dataset, &name, u64::from(index)),
            &scene,
            &cameras,
            &space,
            params,
            &report,
        )
        .await?;
        merge_queries(&mut queries, scene_queries);
        scenes.push(summary);
    }
    write_embeddings(&mut output, dataset, &space, queries.clone()).await?;
    output
        .put(synth_params_key(dataset), synth_params_bytes(params))
        .await?;
    progress(total, total, "text embeddings written");
    Ok(SynthSummary {
        dataset: dataset.to_string(),
        mode: "synthetic".into(),
        granularity: SYNTHETIC_GRANULARITY.into(),
        scenes,
        num_queries: queries.len() as u32,
        num_files: output.num_files,
        num_bytes: output.num_bytes,
    })
}

/// Adds a test view's categories to a scene's annotated names, first seen first.
fn add_categories(annotated: &mut Vec<String>, categories: &[String]) {
    for category in categories {
        if !annotated.contains(category) {
            annotated.push(category.clone());
        }
    }
}

/// The (query, text embedding) pairs of a scene's annotated names.
fn annotated_queries(
    scene: &Scene,
    texts: &[Vec<f64>],
    annotated: &[String],
) -> Vec<(String, Vec<f32>)> {
    annotated
        .iter()
        .map(|name| {
            let node = scene
                .nodes
                .iter()
                .position(|n| &n.name == name)
                .unwrap_or(0);
            (name.clone(), embedding::to_f32(&texts[node]))
        })
        .collect()
}

/// Appends a scene's queries to the dataset's, keeping the first of each text.
fn merge_queries(queries: &mut Vec<(String, Vec<f32>)>, scene_queries: Vec<(String, Vec<f32>)>) {
    for query in scene_queries {
        if !queries.iter().any(|(text, _)| *text == query.0) {
            queries.push(query);
        }
    }
}

/// Scene `index` of a synthetic dataset and its cameras.
pub fn scene_and_cameras(params: &SynthParams, index: u32) -> (Scene, Vec<CameraRecord>) {
    let sizes = params.sizes();
    let scene = scene::synthetic_scene(params, &sizes, u64::from(index));
    let cameras = cameras::scene_cameras(&scene.layout, &sizes, params.seed, u64::from(index));
    (scene, cameras)
}

fn check_params(params: &SynthParams) -> Result<(), StageError> {
    params
        .validate()
        .map_err(|problem| StageError::bad_input(format!("synth params: {problem}")))
}

/// What one synth scene job wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneOutput {
    pub summary: SynthSceneSummary,
    pub num_files: u64,
    pub num_bytes: u64,
}

/// Generates scene `index` of the dataset `params` describe, exactly the files
/// [`run_synth`] writes for it, but not the dataset's text embeddings (see
/// [`run_synth_text_embeddings`]). `progress(done, total, message)` is called after each step.
pub async fn run_synth_scene(
    store: &Store,
    dataset: &DatasetName,
    params: &SynthParams,
    index: u32,
    progress: impl Fn(u64, u64, &str),
) -> Result<SceneOutput, StageError> {
    check_params(params)?;
    if index >= params.num_scenes {
        return Err(StageError::bad_input(format!(
            "synth: scene index {index} is outside the dataset's {} scenes",
            params.num_scenes
        )));
    }
    let sizes = params.sizes();
    let space = EmbeddingSpace::new(params.seed, &params.embedding);
    let mut output = Output {
        store,
        num_files: 0,
        num_bytes: 0,
    };
    let total = u64::from(sizes.num_train_views + sizes.num_test_views) + 1;
    let name = scene_name(index);
    let (scene, cameras) = scene_and_cameras(params, index);
    let report = |step: u64, message: &str| progress(step, total, message);
    let (summary, _) = write_scene(
        &mut output,
        (dataset, &name, u64::from(index)),
        &scene,
        &cameras,
        &space,
        params,
        &report,
    )
    .await?;
    Ok(SceneOutput {
        summary,
        num_files: output.num_files,
        num_bytes: output.num_bytes,
    })
}

/// The annotated names of a scene's test views, as [`write_scene`] finds them (renders the
/// test views only; writes nothing).
fn scene_annotations(
    params: &SynthParams,
    index: u32,
) -> Result<Vec<(String, Vec<f32>)>, StageError> {
    let (scene, cameras) = scene_and_cameras(params, index);
    let space = EmbeddingSpace::new(params.seed, &params.embedding);
    let texts = space.node_texts(&scene.nodes);
    let renderer = GroundTruthRenderer::new(&scene, params.min_alpha);
    let queried: Vec<usize> = (0..scene.nodes.len())
        .filter(|&n| scene.nodes[n].queried)
        .collect();
    let test: Vec<&CameraRecord> = cameras.iter().filter(|c| c.split == Split::Test).collect();
    let categories: Vec<Result<Vec<String>, StageError>> = test
        .par_iter()
        .map(|record| {
            let truth = renderer.view(record, true).map_err(splat_error)?;
            let labels = labels::test_labels(
                &record.name,
                &truth,
                &scene.nodes,
                &queried,
                params.min_label_fraction,
            );
            Ok(labels.categories)
        })
        .collect();
    let mut annotated = Vec::new();
    for view in categories {
        add_categories(&mut annotated, &view?);
    }
    Ok(annotated_queries(&scene, &texts, &annotated))
}

/// Writes the dataset's `text_embeddings.parquet`, byte for byte the one [`run_synth`]
/// writes: it finds every scene's annotated queries again (rendering the test views, the
/// only part of a scene they depend on), so it needs none of the scene jobs' output and runs
/// beside them. The file is written only if absent; one already there must hold the same
/// bytes (else the dataset was generated with other params, an error). Returns the number of
/// queries.
pub async fn run_synth_text_embeddings(
    store: &Store,
    dataset: &DatasetName,
    params: &SynthParams,
    progress: impl Fn(u64, u64, &str),
) -> Result<u32, StageError> {
    check_params(params)?;
    let total = u64::from(params.num_scenes) + 1;
    let mut queries: Vec<(String, Vec<f32>)> = Vec::new();
    for index in 0..params.num_scenes {
        let scene_queries = super::run_cpu(|| scene_annotations(params, index))?;
        merge_queries(&mut queries, scene_queries);
        progress(
            u64::from(index) + 1,
            total,
            &format!("{}: test views annotated", scene_name(index)),
        );
    }
    let space = EmbeddingSpace::new(params.seed, &params.embedding);
    let num_queries = queries.len() as u32;
    let bytes = Bytes::from(embeddings_bytes(&space, queries)?);
    let params_bytes = Bytes::from(synth_params_bytes(params));
    for (key, bytes) in [
        (text_embeddings_key(dataset), bytes),
        (synth_params_key(dataset), params_bytes),
    ] {
        if !store.put_if_absent(&key, bytes.clone()).await? {
            let existing = store.get(&key).await?;
            if existing != bytes {
                return Err(StageError::bad_input(format!(
                    "{key} exists with other contents: the dataset was generated with other params"
                )));
            }
        }
    }
    progress(total, total, "text embeddings written");
    Ok(num_queries)
}

/// `synth_params.json`: the params, pretty JSON, so the dataset says how it was made.
fn synth_params_bytes(params: &SynthParams) -> Vec<u8> {
    let mut bytes = serde_json::to_vec_pretty(params).expect("params serialize");
    bytes.push(b'\n');
    bytes
}

fn embeddings_bytes(
    space: &EmbeddingSpace,
    queries: Vec<(String, Vec<f32>)>,
) -> Result<Vec<u8>, StageError> {
    let embeddings = TextEmbeddings {
        dim: space.dim(),
        queries,
        negatives: CANONICAL_NEGATIVES
            .iter()
            .map(|name| (name.to_string(), space.negative(name)))
            .collect(),
    };
    write_text_embeddings(&embeddings).map_err(|error| {
        StageError::bad_input(format!("text_embeddings.parquet: cannot encode: {error}"))
    })
}

async fn write_embeddings(
    output: &mut Output<'_>,
    dataset: &DatasetName,
    space: &EmbeddingSpace,
    queries: Vec<(String, Vec<f32>)>,
) -> Result<(), StageError> {
    let bytes = embeddings_bytes(space, queries)?;
    output.put(text_embeddings_key(dataset), bytes).await
}

/// The LangSplat rows of one training view and what the noise model did.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewFeatures {
    /// `_f.npy`: `num_rows` × dim feature rows, levels 1, 2, 3 in turn.
    pub rows: Vec<f32>,
    pub num_rows: usize,
    /// `_s.npy`: (4, H, W) row index, −1 none.
    pub segments: Vec<f32>,
    pub counts: NoiseCounts,
    /// Per row, the ground truth: its level (1..=3), the node its mask shows and the node
    /// whose feature it took.
    pub row_nodes: Vec<RowTruth>,
}

/// The ground truth of one `_f.npy` row.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RowTruth {
    pub level: u8,
    pub shown: usize,
    pub feature: usize,
}

/// The LangSplat files of one training view: `_f.npy` rows and `_s.npy` (4, H, W), and what
/// the noise model did.
pub fn training_view_features(
    truth: &ViewTruth,
    hierarchy: &Hierarchy,
    embeddings: &NodeEmbeddings,
    space: &EmbeddingSpace,
    params: &SynthParams,
    (scene_index, view_index): (u64, u64),
) -> ViewFeatures {
    let (width, height) = (truth.width, truth.height);
    let pixels = width * height;
    let mut rows: Vec<f32> = Vec::new();
    let mut num_rows = 0usize;
    let mut segments = vec![-1.0f32; 4 * pixels];
    let mut counts = NoiseCounts::default();
    let mut row_nodes = Vec::new();
    for g in 0..3 {
        let mut rng = stream(
            params.seed,
            &[scene_index, purpose::NOISE, view_index, g as u64],
        );
        let masks = noisy_masks(
            &truth.labels[g],
            &truth.depth,
            (width, height),
            g,
            hierarchy,
            &params.noise,
            &mut rng,
        );
        counts.add(&masks.counts);
        for (&shown, &feature) in masks.mask_nodes.iter().zip(&masks.feature_nodes) {
            let key = [
                scene_index,
                purpose::FEATURE,
                view_index,
                g as u64,
                shown as u64,
            ];
            let mut rng = stream(params.seed, &key);
            rows.extend(space.image_feature(embeddings, feature, &mut rng));
            row_nodes.push(RowTruth {
                level: g as u8 + 1,
                shown,
                feature,
            });
        }
        let channel = &mut segments[(g + 1) * pixels..(g + 2) * pixels];
        for (value, &mask) in channel.iter_mut().zip(&masks.map) {
            if mask >= 0 {
                *value = (num_rows + mask as usize) as f32;
            }
        }
        num_rows += masks.mask_nodes.len();
    }
    segments.copy_within(3 * pixels..4 * pixels, 0);
    ViewFeatures {
        rows,
        num_rows,
        segments,
        counts,
        row_nodes,
    }
}

/// Writes one scene (PLY, COLMAP, test.txt, training features, test labels, previews) and
/// returns its summary and the (query, text embedding) pairs of its annotated categories.
async fn write_scene(
    output: &mut Output<'_>,
    (dataset, scene_name, scene_index): (&DatasetName, &SceneName, u64),
    scene: &Scene,
    cameras: &[CameraRecord],
    space: &EmbeddingSpace,
    params: &SynthParams,
    report: &impl Fn(u64, &str),
) -> Result<(SynthSceneSummary, Vec<(String, Vec<f32>)>), StageError> {
    let key = |relative: &str| dataset_file_key(dataset, scene_name, relative);
    output
        .put(key("point_cloud.ply"), write_gaussian_ply(&scene.cloud))
        .await?;
    let (cameras_bin, images_bin, test_txt) = cameras::colmap_files(cameras);
    output.put(key("sparse/0/cameras.bin"), cameras_bin).await?;
    output.put(key("sparse/0/images.bin"), images_bin).await?;
    output.put(key("test.txt"), test_txt.into_bytes()).await?;
    report(1, &format!("{scene_name}: {} gaussians", scene.cloud.len()));

    let embeddings = space.nodes(&scene.nodes);
    let renderer = GroundTruthRenderer::new(scene, params.min_alpha);
    let hierarchy = Hierarchy::new(scene);
    let train: Vec<(u64, &CameraRecord)> = cameras
        .iter()
        .enumerate()
        .filter(|(_, c)| c.split == Split::Train)
        .map(|(i, c)| (i as u64, c))
        .collect();
    let test: Vec<&CameraRecord> = cameras.iter().filter(|c| c.split == Split::Test).collect();
    let mut counts = NoiseCounts::default();
    let chunk = (2 * rayon::current_num_threads()).max(4);
    let mut done = 1;
    for views in train.chunks(chunk) {
        let files: Vec<Result<_, StageError>> = views
            .par_iter()
            .map(|&(view_index, record)| {
                let truth = renderer.view(record, false).map_err(splat_error)?;
                let view = training_view_features(
                    &truth,
                    &hierarchy,
                    &embeddings,
                    space,
                    params,
                    (scene_index, view_index),
                );
                let f = write_npy_f32(&[view.num_rows, space.dim()], &view.rows)?;
                let s = write_npy_f32(&[4, truth.height, truth.width], &view.segments)?;
                Ok((record.name.clone(), f, s, view.counts))
            })
            .collect();
        for file in files {
            let (stem, f, s, view_counts) = file?;
            counts.add(&view_counts);
            let (f_name, s_name) = feature_file_names(&stem);
            output
                .put(key(&format!("language_features/{f_name}")), f)
                .await?;
            output
                .put(key(&format!("language_features/{s_name}")), s)
                .await?;
        }
        done += views.len() as u64;
        report(done, &format!("{scene_name}: training view features"));
    }

    let queried: Vec<usize> = (0..scene.nodes.len())
        .filter(|&n| scene.nodes[n].queried)
        .collect();
    let labelled: Vec<Result<_, StageError>> = test
        .par_iter()
        .map(|record| {
            let truth = renderer.view(record, true).map_err(splat_error)?;
            let labels = labels::test_labels(
                &record.name,
                &truth,
                &scene.nodes,
                &queried,
                params.min_label_fraction,
            );
            let (rgb, painted) = labels::previews(&truth, &labels)?;
            Ok((record.name.clone(), labels, rgb, painted))
        })
        .collect();
    let mut annotated: Vec<String> = Vec::new();
    for result in labelled {
        let (stem, labels, rgb, painted) = result?;
        add_categories(&mut annotated, &labels.categories);
        output
            .put(key(&format!("label/{stem}.json")), labels.json)
            .await?;
        output
            .put(key(&format!("previews/{stem}_rgb.png")), rgb)
            .await?;
        output
            .put(key(&format!("previews/{stem}_labels.png")), painted)
            .await?;
        done += 1;
        report(done, &format!("{scene_name}: test labels"));
    }
    let queries = annotated_queries(scene, &embeddings.texts, &annotated);
    let summary = SynthSceneSummary {
        scene: scene_name.to_string(),
        num_gaussians: scene.cloud.len() as u64,
        num_train_views: train.len() as u32,
        num_test_views: test.len() as u32,
        num_nodes: [1u8, 2, 3].map(|g| renderer.level_nodes(g).len() as u32),
        queries: annotated,
        num_label_files: test.len() as u32,
        noise: counts,
    };
    Ok((summary, queries))
}
