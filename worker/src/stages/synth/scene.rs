//! The scene model: a table and objects (wholes → parts → subparts) as pre-activation 3DGS
//! Gaussians with ground-truth node ids per level, plus floaters.
//!
//! The world: Gaussians sampled uniformly in area on the template surfaces; each a flat disc in
//! the surface (log-normal tangent scales around the local spacing, normal scale 5-25%
//! of the smaller one), rotated to the surface frame with a random in-plane angle and a small
//! jitter, mostly opaque (80% in [0.6, 0.99], 20% in [0.05, 0.5]), coloured per leaf with
//! noise. The ground truth (2D masks, test labels) is rendered from the world.
//!
//! The PLY: with `GeometryParams::trained` each world Gaussian becomes what a 3DGS optimisation
//! leaves (`trained_gaussian`: real-scene deciles of opacity, size and anisotropy, a normal
//! jitter, a fraction off the surface); else the world itself. Floaters are misplaced
//! Gaussians at random positions above the table with random colours and no node (−1), in the
//! PLY only. The PLY order is a seeded shuffle, as in a trained scene.

use super::geometry::{apply, area, axis_angle, compose, quaternion, sample, surface_frame};
use super::random::{normal, purpose, stream, unit_vector};
use super::templates::{Colour, PALETTE, SIDES, Shape, TEMPLATES, TOP, Template, footprint_radius};
use crate::calibrate::geometry::local_spacing;
use crate::gaussians::{GaussianCloud, SH_C0, num_rest_coefficients};
use nrgs_schemas::synth::GeometryParams;
use nrgs_schemas::synth::{SynthParams, SynthSizes};
use rand::Rng;
use rand::seq::SliceRandom;
use rayon::prelude::*;
use std::f64::consts::TAU;

/// How a node's text embedding is made (see `EmbeddingParams`).
#[derive(Debug, Clone, PartialEq)]
pub enum TextRecipe {
    /// normalize(α c_text + r(kind)), blended with r(colour) when coloured.
    Root {
        kind: String,
        colour: Option<String>,
    },
    /// A part of a whole of kind `kind`: around the kind's embedding.
    Part { kind: String, name: String },
    /// A child of node `parent`: around the parent's embedding, with the part spread when
    /// `level` is 2 and the subpart spread otherwise.
    Child {
        parent: usize,
        name: String,
        level: u8,
    },
}

/// A node of the scene's hierarchy.
#[derive(Debug, Clone, PartialEq)]
pub struct Node {
    /// The query text, unique in the scene, e.g. "red mug", "mug handle".
    pub name: String,
    /// Its own granularity: 3 whole, 2 part, 1 subpart.
    pub level: u8,
    pub parent: Option<usize>,
    pub recipe: TextRecipe,
    /// Whether test views annotate it (it is then a query of the dataset).
    pub queried: bool,
}

/// Where cameras go.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CameraLayout {
    /// An upper-hemisphere orbit around `target` at distances `distance` (min, max).
    Orbit {
        target: [f64; 3],
        distance: [f64; 2],
    },
    /// A full sphere of radius `distance` around `target`, `up` the world's up axis.
    Sphere {
        target: [f64; 3],
        distance: f64,
        up: [f64; 3],
    },
}

/// Where a Gaussian of the PLY sits relative to the world's surfaces.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Placement {
    /// On its surface (within the normal jitter).
    Surface,
    /// Moved off the surface, into the object or out of it.
    OffSurface,
    /// A floater: no node, not in the world.
    Floater,
}

/// A generated or labelled scene.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The Gaussians of the PLY.
    pub cloud: GaussianCloud,
    /// The world the ground truth is rendered from, Gaussian for Gaussian the same nodes as
    /// `cloud`, when it differs from `cloud` (trained geometry; floaters have opacity 0 there).
    pub world: Option<GaussianCloud>,
    /// Per Gaussian the node at levels 1, 2, 3 (index 0 = subpart level), −1 for none.
    pub labels: Vec<[i32; 3]>,
    /// Per Gaussian of the PLY, where it sits (all `Surface` in labelled mode, unknown there).
    pub placement: Vec<Placement>,
    pub nodes: Vec<Node>,
    pub layout: CameraLayout,
}

/// A leaf placed in the world: its shapes, labels, colour and object transform.
struct PlacedLeaf {
    shapes: Vec<Shape>,
    labels: [i32; 3],
    colour: [f64; 3],
    scale: f64,
    yaw: f64,
    offset: [f64; 3],
    area: f64,
    /// Wood grain modulation (the table).
    grain: bool,
}

