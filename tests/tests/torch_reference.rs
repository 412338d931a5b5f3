//! The regularize stage against its independent PyTorch implementation
//! (`tests/python/nrgs_reference.py`, docs/benchmarks.md §Reference), as real processes:
//! `synth --preset tiny` (1 scene) → `stage regularize` with `NRGS_TRAINING_EXPORT` → the
//! reference trains the same MLP on the same batches from the same initial weights (its exit
//! status says whether every epoch's mean loss agrees to 1e-3 and the weights p_i to 1e-5) →
//! `stage evaluate` scores both artifacts, whose mIoU must agree to ±0.005.
//!
//! Runs where `import torch, numpy, pyarrow, safetensors` works in `NRGS_TORCH_PYTHON`
//! (default `python3`), and skips with a message elsewhere: torch is about 3 GB, so CI does not
//! install it. Localization is printed, not held: on a `tiny` scene one (frame, query) pair is
//! 0.016 of it, and the two float32 trainings drift apart in the last bits after a few epochs,
//! which flips near-tied arg-maxes (the figures in docs/benchmarks.md §Reference).

use anyhow::{Context, Result, ensure};
use nrgs_tests::binary;
use std::path::Path;
use std::process::Command;

const SCRIPT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/python/nrgs_reference.py");
const DATASET: &str = "torchref";
const SCENE: &str = "scene_000";
/// The mIoU of the two artifacts may differ by this much (the tolerance).
const MIOU_TOLERANCE: f64 = 0.005;

fn python() -> String {
    std::env::var("NRGS_TORCH_PYTHON").unwrap_or_else(|_| "python3".into())
}

fn torch_importable(python: &str) -> bool {
    Command::new(python)
        .args(["-c", "import torch, numpy, pyarrow, safetensors"])
        .output()
        .map(|output| output.status.success())
        .unwrap_or(false)
}

/// Runs `nrgs-worker ARGS` (with `env`), returning stdout and failing with stderr.
fn worker(args: &[&str], env: &[(&str, &Path)]) -> Result<String> {
    let mut command = Command::new(binary("nrgs-worker"));
    command.args(args).env("RUST_LOG", "warn");
    for (key, value) in env {
        command.env(key, value);
    }
    let output = command.output().context("running nrgs-worker")?;
    ensure!(
        output.status.success(),
        "nrgs-worker {args:?} failed:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    Ok(String::from_utf8(output.stdout)?)
}

/// The manifest key a `stage` command prints on its first line.
fn first_line(stdout: &str) -> Result<String> {
    stdout
        .lines()
        .next()
        .map(str::to_owned)
        .with_context(|| format!("no manifest key in {stdout:?}"))
}

/// `stage evaluate --json` of the artifact whose manifest key is `manifest`, labelled `trial`:
/// mIoU and localization accuracy.
fn evaluate(store: &str, trial: &str, manifest: &str) -> Result<(f64, f64)> {
    let args = [
        "stage",
        "evaluate",
        "--store",
        store,
        "--dataset",
        DATASET,
        "--scene",
        SCENE,
        "--features",
        trial,
        "--json",
        "--features-manifest",
        manifest,
    ];
    let stdout = worker(&args, &[])?;
    let evaluation: serde_json::Value =
        serde_json::from_str(&stdout).with_context(|| format!("not JSON: {stdout}"))?;
    let figure = |name: &str| {
        evaluation[name]
            .as_f64()
            .with_context(|| format!("no number {name:?} in the evaluation of {trial}"))
    };
    Ok((figure("miou")?, figure("localization_accuracy")?))
}

#[test]
fn regularize_agrees_with_the_pytorch_reference() -> Result<()> {
    let python = python();
    if !torch_importable(&python) {
        eprintln!(
            "skipped: `{python} -c 'import torch, numpy, pyarrow, safetensors'` fails; set \
             NRGS_TORCH_PYTHON to an interpreter that has them (e.g. a venv with \
             `pip install torch numpy pyarrow safetensors`)"
        );
        return Ok(());
    }
    let dir = tempfile::tempdir()?;
    let store_dir = dir.path().join("store");
    let store = store_dir.to_str().context("a UTF-8 path")?;
    let export = dir.path().join("export");

    worker(
        &[
            "synth",
            "--store",
            store,
            "--preset",
            "tiny",
            "--scenes",
            "1",
            "--seed",
            "5",
            "--dataset",
            DATASET,
        ],
        &[],
    )?;
    let scene = ["--store", store, "--dataset", DATASET, "--scene", SCENE];
    let lifted = first_line(&worker(&[&["stage", "lift"][..], &scene].concat(), &[])?)?;
    let regularized = first_line(&worker(
        &[
            &["stage", "regularize"][..],
            &scene,
            &["--gamma", "3", "--lambda-cos", "1", "--seed", "9"],
        ]
        .concat(),
        &[("NRGS_TRAINING_EXPORT", &export)],
    )?)?;

    let reference = Command::new(&python)
        .arg(SCRIPT)
        .args(["--store", store, "--export"])
        .arg(&export)
        .args(["--lifted", &lifted, "--regularized", &regularized])
        .args(["--threads", "2"])
        .output()
        .context("running the PyTorch reference")?;
    let stdout = String::from_utf8_lossy(&reference.stdout);
    println!("{stdout}");
    ensure!(
        reference.status.success(),
        "the PyTorch reference disagrees with the regularize stage (losses to 1e-3 per epoch, \
         p_i to 1e-5):\n{stdout}\n{}",
        String::from_utf8_lossy(&reference.stderr)
    );
    let reference_key = stdout
        .lines()
        .find_map(|line| line.strip_prefix("reference artifact: "))
        .context("the reference printed no artifact key")?
        .trim()
        .to_owned();

    let trial = "g3_l1_shared_s9";
    let (ours_miou, ours_loc) = evaluate(store, trial, &regularized)?;
    let (torch_miou, torch_loc) = evaluate(store, "torch-reference", &reference_key)?;
    println!(
        "mIoU: rust {ours_miou:.4}, pytorch {torch_miou:.4}; localization: rust {ours_loc:.4}, \
         pytorch {torch_loc:.4}"
    );
    ensure!(
        (ours_miou - torch_miou).abs() <= MIOU_TOLERANCE,
        "mIoU differs by more than {MIOU_TOLERANCE}: rust {ours_miou}, pytorch {torch_miou}"
    );
    Ok(())
}
