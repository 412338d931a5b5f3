//! Ground truth per view through the project's rasterizer: the node that dominates each pixel
//! at each level, the expected depth, and an RGB render.
//!
//! Rule: one channel per node of the level plus one "no node" channel (table-less floaters,
//! unlabelled Gaussians), each Gaussian one-hot in its class; after compositing
//! (docs/protocol.md §3) the pixel's node is the channel with the largest accumulated α·T (the
//! first on ties). Pixels whose alpha is below `min_alpha`, or where "no node" wins, have no mask
//! (−1).

use super::scene::Scene;
use crate::gaussians::Gaussians;
use crate::splat::{Camera, SplatError, project, rasterize, render};
use nrgs_schemas::CameraRecord;
use nrgs_schemas::stage::RasterParams;

/// Renders the ground truth of a scene's views.
pub struct GroundTruthRenderer {
    gaussians: Gaussians,
    /// N × C one-hot classes of the three levels, then nothing else.
    one_hot: Vec<f32>,
    num_channels: usize,
    /// Per level (index g − 1): first channel and the nodes of its classes; the class after
    /// the last node is "no node".
    levels: [(usize, Vec<usize>); 3],
    min_alpha: f32,
    params: RasterParams,
}

/// What one view shows.
#[derive(Debug, Clone)]
pub struct ViewTruth {
    pub width: usize,
    pub height: usize,
    /// Per level g (index g − 1), H × W node ids, −1 for none.
    pub labels: [Vec<i32>; 3],
    /// H × W expected depth Σ z α T / alpha (0 where alpha is 0).
    pub depth: Vec<f32>,
    /// H × W × 3 RGB over a black background.
    pub rgb: Vec<f32>,
}

impl GroundTruthRenderer {
    /// Prepares the one-hot classes of a scene.
    pub fn new(scene: &Scene, min_alpha: f32) -> Self {
        let gaussians = scene.world_cloud().activate();
        let mut levels: [(usize, Vec<usize>); 3] = Default::default();
        let mut num_channels = 0;
        for (g, level) in levels.iter_mut().enumerate() {
            let nodes = scene.level_nodes(g as u8 + 1);
            *level = (num_channels, nodes);
            num_channels += level.1.len() + 1;
        }
        let mut class_of = vec![vec![usize::MAX; scene.nodes.len()]; 3];
        for (g, (_, nodes)) in levels.iter().enumerate() {
            for (class, &node) in nodes.iter().enumerate() {
                class_of[g][node] = class;
            }
        }
        let mut one_hot = vec![0.0f32; gaussians.len() * num_channels];
        for (i, labels) in scene.labels.iter().enumerate() {
            for (g, (first, nodes)) in levels.iter().enumerate() {
                let class = usize::try_from(labels[g]).map_or(nodes.len(), |n| class_of[g][n]);
                one_hot[i * num_channels + first + class] = 1.0;
            }
        }
        Self {
            gaussians,
            one_hot,
            num_channels,
            levels,
            min_alpha,
            params: RasterParams::default(),
        }
    }

    /// The nodes of level `level` ∈ {1, 2, 3} that can be rendered.
    pub fn level_nodes(&self, level: u8) -> &[usize] {
        &self.levels[level as usize - 1].1
    }

    /// The ground truth of one view; `with_rgb` adds the RGB render.
    pub fn view(&self, record: &CameraRecord, with_rgb: bool) -> Result<ViewTruth, SplatError> {
        let camera = Camera::from_record(record)?;
        let projection = project(&self.gaussians, &camera, &self.params)?;
        let classes = rasterize(
            &projection,
            &camera,
            &self.params,
            Some((&self.one_hot, self.num_channels)),
            &[],
            false,
        )?;
        // Depth and colour: 4 cheap channels [z, r, g, b].
        let channels = if with_rgb { 4 } else { 1 };
        let mut extra = Vec::with_capacity(self.gaussians.len() * channels);
        for (position, rgb) in self.gaussians.positions.iter().zip(&self.gaussians.rgb) {
            extra.push(camera.world_to_camera(*position)[2]);
            if with_rgb {
                extra.extend_from_slice(rgb);
            }
        }
        let shading = rasterize(
            &projection,
            &camera,
            &self.params,
            Some((&extra, channels)),
            &[],
            false,
        )?;
        let (width, height) = (record.width as usize, record.height as usize);
        let mut labels: [Vec<i32>; 3] = Default::default();
        for (g, (first, nodes)) in self.levels.iter().enumerate() {
            labels[g] = (0..width * height)
                .map(|pixel| {
                    if classes.alpha[pixel] < self.min_alpha {
                        return -1;
                    }
                    let start = pixel * self.num_channels + first;
                    let block = &classes.channels[start..start + nodes.len() + 1];
                    let mut best = 0;
                    for (class, &weight) in block.iter().enumerate() {
                        if weight > block[best] {
                            best = class;
                        }
                    }
                    nodes.get(best).map_or(-1, |&node| node as i32)
                })
                .collect();
        }
        let depth = (0..width * height)
            .map(|pixel| {
                let alpha = shading.alpha[pixel];
                if alpha > 0.0 {
                    shading.channels[pixel * channels] / alpha
                } else {
                    0.0
                }
            })
            .collect();
        let rgb = if with_rgb {
            shading
                .channels
                .chunks_exact(4)
                .flat_map(|c| [c[1], c[2], c[3]])
                .collect()
        } else {
            Vec::new()
        };
        Ok(ViewTruth {
            width,
            height,
            labels,
            depth,
            rgb,
        })
    }
}

/// Renders a flat N × C feature through the rasterizer (for tests and previews).
pub fn render_channels(
    gaussians: &Gaussians,
    record: &CameraRecord,
    features: &[f32],
    num_channels: usize,
) -> Result<crate::splat::RenderOutput, SplatError> {
    let camera = Camera::from_record(record)?;
    render(
        gaussians,
        &camera,
        &RasterParams::default(),
        Some((features, num_channels)),
        &[],
        false,
    )
}
