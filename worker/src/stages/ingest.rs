//! The ingest stage: read a scene laid out as in docs/store.md §Dataset files from the store
//! (`datasets/<dataset>/<scene>/point_cloud.ply`, `cameras.json` or `sparse/0/…`, `test.txt`)
//! and write the gaussians artifact: shards with ids, raw and activated attributes, and the
//! scene's cameras as `cameras.json`, under one manifest.

use super::pipeline::{PipelineStage, StageJob, run_stage};
use super::{StageContext, StageError};
use crate::formats::FormatError;
use crate::gaussians::GaussianCloud;
use arrow_array::builder::{Float32Builder, ListBuilder};
use arrow_array::{Array, ArrayRef, Float32Array, RecordBatch, UInt32Array};
use bytes::Bytes;
use nrgs_schemas::api::{InputRole, StageParams};
use nrgs_schemas::arrow::gaussians_schema;
use nrgs_schemas::artifact::{Manifest, dataset_file_key};
use nrgs_schemas::limits::quote;
use nrgs_schemas::stage::IngestParams;
use nrgs_schemas::{CameraRecord, CamerasFile, DatasetName, SceneName, Split, Stage};
use nrgs_store::Store;
use nrgs_store::artifact::{ArtifactWriter, CommitDetails, read_artifact_file};
use nrgs_store::columns::{fixed_list_f32, read_fixed_list_f32};
use nrgs_store::shards::for_each_batch;
use std::collections::HashSet;
use std::sync::Arc;

/// The shard set of the gaussians artifact.
pub const GAUSSIANS_SET: &str = "gaussians";
/// The cameras file of the gaussians artifact.
pub const CAMERAS_FILE: &str = "cameras.json";

/// Rows per record batch when writing.
const WRITE_BATCH_ROWS: usize = 65_536;

/// The ingest stage: reads the scene's files, no artifact.
pub struct Ingest;

impl PipelineStage for Ingest {
    const STAGE: Stage = Stage::Ingest;
    const INPUTS: &'static [InputRole] = &[];
    type Params = IngestParams;

    fn params(params: &StageParams) -> Option<&IngestParams> {
        match params {
            StageParams::Ingest(params) => Some(params),
            _ => None,
        }
    }

    fn job_params(params: &IngestParams) -> StageParams {
        StageParams::Ingest(params.clone())
    }

    fn check(params: &IngestParams) -> Result<(), StageError> {
        params.validate().map_err(StageError::BadInput)
    }

    async fn produce(
        ctx: &StageContext,
        job: &StageJob<'_, IngestParams>,
    ) -> Result<Manifest, StageError> {
        produce_gaussians(ctx, job).await
    }
}

async fn get_optional(store: &Store, key: &str) -> Result<Option<Bytes>, StageError> {
    match store.get(key).await {
        Ok(bytes) => Ok(Some(bytes)),
        Err(nrgs_store::StoreError::NotFound { .. }) => Ok(None),
        Err(error) => Err(error.into()),
    }
}

/// Test view stems from `test.txt`: one image name per line, extension optional, `#` comments.
pub fn parse_test_list(text: &str) -> HashSet<String> {
    text.lines()
        .map(|line| line.split('#').next().unwrap_or_default().trim())
        .filter(|line| !line.is_empty())
        .map(|line| {
            let name = line.rsplit('/').next().unwrap_or(line);
            match name.rsplit_once('.') {
                Some((stem, _)) if !stem.is_empty() => stem.to_string(),
                _ => name.to_string(),
            }
        })
        .collect()
}

/// Refuses a `test.txt` naming an image the reconstruction does not have: a typo there would
/// otherwise move a labelled view into the lift's training views without a word.
pub fn check_test_names(
    test_names: &HashSet<String>,
    cameras: &[CameraRecord],
    file: &str,
) -> Result<(), StageError> {
    let mut unknown: Vec<&str> = test_names
        .iter()
        .filter(|name| !cameras.iter().any(|camera| &camera.name == *name))
        .map(String::as_str)
        .collect();
    if unknown.is_empty() {
        return Ok(());
    }
    unknown.sort_unstable();
    let shown: Vec<String> = unknown.iter().take(5).map(|n| quote(n)).collect();
    let examples: Vec<String> = cameras.iter().take(3).map(|c| quote(&c.name)).collect();
    Err(StageError::bad_input(format!(
        "{file}: {} of its {} names match no image of the reconstruction ({}{}); expected \
         image names such as {}",
        unknown.len(),
        test_names.len(),
        shown.join(", "),
        if unknown.len() > 5 { ", …" } else { "" },
        examples.join(", ")
    )))
}

/// The dataset file of our own camera form (docs/protocol.md §2).
pub const CAMERA_RECORDS_FILE: &str = "nrgs_cameras.json";

