//! `import langsplat` on a fixture tree in exactly the LangSplat / graphdeco layout, made from
//! a synthetic scene: the imported scene evaluates to the same figures, bit for bit, as the
//! same scene laid out by hand; bad inputs are named and leave nothing in the store.

use super::*;
use crate::formats::graphdeco_cameras::write_graphdeco_cameras;
use crate::stages::StageContext;
use crate::stages::evaluate::{run_evaluate, scene_evaluation};
use crate::stages::ingest::{load_scene_cameras, run_ingest};
use crate::stages::lift::run_lift;
use nrgs_schemas::stage::{EvaluateParams, IngestParams, LiftParams};
use nrgs_schemas::synth::{SynthParams, SynthPreset};
use std::path::Path;

const SCENE: &str = "scene_000";

fn hand_dataset() -> DatasetName {
    DatasetName::new("hand").unwrap()
}

/// A synthetic scene in the store at `hand/scene_000`, the way it is laid out by hand today.
async fn synthetic(store: &Store) {
    let params = SynthParams {
        preset: SynthPreset::Tiny,
        num_scenes: 1,
        seed: 5,
        num_gaussians: Some(4000),
        num_train_views: Some(8),
        num_test_views: Some(2),
        width: Some(96),
        height: Some(72),
        num_objects: Some(3),
        ..SynthParams::default()
    };
    crate::stages::synth::run_synth(store, &hand_dataset(), &params, |_, _, _| {})
        .await
        .unwrap();
}

/// Writes the hand-laid scene out as LangSplat and graphdeco leave it:
/// `data/<scene>/{sparse/0, language_features}`, `output/<scene>/{point_cloud/iteration_N,
/// cameras.json, cfg_args}`, `label/<scene>/frame_*.json` (+ a .jpg), and the text embeddings.
async fn langsplat_tree(store: &Store, root: &Path) {
    let scene = SceneName::new(SCENE).unwrap();
    let folder = dataset_file_key(&hand_dataset(), &scene, "");
    let data = root.join("data").join(SCENE);
    let output = root.join("output").join(SCENE);
    let labels = root.join("label").join(SCENE);
    for object in store.list(folder.trim_end_matches('/')).await.unwrap() {
        let key = object.location.as_ref();
        let relative = key.strip_prefix(folder.as_str()).unwrap();
        let bytes = store.get(key).await.unwrap();
        let target =
            if relative.starts_with("sparse/") || relative.starts_with("language_features/") {
                data.join(relative)
            } else if let Some(name) = relative.strip_prefix("label/") {
                labels.join(name)
            } else if relative == "point_cloud.ply" {
                output.join("point_cloud/iteration_30000/point_cloud.ply")
            } else {
                continue; // test.txt (made by the import), previews
            };
        std::fs::create_dir_all(target.parent().unwrap()).unwrap();
        std::fs::write(target, bytes).unwrap();
    }
    // An earlier iteration that must not be taken: a truncated PLY.
    let early = output.join("point_cloud/iteration_7000");
    std::fs::create_dir_all(&early).unwrap();
    std::fs::write(early.join("point_cloud.ply"), b"ply\nformat binary").unwrap();
    std::fs::write(labels.join("frame_00001.jpg"), b"\xff\xd8").unwrap();
    let cameras = load_scene_cameras(store, &hand_dataset(), &scene, &IngestParams::default())
        .await
        .unwrap();
    std::fs::write(
        output.join("cameras.json"),
        write_graphdeco_cameras(&cameras),
    )
    .unwrap();
    // The images: only their sizes are read.
    let images = data.join("images");
    std::fs::create_dir_all(&images).unwrap();
    for camera in &cameras {
        let (w, h) = (camera.width, camera.height);
        let png =
            crate::formats::png_mask::write_png_gray8(w, h, &vec![128; (w * h) as usize]).unwrap();
        std::fs::write(images.join(format!("{}.png", camera.name)), png).unwrap();
    }
    std::fs::write(
        output.join("cfg_args"),
        "Namespace(eval=False, source_path='data/scene_000')",
    )
    .unwrap();
    let texts = store
        .get(&text_embeddings_key(&hand_dataset()))
        .await
        .unwrap();
    std::fs::write(root.join("text_embeddings.parquet"), texts).unwrap();
}

