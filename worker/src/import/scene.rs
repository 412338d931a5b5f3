//! Validation of one scene of a LangSplat-prepared tree before anything is copied: what the
//! files hold, what is missing, and the list of files to copy with their place in the store.

use crate::formats::colmap::{self, CameraModel};
use crate::formats::graphdeco_cameras::{
    CamerasJsonForm, disagreement_with_colmap, read_graphdeco_cameras,
};
use crate::formats::langsplat::{feature_file_names, read_language_features};
use crate::formats::lerf_labels::read_lerf_labels;
use crate::formats::{FormatError, read_file};
use crate::stages::evaluate::camera_for_label;
use crate::stages::ingest::check_finite;
use nrgs_schemas::stage::{IngestParams, Protocol};
use nrgs_schemas::{CameraRecord, Split};
use rayon::prelude::*;
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet, HashSet};
use std::path::{Path, PathBuf};

/// The feature size of CLIP ViT-B/16, the only one LangSplat's features have.
pub const FEATURE_DIM: usize = 512;

/// Where one scene's inputs are.
#[derive(Debug, Clone)]
pub struct SceneSources {
    pub scene: String,
    /// `DATA/<scene>`: `sparse/0/`, `images/`, `language_features/`.
    pub data: PathBuf,
    /// `OUTPUTS/<scene>`: `point_cloud/iteration_<N>/point_cloud.ply`, `cameras.json`, `cfg_args`.
    pub output: PathBuf,
    /// `LABELS/<scene>`: `frame_XXXXX.json`.
    pub labels: PathBuf,
}

/// What validation found in one scene; `problems` non-empty means the scene is not imported.
#[derive(Debug, Clone, Default, Serialize)]
pub struct SceneReport {
    pub scene: String,
    /// Fatal: each names the file and what was expected.
    pub problems: Vec<String>,
    pub warnings: Vec<String>,
    pub iteration: Option<u32>,
    pub num_gaussians: Option<usize>,
    pub sh_degree: Option<u32>,
    /// `colmap (bin)`, `colmap (txt)` or `graphdeco cameras.json`.
    pub cameras_from: Option<String>,
    pub num_images: usize,
    /// Images of `DATA/<scene>/images/` whose size was read (the files are not copied), and
    /// those of another size than their camera.
    pub num_image_files: usize,
    pub num_image_size_mismatches: usize,
    /// COLMAP camera models and how many cameras use each.
    pub camera_models: BTreeMap<String, usize>,
    /// The images the lift reads (every image under `langsplat`, the unlabelled ones under `nrgs`).
    pub num_lifted_images: usize,
    pub num_features_present: usize,
    pub missing_features: Vec<String>,
    pub feature_dim: Option<usize>,
    /// Per level g = 1, 2, 3: masks (distinct `_s` indices) summed over the lifted images.
    pub masks_per_level: [usize; 3],
    pub num_label_frames: usize,
    /// Label frames of another size than their image (a uniform rescale within 1 %).
    pub num_rescaled_labels: usize,
    pub queries: Vec<String>,
    /// Queries without a row in the text embeddings (when a file was given or is in the store).
    pub missing_embeddings: Vec<String>,
    /// `(source file, path inside the scene's folder of the store)`.
    #[serde(skip)]
    pub files: Vec<(PathBuf, String)>,
    /// The `test.txt` to write.
    #[serde(skip)]
    pub test_txt: String,
}

fn display(path: &Path) -> String {
    path.display().to_string()
}

/// The iteration folders `point_cloud/iteration_<N>` that hold a `point_cloud.ply`, sorted.
fn iterations(output: &Path) -> Result<Vec<u32>, String> {
    let folder = output.join("point_cloud");
    let entries = std::fs::read_dir(&folder).map_err(|_| {
        format!(
            "{}: no point_cloud/ folder; expected a graphdeco 3DGS output folder with \
             point_cloud/iteration_<N>/point_cloud.ply",
            display(output)
        )
    })?;
    let mut found: Vec<u32> = entries
        .flatten()
        .filter_map(|entry| {
            let name = entry.file_name().into_string().ok()?;
            let n = name.strip_prefix("iteration_")?.parse().ok()?;
            entry.path().join("point_cloud.ply").is_file().then_some(n)
        })
        .collect();
    found.sort_unstable();
    if found.is_empty() {
        return Err(format!(
            "{}: no iteration_<N>/point_cloud.ply in it",
            display(&folder)
        ));
    }
    Ok(found)
}

