//! The `nrgs-worker` binary on the real files of `../shared/data` (skipped with a message
//! where that folder is absent).

use std::path::PathBuf;
use std::process::Command;

fn data(name: &str) -> Option<PathBuf> {
    let path = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data")).join(name);
    if path.exists() {
        Some(path)
    } else {
        eprintln!("skipping: {} not found", path.display());
        None
    }
}

fn worker() -> Command {
    Command::new(env!("CARGO_BIN_EXE_nrgs-worker"))
}

#[test]
fn render_writes_the_documented_files_for_the_garden_scene() {
    let Some(npz) = data("gsplat_test_garden.npz") else {
        return;
    };
    let out = tempfile::tempdir().unwrap();
    let status = worker()
        .args(["render", "--npz"])
        .arg(&npz)
        .args(["--view", "1", "--significance", "--out"])
        .arg(out.path())
        .status()
        .unwrap();
    assert!(status.success());
    let read = |name: &str| {
        let bytes = std::fs::read(out.path().join(name)).unwrap();
        nrgs_worker::formats::npy::read_npy(&bytes, name).unwrap()
    };
    let render = read("render.npy");
    assert_eq!(render.shape, [420, 648, 3]);
    let alpha = read("alpha.npy");
    assert_eq!(alpha.shape, [420, 648]);
    let alpha = alpha.to_f32_vec();
    assert!(alpha.iter().all(|a| (0.0..=1.0).contains(a)));
    let covered = alpha.iter().filter(|&&a| a > 0.5).count() as f64 / alpha.len() as f64;
    assert!(
        covered > 0.5,
        "the garden fills most of the view: {covered}"
    );
    let significance = read("significance.npy");
    assert_eq!(significance.shape, [111_785]);
    let weights = significance.to_f32_vec();
    let taken = weights.iter().filter(|&&w| w > 0.0).count();
    assert!(
        taken > 1000 && weights.iter().all(|w| (0.0..=1.0).contains(w)),
        "{taken} weights taken"
    );
    let png = std::fs::read(out.path().join("rgb.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
}

#[test]
fn inspect_describes_a_real_ply_as_json() {
    let Some(ply) = data("donut_3dgs.ply") else {
        return;
    };
    let output = worker()
        .args(["inspect", "--json"])
        .arg(&ply)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let value: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(value["num_gaussians"], 45_624);
    assert_eq!(value["sh_degree"], 0);
    assert!(value["bounding_box"]["min"].is_array());
}

#[test]
fn inspect_names_the_file_of_a_truncated_ply() {
    let Some(ply) = data("donut_3dgs.ply") else {
        return;
    };
    let bytes = std::fs::read(ply).unwrap();
    let folder = tempfile::tempdir().unwrap();
    let cut = folder.path().join("cut.ply");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let output = worker().arg("inspect").arg(&cut).output().unwrap();
    assert!(!output.status.success());
    let text = String::from_utf8_lossy(&output.stderr);
    assert!(
        text.contains("cut.ply") && text.contains("expected 45624 vertices"),
        "{text}"
    );
}

/// A PLY of four Gaussians, the second with a NaN position and the third an infinite scale.
fn ply_with_non_finite_values() -> Vec<u8> {
    let cloud = nrgs_worker::gaussians::GaussianCloud {
        positions: vec![
            [0.0, 0.0, 1.0],
            [f32::NAN, 0.0, 0.0],
            [9.0, 9.0, 9.0],
            [1.0, 2.0, 3.0],
        ],
        f_dc: vec![[0.1; 3]; 4],
        sh_degree: 0,
        f_rest: Vec::new(),
        opacity_raw: vec![0.0; 4],
        scale_raw: vec![[-2.0; 3], [-2.0; 3], [f32::INFINITY, -2.0, -2.0], [-2.0; 3]],
        rotation_raw: vec![[1.0, 0.0, 0.0, 0.0]; 4],
    };
    nrgs_worker::formats::ply::write_gaussian_ply(&cloud)
}

#[test]
fn inspect_warns_of_non_finite_values_instead_of_printing_null() {
    let folder = tempfile::tempdir().unwrap();
    let path = folder.path().join("nan.ply");
    std::fs::write(&path, ply_with_non_finite_values()).unwrap();
    let output = worker()
        .args(["inspect", "--json"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("warning:") && stderr.contains("2 of 4 gaussians have NaN or infinite"),
        "{stderr}"
    );
    let value: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert_eq!(value["num_non_finite"], 2);
    assert_eq!(
        value["bounding_box"]["min"],
        serde_json::json!([0.0, 0.0, 1.0])
    );
    assert_eq!(
        value["bounding_box"]["max"],
        serde_json::json!([1.0, 2.0, 3.0])
    );
    assert!(!value.to_string().contains("null"), "{value}");
}

#[test]
fn a_malformed_ply_header_is_told_in_plain_words() {
    let folder = tempfile::tempdir().unwrap();
    let path = folder.path().join("bad.ply");
    std::fs::write(
        &path,
        b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\0\0\nend_header\n",
    )
    .unwrap();
    let output = worker().arg("inspect").arg(&path).output().unwrap();
    assert!(!output.status.success());
    let text = String::from_utf8_lossy(&output.stderr);
    assert!(!text.contains('\0'), "a raw NUL in {text:?}");
    assert!(
        !text.contains("ParseError") && !text.contains("ExpectedSet"),
        "the parser's debug dump in {text}"
    );
    assert!(
        text.contains("bad.ply")
            && text.contains("line 4")
            && text.contains(r#""property float x\0\0""#),
        "{text}"
    );
}

/// Regularize params that would exhaust a worker (a hidden width of 10^8 once aborted the
/// process on a 21 GB allocation, exit 134) are refused by `stage regularize` at once, naming
/// the limit, before the ingest and lift it needs have run: nothing is written.
#[test]
fn stage_regularize_refuses_sizes_past_the_limits_before_running_anything() {
    let folder = tempfile::tempdir().unwrap();
    let store = folder.path().join("store");
    let output = worker()
        .args(["stage", "regularize", "--store"])
        .arg(&store)
        .args([
            "--dataset",
            "d",
            "--scene",
            "s",
            "--hidden-width",
            "100000000",
        ])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(1), "{text}");
    assert!(
        text.contains("MAX_HIDDEN_WIDTH") && text.contains("100000000"),
        "{text}"
    );
    assert!(
        !store.join("artifacts").exists(),
        "nothing is committed before the refusal"
    );
}