/// Builds synthetic scene `scene_index` of a dataset.
pub fn synthetic_scene(params: &SynthParams, sizes: &SynthSizes, scene_index: u64) -> Scene {
    let seed = params.seed;
    let mut rng = stream(seed, &[scene_index, purpose::LAYOUT]);
    let mut kinds: Vec<usize> = (0..TEMPLATES.len()).collect();
    kinds.shuffle(&mut rng);
    kinds.truncate(sizes.num_objects as usize);
    let mut palette: Vec<usize> = (0..PALETTE.len()).collect();
    palette.shuffle(&mut rng);

    // Object placement: rejection sampling in a disc that grows with the number of objects.
    let mut disc = 0.3 + 0.06 * f64::from(sizes.num_objects);
    let mut placed: Vec<([f64; 2], f64, f64)> = Vec::new(); // (xy, radius, yaw)
    let mut scales = Vec::new();
    for &kind in &kinds {
        let scale = rng.random_range(1.3..1.7);
        let radius = footprint_radius(&TEMPLATES[kind]) * scale;
        let mut tries = 0;
        let position = loop {
            tries += 1;
            if tries % 200 == 0 {
                disc *= 1.05;
            }
            let r = (disc - radius).max(0.0) * rng.random::<f64>().sqrt();
            let (s, c) = rng.random_range(0.0..TAU).sin_cos();
            let xy = [r * c, r * s];
            let clear = placed.iter().all(|(other, other_radius, _)| {
                (xy[0] - other[0]).hypot(xy[1] - other[1]) >= radius + other_radius + 0.03
            });
            if clear {
                break xy;
            }
        };
        placed.push((position, radius, rng.random_range(0.0..TAU)));
        scales.push(scale);
    }

    let mut nodes = vec![Node {
        name: "wooden table".into(),
        level: 3,
        parent: None,
        recipe: TextRecipe::Root {
            kind: "wooden table".into(),
            colour: None,
        },
        queried: false,
    }];
    let mut query_rng = stream(seed, &[scene_index, purpose::QUERIES]);
    let half = disc + 0.25;
    let mut leaves = vec![PlacedLeaf {
        shapes: vec![Shape::Cuboid {
            centre: [0.0, 0.0, -0.02],
            half: [half, half, 0.02],
            faces: TOP | SIDES,
        }],
        labels: [0, 0, 0],
        colour: [0.55, 0.37, 0.21],
        scale: 1.0,
        yaw: 0.0,
        offset: [0.0; 3],
        area: 0.0,
        grain: true,
    }];
    let mut used_colours = 0;
    for (object, &kind) in kinds.iter().enumerate() {
        let template: &Template = &TEMPLATES[kind];
        let (colour_name, colour) = if template.kind == "apple" {
            let pick = ["red", "green", "yellow"][query_rng.random_range(0..3)];
            PALETTE.iter().copied().find(|p| p.0 == pick).unwrap()
        } else {
            used_colours += 1;
            PALETTE[palette[(used_colours - 1) % PALETTE.len()]]
        };
        let whole = nodes.len();
        nodes.push(Node {
            name: if template.coloured {
                format!("{colour_name} {}", template.kind)
            } else {
                template.kind.to_string()
            },
            level: 3,
            parent: None,
            recipe: TextRecipe::Root {
                kind: template.kind.into(),
                colour: template.coloured.then(|| colour_name.to_string()),
            },
            queried: true,
        });
        let mut find_or_add = |nodes: &mut Vec<Node>, name: &str, level: u8, parent: usize| {
            if let Some(index) = nodes.iter().position(|n| n.name == name) {
                return index;
            }
            let fraction = if level == 2 {
                params.part_query_fraction
            } else {
                params.subpart_query_fraction
            };
            let recipe = if level == 2 {
                TextRecipe::Part {
                    kind: template.kind.into(),
                    name: name.into(),
                }
            } else {
                TextRecipe::Child {
                    parent,
                    name: name.into(),
                    level,
                }
            };
            nodes.push(Node {
                name: name.into(),
                level,
                parent: Some(parent),
                recipe,
                queried: query_rng.random::<f64>() < fraction,
            });
            nodes.len() - 1
        };
        for leaf in template.leaves {
            let part = find_or_add(&mut nodes, leaf.part, 2, whole);
            let subpart = leaf
                .subpart
                .map_or(part, |name| find_or_add(&mut nodes, name, 1, part));
            let rgb = match leaf.colour {
                Colour::Main(factor) => colour.map(|c| (c * factor).clamp(0.02, 0.98)),
                Colour::Fixed(rgb) => rgb,
            };
            let (xy, _, yaw) = placed[object];
            leaves.push(PlacedLeaf {
                shapes: leaf.shapes.to_vec(),
                labels: [subpart as i32, part as i32, whole as i32],
                colour: rgb,
                scale: scales[object],
                yaw,
                offset: [xy[0], xy[1], 0.0],
                area: 0.0,
                grain: false,
            });
        }
    }
    for leaf in &mut leaves {
        leaf.area = leaf.shapes.iter().map(area).sum::<f64>() * leaf.scale * leaf.scale;
    }

    // Gaussian budget: table and floaters by fraction, objects by area (≥ 20 per leaf).
    let total = sizes.num_gaussians as usize;
    let num_floaters = (total as f64 * params.floater_fraction).round() as usize;
    let num_table = (total as f64 * params.table_fraction).round() as usize;
    let num_objects = total - num_floaters - num_table;
    let object_area: f64 = leaves[1..].iter().map(|l| l.area).sum();
    let mut counts: Vec<usize> = std::iter::once(num_table)
        .chain(
            leaves[1..]
                .iter()
                .map(|l| ((num_objects as f64 * l.area / object_area) as usize).max(20)),
        )
        .collect();
    let assigned: usize = counts[1..].iter().sum();
    let largest = (1..counts.len()).max_by_key(|&i| counts[i]).unwrap_or(0);
    counts[largest] = (counts[largest] + num_objects)
        .saturating_sub(assigned)
        .max(20);

    let sh_degree = sizes.sh_degree;
    let geometry = &params.geometry;
    let mut samples: Vec<Vec<GaussianSample>> = leaves
        .par_iter()
        .zip(counts.par_iter())
        .enumerate()
        .map(|(index, (leaf, &count))| {
            let mut rng = stream(seed, &[scene_index, purpose::GAUSSIANS, index as u64]);
            sample_leaf(leaf, count, sh_degree, &mut rng)
        })
        .collect();
    // The floaters, the last group (the stream goes on to shuffle the PLY order).
    let mut rng = stream(seed, &[scene_index, purpose::GAUSSIANS, u64::MAX]);
    samples.push(
        (0..num_floaters)
            .map(|_| floater(disc, sh_degree, &mut rng))
            .collect(),
    );
    if geometry.trained {
        // Positions move first (by the world's local spacing); sizes then follow the local
        // spacing of the moved Gaussians, as a trained scene's do.
        let world_positions: Vec<[f64; 3]> = samples
            .iter()
            .flatten()
            .map(|g| g.position.map(f64::from))
            .collect();
        let world_spacing = local_spacing(&world_positions);
        let ranges = leaf_ranges(&samples);
        samples
            .par_iter_mut()
            .zip(ranges.clone())
            .enumerate()
            .for_each(|(index, (leaf, range))| {
                let key = [scene_index, purpose::TRAINED_GEOMETRY, index as u64, 0];
                let mut rng = stream(seed, &key);
                for (sample, &spacing) in leaf.iter_mut().zip(&world_spacing[range]) {
                    if spacing > 0.0 {
                        sample.spacing = spacing;
                    }
                    // Floaters stay where they are; only their size is trained.
                    sample.trained = Some(if sample.floater {
                        TrainedGaussian::at(sample, sample.position, false)
                    } else {
                        trained_position(sample, geometry, &mut rng)
                    });
                }
            });
        let trained_positions: Vec<[f64; 3]> = samples
            .iter()
            .flatten()
            .map(|g| {
                g.trained
                    .as_ref()
                    .map_or(g.position, |t| t.position)
                    .map(f64::from)
            })
            .collect();
        let mut trained_spacing = local_spacing(&trained_positions);
        // Floaters keep their place, faint opacity and random rotation; their size follows
        // the deciles at their own spacing, at most 6× the median spacing of the surface
        // Gaussians (a lone floater's neighbourhood is empty space and would make it a
        // blanket over the views).
        let floater_range = ranges[ranges.len() - 1].clone();
        let mut surface: Vec<f64> = trained_spacing[..floater_range.start].to_vec();
        surface.sort_by(f64::total_cmp);
        let median = surface.get(surface.len() / 2).copied().unwrap_or(0.0);
        for spacing in &mut trained_spacing[floater_range] {
            *spacing = spacing.min(6.0 * median);
        }
        samples
            .par_iter_mut()
            .zip(ranges)
            .enumerate()
            .for_each(|(index, (leaf, range))| {
                let key = [scene_index, purpose::TRAINED_GEOMETRY, index as u64, 1];
                let mut rng = stream(seed, &key);
                for (sample, &spacing) in leaf.iter_mut().zip(&trained_spacing[range]) {
                    let spacing = if spacing > 0.0 {
                        spacing
                    } else {
                        sample.spacing
                    };
                    let shape = trained_shape(sample.normal, spacing, geometry, &mut rng);
                    let floater = sample.floater;
                    if let Some(trained) = &mut sample.trained {
                        trained.scale_raw = shape.scale_raw;
                        if !floater {
                            trained.opacity_raw = shape.opacity_raw;
                            trained.rotation = shape.rotation;
                        }
                    }
                }
            });
    }
    let mut all: Vec<GaussianSample> = samples.into_iter().flatten().collect();
    all.shuffle(&mut rng);

    let mut cloud = GaussianCloud {
        sh_degree,
        ..Default::default()
    };
    let mut world = geometry.trained.then(|| cloud.clone());
    let mut labels = Vec::with_capacity(all.len());
    let mut placement = Vec::with_capacity(all.len());
    for g in all {
        if let Some(world) = &mut world {
            world.positions.push(g.position);
            world.f_dc.push(g.f_dc);
            world.f_rest.extend_from_slice(&g.f_rest);
            // Floaters are not in the world.
            world.opacity_raw.push(if g.floater {
                WORLD_FLOATER_OPACITY_RAW
            } else {
                g.opacity_raw
            });
            world.scale_raw.push(g.scale_raw);
            world.rotation_raw.push(g.rotation);
        }
        let trained = g.trained.as_ref();
        cloud
            .positions
            .push(trained.map_or(g.position, |t| t.position));
        cloud.f_dc.push(g.f_dc);
        cloud.f_rest.extend_from_slice(&g.f_rest);
        cloud
            .opacity_raw
            .push(trained.map_or(g.opacity_raw, |t| t.opacity_raw));
        cloud
            .scale_raw
            .push(trained.map_or(g.scale_raw, |t| t.scale_raw));
        cloud
            .rotation_raw
            .push(trained.map_or(g.rotation, |t| t.rotation));
        labels.push(g.labels);
        placement.push(if g.floater {
            Placement::Floater
        } else if trained.is_some_and(|t| t.off_surface) {
            Placement::OffSurface
        } else {
            Placement::Surface
        });
    }
    let distance = [1.9 * disc + 0.1, 2.3 * disc + 0.2];
    Scene {
        cloud,
        world,
        labels,
        placement,
        nodes,
        layout: CameraLayout::Orbit {
            target: [0.0, 0.0, 0.06],
            distance,
        },
    }
}

