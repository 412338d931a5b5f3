//! `nrgs-worker inspect PATH [--json]`: tells a user what a file holds.

use crate::formats::{self, FormatError};
use anyhow::{Context, Result, bail};
use serde_json::{Value, json};
use std::path::Path;

/// Describes a file as JSON; the text output is a rendering of the same value.
pub fn describe(path: &Path) -> Result<Value> {
    let file = path.display().to_string();
    let bytes = formats::read_file(path)?;
    let extension = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or_default()
        .to_ascii_lowercase();
    Ok(match extension.as_str() {
        "ply" => describe_ply(&bytes, &file)?,
        "npy" => {
            let array = formats::npy::read_npy(&bytes, &file)?;
            json!({"kind": "npy", "file": file, "shape": array.shape, "dtype": array.dtype_name()})
        }
        "npz" => {
            let arrays = formats::npy::read_npz(&bytes, &file)?;
            let arrays: Vec<Value> = arrays
                .iter()
                .map(|(name, array)| {
                    let mut entry =
                        json!({"name": name, "shape": array.shape, "dtype": array.dtype_name()});
                    if let Some(value) = array.scalar_i64() {
                        entry["value"] = json!(value);
                    }
                    entry
                })
                .collect();
            json!({"kind": "npz", "file": file, "arrays": arrays})
        }
        "json" => describe_json(&bytes, &file)?,
        "parquet" => describe_parquet(bytes, &file)?,
        other => bail!(
            "{file}: cannot inspect files of type {other:?}; expected .ply, .npy, .npz, .json or .parquet"
        ),
    })
}

fn describe_ply(bytes: &[u8], file: &str) -> Result<Value> {
    let info = formats::ply::read_ply_info(bytes, file)?;
    let properties: Vec<Value> = info
        .vertex_properties
        .iter()
        .map(|p| json!(format!("{} {}", p.type_name, p.name)))
        .collect();
    let mut value = json!({
        "kind": "ply",
        "file": file,
        "format": format!("{:?}", info.format),
        "num_gaussians": info.num_vertices,
        "elements": info.elements,
        "sh_degree": info.sh_degree,
        "properties": properties,
    });
    if info.is_playcanvas_compressed {
        value["note"] = json!("PlayCanvas compressed PLY: not readable as 3DGS Gaussians");
        return Ok(value);
    }
    let cloud = formats::ply::read_gaussian_ply(bytes, file)?;
    // JSON has no NaN: a non-finite value would print as null. Count them instead, describe
    // the finite Gaussians, and say that ingest refuses the file.
    let finite: Vec<bool> = (0..cloud.len())
        .map(|i| cloud.attributes_finite(i))
        .collect();
    let num_bad = finite.iter().filter(|&&ok| !ok).count();
    let positions: Vec<[f32; 3]> = (0..cloud.len())
        .filter(|&i| finite[i])
        .map(|i| cloud.positions[i])
        .collect();
    if let Some((low, high)) = crate::gaussians::bounding_box(&positions) {
        value["bounding_box"] = json!({"min": low, "max": high});
    }
    let opacities = cloud.activate().opacities;
    let finite_opacities: Vec<f64> = (0..opacities.len())
        .filter(|&i| finite[i])
        .map(|i| f64::from(opacities[i]))
        .collect();
    if !finite_opacities.is_empty() {
        let mean = finite_opacities.iter().sum::<f64>() / finite_opacities.len() as f64;
        value["mean_opacity"] = json!(mean);
    }
    if num_bad > 0 {
        let first = finite.iter().position(|&ok| !ok).unwrap_or_default();
        value["num_non_finite"] = json!(num_bad);
        value["warnings"] = json!([format!(
            "{num_bad} of {} gaussians have NaN or infinite attributes (the first is gaussian \
             {first}); the bounding box and mean opacity are of the others, and ingest refuses \
             the file",
            cloud.len()
        )]);
    }
    Ok(value)
}