/// Reads the scene's cameras, first found wins:
/// 1. `nrgs_cameras.json`, or `cameras.json` in our form: splits as given;
/// 2. COLMAP `sparse/0/{cameras,images}.bin` (or `.txt`) with the splits of `test.txt`; a
///    graphdeco `cameras.json` beside it is compared and a warning names the worst camera
///    when they differ by more than
///    [`CAMERA_FORMS_TOLERANCE`](crate::formats::graphdeco_cameras::CAMERA_FORMS_TOLERANCE)
///    (COLMAP is the source of truth);
/// 3. a graphdeco `cameras.json` (a 3DGS output folder's) with the splits of `test.txt`.
///
/// A `cameras.json` of neither form is refused, naming both.
pub async fn load_scene_cameras(
    store: &Store,
    dataset: &DatasetName,
    scene: &SceneName,
    params: &IngestParams,
) -> Result<Vec<CameraRecord>, StageError> {
    use crate::formats::cameras_json::read_cameras_json;
    use crate::formats::graphdeco_cameras::{
        CamerasJsonForm, disagreement_with_colmap, read_graphdeco_cameras,
    };
    let key = |relative: &str| dataset_file_key(dataset, scene, relative);
    let ours_key = key(CAMERA_RECORDS_FILE);
    if let Some(bytes) = get_optional(store, &ours_key).await? {
        if CamerasJsonForm::of(&bytes, &ours_key)? != CamerasJsonForm::Nrgs {
            return Err(StageError::bad_input(format!(
                "{ours_key}: holds a graphdeco 3DGS camera list; expected our form \
                 {{\"cameras\": [...]}} under this name (name a graphdeco file cameras.json)"
            )));
        }
        return Ok(read_cameras_json(&bytes, &ours_key)?.cameras);
    }
    let json_key = key("cameras.json");
    let json = match get_optional(store, &json_key).await? {
        Some(bytes) => Some((CamerasJsonForm::of(&bytes, &json_key)?, bytes)),
        None => None,
    };
    if let Some((CamerasJsonForm::Nrgs, bytes)) = &json {
        return Ok(read_cameras_json(bytes, &json_key)?.cameras);
    }
    let test_names = match get_optional(store, &key("test.txt")).await? {
        Some(bytes) => parse_test_list(&String::from_utf8_lossy(&bytes)),
        None => HashSet::new(),
    };
    let graphdeco = match &json {
        Some((_, bytes)) => Some(read_graphdeco_cameras(bytes, &json_key, &test_names)?),
        None => None,
    };
    use crate::formats::colmap;
    for format in colmap::ModelFormat::ALL {
        let cameras_key = key(&format!("sparse/0/cameras.{}", format.extension()));
        let images_key = key(&format!("sparse/0/images.{}", format.extension()));
        let Some(cameras_bytes) = get_optional(store, &cameras_key).await? else {
            continue;
        };
        let images_bytes = get_optional(store, &images_key).await?.ok_or_else(|| {
            StageError::bad_input(format!("{images_key}: missing; {cameras_key} needs it"))
        })?;
        let (cameras, images) = colmap::read_model(
            format,
            (&cameras_bytes, &cameras_key),
            (&images_bytes, &images_key),
        )?;
        let records =
            colmap::colmap_cameras(&cameras, &images, params.principal_point, &test_names)?;
        check_test_names(&test_names, &records, &key("test.txt"))?;
        if let Some(warning) = graphdeco.as_ref().and_then(|graphdeco| {
            disagreement_with_colmap(&records, graphdeco, &images_key, &json_key)
        }) {
            tracing::warn!("{warning}");
        }
        return Ok(records);
    }
    if let Some(records) = graphdeco {
        check_test_names(&test_names, &records, &key("test.txt"))?;
        return Ok(records);
    }
    Err(StageError::bad_input(format!(
        "{}: expected {CAMERA_RECORDS_FILE}, sparse/0/cameras.bin (or .txt) or a graphdeco \
         cameras.json for the scene",
        key("")
    )))
}

/// Refuses non-finite attributes, naming the file and the first bad Gaussian.
pub fn check_finite(cloud: &GaussianCloud, file: &str) -> Result<(), FormatError> {
    for index in 0..cloud.len() {
        if !cloud.attributes_finite(index) {
            return Err(FormatError::new(
                file,
                format!("gaussian {index} has a non-finite attribute (NaN or infinity)"),
            ));
        }
    }
    let rest = cloud.num_rest_coefficients();
    if let Some(position) = cloud.f_rest.iter().position(|v| !v.is_finite()) {
        return Err(FormatError::new(
            file,
            format!(
                "gaussian {} has a non-finite f_rest coefficient",
                position / rest.max(1)
            ),
        ));
    }
    Ok(())
}