/// The names in `folder` that end with `suffix`, without it, sorted.
fn stems(folder: &Path, suffix: &str) -> Vec<String> {
    let mut stems: Vec<String> = std::fs::read_dir(folder)
        .unwrap()
        .flatten()
        .filter_map(|e| {
            e.file_name()
                .into_string()
                .ok()?
                .strip_suffix(suffix)
                .map(String::from)
        })
        .collect();
    stems.sort();
    stems
}

fn args(root: &Path, store: &Path, protocol: Protocol) -> LangsplatArgs {
    LangsplatArgs {
        data: root.join("data"),
        outputs: root.join("output"),
        labels: root.join("label"),
        dataset: DatasetName::new("imported").unwrap(),
        store: store.display().to_string(),
        scenes: None,
        iteration: None,
        protocol,
        text_embeddings: Some(root.join("text_embeddings.parquet")),
        strict: false,
        dry_run: false,
        json: false,
        coordinator: None,
        token: None,
    }
}

async fn baseline_figures(
    store: &Store,
    dataset: &DatasetName,
    protocol: Protocol,
) -> nrgs_schemas::evaluation::SceneEvaluation {
    let scene = SceneName::new(SCENE).unwrap();
    let ctx = StageContext::new(store.clone());
    let gaussians = run_ingest(&ctx, dataset, &scene, &IngestParams::default())
        .await
        .unwrap();
    let lifted = run_lift(&ctx, &gaussians, &LiftParams::default())
        .await
        .unwrap();
    let params = EvaluateParams {
        protocol,
        ..Default::default()
    };
    let manifest = run_evaluate(&ctx, &gaussians, &lifted, &lifted, "baseline", &params)
        .await
        .unwrap();
    scene_evaluation(&manifest).unwrap()
}

async fn fixture() -> (tempfile::TempDir, Store) {
    let folder = tempfile::tempdir().unwrap();
    let hand = Store::open(folder.path().join("hand-store").to_str().unwrap()).unwrap();
    synthetic(&hand).await;
    langsplat_tree(&hand, folder.path()).await;
    (folder, hand)
}

#[tokio::test]
async fn an_imported_tree_evaluates_bit_for_bit_as_the_scene_laid_out_by_hand() {
    let (folder, hand) = fixture().await;
    let target = folder.path().join("store");
    let outcome = import_langsplat(&args(folder.path(), &target, Protocol::Nrgs))
        .await
        .unwrap();
    let report = &outcome.scenes[0];
    assert!(report.problems.is_empty(), "{:?}", report.problems);
    assert_eq!(outcome.imported, [SCENE]);
    assert_eq!(report.iteration, Some(30000), "the highest iteration");
    assert_eq!(report.cameras_from.as_deref(), Some("colmap (bin)"));
    assert_eq!((report.num_images, report.num_lifted_images), (10, 8));
    assert_eq!(report.num_features_present, 8);
    assert_eq!(report.num_label_frames, 2);
    assert!(report.masks_per_level.iter().all(|&n| n > 0));
    assert!(report.warnings.is_empty(), "{:?}", report.warnings);
    assert_eq!(
        (report.num_image_files, report.num_image_size_mismatches),
        (10, 0)
    );
    let store = Store::open(target.to_str().unwrap()).unwrap();
    assert!(
        store.list("imports").await.unwrap().is_empty(),
        "staging removed"
    );
    let imported = DatasetName::new("imported").unwrap();
    let test_txt = store
        .get(&dataset_file_key(
            &imported,
            &SceneName::new(SCENE).unwrap(),
            "test.txt",
        ))
        .await
        .unwrap();
    let hand_test = hand
        .get(&dataset_file_key(
            &hand_dataset(),
            &SceneName::new(SCENE).unwrap(),
            "test.txt",
        ))
        .await
        .unwrap();
    assert_eq!(
        crate::stages::ingest::parse_test_list(&String::from_utf8_lossy(&test_txt)),
        crate::stages::ingest::parse_test_list(&String::from_utf8_lossy(&hand_test)),
    );
    let by_hand = baseline_figures(&hand, &hand_dataset(), Protocol::Nrgs).await;
    let by_import = baseline_figures(&store, &imported, Protocol::Nrgs).await;
    assert_eq!(by_import.figures, by_hand.figures, "bit for bit");
    assert_eq!(by_import.rows, by_hand.rows);
    assert_eq!(by_import.num_frames, 2);

    // Importing again into the same dataset is refused, and changes nothing.
    let error = import_langsplat(&args(folder.path(), &target, Protocol::Nrgs))
        .await
        .unwrap_err()
        .to_string();
    assert!(error.contains("already has this scene"), "{error}");
}

