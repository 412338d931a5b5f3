//! Tests of the generator on small custom presets: determinism, exactness without noise,
//! measured noise rates, and the round trip through the project's readers.

mod labelled_mode;
mod noise_rates;
mod round_trip;
mod stage_job;

use super::embedding::EmbeddingSpace;
use super::render::render_channels;
use super::scene::{Scene, synthetic_scene};
use super::*;
use crate::formats::langsplat::{LanguageFeatures, read_language_features};
use nrgs_schemas::synth::{NoiseParams, SynthPreset};
use std::collections::BTreeMap;

/// A scene small enough for debug tests: 6k Gaussians, 8 + 3 views at 96×72, 3 objects.
pub(super) fn small_params(seed: u64) -> SynthParams {
    SynthParams {
        preset: SynthPreset::Tiny,
        seed,
        num_gaussians: Some(6000),
        num_train_views: Some(8),
        num_test_views: Some(3),
        width: Some(96),
        height: Some(72),
        num_objects: Some(3),
        ..SynthParams::default()
    }
}

pub(super) fn dataset() -> DatasetName {
    DatasetName::new("synth-test").unwrap()
}

pub(super) fn block_on<T>(future: impl std::future::Future<Output = T>) -> T {
    tokio::runtime::Builder::new_current_thread()
        .build()
        .unwrap()
        .block_on(future)
}

/// Generates into a fresh memory store; returns it with the summary.
pub(super) fn generate(params: &SynthParams) -> (Store, SynthSummary) {
    let store = Store::open("memory://").unwrap();
    let summary = block_on(run_synth(&store, &dataset(), params, |_, _, _| {})).unwrap();
    (store, summary)
}

/// Every file of the store: key → bytes.
pub(super) fn files(store: &Store) -> BTreeMap<String, Bytes> {
    block_on(async {
        let mut out = BTreeMap::new();
        for meta in store.list("datasets").await.unwrap() {
            let key = meta.location.to_string();
            let bytes = store.get(&key).await.unwrap();
            out.insert(key, bytes);
        }
        out
    })
}

pub(super) fn get(store: &Store, key: &str) -> Bytes {
    block_on(store.get(key)).unwrap()
}

pub(super) fn scene_key(relative: &str) -> String {
    dataset_file_key(&dataset(), &scene_name(0), relative)
}

pub(super) fn features_of(store: &Store, stem: &str) -> LanguageFeatures {
    let (f, s) = feature_file_names(stem);
    let (f, s) = (
        scene_key(&format!("language_features/{f}")),
        scene_key(&format!("language_features/{s}")),
    );
    read_language_features(&get(store, &f), &f, &get(store, &s), &s, 512).unwrap()
}

pub(super) fn cameras_of(params: &SynthParams) -> (Scene, Vec<CameraRecord>) {
    let scene = synthetic_scene(params, &params.sizes(), 0);
    let cameras = cameras::scene_cameras(&scene.layout, &params.sizes(), params.seed, 0);
    (scene, cameras)
}

#[test]
fn same_seed_same_bytes_other_seed_other_bytes() {
    let params = small_params(11);
    let (first, summary) = generate(&params);
    let (second, _) = generate(&params);
    let (a, b) = (files(&first), files(&second));
    assert_eq!(a.len() as u64, summary.num_files);
    let digest = |files: &BTreeMap<String, Bytes>| -> Vec<(String, String)> {
        files
            .iter()
            .map(|(k, v)| (k.clone(), nrgs_store::sha256_hex(v)))
            .collect()
    };
    assert_eq!(digest(&a), digest(&b));
    let one_thread = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let (single, _) = one_thread.install(|| generate(&params));
    assert_eq!(
        digest(&files(&single)),
        digest(&a),
        "thread count changes the output"
    );
    let (other, _) = generate(&small_params(12));
    let c = files(&other);
    for name in ["point_cloud.ply", "sparse/0/images.bin"] {
        assert_ne!(a[&scene_key(name)], c[&scene_key(name)], "{name}");
    }
    let differing = a.iter().filter(|(k, v)| c.get(*k) != Some(v)).count();
    assert!(differing > a.len() / 2, "{differing} of {} differ", a.len());
}

/// The node with the largest accumulated α·T per pixel and level, computed here from a
/// one-hot render of each level's node ids (the rule of `render`).
pub(super) fn dominant_nodes(
    scene: &Scene,
    record: &CameraRecord,
    min_alpha: f32,
) -> [Vec<i32>; 3] {
    let gaussians = scene.world_cloud().activate();
    std::array::from_fn(|g| {
        let nodes: Vec<i32> = {
            let mut v: Vec<i32> = scene
                .labels
                .iter()
                .map(|l| l[g])
                .filter(|&l| l >= 0)
                .collect();
            v.sort_unstable();
            v.dedup();
            v
        };
        let c = nodes.len() + 1;
        let mut one_hot = vec![0.0f32; scene.labels.len() * c];
        for (i, labels) in scene.labels.iter().enumerate() {
            let class = nodes.binary_search(&labels[g]).unwrap_or(nodes.len());
            one_hot[i * c + class] = 1.0;
        }
        let out = render_channels(&gaussians, record, &one_hot, c).unwrap();
        (0..out.alpha.len())
            .map(|pixel| {
                let weights = &out.channels[pixel * c..(pixel + 1) * c];
                let best = (0..c).fold(
                    0,
                    |best, k| if weights[k] > weights[best] { k } else { best },
                );
                if out.alpha[pixel] < min_alpha || best == nodes.len() {
                    -1
                } else {
                    nodes[best]
                }
            })
            .collect()
    })
}

#[test]
fn without_noise_each_masked_pixel_has_its_dominant_nodes_feature() {
    let mut params = small_params(5);
    params.noise = NoiseParams::none();
    params.embedding.view_noise = 0.0;
    let (store, _) = generate(&params);
    let (scene, cameras) = cameras_of(&params);
    let space = EmbeddingSpace::new(params.seed, &params.embedding);
    let embeddings = space.nodes(&scene.nodes);
    let mut rng = random::stream(0, &[]);
    let expected: Vec<Vec<f32>> = (0..scene.nodes.len())
        .map(|node| space.image_feature(&embeddings, node, &mut rng))
        .collect();
    let mut masked = 0;
    for record in cameras.iter().filter(|c| c.split == Split::Train) {
        let features = features_of(&store, &record.name);
        features.expect_size(record.width, record.height).unwrap();
        let truth = dominant_nodes(&scene, record, params.min_alpha);
        for level in 1..=3 {
            for (pixel, &node) in truth[level - 1].iter().enumerate() {
                let (y, x) = (pixel / features.width, pixel % features.width);
                let row = features.segment(level, y, x).unwrap();
                if node < 0 {
                    assert_eq!(row, -1, "{} level {level} pixel {pixel}", record.name);
                    continue;
                }
                masked += 1;
                let feature = features.feature(row as usize).unwrap();
                assert_eq!(
                    feature,
                    expected[node as usize].as_slice(),
                    "{} {pixel}",
                    record.name
                );
            }
        }
    }
    assert!(masked > 10_000, "only {masked} masked pixels");
}
