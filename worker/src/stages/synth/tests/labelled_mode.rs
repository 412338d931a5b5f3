//! Labelled-scene mode and the refusal of bad inputs.

use super::*;
use crate::formats::lerf_labels::read_lerf_labels;
use crate::formats::ply::read_gaussian_ply;

/// A labels file made from a synthetic scene's subpart-level labels, with or without the
/// hierarchy as parents.
fn label_file_of(scene: &Scene, with_parents: bool) -> Vec<u8> {
    let used = scene.level_nodes(1);
    let names: Vec<&str> = used.iter().map(|&n| scene.nodes[n].name.as_str()).collect();
    let labels: Vec<i64> = scene
        .labels
        .iter()
        .map(|l| {
            used.iter()
                .position(|&n| n as i32 == l[0])
                .map_or(-1, |i| i as i64)
        })
        .collect();
    let mut file = serde_json::json!({"names": names, "labels": labels});
    if with_parents {
        // Parents among the named nodes only: a whole that is not itself a label has none.
        let parents: Vec<i64> = used
            .iter()
            .map(|&n| {
                scene.nodes[n]
                    .parent
                    .and_then(|p| used.iter().position(|&u| u == p))
                    .map_or(-1, |i| i as i64)
            })
            .collect();
        file["parents"] = serde_json::json!(parents);
    }
    serde_json::to_vec(&file).unwrap()
}

#[test]
fn labelled_scenes_render_their_labels_into_features_and_test_labels() {
    let params = small_params(8);
    let source = synthetic_scene(&params, &params.sizes(), 0);
    for with_parents in [false, true] {
        let bytes = label_file_of(&source, with_parents);
        let file = labelled::read_label_file(&bytes, "labels.json").unwrap();
        let scene = labelled::labelled_scene(source.cloud.clone(), &file, "labels.json").unwrap();
        let store = Store::open("memory://").unwrap();
        let summary = block_on(labelled::run_labelled(
            &store,
            &dataset(),
            &scene_name(0),
            &scene,
            &params,
            |_, _, _| {},
        ))
        .unwrap();
        let expected = if with_parents {
            labelled::WITH_PARENTS
        } else {
            labelled::ONE_GRANULARITY
        };
        assert_eq!(summary.granularity, expected);
        assert_eq!(summary.mode, "labelled");
        let cameras = cameras::scene_cameras(&scene.layout, &params.sizes(), params.seed, 0);
        let record = cameras.iter().find(|c| c.split == Split::Train).unwrap();
        let features = features_of(&store, &record.name);
        let masked = |level: usize| -> Vec<bool> {
            features.segments[level - 1]
                .iter()
                .map(|&r| r >= 0)
                .collect()
        };
        if with_parents {
            assert_ne!(
                summary.scenes[0].num_nodes[0],
                summary.scenes[0].num_nodes[2]
            );
        } else {
            assert_eq!(
                summary.scenes[0].num_nodes[0],
                summary.scenes[0].num_nodes[2]
            );
            assert!(masked(1).iter().any(|&m| m));
        }
        let test = cameras.iter().find(|c| c.split == Split::Test).unwrap();
        let key = scene_key(&format!("label/{}.json", test.name));
        let labels = read_lerf_labels(&get(&store, &key), &key).unwrap();
        assert!(!labels.categories().is_empty());
        assert!(summary.num_queries > 0);
    }
}

#[test]
fn bad_label_files_are_refused_with_the_reason() {
    let cases = [
        (
            r#"{"names": ["a"], "labels": [0, 2]}"#,
            "expected labels in -1..1",
        ),
        (
            r#"{"names": ["a", "a"], "labels": []}"#,
            "unique non-empty names",
        ),
        (
            r#"{"names": ["a", "b"], "labels": [], "parents": [1, 0]}"#,
            "cycle",
        ),
        (
            r#"{"names": ["a"], "labels": [], "parents": []}"#,
            "one parent per name",
        ),
        (r#"{"names": ["a"]}"#, "expected {\"names\""),
    ];
    for (text, expected) in cases {
        let error = labelled::read_label_file(text.as_bytes(), "l.json").unwrap_err();
        assert!(error.to_string().starts_with("l.json: "), "{error}");
        assert!(error.to_string().contains(expected), "{error}");
    }
    let file =
        labelled::read_label_file(br#"{"names": ["a"], "labels": [0, -1]}"#, "l.json").unwrap();
    let error = labelled::labelled_scene(Default::default(), &file, "l.json").unwrap_err();
    assert!(
        error.to_string().contains("one label per gaussian"),
        "{error}"
    );
}

#[test]
fn invalid_params_are_refused_before_anything_is_written() {
    let mut params = small_params(0);
    params.noise.wrong_node_rate = 0.7;
    params.noise.granularity_rate = 0.5;
    let store = Store::open("memory://").unwrap();
    let error = block_on(run_synth(&store, &dataset(), &params, |_, _, _| {})).unwrap_err();
    assert!(
        error
            .to_string()
            .contains("wrong_node_rate + noise.granularity_rate"),
        "{error}"
    );
    assert!(files(&store).is_empty());
}

#[test]
fn a_real_3dgs_scene_with_labels_becomes_a_dataset() {
    let Some(ply) = crate::formats::test_support::data_file("donut_3dgs.ply") else {
        return;
    };
    let cloud = read_gaussian_ply(&ply, "donut_3dgs.ply").unwrap();
    // Label the Gaussians above the median height "icing", the rest "dough".
    let mut heights: Vec<f32> = cloud.positions.iter().map(|p| p[2]).collect();
    heights.sort_by(f32::total_cmp);
    let median = heights[heights.len() / 2];
    let labels: Vec<i64> = cloud
        .positions
        .iter()
        .map(|p| i64::from(p[2] < median))
        .collect();
    let text = serde_json::json!({"names": ["icing", "dough"], "labels": labels});
    let file = labelled::read_label_file(&serde_json::to_vec(&text).unwrap(), "l.json").unwrap();
    let scene = labelled::labelled_scene(cloud, &file, "l.json").unwrap();
    let params = SynthParams {
        num_train_views: Some(4),
        num_test_views: Some(2),
        width: Some(80),
        height: Some(60),
        ..SynthParams::default()
    };
    let store = Store::open("memory://").unwrap();
    let (name, scene_id) = (dataset(), scene_name(0));
    let run = labelled::run_labelled(&store, &name, &scene_id, &scene, &params, |_, _, _| {});
    let summary = block_on(run).unwrap();
    assert_eq!(summary.scenes[0].num_gaussians, 45_624);
    assert_eq!(summary.granularity, labelled::ONE_GRANULARITY);
    let cameras = cameras::scene_cameras(&scene.layout, &params.sizes(), params.seed, 0);
    let masked: usize = cameras
        .iter()
        .filter(|c| c.split == Split::Train)
        .map(|c| {
            features_of(&store, &c.name).segments[2]
                .iter()
                .filter(|&&r| r >= 0)
                .count()
        })
        .sum();
    assert!(
        masked > 4 * 80 * 60 / 20,
        "only {masked} masked pixels: is the donut in view?"
    );
}