/// `sh_degree`, `eval` and `resolution` of graphdeco's `cfg_args` (a Python `Namespace(...)`).
fn cfg_value<'a>(text: &'a str, key: &str) -> Option<&'a str> {
    let start = text.find(&format!("{key}="))? + key.len() + 1;
    let rest = &text[start..];
    let end = rest.find([',', ')']).unwrap_or(rest.len());
    Some(rest[..end].trim().trim_matches('\''))
}

/// A label file's frame: its stem (file name without `.json`).
fn label_files(folder: &Path) -> Result<Vec<(String, PathBuf)>, String> {
    let entries = std::fs::read_dir(folder).map_err(|error| {
        format!(
            "{}: cannot read the label folder ({error}); expected LABELS/<scene>/frame_XXXXX.json",
            display(folder)
        )
    })?;
    let mut files: Vec<(String, PathBuf)> = entries
        .flatten()
        .filter_map(|entry| {
            let path = entry.path();
            let stem = path
                .file_name()?
                .to_str()?
                .strip_suffix(".json")?
                .to_string();
            path.is_file().then_some((stem, path))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(format!(
            "{}: no label file (frame_XXXXX.json) in it",
            display(folder)
        ));
    }
    Ok(files)
}

/// Reads the size of each camera's image in `images/` (the header only) and warns, naming
/// the first, when some differ from their camera's: LangSplat's `_s` maps are made at the
/// image's size and the lift requires the camera's. An absent folder is only noted.
fn check_image_sizes(folder: &Path, cameras: &[CameraRecord], report: &mut SceneReport) {
    let Ok(entries) = std::fs::read_dir(folder) else {
        report.warnings.push(format!(
            "{}: absent; image sizes not checked against the cameras",
            display(folder)
        ));
        return;
    };
    let files: Vec<PathBuf> = entries.flatten().map(|e| e.path()).collect();
    let mut first = None;
    for camera in cameras {
        let Some(path) = files
            .iter()
            .find(|path| path.file_stem().and_then(|s| s.to_str()) == Some(camera.name.as_str()))
        else {
            continue;
        };
        let Ok(size) = imagesize::size(path) else {
            report.warnings.push(format!(
                "{}: not an image whose size can be read",
                display(path)
            ));
            continue;
        };
        report.num_image_files += 1;
        if (size.width, size.height) != (camera.width as usize, camera.height as usize) {
            report.num_image_size_mismatches += 1;
            first.get_or_insert(format!(
                "{}: {}×{}, but its camera is {}×{}",
                display(path),
                size.width,
                size.height,
                camera.width,
                camera.height
            ));
        }
    }
    if let Some(first) = first {
        report.warnings.push(format!(
            "{} of {} images are not their camera's size (e.g. {first}); the features must be \
             at the camera's size",
            report.num_image_size_mismatches, report.num_image_files
        ));
    }
}

/// Validates one scene. `queries_known` is the text embeddings' query set when one is known.
pub fn validate_scene(
    sources: &SceneSources,
    iteration: Option<u32>,
    protocol: Protocol,
    queries_known: Option<&HashSet<String>>,
) -> SceneReport {
    let mut report = SceneReport {
        scene: sources.scene.clone(),
        ..Default::default()
    };
    if let Err(problem) = validate_into(sources, iteration, protocol, queries_known, &mut report) {
        report.problems.push(problem);
    }
    report
}

fn validate_into(
    sources: &SceneSources,
    iteration: Option<u32>,
    protocol: Protocol,
    queries_known: Option<&HashSet<String>>,
    report: &mut SceneReport,
) -> Result<(), String> {
    // The trained Gaussians.
    let found = iterations(&sources.output)?;
    let chosen = match iteration {
        Some(n) if found.contains(&n) => n,
        Some(n) => {
            return Err(format!(
                "{}: no iteration_{n}/point_cloud.ply; the folder has iterations {found:?}",
                display(&sources.output.join("point_cloud"))
            ));
        }
        None => *found.last().unwrap_or(&0),
    };
    report.iteration = Some(chosen);
    let ply = sources
        .output
        .join(format!("point_cloud/iteration_{chosen}/point_cloud.ply"));
    let ply_name = display(&ply);
    let bytes = read_file(&ply).map_err(|e| e.to_string())?;
    let cloud =
        crate::formats::ply::read_gaussian_ply(&bytes, &ply_name).map_err(|e| e.to_string())?;
    drop(bytes);
    check_finite(&cloud, &ply_name).map_err(|e| e.to_string())?;
    report.num_gaussians = Some(cloud.len());
    report.sh_degree = Some(cloud.sh_degree);
    drop(cloud);
    report.files.push((ply, "point_cloud.ply".into()));
    let cfg = sources.output.join("cfg_args");
    if let Ok(text) = std::fs::read_to_string(&cfg) {
        if let Some(degree) = cfg_value(&text, "sh_degree").and_then(|d| d.parse::<u32>().ok())
            && Some(degree) != report.sh_degree
        {
            report.warnings.push(format!(
                "{}: sh_degree={degree}, but the PLY has degree {}",
                display(&cfg),
                report.sh_degree.unwrap_or_default()
            ));
        }
        if cfg_value(&text, "eval") == Some("True") {
            report.warnings.push(format!(
                "{}: eval=True: 3DGS held out every 8th image from its training; the \
                 Gaussians never saw those views",
                display(&cfg)
            ));
        }
    }

    // The labelled frames decide the splits under protocol nrgs.
    let labels = label_files(&sources.labels)?;
    let test_names: HashSet<String> = match protocol {
        Protocol::Nrgs => labels.iter().map(|(stem, _)| stem.clone()).collect(),
        Protocol::Langsplat => HashSet::new(),
    };

    // The cameras: COLMAP first, a graphdeco cameras.json compared with it or used alone.
    let principal_point = IngestParams::default().principal_point;
    let sparse = sources.data.join("sparse/0");
    let colmap_model = colmap::read_model_folder(&sparse).map_err(|e| e.to_string())?;
    let graphdeco_path = sources.output.join("cameras.json");
    let name = display(&graphdeco_path);
    let graphdeco = if graphdeco_path.is_file() {
        let bytes = read_file(&graphdeco_path).map_err(|e| e.to_string())?;
        match CamerasJsonForm::of(&bytes, &name).map_err(|e| e.to_string())? {
            CamerasJsonForm::Graphdeco => Some(
                read_graphdeco_cameras(&bytes, &name, &test_names).map_err(|e| e.to_string())?,
            ),
            CamerasJsonForm::Nrgs => {
                return Err(format!(
                    "{name}: holds our camera records, not graphdeco's list; expected the \
                     cameras.json that graphdeco 3DGS writes into its output folder"
                ));
            }
        }
    } else {
        None
    };
    let cameras: Vec<CameraRecord> = match (&colmap_model, graphdeco) {
        (Some((cameras, images, format)), graphdeco) => {
            for camera in &cameras.cameras {
                *report
                    .camera_models
                    .entry(camera.model.name().to_string())
                    .or_default() += 1;
                let ignored = match camera.model {
                    CameraModel::SimpleRadial | CameraModel::Radial | CameraModel::Opencv => {
                        Some(&camera.params[3.min(camera.params.len())..])
                    }
                    _ => None,
                };
                if let Some(distortion) = ignored {
                    report.warnings.push(format!(
                        "{}: camera {} is {}: its distortion {distortion:?} is ignored (the \
                         rasterizer is a pinhole one, as 3DGS's and LangSplat's are)",
                        cameras.file,
                        camera.id,
                        camera.model.name()
                    ));
                }
            }
            let records = colmap::colmap_cameras(cameras, images, principal_point, &test_names)
                .map_err(|e| e.to_string())?;
            if let Some(warning) = graphdeco.and_then(|graphdeco| {
                disagreement_with_colmap(&records, &graphdeco, &images.file, &name)
            }) {
                report.warnings.push(warning);
            }
            report.cameras_from = Some(format!("colmap ({})", format.extension()));
            for file in ["cameras", "images"] {
                let name = format!("{file}.{}", format.extension());
                report
                    .files
                    .push((sparse.join(&name), format!("sparse/0/{name}")));
            }
            records
        }
        (None, Some(graphdeco)) => {
            report.cameras_from = Some("graphdeco cameras.json".into());
            report
                .files
                .push((graphdeco_path.clone(), "cameras.json".into()));
            graphdeco
        }
        (None, None) => {
            return Err(format!(
                "{}: no COLMAP model (sparse/0/cameras.bin or .txt) and no {name}; expected \
                 one of them",
                display(&sources.data),
            ));
        }
    };
    report.num_images = cameras.len();
    check_image_sizes(&sources.data.join("images"), &cameras, report);

    // Labels: each must name an image of the model, at its size or a uniform rescale.
    let mut queries = BTreeSet::new();
    for (stem, path) in &labels {
        let name = display(path);
        let bytes = read_file(path).map_err(|e| e.to_string())?;
        let label = read_lerf_labels(&bytes, &name).map_err(|e| e.to_string())?;
        let Some(camera) = cameras.iter().find(|camera| &camera.name == stem) else {
            let examples: Vec<&str> = cameras.iter().take(3).map(|c| c.name.as_str()).collect();
            return Err(format!(
                "{name}: no image of the COLMAP model is named {stem:?}; expected a label of \
                 one of its images (e.g. {examples:?})"
            ));
        };
        let (_, rescaled) = camera_for_label(camera, &label).map_err(|e| e.to_string())?;
        report.num_rescaled_labels += usize::from(rescaled);
        queries.extend(label.categories().into_iter().map(str::to_string));
        report
            .files
            .push((path.clone(), format!("label/{stem}.json")));
    }
    report.num_label_frames = labels.len();
    report.queries = queries.into_iter().collect();
    if let Some(known) = queries_known {
        report.missing_embeddings = report
            .queries
            .iter()
            .filter(|query| !known.contains(*query))
            .cloned()
            .collect();
        if !report.missing_embeddings.is_empty() {
            return Err(format!(
                "the text embeddings lack {} of the scene's {} queries: {:?}; make them with \
                 scripts/text_embeddings.py over the same label folder",
                report.missing_embeddings.len(),
                report.queries.len(),
                report.missing_embeddings
            ));
        }
    }

    // Features of every image the lift reads.
    let lifted: Vec<&CameraRecord> = cameras
        .iter()
        .filter(|camera| camera.split == Split::Train)
        .collect();
    report.num_lifted_images = lifted.len();
    let features_dir = sources.data.join("language_features");
    let checked: Vec<Result<[usize; 3], (bool, String)>> = lifted
        .par_iter()
        .map(|camera| {
            let (f_name, s_name) = feature_file_names(&camera.name);
            let (f_path, s_path) = (features_dir.join(&f_name), features_dir.join(&s_name));
            if !f_path.is_file() || !s_path.is_file() {
                let missing = if f_path.is_file() { s_path } else { f_path };
                return Err((true, display(&missing)));
            }
            let read = || -> Result<[usize; 3], FormatError> {
                let f_bytes = read_file(&f_path)?;
                let s_bytes = read_file(&s_path)?;
                let features = read_language_features(
                    &f_bytes,
                    &display(&f_path),
                    &s_bytes,
                    &display(&s_path),
                    FEATURE_DIM,
                )?;
                features.expect_size(camera.width, camera.height)?;
                Ok(features.segments.each_ref().map(|level| {
                    level
                        .iter()
                        .filter(|&&index| index >= 0)
                        .collect::<HashSet<_>>()
                        .len()
                }))
            };
            read().map_err(|error| (false, error.to_string()))
        })
        .collect();
    let mut first_bad = None;
    for (camera, result) in lifted.iter().zip(checked) {
        match result {
            Ok(masks) => {
                report.num_features_present += 1;
                for (total, count) in report.masks_per_level.iter_mut().zip(masks) {
                    *total += count;
                }
                let (f_name, s_name) = feature_file_names(&camera.name);
                for name in [f_name, s_name] {
                    report.files.push((
                        features_dir.join(&name),
                        format!("language_features/{name}"),
                    ));
                }
            }
            Err((true, missing)) => report.missing_features.push(missing),
            Err((false, problem)) => {
                first_bad.get_or_insert(problem);
            }
        }
    }
    if report.num_features_present > 0 {
        report.feature_dim = Some(FEATURE_DIM);
    }
    if let Some(problem) = first_bad {
        return Err(problem);
    }
    if let Some(first) = report.missing_features.first() {
        return Err(format!(
            "{first}: missing ({} of the {} images the lift reads have no features); expected \
             LangSplat's <stem>_f.npy and <stem>_s.npy for each",
            report.missing_features.len(),
            report.num_lifted_images
        ));
    }
    let mut test_list: Vec<&String> = test_names.iter().collect();
    test_list.sort();
    report.test_txt = match protocol {
        Protocol::Nrgs => {
            let mut text = String::from(
                "# protocol nrgs: the labelled frames, held out of the lift and scored\n",
            );
            for name in test_list {
                text.push_str(name);
                text.push('\n');
            }
            text
        }
        Protocol::Langsplat => {
            "# protocol langsplat: every image is lifted; the labelled frames are scored\n".into()
        }
    };
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::cfg_value;

    #[test]
    fn cfg_args_values_are_read() {
        let text = "Namespace(data_device='cuda', eval=False, images='images', \
                    model_path='./output/ramen', resolution=-1, sh_degree=3, \
                    source_path='/data/lerf_ovs/ramen', white_background=False)";
        assert_eq!(cfg_value(text, "sh_degree"), Some("3"));
        assert_eq!(cfg_value(text, "eval"), Some("False"));
        assert_eq!(cfg_value(text, "source_path"), Some("/data/lerf_ovs/ramen"));
        assert_eq!(cfg_value(text, "white_background"), Some("False"));
        assert_eq!(cfg_value(text, "missing"), None);
    }
}
