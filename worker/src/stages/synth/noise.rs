//! The 2D inconsistency model of SAM + CLIP (docs/benchmarks.md §Synthetic dataset generator), per
//! training view and level: occlusion merges, boundary dilation/erosion, missing masks, then the
//! feature of each mask (wrong node, neighbouring granularity, or its own node). Rates in
//! `NoiseParams`.
//!
//! A mask is the set of pixels of one node in the (merged) ground-truth map of the level, so
//! with every rate at zero each masked pixel carries the feature of the node that dominates it.

use super::masks::{components, dilate};
use super::scene::Scene;
use nrgs_schemas::synth::{NoiseCounts, NoiseParams};
use rand::Rng;
use std::collections::BTreeMap;

/// Fragments smaller than this (rendering speckles) are never merged.
pub const MIN_FRAGMENT_PIXELS: usize = 4;

/// Which nodes a mask can be confused with at the neighbouring granularities.
#[derive(Debug, Clone)]
pub struct Hierarchy {
    /// Per level g (index g − 1), the nodes of that level.
    pub level_nodes: [Vec<usize>; 3],
    /// Per level g < 3, node → the node of the same Gaussians at level g + 1 (if different).
    coarser: [BTreeMap<usize, usize>; 3],
    /// Per level g > 1, node → the distinct other nodes of its Gaussians at level g − 1.
    finer: [BTreeMap<usize, Vec<usize>>; 3],
}

impl Hierarchy {
    /// Reads the hierarchy off the per-Gaussian labels.
    pub fn new(scene: &Scene) -> Self {
        let mut coarser: [BTreeMap<usize, usize>; 3] = Default::default();
        let mut finer: [BTreeMap<usize, Vec<usize>>; 3] = Default::default();
        for labels in &scene.labels {
            for g in 0..2 {
                let (Ok(fine), Ok(coarse)) =
                    (usize::try_from(labels[g]), usize::try_from(labels[g + 1]))
                else {
                    continue;
                };
                if fine != coarse {
                    coarser[g].entry(fine).or_insert(coarse);
                    let children = finer[g + 1].entry(coarse).or_default();
                    if !children.contains(&fine) {
                        children.push(fine);
                    }
                }
            }
        }
        for map in &mut finer {
            map.values_mut()
                .for_each(|children| children.sort_unstable());
        }
        Hierarchy {
            level_nodes: [1, 2, 3].map(|g| scene.level_nodes(g)),
            coarser,
            finer,
        }
    }

    /// The candidates a mask of `node` at level index `g` (0..3) can be confused with at a
    /// neighbouring granularity: (coarser, finer).
    pub fn neighbours(&self, g: usize, node: usize) -> (Option<usize>, &[usize]) {
        let coarser = self.coarser[g].get(&node).copied();
        let finer = self.finer[g].get(&node).map_or(&[][..], Vec::as_slice);
        (coarser, finer)
    }
}

/// The masks of one view and level after the noise model.
#[derive(Debug, Clone, PartialEq)]
pub struct LevelMasks {
    /// H × W mask index into `feature_nodes`, −1 for no mask.
    pub map: Vec<i32>,
    /// Per mask, the node it shows (its pixels' node after merges).
    pub mask_nodes: Vec<usize>,
    /// Per mask, the node whose feature it takes.
    pub feature_nodes: Vec<usize>,
    pub counts: NoiseCounts,
}