/// Pre-activation opacity of floaters in the world (σ ≈ 1e-6: never rendered).
const WORLD_FLOATER_OPACITY_RAW: f32 = -14.0;

/// One world Gaussian, pre-activation, and what the PLY holds for it when trained.
struct GaussianSample {
    position: [f32; 3],
    f_dc: [f32; 3],
    f_rest: Vec<f32>,
    opacity_raw: f32,
    scale_raw: [f32; 3],
    rotation: [f32; 4],
    labels: [i32; 3],
    /// Surface normal and local spacing (for the trained geometry).
    normal: [f64; 3],
    spacing: f64,
    floater: bool,
    trained: Option<TrainedGaussian>,
}

/// What a 3DGS optimisation leaves of a world Gaussian.
struct TrainedGaussian {
    position: [f32; 3],
    opacity_raw: f32,
    scale_raw: [f32; 3],
    rotation: [f32; 4],
    off_surface: bool,
}

impl TrainedGaussian {
    /// The world Gaussian `sample` at `position`, its shape the world's until
    /// [`trained_shape`] replaces it.
    fn at(sample: &GaussianSample, position: [f32; 3], off_surface: bool) -> Self {
        Self {
            position,
            opacity_raw: sample.opacity_raw,
            scale_raw: sample.scale_raw,
            rotation: sample.rotation,
            off_surface,
        }
    }
}