/// Protocol nrgs never needs (nor copies) a labelled frame's features: the fixture has none
/// for its test views. Protocol langsplat lifts them, so it needs them, and scores the
/// labelled frames as lifted views.
#[tokio::test]
async fn protocol_langsplat_lifts_the_labelled_frames_and_nrgs_never_reads_them() {
    let (folder, _hand) = fixture().await;
    let features = folder
        .path()
        .join("data")
        .join(SCENE)
        .join("language_features");
    let target = folder.path().join("store");
    let error = import_langsplat(&args(folder.path(), &target, Protocol::Langsplat))
        .await
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("language_features/frame_") && error.contains("missing"),
        "{error}"
    );
    // Give the labelled frames features (a training view's, same size) and import again.
    let labels = stems(&folder.path().join("label").join(SCENE), ".json");
    let donor_stem = stems(&features, "_f.npy").remove(0);
    for stem in &labels {
        for suffix in ["f", "s"] {
            std::fs::copy(
                features.join(format!("{donor_stem}_{suffix}.npy")),
                features.join(format!("{stem}_{suffix}.npy")),
            )
            .unwrap();
        }
    }
    let outcome = import_langsplat(&args(folder.path(), &target, Protocol::Langsplat))
        .await
        .unwrap();
    let report = &outcome.scenes[0];
    assert_eq!(
        (report.num_lifted_images, report.num_features_present),
        (10, 10)
    );
    let store = Store::open(target.to_str().unwrap()).unwrap();
    let imported = DatasetName::new("imported").unwrap();
    let evaluation = baseline_figures(&store, &imported, Protocol::Langsplat).await;
    assert_eq!(evaluation.protocol, Protocol::Langsplat);
    assert_eq!(evaluation.num_frames, 2);

    // Under nrgs the labelled frames' features are not copied, so the lift cannot read them.
    let nrgs_target = folder.path().join("store-nrgs");
    import_langsplat(&args(folder.path(), &nrgs_target, Protocol::Nrgs))
        .await
        .unwrap();
    let nrgs_store = Store::open(nrgs_target.to_str().unwrap()).unwrap();
    for stem in &labels {
        let key = dataset_file_key(
            &imported,
            &SceneName::new(SCENE).unwrap(),
            &format!("language_features/{stem}_f.npy"),
        );
        assert!(nrgs_store.head(&key).await.unwrap().is_none(), "{key}");
    }
}

