//! Everything written reads back through the project's readers and stages.

use super::*;
use crate::formats::colmap::{colmap_cameras, read_cameras_bin, read_images_bin};
use crate::formats::lerf_labels::read_lerf_labels;
use crate::formats::ply::read_gaussian_ply;
use crate::formats::text_embeddings::read_text_embeddings;
use crate::stages::ingest::parse_test_list;
use nrgs_schemas::stage::PrincipalPoint;

#[test]
fn everything_written_reads_back_through_the_project_readers() {
    let params = small_params(3);
    let (store, summary) = generate(&params);
    let (scene, cameras) = cameras_of(&params);

    let ply = get(&store, &scene_key("point_cloud.ply"));
    let cloud = read_gaussian_ply(&ply, "point_cloud.ply").unwrap();
    assert_eq!(cloud, scene.cloud);
    assert_eq!(cloud.len(), 6000);

    let cameras_bin =
        read_cameras_bin(&get(&store, &scene_key("sparse/0/cameras.bin")), "c").unwrap();
    let images_bin = read_images_bin(&get(&store, &scene_key("sparse/0/images.bin")), "i").unwrap();
    let test_names =
        parse_test_list(std::str::from_utf8(&get(&store, &scene_key("test.txt"))).unwrap());
    let records = colmap_cameras(
        &cameras_bin,
        &images_bin,
        PrincipalPoint::ImageCentre,
        &test_names,
    )
    .unwrap();
    assert_eq!(records.len(), cameras.len());
    for (read, made) in records.iter().zip(&cameras) {
        assert_eq!(
            (&read.name, read.split, read.width),
            (&made.name, made.split, made.width)
        );
        assert_eq!((read.fx, read.cx, read.cy), (made.fx, 48.0, 36.0));
        for r in 0..3 {
            for c in 0..4 {
                let (a, b) = (read.world_to_camera[r][c], made.world_to_camera[r][c]);
                assert!((a - b).abs() < 1e-9, "{} [{r}][{c}] {a} vs {b}", read.name);
            }
        }
    }
    let train: Vec<&CameraRecord> = cameras.iter().filter(|c| c.split == Split::Train).collect();
    let test: Vec<&CameraRecord> = cameras.iter().filter(|c| c.split == Split::Test).collect();
    assert_eq!((train.len(), test.len()), (8, 3));
    for t in &test {
        let centre = t.centre();
        for r in &train {
            let d: f64 = (0..3).map(|k| (centre[k] - r.centre()[k]).powi(2)).sum();
            assert!(
                d.sqrt() > 0.05,
                "test view {} sits on training view {}",
                t.name,
                r.name
            );
        }
    }
    for record in &train {
        let features = features_of(&store, &record.name);
        features.expect_size(record.width, record.height).unwrap();
        assert!(features.num_rows > 0);
        assert_eq!(features.segments[2].len(), 96 * 72);
    }

    let embeddings = read_text_embeddings(
        get(&store, &text_embeddings_key(&dataset())),
        "text_embeddings.parquet",
        None,
    )
    .unwrap();
    let negatives: Vec<&str> = embeddings
        .negatives
        .iter()
        .map(|(n, _)| n.as_str())
        .collect();
    assert_eq!(negatives, CANONICAL_NEGATIVES);
    assert_eq!(embeddings.queries.len() as u32, summary.num_queries);

    let min_pixels = ((params.min_label_fraction * (96.0 * 72.0)).ceil() as usize).max(4);
    let (mut covered, mut extra) = (0usize, 0usize);
    for record in &test {
        let key = scene_key(&format!("label/{}.json", record.name));
        let labels = read_lerf_labels(&get(&store, &key), &key).unwrap();
        assert_eq!(
            (labels.width, labels.height, labels.stem()),
            (96, 72, record.name.as_str())
        );
        let truth = dominant_nodes(&scene, record, params.min_alpha);
        assert!(!labels.categories().is_empty());
        for category in labels.categories() {
            embeddings.query(category).unwrap();
            let node = scene.nodes.iter().position(|n| n.name == category).unwrap();
            let level = scene.nodes[node].level as usize;
            let binary: Vec<i32> = truth[level - 1]
                .iter()
                .map(|&l| if l == node as i32 { 1 } else { -1 })
                .collect();
            let (found, _) = masks::components(&binary, 96, 72);
            let mut gt = vec![false; 96 * 72];
            for component in found.iter().filter(|c| c.pixels.len() >= min_pixels) {
                component.pixels.iter().for_each(|&p| gt[p] = true);
            }
            let filled = labels.category_mask(category);
            for pixel in 0..gt.len() {
                if gt[pixel] {
                    assert_eq!(
                        filled[pixel], 1,
                        "{key} {category}: pixel {pixel} not covered"
                    );
                    covered += 1;
                } else if filled[pixel] == 1 {
                    extra += 1; // a hole of a component, filled by its outer polygon
                }
            }
            for bbox in labels.category_bboxes(category) {
                assert!(bbox.x_min <= bbox.x_max && bbox.x_max < 96 && bbox.y_max < 72);
            }
        }
        for preview in ["rgb", "labels"] {
            let key = scene_key(&format!("previews/{}_{preview}.png", record.name));
            assert!(get(&store, &key).starts_with(b"\x89PNG"));
        }
    }
    println!("labels: {covered} gt pixels covered, {extra} extra (holes)");
    assert!(
        covered > 1000 && extra * 20 < covered,
        "{extra} extra pixels"
    );
}

#[test]
fn the_ingest_stage_reads_a_synthetic_scene() {
    let params = small_params(4);
    let (store, _) = generate(&params);
    let ctx = crate::stages::StageContext::new(store);
    let manifest = block_on(crate::stages::ingest::run_ingest(
        &ctx,
        &dataset(),
        &scene_name(0),
        &Default::default(),
    ))
    .unwrap();
    assert_eq!(manifest.summary["num_gaussians"], 6000);
    assert_eq!(manifest.summary["num_train_views"], 8);
    assert_eq!(manifest.summary["num_test_views"], 3);
}