/// The gaussians record batch of rows `start..end` of a cloud.
pub fn gaussians_batch(cloud: &GaussianCloud, start: usize, end: usize) -> RecordBatch {
    let flat3 =
        |rows: &[[f32; 3]]| fixed_list_f32(&rows.iter().flatten().copied().collect::<Vec<_>>(), 3);
    let flat4 =
        |rows: &[[f32; 4]]| fixed_list_f32(&rows.iter().flatten().copied().collect::<Vec<_>>(), 4);
    let rest = cloud.num_rest_coefficients();
    let mut f_rest =
        ListBuilder::new(Float32Builder::with_capacity((end - start) * rest)).with_field(Arc::new(
            arrow_schema::Field::new("item", arrow_schema::DataType::Float32, false),
        ));
    for index in start..end {
        f_rest
            .values()
            .append_slice(&cloud.f_rest[index * rest..(index + 1) * rest]);
        f_rest.append(true);
    }
    let range = start..end;
    let opacity: Vec<f32> = cloud.opacity_raw[range.clone()]
        .iter()
        .map(|&o| crate::gaussians::sigmoid(o))
        .collect();
    let scale: Vec<[f32; 3]> = cloud.scale_raw[range.clone()]
        .iter()
        .map(|s| s.map(f32::exp))
        .collect();
    let rotation: Vec<[f32; 4]> = cloud.rotation_raw[range.clone()]
        .iter()
        .map(|&q| crate::gaussians::normalize_quaternion(q))
        .collect();
    let rgb: Vec<[f32; 3]> = cloud.f_dc[range.clone()]
        .iter()
        .map(|c| c.map(|v| (0.5 + crate::gaussians::SH_C0 * v).max(0.0)))
        .collect();
    let columns: Vec<ArrayRef> = vec![
        Arc::new(UInt32Array::from_iter_values(start as u32..end as u32)),
        Arc::new(flat3(&cloud.positions[range.clone()])),
        Arc::new(flat3(&cloud.f_dc[range.clone()])),
        Arc::new(f_rest.finish()),
        Arc::new(Float32Array::from(
            cloud.opacity_raw[range.clone()].to_vec(),
        )),
        Arc::new(flat3(&cloud.scale_raw[range.clone()])),
        Arc::new(flat4(&cloud.rotation_raw[range])),
        Arc::new(Float32Array::from(opacity)),
        Arc::new(flat3(&scale)),
        Arc::new(flat4(&rotation)),
        Arc::new(flat3(&rgb)),
    ];
    RecordBatch::try_new(Arc::new(gaussians_schema()), columns)
        .expect("columns match the gaussians schema")
}

/// Runs ingest for one scene and returns the committed manifest (or the one already there).
pub async fn run_ingest(
    ctx: &StageContext,
    dataset: &DatasetName,
    scene: &SceneName,
    params: &IngestParams,
) -> Result<Manifest, StageError> {
    let job = StageJob::new::<Ingest>(dataset, scene, params, Vec::new(), None)?;
    run_stage::<Ingest>(ctx, &job).await
}

