//! The CPU Gaussian rasterizer (docs/protocol.md §3, gsplat v1.4 rules).
//!
//! [`project`] turns the activated [`Gaussians`] into screen-space ellipses for one
//! [`Camera`]; [`rasterize`] bins them into tiles and composites them front to back, for any
//! number of channels, and records the lift's significance weight (docs/protocol.md §4) on
//! request; [`render`] does both. Everything is f32, parallel with rayon, and bitwise
//! independent of the thread count.

mod bins;
mod camera;
mod exp;
mod project;
mod raster;

#[cfg(test)]
mod properties;

pub use camera::Camera;
pub use project::{ProjectedGaussian, Projection, covariance_3d, project, project_one};
pub use raster::{RenderOutput, Significance, rasterize, rasterize_bands};

use crate::gaussians::Gaussians;
use nrgs_schemas::stage::RasterParams;

/// Why the rasterizer refused its input. None of these can be cured by a retry.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SplatError {
    /// A camera that no projection can use (zero size, bad focal length, NaN pose).
    #[error("invalid camera: {0}")]
    InvalidCamera(String),
    /// Raster parameters out of range.
    #[error("invalid raster parameters: {0}")]
    InvalidParams(String),
    /// Two inputs that must have matching lengths do not.
    #[error("{what}: expected {expected} values, got {got}")]
    LengthMismatch {
        what: &'static str,
        expected: usize,
        got: usize,
    },
}

/// Projects and rasterizes one view: [`project`] then [`rasterize`].
///
/// `features` is a flat N × C slice with its C (`None`: C = 0, alpha and significance only);
/// `background` has C values or none (black). For RGB pass
/// `Some((gaussians.rgb.as_flattened(), 3))`.
pub fn render(
    gaussians: &Gaussians,
    camera: &Camera,
    params: &RasterParams,
    features: Option<(&[f32], usize)>,
    background: &[f32],
    want_significance: bool,
) -> Result<RenderOutput, SplatError> {
    let projection = project(gaussians, camera, params)?;
    rasterize(
        &projection,
        camera,
        params,
        features,
        background,
        want_significance,
    )
}