/// Applies the noise model to the ground-truth map `labels` of level index `g` (0..3).
pub fn noisy_masks(
    labels: &[i32],
    depth: &[f32],
    (width, height): (usize, usize),
    g: usize,
    hierarchy: &Hierarchy,
    noise: &NoiseParams,
    rng: &mut impl Rng,
) -> LevelMasks {
    let mut counts = NoiseCounts::default();
    let mut map = labels.to_vec();

    // 1. Occlusion merges: a fragment of a node (a piece other than its largest in the view,
    // of at least MIN_FRAGMENT_PIXELS) bordering a nearer node at least as large joins the
    // mask of the nearer node it borders most.
    let (found, component_of) = components(labels, width, height);
    let mut area_of: BTreeMap<i32, usize> = BTreeMap::new();
    let mut largest: BTreeMap<i32, usize> = BTreeMap::new();
    for (index, component) in found.iter().enumerate() {
        *area_of.entry(component.label).or_default() += component.pixels.len();
        let best = largest.entry(component.label).or_insert(index);
        if found[*best].pixels.len() < component.pixels.len() {
            *best = index;
        }
    }
    for (index, component) in found.iter().enumerate() {
        // A fragment: not the node's largest piece in the view, and not a speckle.
        if largest[&component.label] == index || component.pixels.len() < MIN_FRAGMENT_PIXELS {
            continue;
        }
        let mut occluders: BTreeMap<i32, usize> = BTreeMap::new();
        for &pixel in &component.pixels {
            let (x, y) = ((pixel % width) as i64, (pixel / width) as i64);
            for (dx, dy) in [(-1, 0), (1, 0), (0, -1), (0, 1)] {
                let (nx, ny) = (x + dx, y + dy);
                if nx < 0 || ny < 0 || nx >= width as i64 || ny >= height as i64 {
                    continue;
                }
                let neighbour = ny as usize * width + nx as usize;
                let other = labels[neighbour];
                if other >= 0
                    && other != component.label
                    && component_of[neighbour] != usize::MAX
                    && depth[neighbour] < 0.99 * depth[pixel]
                {
                    *occluders.entry(other).or_default() += 1;
                }
            }
        }
        let occluder = occluders
            .iter()
            .filter(|&(_, &count)| count >= 2)
            .max_by_key(|&(&label, &count)| (count, std::cmp::Reverse(label)))
            .map(|(&label, _)| label);
        let Some(occluder) = occluder else { continue };
        if area_of[&occluder] < component.pixels.len() {
            continue;
        }
        counts.merge_eligible += 1;
        if rng.random::<f64>() < noise.occlusion_merge_rate {
            counts.merged += 1;
            for &pixel in &component.pixels {
                map[pixel] = occluder;
            }
        }
    }

    // Masks: one per node present in the merged map.
    let mut mask_nodes: Vec<usize> = map
        .iter()
        .filter_map(|&l| usize::try_from(l).ok())
        .collect();
    mask_nodes.sort_unstable();
    mask_nodes.dedup();
    let index_of: BTreeMap<usize, i32> = mask_nodes
        .iter()
        .enumerate()
        .map(|(index, &node)| (node, index as i32))
        .collect();
    let mut mask_map: Vec<i32> = map
        .iter()
        .map(|&l| usize::try_from(l).map_or(-1, |node| index_of[&node]))
        .collect();
    counts.num_masks = mask_nodes.len() as u64;

    // 2. Boundary shifts: erosions first, then dilations (earlier masks claim first).
    let shifts: Vec<i64> = mask_nodes
        .iter()
        .map(|_| {
            if noise.boundary_max_px == 0 || rng.random::<f64>() >= noise.boundary_rate {
                return 0;
            }
            let size = rng.random_range(1..=i64::from(noise.boundary_max_px));
            if rng.random::<bool>() { size } else { -size }
        })
        .collect();
    if shifts.iter().any(|&s| s != 0) {
        let original = mask_map.clone();
        for (mask, &shift) in shifts.iter().enumerate().filter(|(_, s)| **s < 0) {
            counts.eroded += 1;
            let outside: Vec<bool> = original.iter().map(|&m| m != mask as i32).collect();
            let near_outside = dilate(&outside, width, height, (-shift) as usize);
            for (pixel, value) in mask_map.iter_mut().enumerate() {
                if *value == mask as i32 && near_outside[pixel] {
                    *value = -1;
                }
            }
        }
        let mut claimed = vec![false; mask_map.len()];
        for (mask, &shift) in shifts.iter().enumerate().filter(|(_, s)| **s > 0) {
            counts.dilated += 1;
            let inside: Vec<bool> = original.iter().map(|&m| m == mask as i32).collect();
            let grown = dilate(&inside, width, height, shift as usize);
            for (pixel, value) in mask_map.iter_mut().enumerate() {
                if grown[pixel] && !inside[pixel] && !claimed[pixel] {
                    *value = mask as i32;
                    claimed[pixel] = true;
                }
            }
        }
    }

    // 3. Missing masks, 4. the feature of each remaining mask.
    let mut keep = vec![true; mask_nodes.len()];
    let mut feature_nodes = Vec::new();
    let mut kept_nodes = Vec::new();
    let level_nodes = &hierarchy.level_nodes[g];
    for (mask, &node) in mask_nodes.iter().enumerate() {
        if rng.random::<f64>() < noise.missing_rate {
            keep[mask] = false;
            counts.missing += 1;
            continue;
        }
        let (coarser, finer) = hierarchy.neighbours(g, node);
        let eligible = coarser.is_some() || !finer.is_empty();
        counts.granularity_eligible += u64::from(eligible);
        let draw = rng.random::<f64>();
        let feature = if draw < noise.wrong_node_rate && level_nodes.len() > 1 {
            counts.wrong_node += 1;
            let pick = rng.random_range(0..level_nodes.len() - 1);
            let others: Vec<usize> = level_nodes.iter().copied().filter(|&n| n != node).collect();
            others[pick.min(others.len() - 1)]
        } else if eligible && draw < noise.wrong_node_rate + noise.granularity_rate {
            counts.granularity += 1;
            let go_coarser = match (coarser, finer.is_empty()) {
                (Some(_), true) => true,
                (None, _) => false,
                (Some(_), false) => rng.random::<bool>(),
            };
            if go_coarser {
                coarser.unwrap_or(node)
            } else {
                finer[rng.random_range(0..finer.len())]
            }
        } else {
            node
        };
        feature_nodes.push(feature);
        kept_nodes.push(node);
    }
    // Renumber the kept masks densely.
    let mut renumber = vec![-1i32; mask_nodes.len()];
    let mut next = 0;
    for (mask, &kept) in keep.iter().enumerate() {
        if kept {
            renumber[mask] = next;
            next += 1;
        }
    }
    for value in &mut mask_map {
        if *value >= 0 {
            *value = renumber[*value as usize];
        }
    }
    LevelMasks {
        map: mask_map,
        mask_nodes: kept_nodes,
        feature_nodes,
        counts,
    }
}
