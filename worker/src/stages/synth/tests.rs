//! Tests of the generator on small custom presets: determinism, exactness without noise,
//! measured noise rates, and the round trip through the project's readers.

use super::embedding::EmbeddingSpace;
use super::noise::Hierarchy;
use super::render::render_channels;
use super::scene::{Scene, synthetic_scene};
use super::*;
use crate::formats::colmap::{colmap_cameras, read_cameras_bin, read_images_bin};
use crate::formats::langsplat::{LanguageFeatures, read_language_features};
use crate::formats::lerf_labels::read_lerf_labels;
use crate::formats::ply::read_gaussian_ply;
use crate::formats::text_embeddings::read_text_embeddings;
use crate::stages::ingest::parse_test_list;
use nrgs_schemas::stage::PrincipalPoint;
use nrgs_schemas::synth::{NoiseParams, SynthPreset};
use std::collections::BTreeMap;

/// A scene small enough for debug tests: 6k Gaussians, 8 + 3 views at 96×72, 3 objects.
fn small_params(seed: u64) -> SynthParams {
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

fn dataset() -> DatasetName {
    DatasetName::new("synth-test").unwrap()
}

fn block_on<T>(future: impl std::future::Future<Output = T>) -> T {
    tokio::runtime::Builder::new_current_thread()
        .build()
        .unwrap()
        .block_on(future)
}

/// Generates into a fresh memory store; returns it with the summary.
fn generate(params: &SynthParams) -> (Store, SynthSummary) {
    let store = Store::open("memory://").unwrap();
    let summary = block_on(run_synth(&store, &dataset(), params, |_, _, _| {})).unwrap();
    (store, summary)
}

/// Every file of the store: key → bytes.
fn files(store: &Store) -> BTreeMap<String, Bytes> {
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

fn get(store: &Store, key: &str) -> Bytes {
    block_on(store.get(key)).unwrap()
}

fn scene_key(relative: &str) -> String {
    dataset_file_key(&dataset(), &scene_name(0), relative)
}

fn features_of(store: &Store, stem: &str) -> LanguageFeatures {
    let (f, s) = feature_file_names(stem);
    let (f, s) = (
        scene_key(&format!("language_features/{f}")),
        scene_key(&format!("language_features/{s}")),
    );
    read_language_features(&get(store, &f), &f, &get(store, &s), &s, 512).unwrap()
}

fn cameras_of(params: &SynthParams) -> (Scene, Vec<CameraRecord>) {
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
            .map(|(k, v)| (k.clone(), crate::store::sha256_hex(v)))
            .collect()
    };
    assert_eq!(digest(&a), digest(&b));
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
fn dominant_nodes(scene: &Scene, record: &CameraRecord, min_alpha: f32) -> [Vec<i32>; 3] {
    let gaussians = scene.cloud.activate();
    std::array::from_fn(|g| {
        let nodes: Vec<i32> = {
            let mut v: Vec<i32> = scene.labels.iter().map(|l| l[g]).filter(|&l| l >= 0).collect();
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
                let best = (0..c).fold(0, |best, k| if weights[k] > weights[best] { k } else { best });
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
    let texts = space.node_texts(&scene.nodes);
    let mut rng = random::stream(0, &[]);
    let expected: Vec<Vec<f32>> = texts.iter().map(|t| space.image_feature(t, &mut rng)).collect();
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
                assert_eq!(feature, expected[node as usize].as_slice(), "{} {pixel}", record.name);
            }
        }
    }
    assert!(masked > 10_000, "only {masked} masked pixels");
}

/// Per view and level: mask row → (node of its feature, its pixels), with nodes recognized by
/// their noiseless features (view_noise 0).
fn masks_by_node(
    store: &Store,
    stem: &str,
    expected: &[Vec<f32>],
) -> [BTreeMap<i32, (usize, Vec<usize>)>; 3] {
    let features = features_of(store, stem);
    std::array::from_fn(|g| {
        let mut masks: BTreeMap<i32, (usize, Vec<usize>)> = BTreeMap::new();
        for (pixel, &row) in features.segments[g].iter().enumerate() {
            if row >= 0 {
                let feature = features.feature(row as usize).unwrap();
                let node = expected.iter().position(|e| e == feature).unwrap();
                masks.entry(row).or_insert((node, Vec::new())).1.push(pixel);
            }
        }
        masks
    })
}

/// Generates the clean and a noisy dataset of one seed and pairs their masks: per (view,
/// level), the clean masks by node and the noisy masks.
struct Paired {
    clean: Vec<[BTreeMap<i32, (usize, Vec<usize>)>; 3]>,
    noisy: Vec<[BTreeMap<i32, (usize, Vec<usize>)>; 3]>,
    hierarchy: Hierarchy,
    summary: SynthSummary,
}

fn paired(noise: NoiseParams) -> Paired {
    let mut params = small_params(21);
    params.num_train_views = Some(16);
    params.num_objects = Some(4);
    params.embedding.view_noise = 0.0;
    params.noise = NoiseParams::none();
    let (clean_store, _) = generate(&params);
    params.noise = noise;
    let (noisy_store, summary) = generate(&params);
    let (scene, cameras) = cameras_of(&params);
    let space = EmbeddingSpace::new(params.seed, &params.embedding);
    let mut rng = random::stream(0, &[]);
    let expected: Vec<Vec<f32>> = space
        .node_texts(&scene.nodes)
        .iter()
        .map(|t| space.image_feature(t, &mut rng))
        .collect();
    let train = cameras.iter().filter(|c| c.split == Split::Train);
    let (clean, noisy) = train
        .map(|c| {
            (
                masks_by_node(&clean_store, &c.name, &expected),
                masks_by_node(&noisy_store, &c.name, &expected),
            )
        })
        .unzip();
    Paired {
        clean,
        noisy,
        hierarchy: Hierarchy::new(&scene),
        summary,
    }
}

/// Noisy masks whose pixels equal a clean mask's: (clean node, noisy node) pairs.
fn matched(p: &Paired) -> (usize, Vec<(usize, usize, usize)>) {
    let mut num_clean = 0;
    let mut pairs = Vec::new();
    for (clean, noisy) in p.clean.iter().zip(&p.noisy) {
        for g in 0..3 {
            num_clean += clean[g].len();
            let by_pixels: BTreeMap<&Vec<usize>, usize> =
                clean[g].values().map(|(node, pixels)| (pixels, *node)).collect();
            for (node, pixels) in noisy[g].values() {
                let gt = by_pixels[pixels];
                pairs.push((g, gt, *node));
            }
        }
    }
    (num_clean, pairs)
}

#[test]
fn wrong_node_and_missing_rates_are_measured_as_requested() {
    // 16 views × 3 levels × ~8 masks ≈ 400 masks: 3σ of a 0.2 rate is about 0.06.
    let requested = (0.2, 0.1);
    let p = paired(NoiseParams {
        wrong_node_rate: requested.0,
        missing_rate: requested.1,
        ..NoiseParams::none()
    });
    let (num_clean, pairs) = matched(&p);
    let missing = 1.0 - pairs.len() as f64 / num_clean as f64;
    let wrong = pairs.iter().filter(|(_, gt, node)| gt != node).count() as f64 / pairs.len() as f64;
    println!("masks {num_clean}: wrong-node {wrong:.3} (asked {}), missing {missing:.3} (asked {})", requested.0, requested.1);
    assert!(num_clean > 250, "{num_clean} masks");
    assert!((wrong - requested.0).abs() < 0.06, "wrong-node rate {wrong}");
    assert!((missing - requested.1).abs() < 0.05, "missing rate {missing}");
    let counts = &p.summary.scenes[0].noise;
    assert_eq!(counts.num_masks as usize, num_clean);
    assert_eq!(counts.missing as usize, num_clean - pairs.len());
}

#[test]
fn granularity_confusion_takes_a_parent_or_child_at_the_requested_rate() {
    let requested = 0.3;
    let p = paired(NoiseParams {
        granularity_rate: requested,
        ..NoiseParams::none()
    });
    let (_, pairs) = matched(&p);
    let mut eligible = 0;
    let mut confused = 0;
    for &(g, gt, node) in &pairs {
        let level = &p.hierarchy;
        let (coarser, finer) = level.neighbours(g, gt);
        if coarser.is_some() || !finer.is_empty() {
            eligible += 1;
        }
        if gt != node {
            confused += 1;
            assert!(coarser == Some(node) || finer.contains(&node), "level {g}: {gt} → {node}");
        }
    }
    let rate = confused as f64 / eligible as f64;
    println!("granularity {rate:.3} of {eligible} eligible masks (asked {requested})");
    assert!(eligible > 150, "{eligible} eligible masks");
    assert!((rate - requested).abs() < 0.07, "granularity rate {rate}");
}

/// Per (view, level) the per-pixel node of each paired side (−1 where no mask).
fn pixel_nodes(masks: &BTreeMap<i32, (usize, Vec<usize>)>, pixels: usize) -> Vec<i32> {
    let mut map = vec![-1; pixels];
    for (node, list) in masks.values() {
        for &pixel in list {
            map[pixel] = *node as i32;
        }
    }
    map
}

#[test]
fn boundary_shifts_stay_within_the_requested_pixels() {
    let p = paired(NoiseParams {
        boundary_rate: 1.0,
        boundary_max_px: 2,
        ..NoiseParams::none()
    });
    let (width, height) = (96usize, 72usize);
    let (mut changed_masks, mut masks, mut changed_pixels) = (0, 0, 0);
    for (clean, noisy) in p.clean.iter().zip(&p.noisy) {
        for g in 0..3 {
            let before = pixel_nodes(&clean[g], width * height);
            let after = pixel_nodes(&noisy[g], width * height);
            // Distance of each pixel to the nearest pixel of another clean label.
            let near_boundary = |pixel: usize| {
                let (x, y) = ((pixel % width) as i64, (pixel / width) as i64);
                (-2..=2).any(|dy| {
                    (-2..=2).any(|dx| {
                        let (nx, ny) = (x + dx, y + dy);
                        nx >= 0
                            && ny >= 0
                            && nx < width as i64
                            && ny < height as i64
                            && before[ny as usize * width + nx as usize] != before[pixel]
                    })
                })
            };
            for pixel in 0..width * height {
                if before[pixel] != after[pixel] {
                    changed_pixels += 1;
                    assert!(near_boundary(pixel), "pixel {pixel} moved more than 2 px");
                }
            }
            for (node, pixels) in clean[g].values() {
                masks += 1;
                let kept = noisy[g].values().find(|(n, _)| n == node);
                changed_masks += usize::from(kept.is_none_or(|(_, list)| list != pixels));
            }
        }
    }
    println!("boundary: {changed_masks} of {masks} masks changed, {changed_pixels} pixels");
    assert!(changed_pixels > 0 && changed_masks * 10 > masks * 7);
    let counts = &p.summary.scenes[0].noise;
    assert_eq!((counts.dilated + counts.eroded) as usize, masks);
}

#[test]
fn occlusion_merges_relabel_whole_fragments_with_a_neighbouring_node() {
    let p = paired(NoiseParams {
        occlusion_merge_rate: 1.0,
        ..NoiseParams::none()
    });
    let counts = &p.summary.scenes[0].noise;
    assert!(counts.merge_eligible > 0);
    assert_eq!(counts.merged, counts.merge_eligible);
    let (width, height) = (96usize, 72usize);
    let mut relabelled = 0;
    for (clean, noisy) in p.clean.iter().zip(&p.noisy) {
        for g in 0..3 {
            let before = pixel_nodes(&clean[g], width * height);
            let after = pixel_nodes(&noisy[g], width * height);
            for pixel in 0..width * height {
                if before[pixel] != after[pixel] {
                    relabelled += 1;
                    assert!(before[pixel] >= 0 && after[pixel] >= 0, "merges keep masks");
                    assert!(before.contains(&after[pixel]), "the occluder is in the view");
                }
            }
        }
    }
    assert!(relabelled > 0);
    let half = paired(NoiseParams {
        occlusion_merge_rate: 0.5,
        ..NoiseParams::none()
    });
    let counts = &half.summary.scenes[0].noise;
    let rate = counts.merged as f64 / counts.merge_eligible as f64;
    println!("merges: {} of {} fragments", counts.merged, counts.merge_eligible);
    assert!((rate - 0.5).abs() < 0.15, "merge rate {rate}");
}

#[test]
fn everything_written_reads_back_through_the_project_readers() {
    let params = small_params(3);
    let (store, summary) = generate(&params);
    let (scene, cameras) = cameras_of(&params);

    let ply = get(&store, &scene_key("point_cloud.ply"));
    let cloud = read_gaussian_ply(&ply, "point_cloud.ply").unwrap();
    assert_eq!(cloud, scene.cloud);
    assert_eq!(cloud.len(), 6000);

    let cameras_bin = read_cameras_bin(&get(&store, &scene_key("sparse/0/cameras.bin")), "c").unwrap();
    let images_bin = read_images_bin(&get(&store, &scene_key("sparse/0/images.bin")), "i").unwrap();
    let test_names = parse_test_list(&String::from_utf8(get(&store, &scene_key("test.txt")).to_vec()).unwrap());
    let records =
        colmap_cameras(&cameras_bin, &images_bin, PrincipalPoint::ImageCentre, &test_names).unwrap();
    assert_eq!(records.len(), cameras.len());
    for (read, made) in records.iter().zip(&cameras) {
        assert_eq!((&read.name, read.split, read.width), (&made.name, made.split, made.width));
        assert_eq!((read.fx, read.cx, read.cy), (made.fx, 48.0, 36.0));
        for r in 0..3 {
            for c in 0..4 {
                let (a, b) = (read.world_to_camera[r][c], made.world_to_camera[r][c]);
                assert!((a - b).abs() < 1e-9, "{} [{r}][{c}] {a} vs {b}", read.name);
            }
        }
    }
    let train: Vec<&CameraRecord> = cameras.iter().filter(|c| c.split == Split::Train).collect();
    let test: Vec<&CameraRecord> = cameras.iter().filter(|c| c.split == Split::Test).collect();
    assert_eq!((train.len(), test.len()), (8, 3));
    for t in &test {
        let centre = t.centre();
        for r in &train {
            let d: f64 = (0..3).map(|k| (centre[k] - r.centre()[k]).powi(2)).sum();
            assert!(d.sqrt() > 0.05, "test view {} sits on training view {}", t.name, r.name);
        }
    }
    for record in &train {
        let features = features_of(&store, &record.name);
        features.expect_size(record.width, record.height).unwrap();
        assert!(features.num_rows > 0);
        assert_eq!(features.segments[2].len(), 96 * 72);
    }

    let embeddings = read_text_embeddings(
        get(&store, &text_embeddings_key(&dataset())),
        "text_embeddings.parquet",
    )
    .unwrap();
    let negatives: Vec<&str> = embeddings.negatives.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(negatives, CANONICAL_NEGATIVES);
    assert_eq!(embeddings.queries.len() as u32, summary.num_queries);

    let min_pixels = ((params.min_label_fraction * (96.0 * 72.0)).ceil() as usize).max(4);
    let (mut covered, mut extra) = (0usize, 0usize);
    for record in &test {
        let key = scene_key(&format!("label/{}.json", record.name));
        let labels = read_lerf_labels(&get(&store, &key), &key).unwrap();
        assert_eq!((labels.width, labels.height, labels.stem()), (96, 72, record.name.as_str()));
        let truth = dominant_nodes(&scene, record, params.min_alpha);
        assert!(!labels.categories().is_empty());
        for category in labels.categories() {
            embeddings.query(category).unwrap();
            let node = scene.nodes.iter().position(|n| n.name == category).unwrap();
            let level = scene.nodes[node].level as usize;
            let binary: Vec<i32> = truth[level - 1]
                .iter()
                .map(|&l| if l == node as i32 { 1 } else { -1 })
                .collect();
            let (found, _) = masks::components(&binary, 96, 72);
            let mut gt = vec![false; 96 * 72];
            for component in found.iter().filter(|c| c.pixels.len() >= min_pixels) {
                component.pixels.iter().for_each(|&p| gt[p] = true);
            }
            let filled = labels.category_mask(category);
            for pixel in 0..gt.len() {
                if gt[pixel] {
                    assert_eq!(filled[pixel], 1, "{key} {category}: pixel {pixel} not covered");
                    covered += 1;
                } else if filled[pixel] == 1 {
                    extra += 1; // a hole of a component, filled by its outer polygon
                }
            }
            for bbox in labels.category_bboxes(category) {
                assert!(bbox.x_min <= bbox.x_max && bbox.x_max < 96 && bbox.y_max < 72);
            }
        }
        for preview in ["rgb", "labels"] {
            let key = scene_key(&format!("previews/{}_{preview}.png", record.name));
            assert!(get(&store, &key).starts_with(b"\x89PNG"));
        }
    }
    println!("labels: {covered} gt pixels covered, {extra} extra (holes)");
    assert!(covered > 1000 && extra * 20 < covered, "{extra} extra pixels");
}

#[test]
fn the_ingest_stage_reads_a_synthetic_scene() {
    let params = small_params(4);
    let (store, _) = generate(&params);
    let ctx = crate::stages::StageContext::new(store);
    let manifest = block_on(crate::stages::ingest::run_ingest(
        &ctx,
        &dataset(),
        &scene_name(0),
        &Default::default(),
    ))
    .unwrap();
    assert_eq!(manifest.summary["num_gaussians"], 6000);
    assert_eq!(manifest.summary["num_train_views"], 8);
    assert_eq!(manifest.summary["num_test_views"], 3);
}