/// The trained opacity, size and orientation of a Gaussian, pre-activation.
struct TrainedShape {
    opacity_raw: f32,
    scale_raw: [f32; 3],
    rotation: [f32; 4],
}

/// A value drawn from a distribution given by its 11 deciles: `u` ∈ [0, 1) picks the
/// quantile, linear between deciles (on a log scale when `log`).
pub fn from_deciles(deciles: &[f64; 11], u: f64, log: bool) -> f64 {
    let position = (u.clamp(0.0, 1.0) * 10.0).min(10.0 - 1e-12);
    let index = position.floor() as usize;
    let t = position - index as f64;
    let (a, b) = (deciles[index], deciles[index + 1]);
    if log {
        (a.ln() + t * (b.ln() - a.ln())).exp()
    } else {
        a + t * (b - a)
    }
}

/// The index range of each leaf's samples in the flattened list.
fn leaf_ranges(samples: &[Vec<GaussianSample>]) -> Vec<std::ops::Range<usize>> {
    let mut first = 0;
    samples
        .iter()
        .map(|leaf| {
            first += leaf.len();
            first - leaf.len()..first
        })
        .collect()
}

/// The trained position of a world Gaussian (`GeometryParams`): jittered along the normal by
/// N(0, `normal_jitter`) local spacings, and for `off_surface_fraction` of them moved by a
/// log-normal distance into the object or out of it. The shape is the world's until
/// [`trained_shape`].
fn trained_position(
    sample: &GaussianSample,
    geometry: &GeometryParams,
    rng: &mut impl Rng,
) -> TrainedGaussian {
    let off_surface = rng.random::<f64>() < geometry.off_surface_fraction;
    let mut offset = geometry.normal_jitter * normal(rng);
    if off_surface {
        let distance =
            geometry.off_surface_median * (geometry.off_surface_log_sd * normal(rng)).exp();
        let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
        offset += side * distance;
    }
    let n = sample.normal;
    let spacing = sample.spacing;
    let position =
        [0, 1, 2].map(|k| (f64::from(sample.position[k]) + offset * spacing * n[k]) as f32);
    TrainedGaussian::at(sample, position, off_surface)
}

