//! gsplat's test asset (`assets/test_garden.npz`): real positions and colours of the
//! Mip-NeRF-360 garden scene and real cameras, without scales, rotations or opacities. The
//! loader follows gsplat's test conventions for those: crop to [−2, 2]³, scales U(0, 0.02),
//! normalized Gaussian-random quaternions, opacities U(0, 1), drawn from a seeded generator.

use super::FormatError;
use super::npy::read_npz;
use crate::gaussians::Gaussians;
use nrgs_schemas::{CameraRecord, Split};
use rand::{Rng, SeedableRng};
use rand_distr_free::standard_normal;

/// Half-size of the crop box gsplat's tests apply.
pub const CROP: f32 = 2.0;

/// The garden scene: activated Gaussians and its cameras (all marked `Train`).
pub fn read_gsplat_npz(
    bytes: &[u8],
    file: &str,
    seed: u64,
) -> Result<(Gaussians, Vec<CameraRecord>), FormatError> {
    let arrays = read_npz(bytes, file)?;
    let get = |name: &str| {
        arrays.get(name).ok_or_else(|| {
            FormatError::new(
                file,
                format!(
                    "expected an array {name:?} (means3d, colors, viewmats, Ks, width, height)"
                ),
            )
        })
    };
    let means = get("means3d")?;
    means.expect_shape(&format!("{file}:means3d"), &[None, Some(3)])?;
    let colors = get("colors")?;
    colors.expect_shape(&format!("{file}:colors"), &[Some(means.shape[0]), Some(3)])?;
    let viewmats = get("viewmats")?;
    viewmats.expect_shape(&format!("{file}:viewmats"), &[None, Some(4), Some(4)])?;
    let ks = get("Ks")?;
    ks.expect_shape(
        &format!("{file}:Ks"),
        &[Some(viewmats.shape[0]), Some(3), Some(3)],
    )?;
    let scalar = |name: &str| -> Result<u32, FormatError> {
        get(name)?
            .scalar_i64()
            .and_then(|v| u32::try_from(v).ok())
            .filter(|&v| v > 0)
            .ok_or_else(|| {
                FormatError::new(
                    file,
                    format!("expected {name} to be a positive integer scalar"),
                )
            })
    };
    let (width, height) = (scalar("width")?, scalar("height")?);
    let positions = means.to_f32_vec();
    let colour_values = colors.to_f32_vec();
    let colour_scale = if colors.dtype_name() == "uint8" {
        1.0 / 255.0
    } else {
        1.0
    };

    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut gaussians = Gaussians::default();
    for (index, p) in positions.chunks_exact(3).enumerate() {
        if !p.iter().all(|v| v.is_finite() && v.abs() <= CROP) {
            continue;
        }
        gaussians.positions.push([p[0], p[1], p[2]]);
        let c = &colour_values[index * 3..index * 3 + 3];
        gaussians.rgb.push([
            c[0] * colour_scale,
            c[1] * colour_scale,
            c[2] * colour_scale,
        ]);
        gaussians
            .scales
            .push([0.0; 3].map(|_: f32| rng.random::<f32>() * 0.02));
        let q = [0.0; 4].map(|_: f32| standard_normal(&mut rng));
        gaussians
            .rotations
            .push(crate::gaussians::normalize_quaternion(q));
        gaussians.opacities.push(rng.random::<f32>());
    }
    let view_values = viewmats.to_f64_vec();
    let k_values = ks.to_f64_vec();
    let cameras = (0..viewmats.shape[0])
        .map(|view| {
            let m = &view_values[view * 16..view * 16 + 16];
            let k = &k_values[view * 9..view * 9 + 9];
            let mut world_to_camera = [[0.0; 4]; 4];
            for (row, out) in world_to_camera.iter_mut().enumerate() {
                out.copy_from_slice(&m[row * 4..row * 4 + 4]);
            }
            CameraRecord {
                name: format!("view_{view:03}"),
                width,
                height,
                fx: k[0],
                fy: k[4],
                cx: k[2],
                cy: k[5],
                world_to_camera,
                split: Split::Train,
            }
        })
        .collect();
    Ok((gaussians, cameras))
}

/// A standard normal sample by Box–Muller (no extra crate for one distribution).
mod rand_distr_free {
    use rand::Rng;

    pub fn standard_normal(rng: &mut impl Rng) -> f32 {
        let u1: f32 = rng.random::<f32>().max(f32::MIN_POSITIVE);
        let u2: f32 = rng.random();
        (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn garden_scene_follows_gsplat_conventions() {
        let Some(bytes) = super::super::test_support::data_file("gsplat_test_garden.npz") else {
            return;
        };
        let (gaussians, cameras) = read_gsplat_npz(&bytes, "gsplat_test_garden.npz", 0).unwrap();
        assert_eq!(gaussians.len(), 111_785, "gsplat's crop to [-2, 2]^3");
        assert_eq!(cameras.len(), 3);
        assert!(cameras.iter().all(|c| (c.width, c.height) == (648, 420)));
        assert!(
            gaussians
                .scales
                .iter()
                .flatten()
                .all(|&s| (0.0..0.02).contains(&s))
        );
        assert!(gaussians.opacities.iter().all(|&o| (0.0..1.0).contains(&o)));
        let (again, _) = read_gsplat_npz(&bytes, "g", 0).unwrap();
        assert_eq!(again, gaussians, "seeded");
        let (other, _) = read_gsplat_npz(&bytes, "g", 1).unwrap();
        assert_ne!(other.opacities, gaussians.opacities);
    }
}
