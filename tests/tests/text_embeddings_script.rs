//! `scripts/text_embeddings.py` writes the text-embeddings file the worker's evaluate stage
//! reads: run as a real process on LERF-OVS-shaped label files, its output must pass the
//! worker's own reader (`read_text_embeddings`). Only the deterministic stand-in encoder runs
//! here (open_clip cannot download weights on these machines).
//!
//! Runs wherever `python3 -c "import pyarrow, numpy"` works; `.ci/run` installs both, and
//! under `CI=true` a missing one is a failure, not a skip. The real label files of
//! `../shared/data/lerf_ovs_labels` are used where that folder exists (skipped otherwise).

use bytes::Bytes;
use nrgs_schemas::stage::CANONICAL_NEGATIVES;
use nrgs_worker::formats::lerf_labels::read_lerf_labels;
use nrgs_worker::formats::text_embeddings::{TextEmbeddings, read_text_embeddings};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::Compression;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const SCRIPT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../scripts/text_embeddings.py");
const DIM: usize = 512;
const FILE_NAME: &str = "text_embeddings.parquet";

fn importable(module: &str) -> bool {
    Command::new("python3")
        .args(["-c", &format!("import {module}")])
        .status()
        .map(|status| status.success())
        .unwrap_or(false)
}

/// Runs the script with the stand-in encoder on `labels`, writing `out`.
fn standin_to(labels: &Path, out: &Path) -> Output {
    run_script(&[
        "--labels",
        path_str(labels),
        "--encoder",
        "standin",
        "--out",
        path_str(out),
    ])
}

