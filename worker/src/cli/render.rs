//! `nrgs-worker render`: renders one view of a scene to `rgb.png`, `render.npy` (H×W×3
//! float32), `alpha.npy` (H×W float32) and, with `--significance`, `significance.npy` (N
//! float32, 0 where no weight was taken). Users preview scenes with it; tests compare with it.

use crate::formats::{self, npy, png_mask};
use crate::gaussians::Gaussians;
use crate::splat::{Camera, render};
use anyhow::{Context, Result, bail};
use nrgs_schemas::CameraRecord;
use nrgs_schemas::stage::{PrincipalPoint, RasterParams};
use std::collections::HashSet;
use std::path::{Path, PathBuf};

/// Arguments of `render`.
#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    /// A 3DGS PLY file.
    #[arg(long, conflicts_with = "npz", required_unless_present = "npz")]
    pub ply: Option<PathBuf>,
    /// gsplat's test_garden.npz (positions, colours, cameras; the rest drawn as gsplat's tests do).
    #[arg(long)]
    pub npz: Option<PathBuf>,
    /// Seed for the attributes an npz lacks.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// A camera file: ours (nrgs_cameras.json) or a graphdeco 3DGS output's cameras.json.
    #[arg(long, conflicts_with = "colmap")]
    pub cameras: Option<PathBuf>,
    /// A COLMAP model folder (cameras.bin + images.bin, or .txt), e.g. sparse/0.
    #[arg(long)]
    pub colmap: Option<PathBuf>,
    /// Index of the view (in the cameras' order: file order for cameras.json, name order for COLMAP).
    #[arg(long, default_value_t = 0)]
    pub view: usize,
    /// Output folder (created).
    #[arg(long)]
    pub out: PathBuf,
    /// Also write the lift's per-Gaussian significance weights.
    #[arg(long)]
    pub significance: bool,
    /// Background colour, 0..1 for all three channels.
    #[arg(long, default_value_t = 0.0)]
    pub background: f32,
}

fn read_colmap_folder(dir: &Path) -> Result<Vec<CameraRecord>> {
    use formats::colmap;
    let Some((cameras, images, _)) = colmap::read_model_folder(dir)? else {
        bail!(
            "{}: expected cameras.bin and images.bin (or .txt) in the folder",
            dir.display()
        );
    };
    Ok(colmap::colmap_cameras(
        &cameras,
        &images,
        PrincipalPoint::ImageCentre,
        &HashSet::new(),
    )?)
}

/// Loads the scene and the cameras the arguments name.
pub fn load_scene(args: &RenderArgs) -> Result<(Gaussians, Vec<CameraRecord>)> {
    let (gaussians, npz_cameras) = match (&args.ply, &args.npz) {
        (Some(ply), _) => {
            let file = ply.display().to_string();
            (
                formats::ply::read_gaussian_ply(&formats::read_file(ply)?, &file)?.activate(),
                None,
            )
        }
        (None, Some(npz)) => {
            let (gaussians, cameras) = formats::gsplat_npz::read_gsplat_npz(
                &formats::read_file(npz)?,
                &npz.display().to_string(),
                args.seed,
            )?;
            (gaussians, Some(cameras))
        }
        (None, None) => bail!("give --ply FILE or --npz FILE"),
    };
    let cameras = match (&args.cameras, &args.colmap, npz_cameras) {
        (Some(path), _, _) => {
            use formats::graphdeco_cameras::{CamerasJsonForm, read_graphdeco_cameras};
            let (bytes, name) = (formats::read_file(path)?, path.display().to_string());
            match CamerasJsonForm::of(&bytes, &name)? {
                CamerasJsonForm::Nrgs => {
                    formats::cameras_json::read_cameras_json(&bytes, &name)?.cameras
                }
                CamerasJsonForm::Graphdeco => {
                    read_graphdeco_cameras(&bytes, &name, &Default::default())?
                }
            }
        }
        (None, Some(dir), _) => read_colmap_folder(dir)?,
        (None, None, Some(cameras)) => cameras,
        (None, None, None) => bail!("give --cameras cameras.json or --colmap DIR"),
    };
    Ok((gaussians, cameras))
}

/// The `render` command.
pub fn run(args: &RenderArgs) -> Result<()> {
    let (gaussians, cameras) = load_scene(args)?;
    let record = cameras.get(args.view).with_context(|| {
        format!(
            "view {} does not exist: the cameras hold {} views",
            args.view,
            cameras.len()
        )
    })?;
    let camera =
        Camera::from_record(record).with_context(|| format!("camera {:?}", record.name))?;
    let params = RasterParams::default();
    let started = std::time::Instant::now();
    let output = render(
        &gaussians,
        &camera,
        &params,
        Some((gaussians.rgb.as_flattened(), 3)),
        &[args.background; 3],
        args.significance,
    )?;
    let elapsed = started.elapsed();
    std::fs::create_dir_all(&args.out).with_context(|| format!("create {}", args.out.display()))?;
    let (width, height) = (output.width as usize, output.height as usize);
    let rgb: Vec<u8> = output
        .channels
        .iter()
        .map(|&v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
        .collect();
    let write = |name: &str, bytes: Vec<u8>| -> Result<()> {
        let path = args.out.join(name);
        std::fs::write(&path, bytes).with_context(|| format!("write {}", path.display()))
    };
    write(
        "rgb.png",
        png_mask::write_png_rgb8(output.width, output.height, &rgb)?,
    )?;
    write(
        "render.npy",
        npy::write_npy_f32(&[height, width, 3], &output.channels)?,
    )?;
    write(
        "alpha.npy",
        npy::write_npy_f32(&[height, width], &output.alpha)?,
    )?;
    if let Some(significance) = &output.significance {
        write(
            "significance.npy",
            npy::write_npy_f32(&[gaussians.len()], &significance.weights)?,
        )?;
    }
    println!(
        "rendered view {} ({}) of {} Gaussians at {width}x{height} in {:.1} ms into {}",
        args.view,
        record.name,
        gaussians.len(),
        elapsed.as_secs_f64() * 1e3,
        args.out.display()
    );
    Ok(())
}