fn describe_json(bytes: &[u8], file: &str) -> Result<Value> {
    let raw: Value = serde_json::from_slice(bytes)
        .map_err(|e| FormatError::new(file, format!("not valid JSON: {e}")))?;
    if raw.get("info").is_some() && raw.get("objects").is_some() {
        let labels = formats::lerf_labels::read_lerf_labels(bytes, file)?;
        let categories: Vec<Value> = labels
            .categories()
            .into_iter()
            .map(|category| {
                let mask = labels.category_mask(category);
                let boxes: Vec<Value> = labels
                    .category_bboxes(category)
                    .iter()
                    .map(|b| json!([b.x_min, b.y_min, b.x_max, b.y_max]))
                    .collect();
                json!({
                    "category": category,
                    "num_objects": labels.objects.iter().filter(|o| o.category == category).count(),
                    "bboxes": boxes,
                    "mask_pixels": mask.iter().filter(|&&m| m != 0).count(),
                })
            })
            .collect();
        return Ok(json!({
            "kind": "lerf_labels",
            "file": file,
            "image": labels.image_name,
            "width": labels.width,
            "height": labels.height,
            "categories": categories,
        }));
    }
    use formats::graphdeco_cameras::{CamerasJsonForm, read_graphdeco_cameras};
    let form = CamerasJsonForm::of(bytes, file).ok();
    if let Some(form) = form {
        let cameras = match form {
            CamerasJsonForm::Nrgs => formats::cameras_json::read_cameras_json(bytes, file)?.cameras,
            CamerasJsonForm::Graphdeco => read_graphdeco_cameras(bytes, file, &Default::default())?,
        };
        let train = cameras
            .iter()
            .filter(|c| c.split == nrgs_schemas::Split::Train)
            .count();
        let sizes: std::collections::BTreeSet<(u32, u32)> =
            cameras.iter().map(|c| (c.width, c.height)).collect();
        let mut value = json!({
            "kind": "cameras",
            "form": form.describe(),
            "file": file,
            "num_cameras": cameras.len(),
            "num_train": train,
            "num_test": cameras.len() - train,
            "sizes": sizes.into_iter().map(|(w, h)| format!("{w}x{h}")).collect::<Vec<_>>(),
        });
        if form == CamerasJsonForm::Graphdeco {
            value["note"] = json!(
                "graphdeco's file has no splits (ingest takes them from test.txt) and no \
                 principal point (the image centre is used)"
            );
        }
        return Ok(value);
    }
    if raw.get("schema_version").is_some() && raw.get("location").is_some() {
        let manifest: nrgs_schemas::Manifest = serde_json::from_value(raw)
            .map_err(|e| FormatError::new(file, format!("not a valid manifest: {e}")))?;
        let mut sets: std::collections::BTreeMap<&str, (usize, u64, u64)> = Default::default();
        for shard in &manifest.shards {
            let entry = sets.entry(shard.set.as_str()).or_default();
            entry.0 += 1;
            entry.1 += shard.num_rows;
            entry.2 += shard.size_bytes;
        }
        let sets: Vec<Value> = sets
            .into_iter()
            .map(|(set, (shards, rows, bytes))| json!({"set": set, "shards": shards, "rows": rows, "bytes": bytes}))
            .collect();
        return Ok(json!({
            "kind": "manifest",
            "file": file,
            "artifact": manifest.location.prefix(),
            "stage": manifest.stage,
            "committed_at": manifest.committed_at,
            "producing_job": manifest.producing_job,
            "inputs": manifest.inputs,
            "dataset_files": local_dataset_files(file, &manifest),
            "shard_sets": sets,
            "files": manifest.files.iter().map(|f| json!({"name": f.name, "bytes": f.size_bytes})).collect::<Vec<_>>(),
            "summary": manifest.summary,
        }));
    }
    bail!(
        "{file}: a JSON file this tool does not know; expected LERF-OVS labels (info, objects), camera records ({{cameras: […]}}), a graphdeco 3DGS cameras.json ([{{img_name, position, rotation, …}}]) or an artifact manifest"
    )
}

/// The dataset files a manifest's stage read (its `dataset_files.json`), read from the local
/// folder store the manifest file sits in; `null` when the artifact has no such file, a note
/// when the manifest is not in a folder store's layout or the file cannot be read.
fn local_dataset_files(file: &str, manifest: &nrgs_schemas::Manifest) -> Value {
    use nrgs_schemas::artifact::{DATASET_FILES_NAME, DatasetFile};
    let Some(entry) = manifest.file(DATASET_FILES_NAME) else {
        return Value::Null;
    };
    let manifest_key = manifest.location.manifest_key();
    let Some(root) = file.strip_suffix(&manifest_key) else {
        return json!(format!(
            "in {} (this manifest is not at {manifest_key} of a folder store)",
            entry.key
        ));
    };
    let path = Path::new(root).join(&entry.key);
    let listing = std::fs::read(&path)
        .map_err(|e| e.to_string())
        .and_then(|bytes| {
            serde_json::from_slice::<Vec<DatasetFile>>(&bytes).map_err(|e| e.to_string())
        });
    match listing {
        Ok(files) => files
            .iter()
            .map(|f| json!({"path": f.path, "bytes": f.size_bytes, "version": f.version}))
            .collect(),
        Err(error) => json!(format!("{}: {error}", path.display())),
    }
}