/// Runs the script with `args`; the output, stdout and stderr included.
fn run_script(args: &[&str]) -> Output {
    Command::new("python3")
        .arg(SCRIPT)
        .args(args)
        .output()
        .expect("running python3 scripts/text_embeddings.py")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn assert_success(output: &Output) {
    assert!(
        output.status.success(),
        "the script failed ({}):\nstdout:\n{}\nstderr:\n{}",
        output.status,
        text(&output.stdout),
        text(&output.stderr)
    );
}

fn path_str(path: &Path) -> &str {
    path.to_str().expect("temporary paths are utf-8")
}

/// A label file shaped like LERF-OVS's (info + objects with category, polygon and box).
fn label_json(image: &str, categories: &[&str]) -> String {
    let objects: Vec<serde_json::Value> = categories
        .iter()
        .enumerate()
        .map(|(index, category)| {
            let x = 10.0 + 30.0 * index as f64;
            serde_json::json!({
                "category": category,
                "group": 1,
                "segmentation": [[x, 10.0], [x + 20.0, 10.0], [x + 20.0, 30.0], [x, 30.0]],
                "area": 400.0,
                "layer": 1.0,
                "bbox": [x, 10.0, x + 20.0, 30.0],
                "iscrowd": 0,
                "note": ""
            })
        })
        .collect();
    serde_json::json!({
        "info": {"name": image, "width": 988, "height": 730, "depth": 3, "note": ""},
        "objects": objects
    })
    .to_string()
}

/// Two scenes in LERF-OVS's `label/` layout, an image beside a label file (ignored); returns
/// the categories annotated.
fn write_two_scenes(labels: &Path) -> BTreeSet<String> {
    let files: [(&str, &str, &[&str]); 3] = [
        ("alpha", "frame_00001", &["red mug", "handle", "red mug"]),
        ("alpha", "frame_00002", &["spoon", "crème brûlée"]),
        (
            "beta",
            "frame_00007",
            &["spoon", "old camera", "Stainless steel pots"],
        ),
    ];
    let mut categories = BTreeSet::new();
    for (scene, stem, objects) in files {
        let folder = labels.join(scene);
        std::fs::create_dir_all(&folder).unwrap();
        let json = label_json(&format!("{stem}.jpg"), objects);
        // The worker's label reader must accept what the test writes.
        read_lerf_labels(json.as_bytes(), stem).unwrap();
        std::fs::write(folder.join(format!("{stem}.json")), json).unwrap();
        categories.extend(objects.iter().map(|c| c.to_string()));
    }
    std::fs::write(labels.join("alpha/frame_00001.jpg"), b"\xff\xd8 not json").unwrap();
    categories
}

/// Reads a written file with the worker's reader, checks the file's compression and encoder
/// metadata, and that its queries are exactly `categories` (sorted, once each), followed by
/// the four canonical negatives, all unit norm.
fn check_file(path: &Path, categories: &BTreeSet<String>) -> TextEmbeddings {
    let bytes = Bytes::from(std::fs::read(path).unwrap());
    let builder = ParquetRecordBatchReaderBuilder::try_new(bytes.clone()).unwrap();
    let metadata = builder.metadata();
    let key_values = metadata.file_metadata().key_value_metadata().unwrap();
    let value = |key: &str| {
        key_values
            .iter()
            .find(|kv| kv.key == key)
            .and_then(|kv| kv.value.clone())
            .unwrap_or_else(|| panic!("no {key} in the file's metadata"))
    };
    assert_eq!(
        value("nrgs.encoder"),
        "standin-sha256 (NOT CLIP; tests only)"
    );
    assert_eq!(value("nrgs.dim"), DIM.to_string());
    for group in metadata.row_groups() {
        for column in group.columns() {
            assert!(
                matches!(column.compression(), Compression::ZSTD(_)),
                "{}: {:?}",
                column.column_path(),
                column.compression()
            );
        }
    }

    let embeddings = read_text_embeddings(bytes, path_str(path), Some(DIM)).unwrap();
    assert_eq!(embeddings.dim, DIM);
    let queries: Vec<&str> = embeddings.queries.iter().map(|(t, _)| t.as_str()).collect();
    let expected: Vec<&str> = categories.iter().map(String::as_str).collect();
    assert_eq!(queries, expected, "every category once, sorted");
    let negatives: Vec<&str> = embeddings
        .negatives
        .iter()
        .map(|(t, _)| t.as_str())
        .collect();
    assert_eq!(negatives, CANONICAL_NEGATIVES.to_vec());
    for (name, embedding) in embeddings.queries.iter().chain(&embeddings.negatives) {
        assert_eq!(embedding.len(), DIM, "{name}");
        let norm = embedding
            .iter()
            .map(|v| f64::from(*v) * f64::from(*v))
            .sum::<f64>()
            .sqrt();
        assert!((norm - 1.0).abs() < 1e-5, "{name}: norm {norm}");
    }
    // Different texts get different directions (the stand-in is seeded by the text).
    let first = &embeddings.queries[0].1;
    let second = &embeddings.queries[1].1;
    let cosine: f32 = first.iter().zip(second).map(|(a, b)| a * b).sum();
    assert!(cosine.abs() < 0.5, "cosine {cosine}");
    embeddings
}

#[test]
fn standin_output_is_read_by_the_worker_and_is_deterministic() {
    if !nrgs_tests::python_has("pyarrow, numpy") {
        return;
    }
    let folder = tempfile::tempdir().unwrap();
    let labels = folder.path().join("label");
    let categories = write_two_scenes(&labels);
    let first_path = folder.path().join("first.parquet");
    let second_path = folder.path().join("out/second.parquet");

    let output = standin_to(&labels, &first_path);
    assert_success(&output);
    let stdout = text(&output.stdout);
    let stderr = text(&output.stderr);
    assert!(stdout.contains("label files: 3"), "{stdout}");
    assert!(
        stdout.contains(&format!("queries:     {}", categories.len())),
        "{stdout}"
    );
    assert!(stdout.contains("dim:         512"), "{stdout}");
    assert!(stdout.contains(path_str(&first_path)), "{stdout}");
    assert!(stderr.contains("NOT CLIP"), "a loud warning: {stderr}");
    let first = check_file(&first_path, &categories);

    let output = standin_to(&labels, &second_path);
    assert_success(&output);
    let second = check_file(&second_path, &categories);
    assert_eq!(first, second, "two runs give the same embeddings");
}

#[test]
fn one_scene_folder_of_frames_reads_too() {
    if !nrgs_tests::python_has("pyarrow, numpy") {
        return;
    }
    let folder = tempfile::tempdir().unwrap();
    let labels = folder.path().join("label");
    write_two_scenes(&labels);
    let out = folder.path().join(FILE_NAME);
    let output = standin_to(&labels.join("beta"), &out);
    assert_success(&output);
    let categories: BTreeSet<String> = ["spoon", "old camera", "Stainless steel pots"]
        .into_iter()
        .map(String::from)
        .collect();
    check_file(&out, &categories);
}

fn sorted_entries(dir: &Path) -> Vec<PathBuf> {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|entry| entry.unwrap().path())
        .collect();
    entries.sort();
    entries
}

