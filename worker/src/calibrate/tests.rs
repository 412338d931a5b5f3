//! `calibrate` on the real reference file and on fresh synthetic datasets (seeds no default
//! was tuned on).

use super::*;
use crate::formats::test_support::data_dir;
use crate::stages::synth::run_synth;
use nrgs_schemas::synth::{EmbeddingParams, GeometryParams, SynthPreset};

#[test]
fn the_reference_is_what_calibrate_measures_on_donut_3dgs() {
    let Some(dir) = data_dir() else { return };
    let calibration = calibrate_ply(&dir.join("donut_3dgs.ply")).unwrap();
    let (_, s) = &calibration.geometry[0];
    assert_eq!(s.num_gaussians, 45_624);
    let close = |a: [f64; 3], b: [f64; 3]| a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 5e-4);
    assert!(close(s.opacity, REFERENCE.opacity), "{s:?}");
    assert!(
        close(s.scale_to_spacing, REFERENCE.scale_to_spacing),
        "{s:?}"
    );
    assert!(close(s.anisotropy, REFERENCE.anisotropy), "{s:?}");
    assert!(close(s.off_plane, REFERENCE.off_plane), "{s:?}");
    assert!((s.faint_fraction - REFERENCE.faint_fraction).abs() < 5e-4);
    assert!(calibration.all_in_range());
}

async fn calibrate_tiny(seed: u64, legacy: bool) -> Calibration {
    let store = Store::open("memory://").unwrap();
    let dataset = DatasetName::new("calibrate").unwrap();
    let mut params = SynthParams {
        preset: SynthPreset::Tiny,
        seed,
        ..Default::default()
    };
    if legacy {
        params.embedding = EmbeddingParams::legacy();
        params.geometry = GeometryParams::legacy();
    }
    run_synth(&store, &dataset, &params, |_, _, _| {})
        .await
        .unwrap();
    calibrate_dataset(&store, &dataset, None).await.unwrap()
}

#[tokio::test]
async fn a_fresh_tiny_dataset_meets_every_target() {
    let calibration = calibrate_tiny(7, false).await;
    let out_of_range: Vec<&Check> = calibration
        .checks
        .iter()
        .filter(|c| c.in_range != Some(true))
        .collect();
    assert!(out_of_range.is_empty(), "{out_of_range:#?}");
    assert_eq!(calibration.checks.len(), 8 + 13);
    let embedding = calibration.embedding.unwrap();
    assert!(embedding.num_rows > 100, "{embedding:?}");
}

#[tokio::test]
async fn the_legacy_generator_misses_the_targets_it_was_calibrated_for() {
    let calibration = calibrate_tiny(7, true).await;
    let missed = |name: &str| {
        calibration
            .checks
            .iter()
            .find(|c| c.statistic == name)
            .unwrap_or_else(|| panic!("{name}"))
            .in_range
            == Some(false)
    };
    // The saturated relevancy and the flat, opaque discs of the issue that asked for this.
    assert!(missed("embedding.matched"));
    assert!(missed("embedding.relevancy_median"));
    assert!(missed("scene_000.faint_fraction"));
    assert!(missed("scene_000.anisotropy_q50"));
    assert!(missed("scene_000.off_plane_q50"));
}

#[tokio::test]
async fn a_dataset_whose_files_disagree_with_its_params_is_refused() {
    let store = Store::open("memory://").unwrap();
    let dataset = DatasetName::new("calibrate").unwrap();
    let params = SynthParams::default();
    run_synth(&store, &dataset, &params, |_, _, _| {})
        .await
        .unwrap();
    let mut other = params.clone();
    other.noise.missing_rate = 0.5;
    let key = synth_params_key(&dataset);
    store
        .put(&key, serde_json::to_vec(&other).unwrap().into())
        .await
        .unwrap();
    let error = calibrate_dataset(&store, &dataset, None)
        .await
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("not generated with the params it records"),
        "{error}"
    );
}

#[test]
fn the_truth_export_has_one_row_per_gaussian_and_marks_boundaries() {
    let params = SynthParams::default();
    let dir = tempfile::tempdir().unwrap();
    write_truth(dir.path(), &params, 0).unwrap();
    let bytes = std::fs::read(dir.path().join("scene_000/truth.npy")).unwrap();
    let truth = crate::formats::npy::read_npy(&bytes, "truth.npy").unwrap();
    let n = params.sizes().num_gaussians as usize;
    assert_eq!(truth.shape, vec![n, 5]);
    let rows = truth.to_f32_vec();
    let count =
        |column: usize, value: f32| (0..n).filter(|&i| rows[i * 5 + column] == value).count();
    // 2 % floaters, about 15 % of the others off the surface, some on boundaries.
    assert_eq!(
        count(0, 2.0),
        (n as f64 * params.floater_fraction).round() as usize
    );
    let off = count(0, 1.0) as f64 / n as f64;
    assert!((0.12..0.18).contains(&off), "{off}");
    let boundary = count(1, 1.0) as f64 / n as f64;
    assert!((0.02..0.5).contains(&boundary), "{boundary}");
    // Floaters have no node; everything else has one at every level.
    for i in 0..n {
        let floater = rows[i * 5] == 2.0;
        assert_eq!(rows[i * 5 + 2] < 0.0, floater, "row {i}");
    }
    let names: Vec<String> =
        serde_json::from_slice(&std::fs::read(dir.path().join("scene_000/nodes.json")).unwrap())
            .unwrap();
    assert_eq!(names[0], "wooden table");
}