/// Φ(z), the standard normal CDF (Abramowitz & Stegun 7.1.26, |error| < 1.5e-7).
pub fn normal_cdf(z: f64) -> f64 {
    let x = z.abs() / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.327_591_1 * x);
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let erf = 1.0 - poly * (-x * x).exp();
    if z >= 0.0 {
        0.5 * (1.0 + erf)
    } else {
        0.5 * (1.0 - erf)
    }
}

/// The trained shape: the opacity, the largest scale (× the local spacing of the trained
/// positions) and the anisotropy drawn from the deciles, size and anisotropy through a
/// Gaussian copula of correlation `size_anisotropy_correlation`; the middle scale from its
/// deciles between the largest and the smallest; the largest two axes in the surface frame (random in-plane
/// angle) tilted by N(0, `tilt`) radians.
fn trained_shape(
    surface_normal: [f64; 3],
    spacing: f64,
    geometry: &GeometryParams,
    rng: &mut impl Rng,
) -> TrainedShape {
    let opacity = from_deciles(&geometry.opacity_deciles, rng.random(), false).clamp(1e-4, 0.9999);
    let rho = geometry.size_anisotropy_correlation;
    let size_score = normal(rng);
    let anisotropy_score = rho * size_score + (1.0 - rho * rho).max(0.0).sqrt() * normal(rng);
    let largest = spacing * from_deciles(&geometry.scale_deciles, normal_cdf(size_score), true);
    let anisotropy = from_deciles(
        &geometry.anisotropy_deciles,
        normal_cdf(anisotropy_score),
        true,
    )
    .max(1.0);
    let smallest = largest / anisotropy;
    let middle_at = from_deciles(&geometry.middle_deciles, rng.random(), false);
    let middle = largest / anisotropy.powf(middle_at);
    let frame = surface_frame(surface_normal, rng.random_range(0.0..TAU));
    let tilt = axis_angle(
        [normal(rng), normal(rng), normal(rng)],
        geometry.tilt * normal(rng),
    );
    TrainedShape {
        opacity_raw: logit(opacity),
        scale_raw: [largest, middle, smallest].map(|s| s.ln() as f32),
        rotation: quaternion(&compose(&tilt, &frame)).map(|v| v as f32),
    }
}

fn logit(p: f64) -> f32 {
    (p / (1.0 - p)).ln() as f32
}

fn f_dc(rgb: [f64; 3]) -> [f32; 3] {
    rgb.map(|c| ((c.clamp(0.01, 0.99) - 0.5) / f64::from(SH_C0)) as f32)
}