/// Each bad input is named with its scene and file, and nothing is left in the store.
#[tokio::test]
async fn bad_inputs_are_named_and_nothing_is_copied() {
    let (folder, _hand) = fixture().await;
    let root = folder.path();
    let data = root.join("data").join(SCENE);
    let output = root.join("output").join(SCENE);
    let features = data.join("language_features");
    let first_train = stems(&features, "_f.npy").remove(0);
    let f_path = features.join(format!("{first_train}_f.npy"));
    let f_bytes = std::fs::read(&f_path).unwrap();
    let ply = output.join("point_cloud/iteration_30000/point_cloud.ply");
    let ply_bytes = std::fs::read(&ply).unwrap();
    let a_label = std::fs::read_dir(root.join("label").join(SCENE))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|e| e == "json"))
        .unwrap();

    type Edit = Box<dyn Fn(bool)>;
    // Writes `bad` over `path` when on, the original bytes back when off.
    let replaced = |path: &Path, bad: Vec<u8>| -> Edit {
        let (path, good) = (path.to_path_buf(), std::fs::read(path).unwrap());
        Box::new(move |on| std::fs::write(&path, if on { &bad } else { &good }).unwrap())
    };
    let npy = |shape: &[usize]| {
        crate::formats::npy::write_npy_f32(shape, &vec![0.0; shape.iter().product()]).unwrap()
    };
    let no_opacity = {
        let header_end = ply_bytes
            .windows(10)
            .position(|w| w == b"end_header")
            .unwrap();
        let header = String::from_utf8(ply_bytes[..header_end].to_vec())
            .unwrap()
            .replace("property float opacity", "property float opacitx");
        let mut edited = ply_bytes.clone();
        edited.splice(..header_end, header.into_bytes());
        edited
    };
    let cases: Vec<(&str, Edit, &str)> = vec![
        (
            "a missing _f.npy",
            Box::new({
                let (path, bytes) = (f_path.clone(), f_bytes.clone());
                move |on| {
                    if on {
                        std::fs::remove_file(&path).unwrap()
                    } else {
                        std::fs::write(&path, &bytes).unwrap()
                    }
                }
            }),
            "_f.npy: missing",
        ),
        (
            "an _s index past _f",
            replaced(&f_path, npy(&[1, 512])),
            "_s.npy: level 1 pixel",
        ),
        (
            "a 768-d feature file",
            replaced(&f_path, npy(&[4, 768])),
            "_f.npy: expected feature dim 512, got 768",
        ),
        (
            "a label frame with no COLMAP image",
            Box::new({
                let (from, to) = (a_label.clone(), a_label.with_file_name("frame_99999.json"));
                move |on| {
                    if on {
                        std::fs::copy(&from, &to).unwrap();
                    } else {
                        std::fs::remove_file(&to).unwrap()
                    }
                }
            }),
            "frame_99999.json: no image of the COLMAP model is named",
        ),
        (
            "a PLY with no opacity",
            replaced(&ply, no_opacity),
            "point_cloud.ply: expected vertex property 'opacity'",
        ),
        (
            "a cameras.json of neither form",
            replaced(&output.join("cameras.json"), br#"{"frames": []}"#.to_vec()),
            "cameras.json: expected a camera file of one of two forms",
        ),
        (
            "an output folder without point_cloud/",
            Box::new({
                let (from, to) = (output.join("point_cloud"), output.join("point_cloud.moved"));
                move |on| {
                    if on {
                        std::fs::rename(&from, &to).unwrap()
                    } else {
                        std::fs::rename(&to, &from).unwrap()
                    }
                }
            }),
            "no point_cloud/ folder",
        ),
    ];
    let target = root.join("store");
    let store = Store::open(target.to_str().unwrap()).unwrap();
    for (what, edit, expected) in &cases {
        edit(true);
        let error = import_langsplat(&args(root, &target, Protocol::Nrgs))
            .await
            .unwrap_err()
            .to_string();
        edit(false);
        assert!(
            error.contains(&format!("{SCENE}: ")) && error.contains(expected),
            "{what}: {error}"
        );
        assert!(
            store.list("datasets").await.unwrap().is_empty()
                && store.list("imports").await.unwrap().is_empty()
                && !target.join("imports").exists(),
            "{what}: nothing in the store"
        );
    }
    // Restored, the same tree imports.
    import_langsplat(&args(root, &target, Protocol::Nrgs))
        .await
        .unwrap();
}

/// An image of another size than its camera is a warning naming it (the lift reads the
/// features, not the images); an absent images/ folder is noted.
#[tokio::test]
async fn image_sizes_are_checked_against_the_cameras() {
    let (folder, _hand) = fixture().await;
    let images = folder.path().join("data").join(SCENE).join("images");
    let first = images.join("frame_00001.png");
    let png = crate::formats::png_mask::write_png_gray8(48, 36, &[0; 48 * 36]).unwrap();
    std::fs::write(&first, png).unwrap();
    let mut dry = args(folder.path(), &folder.path().join("store"), Protocol::Nrgs);
    dry.dry_run = true;
    let outcome = import_langsplat(&dry).await.unwrap();
    let report = &outcome.scenes[0];
    assert!(report.problems.is_empty(), "{:?}", report.problems);
    assert_eq!(report.num_image_size_mismatches, 1);
    assert!(
        report
            .warnings
            .iter()
            .any(|w| w.contains("frame_00001.png: 48×36, but its camera is 96×72")),
        "{:?}",
        report.warnings
    );
    std::fs::remove_dir_all(&images).unwrap();
    let outcome = import_langsplat(&dry).await.unwrap();
    assert!(
        outcome.scenes[0]
            .warnings
            .iter()
            .any(|w| w.contains("images: absent")),
        "{:?}",
        outcome.scenes[0].warnings
    );
    assert!(
        !folder.path().join("store").join("datasets").exists(),
        "a dry run copies nothing"
    );
}