#[test]
fn real_lerf_ovs_label_files_make_a_file_the_worker_reads() {
    if !nrgs_tests::python_has("pyarrow, numpy") {
        return;
    }
    let real = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data"))
        .join("lerf_ovs_labels");
    if !real.is_dir() {
        eprintln!("skipping: {} not found", real.display());
        return;
    }
    let folder = tempfile::tempdir().unwrap();
    let labels = folder.path().join("label");
    let mut categories = BTreeSet::new();
    let mut copied = 0;
    let scenes: Vec<PathBuf> = sorted_entries(&real)
        .into_iter()
        .filter(|p| p.is_dir())
        .take(2)
        .collect();
    for scene in scenes {
        let target = labels.join(scene.file_name().unwrap());
        std::fs::create_dir_all(&target).unwrap();
        let files: Vec<PathBuf> = sorted_entries(&scene)
            .into_iter()
            .filter(|p| p.extension().is_some_and(|e| e == "json"))
            .take(2)
            .collect();
        for file in files {
            let bytes = std::fs::read(&file).unwrap();
            let parsed = read_lerf_labels(&bytes, path_str(&file)).unwrap();
            categories.extend(parsed.categories().into_iter().map(String::from));
            std::fs::write(target.join(file.file_name().unwrap()), bytes).unwrap();
            copied += 1;
        }
    }
    assert!(copied > 0, "no label files in {}", real.display());
    let out = folder.path().join(FILE_NAME);
    let output = standin_to(&labels, &out);
    assert_success(&output);
    assert!(
        text(&output.stdout).contains(&format!("label files: {copied}")),
        "{}",
        text(&output.stdout)
    );
    check_file(&out, &categories);
}

#[test]
fn the_default_encoder_without_open_clip_names_the_requirements() {
    if !nrgs_tests::python_has("pyarrow, numpy") {
        return;
    }
    if importable("open_clip") {
        eprintln!("skipping: open_clip is installed here, so the default encoder would run");
        return;
    }
    let folder = tempfile::tempdir().unwrap();
    let labels = folder.path().join("label");
    write_two_scenes(&labels);
    let out = folder.path().join(FILE_NAME);
    let output = run_script(&["--labels", path_str(&labels), "--out", path_str(&out)]);
    assert!(!output.status.success(), "{}", text(&output.stdout));
    let stderr = text(&output.stderr);
    assert!(
        stderr.contains("pip install -r scripts/requirements.txt"),
        "{stderr}"
    );
    assert!(
        !out.exists(),
        "no file is written when the encoder is missing"
    );
}

#[test]
fn a_json_that_is_not_a_label_file_is_refused_by_name() {
    if !nrgs_tests::python_has("pyarrow, numpy") {
        return;
    }
    let folder = tempfile::tempdir().unwrap();
    let labels = folder.path().join("label");
    write_two_scenes(&labels);
    let bad = labels.join("beta/frame_00009.json");
    std::fs::write(&bad, br#"{"foo": 1}"#).unwrap();
    let out = folder.path().join(FILE_NAME);
    let output = standin_to(&labels, &out);
    assert!(!output.status.success(), "{}", text(&output.stdout));
    let stderr = text(&output.stderr);
    assert!(stderr.contains(path_str(&bad)), "names the file: {stderr}");
    assert!(
        !stderr.contains("Traceback"),
        "a message, not a traceback: {stderr}"
    );
    assert!(!out.exists());

    // A folder without label files is refused too.
    let empty = folder.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let output = standin_to(&empty, &out);
    assert!(!output.status.success());
    let stderr = text(&output.stderr);
    assert!(stderr.contains("no label files"), "{stderr}");
}

#[test]
fn the_store_form_writes_the_dataset_key_and_leaves_no_temporary_file() {
    if !nrgs_tests::python_has("pyarrow, numpy") {
        return;
    }
    let folder = tempfile::tempdir().unwrap();
    let labels = folder.path().join("label");
    let categories = write_two_scenes(&labels);
    let store = folder.path().join("store");

    let output = run_script(&[
        "--labels",
        path_str(&labels),
        "--encoder",
        "standin",
        "--store",
        path_str(&store),
        "--dataset",
        "lerf_ovs",
    ]);
    assert_success(&output);
    let dataset = store.join("datasets/lerf_ovs");
    let written = dataset.join(FILE_NAME);
    assert!(text(&output.stdout).contains(path_str(&written)));
    check_file(&written, &categories);
    let names: Vec<String> = std::fs::read_dir(&dataset)
        .unwrap()
        .map(|entry| entry.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, vec![FILE_NAME.to_string()], "no temporary file left");

    // A file:// URL names the same kind of local store.
    let url = format!("file://{}", path_str(&store));
    let output = run_script(&[
        "--labels",
        path_str(&labels),
        "--encoder",
        "standin",
        "--store",
        url.as_str(),
        "--dataset",
        "other",
    ]);
    assert_success(&output);
    check_file(&store.join("datasets/other").join(FILE_NAME), &categories);

    // An S3 store is refused with what to do instead.
    let output = run_script(&[
        "--labels",
        path_str(&labels),
        "--encoder",
        "standin",
        "--store",
        "s3://bucket/prefix",
        "--dataset",
        "lerf_ovs",
    ]);
    assert!(!output.status.success());
    let stderr = text(&output.stderr);
    assert!(
        stderr.contains("only local stores") && stderr.contains("--out"),
        "{stderr}"
    );
}