/// Reads the scene and commits its gaussians artifact at the job's output.
async fn produce_gaussians(
    ctx: &StageContext,
    job: &StageJob<'_, IngestParams>,
) -> Result<Manifest, StageError> {
    let (dataset, scene, params) = (job.dataset, job.scene, job.params);
    let location = job.output.clone();
    let ply_key = dataset_file_key(dataset, scene, "point_cloud.ply");
    let ply_bytes = get_optional(&ctx.store, &ply_key).await?.ok_or_else(|| {
        StageError::bad_input(format!(
            "{ply_key}: not found; the scene needs its 3DGS point_cloud.ply"
        ))
    })?;
    ctx.report(Stage::Ingest, 0, 3, "reading point_cloud.ply");
    let cloud = crate::formats::ply::read_gaussian_ply(&ply_bytes, &ply_key)?;
    drop(ply_bytes);
    check_finite(&cloud, &ply_key)?;
    if cloud.is_empty() {
        return Err(StageError::bad_input(format!(
            "{ply_key}: the PLY holds no Gaussians"
        )));
    }
    if u32::try_from(cloud.len()).is_err() {
        return Err(StageError::bad_input(format!(
            "{ply_key}: {} Gaussians exceed the u32 id range",
            cloud.len()
        )));
    }
    let cameras = load_scene_cameras(&ctx.store, dataset, scene, params).await?;
    if cameras.is_empty() {
        return Err(StageError::bad_input(format!(
            "scene {dataset}/{scene} has no cameras"
        )));
    }
    ctx.check_cancelled()?;

    let mut writer = ArtifactWriter::begin(&ctx.store, location);
    let outcome = async {
        ctx.report(
            Stage::Ingest,
            1,
            3,
            format!("writing {} gaussians", cloud.len()),
        );
        let mut shards = writer.shard_set(
            GAUSSIANS_SET,
            Arc::new(gaussians_schema()),
            u64::from(params.rows_per_shard),
        );
        for start in (0..cloud.len()).step_by(WRITE_BATCH_ROWS) {
            let end = (start + WRITE_BATCH_ROWS).min(cloud.len());
            shards.write(&gaussians_batch(&cloud, start, end)).await?;
        }
        writer.add_shards(shards.finish().await?);
        let cameras_json = serde_json::to_vec_pretty(&CamerasFile {
            cameras: cameras.clone(),
        })
        .expect("cameras serialize");
        writer
            .put_file(CAMERAS_FILE, Bytes::from(cameras_json))
            .await?;
        Ok::<_, StageError>(())
    }
    .await;
    if let Err(error) = outcome {
        let _ = writer.abort().await;
        return Err(error);
    }
    let (low, high) = cloud.bounding_box().unwrap_or_default();
    let num_test = cameras.iter().filter(|c| c.split == Split::Test).count();
    let summary = serde_json::json!({
        "num_gaussians": cloud.len(),
        "sh_degree": cloud.sh_degree,
        "bounding_box": [low, high],
        "num_cameras": cameras.len(),
        "num_train_views": cameras.len() - num_test,
        "num_test_views": num_test,
        "source": ply_key,
    });
    let outcome = writer
        .commit(CommitDetails {
            stage: Stage::Ingest,
            params: serde_json::to_value(params).expect("params serialize"),
            inputs: vec![],
            dataset_files: job.dataset_files.clone(),
            producing_job: ctx.producing_job.clone(),
            summary,
        })
        .await?;
    ctx.report(Stage::Ingest, 3, 3, "committed");
    Ok(outcome.manifest().clone())
}

/// Reads the gaussians artifact back: the cloud (raw values) and the cameras.
pub async fn load_gaussians(
    store: &Store,
    manifest: &Manifest,
) -> Result<(GaussianCloud, Vec<CameraRecord>), StageError> {
    let num_rows = manifest.num_rows_of(GAUSSIANS_SET) as usize;
    let mut cloud = GaussianCloud {
        positions: Vec::with_capacity(num_rows),
        f_dc: Vec::with_capacity(num_rows),
        sh_degree: manifest.summary["sh_degree"].as_u64().unwrap_or(0) as u32,
        ..Default::default()
    };
    let schema = gaussians_schema();
    for_each_batch(
        store,
        manifest.shards_of(GAUSSIANS_SET),
        Some(&schema),
        |_, batch| {
            let column = |name: &str, size: usize| {
                read_fixed_list_f32(
                    batch.column_by_name(name).expect("schema checked"),
                    Some(size),
                )
                .map_err(|problem| nrgs_store::StoreError::Corrupt {
                    key: format!("{} column {name}", manifest.location.prefix()),
                    problem,
                })
            };
            let as3 = |v: Vec<f32>| {
                v.chunks_exact(3)
                    .map(|c| [c[0], c[1], c[2]])
                    .collect::<Vec<_>>()
            };
            cloud.positions.extend(as3(column("position", 3)?));
            cloud.f_dc.extend(as3(column("f_dc", 3)?));
            cloud.scale_raw.extend(as3(column("scale_raw", 3)?));
            cloud.rotation_raw.extend(
                column("rotation_raw", 4)?
                    .chunks_exact(4)
                    .map(|c| [c[0], c[1], c[2], c[3]]),
            );
            let opacity = batch.column_by_name("opacity_raw").expect("schema checked");
            let opacity = opacity
                .as_any()
                .downcast_ref::<Float32Array>()
                .expect("schema checked");
            cloud.opacity_raw.extend(opacity.values().iter().copied());
            let f_rest = batch.column_by_name("f_rest").expect("schema checked");
            let f_rest = f_rest
                .as_any()
                .downcast_ref::<arrow_array::ListArray>()
                .expect("schema checked");
            let values = f_rest
                .values()
                .as_any()
                .downcast_ref::<Float32Array>()
                .expect("schema checked");
            let offsets = f_rest.value_offsets();
            cloud.f_rest.extend_from_slice(
                &values.values()[offsets[0] as usize..offsets[f_rest.len()] as usize],
            );
            Ok(())
        },
    )
    .await?;
    let cameras_bytes = read_artifact_file(store, manifest, CAMERAS_FILE).await?;
    let cameras: CamerasFile = serde_json::from_slice(&cameras_bytes).map_err(|error| {
        StageError::bad_input(format!("{}: {error}", manifest.location.prefix()))
    })?;
    Ok((cloud, cameras.cameras))
}
