//! The noise model measured from the written files: each rate does what it says.

use super::*;
use crate::stages::synth::noise::Hierarchy;

/// Per mask row: (node of its feature, its pixels).
type MasksByRow = BTreeMap<i32, (usize, Vec<usize>)>;

/// Per view and level: mask row → (node of its feature, its pixels), with nodes recognized by
/// their noiseless features (view_noise 0).
fn masks_by_node(store: &Store, stem: &str, expected: &[Vec<f32>]) -> [MasksByRow; 3] {
    let features = features_of(store, stem);
    std::array::from_fn(|g| {
        let mut masks = MasksByRow::new();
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
    clean: Vec<[MasksByRow; 3]>,
    noisy: Vec<[MasksByRow; 3]>,
    hierarchy: Hierarchy,
    summary: SynthSummary,
}

/// The parameters of the paired datasets: 16 + 3 views, 4 objects, noiseless features.
fn paired_params() -> SynthParams {
    let mut params = small_params(21);
    params.num_train_views = Some(16);
    params.num_objects = Some(4);
    params.embedding.view_noise = 0.0;
    params.noise = NoiseParams::none();
    params
}

/// The clean dataset of [`paired_params`], generated once for all tests.
fn clean_store() -> &'static Store {
    static CLEAN: std::sync::OnceLock<Store> = std::sync::OnceLock::new();
    CLEAN.get_or_init(|| generate(&paired_params()).0)
}

fn paired(noise: NoiseParams) -> Paired {
    let mut params = paired_params();
    let clean_store = clean_store();
    params.noise = noise;
    let (noisy_store, summary) = generate(&params);
    let (scene, cameras) = cameras_of(&params);
    let space = EmbeddingSpace::new(params.seed, &params.embedding);
    let mut rng = random::stream(0, &[]);
    let embeddings = space.nodes(&scene.nodes);
    let expected: Vec<Vec<f32>> = (0..scene.nodes.len())
        .map(|node| space.image_feature(&embeddings, node, &mut rng))
        .collect();
    let train = cameras.iter().filter(|c| c.split == Split::Train);
    let (clean, noisy) = train
        .map(|c| {
            (
                masks_by_node(clean_store, &c.name, &expected),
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
            let by_pixels: BTreeMap<&Vec<usize>, usize> = clean[g]
                .values()
                .map(|(node, pixels)| (pixels, *node))
                .collect();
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
    println!(
        "masks {num_clean}: wrong-node {wrong:.3} (asked {}), missing {missing:.3} (asked {})",
        requested.0, requested.1
    );
    assert!(num_clean > 250, "{num_clean} masks");
    assert!(
        (wrong - requested.0).abs() < 0.06,
        "wrong-node rate {wrong}"
    );
    assert!(
        (missing - requested.1).abs() < 0.05,
        "missing rate {missing}"
    );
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
            assert!(
                coarser == Some(node) || finer.contains(&node),
                "level {g}: {gt} → {node}"
            );
        }
    }
    let rate = confused as f64 / eligible as f64;
    println!("granularity {rate:.3} of {eligible} eligible masks (asked {requested})");
    assert!(eligible > 150, "{eligible} eligible masks");
    assert!((rate - requested).abs() < 0.07, "granularity rate {rate}");
}

/// Per (view, level) the per-pixel node of each paired side (−1 where no mask).
fn pixel_nodes(masks: &MasksByRow, pixels: usize) -> Vec<i32> {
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
                    assert!(
                        before.contains(&after[pixel]),
                        "the occluder is in the view"
                    );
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
    println!(
        "merges: {} of {} fragments",
        counts.merged, counts.merge_eligible
    );
    assert!((rate - 0.5).abs() < 0.15, "merge rate {rate}");
}