fn describe_parquet(bytes: Vec<u8>, file: &str) -> Result<Value> {
    let builder = nrgs_store::shards::open_parquet(bytes::Bytes::from(bytes))
        .map_err(|e| FormatError::new(file, e))?;
    let metadata = builder.metadata().clone();
    let schema = builder.schema().clone();
    let fields: Vec<Value> = schema
        .fields()
        .iter()
        .map(|f| json!({"name": f.name(), "type": f.data_type().to_string()}))
        .collect();
    let compression = metadata
        .row_groups()
        .first()
        .and_then(|rg| rg.columns().first())
        .map(|c| c.compression().to_string());
    let kind = schema
        .metadata()
        .get(nrgs_schemas::arrow::SHARD_KIND_METADATA_KEY)
        .cloned();
    Ok(json!({
        "kind": "parquet",
        "file": file,
        "shard_kind": kind,
        "num_rows": metadata.file_metadata().num_rows(),
        "num_row_groups": metadata.num_row_groups(),
        "compression": compression,
        "fields": fields,
    }))
}

/// Prints a description as indented `key: value` lines.
pub fn print_text(value: &Value) {
    fn print(value: &Value, indent: usize) {
        let pad = " ".repeat(indent);
        match value {
            Value::Object(map) => {
                for (key, item) in map {
                    match item {
                        Value::Object(_) => {
                            println!("{pad}{key}:");
                            print(item, indent + 2);
                        }
                        Value::Array(items) if items.iter().any(|i| i.is_object()) => {
                            println!("{pad}{key}:");
                            for entry in items {
                                println!("{pad}  -");
                                print(entry, indent + 4);
                            }
                        }
                        other => println!("{pad}{key}: {}", compact(other)),
                    }
                }
            }
            other => println!("{pad}{}", compact(other)),
        }
    }
    fn compact(value: &Value) -> String {
        match value {
            Value::String(text) => text.clone(),
            other => other.to_string(),
        }
    }
    print(value, 0);
}

/// The `inspect` command.
pub fn run(path: &Path, as_json: bool) -> Result<()> {
    let value = describe(path).with_context(|| format!("inspect {}", path.display()))?;
    for warning in value["warnings"].as_array().into_iter().flatten() {
        eprintln!(
            "warning: {}: {}",
            path.display(),
            warning.as_str().unwrap_or_default()
        );
    }
    if as_json {
        println!("{}", serde_json::to_string_pretty(&value)?);
    } else {
        print_text(&value);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nrgs_schemas::artifact::{
        ArtifactKind, ArtifactLocation, CacheKey, DATASET_FILES_NAME, FileEntry,
        MANIFEST_SCHEMA_VERSION,
    };
    use nrgs_schemas::{DatasetName, Manifest, SceneName, Stage};

    /// `inspect` of a manifest in a folder store lists the dataset files its stage read, from
    /// the artifact's `dataset_files.json`; elsewhere it says where they are.
    #[test]
    fn a_manifest_in_a_folder_store_shows_the_dataset_files_it_was_made_from() {
        let root = tempfile::tempdir().unwrap();
        let location = ArtifactLocation {
            dataset: DatasetName::new("d").unwrap(),
            scene: SceneName::new("s").unwrap(),
            kind: ArtifactKind::Gaussians,
            cache_key: CacheKey::try_from("a".repeat(64)).unwrap(),
        };
        let key = format!(
            "{}/files/{DATASET_FILES_NAME}",
            location.attempt_prefix("x")
        );
        let listing = br#"[{"path": "point_cloud.ply", "size_bytes": 12, "version": "e1"}]"#;
        let path = root.path().join(&key);
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, listing).unwrap();
        let manifest = Manifest {
            schema_version: MANIFEST_SCHEMA_VERSION,
            location: location.clone(),
            stage: Stage::Ingest,
            code_version: 1,
            params: json!({}),
            inputs: vec![],
            producing_job: None,
            attempt_id: "x".into(),
            committed_at: "2026-12-24T00:00:00Z".into(),
            shards: vec![],
            files: vec![FileEntry {
                name: DATASET_FILES_NAME.into(),
                key: key.clone(),
                size_bytes: listing.len() as u64,
                sha256: String::new(),
            }],
            summary: json!({}),
        };
        let file = format!("{}/{}", root.path().display(), location.manifest_key());
        assert_eq!(
            local_dataset_files(&file, &manifest),
            json!([{"path": "point_cloud.ply", "bytes": 12, "version": "e1"}])
        );
        let elsewhere = local_dataset_files("/tmp/copied/manifest.json", &manifest);
        assert!(elsewhere.as_str().unwrap().contains(&key), "{elsewhere}");
        let none = Manifest {
            files: vec![],
            ..manifest
        };
        assert_eq!(local_dataset_files(&file, &none), Value::Null);
    }
}