fn f_rest(sh_degree: u32, rng: &mut impl Rng) -> Vec<f32> {
    (0..num_rest_coefficients(sh_degree))
        .map(|_| (0.02 * normal(rng)) as f32)
        .collect()
}

fn sample_leaf(
    leaf: &PlacedLeaf,
    count: usize,
    sh_degree: u32,
    rng: &mut impl Rng,
) -> Vec<GaussianSample> {
    let areas: Vec<f64> = leaf.shapes.iter().map(area).collect();
    let total: f64 = areas.iter().sum();
    let spacing = (leaf.area / count.max(1) as f64).sqrt();
    let yaw = axis_angle([0.0, 0.0, 1.0], leaf.yaw);
    (0..count)
        .map(|_| {
            let mut pick = rng.random_range(0.0..total);
            let mut shape = &leaf.shapes[leaf.shapes.len() - 1];
            for (candidate, a) in leaf.shapes.iter().zip(&areas) {
                if pick < *a {
                    shape = candidate;
                    break;
                }
                pick -= a;
            }
            let (local, local_normal) = sample(shape, rng);
            let scaled = local.map(|v| v * leaf.scale);
            let rotated = apply(&yaw, scaled);
            let n = apply(&yaw, local_normal);
            let s1 = spacing * (0.35 * normal(rng)).exp();
            let s2 = s1 * (0.35 * normal(rng)).exp();
            let s3 = s1.min(s2) * rng.random_range(0.05..0.25);
            let offset = 0.3 * s3 * normal(rng);
            let position = [0, 1, 2].map(|k| (rotated[k] + leaf.offset[k] + offset * n[k]) as f32);
            let frame = surface_frame(n, rng.random_range(0.0..TAU));
            let jitter = axis_angle([normal(rng), normal(rng), normal(rng)], 0.08 * normal(rng));
            let rotation = quaternion(&compose(&jitter, &frame)).map(|v| v as f32);
            let opacity = if rng.random::<f64>() < 0.8 {
                rng.random_range(0.6..0.99)
            } else {
                rng.random_range(0.05..0.5)
            };
            let luminance = 0.04 * normal(rng);
            let grain = if leaf.grain {
                0.06 * (45.0 * f64::from(position[0]) + 3.0 * (7.0 * f64::from(position[1])).sin())
                    .sin()
            } else {
                0.0
            };
            let rgb = leaf
                .colour
                .map(|c| c * (1.0 + grain) + luminance + 0.04 * normal(rng));
            GaussianSample {
                position,
                f_dc: f_dc(rgb),
                f_rest: f_rest(sh_degree, rng),
                opacity_raw: logit(opacity),
                scale_raw: [s1, s2, s3].map(|s| s.ln() as f32),
                rotation,
                labels: leaf.labels,
                normal: n,
                spacing,
                floater: false,
                trained: None,
            }
        })
        .collect()
}

fn floater(disc: f64, sh_degree: u32, rng: &mut impl Rng) -> GaussianSample {
    let position = [
        rng.random_range(-disc..disc) as f32,
        rng.random_range(-disc..disc) as f32,
        rng.random_range(0.01..0.5) as f32,
    ];
    let base = 0.006 * (0.5 * normal(rng)).exp();
    let scale_raw = [0; 3].map(|_| (base * (0.3 * normal(rng)).exp()).ln() as f32);
    let q = unit_vector(rng, 4);
    GaussianSample {
        position,
        f_dc: f_dc([0; 3].map(|_| rng.random_range(0.1..0.9))),
        f_rest: f_rest(sh_degree, rng),
        opacity_raw: logit(rng.random_range(0.05..0.4)),
        scale_raw,
        rotation: [q[0] as f32, q[1] as f32, q[2] as f32, q[3] as f32],
        labels: [-1; 3],
        normal: [0.0, 0.0, 1.0],
        spacing: 0.0,
        floater: true,
        trained: None,
    }
}

impl Scene {
    /// The Gaussians the ground truth is rendered from.
    pub fn world_cloud(&self) -> &GaussianCloud {
        self.world.as_ref().unwrap_or(&self.cloud)
    }

    /// The nodes referenced at level `level` ∈ {1, 2, 3}, in node order.
    pub fn level_nodes(&self, level: u8) -> Vec<usize> {
        let mut used = vec![false; self.nodes.len()];
        for labels in &self.labels {
            if let Ok(node) = usize::try_from(labels[level as usize - 1]) {
                used[node] = true;
            }
        }
        (0..self.nodes.len()).filter(|&n| used[n]).collect()
    }
}
