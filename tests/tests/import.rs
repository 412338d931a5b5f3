//! `nrgs-worker import langsplat` as a user runs it: a LangSplat / graphdeco tree on disk
//! (made from a synthetic scene), imported into a store and registered with a real
//! coordinator in one command; `inspect` tells the two `cameras.json` forms apart.

use anyhow::{Context, Result, ensure};
use nrgs_schemas::api::DatasetInfo;
use nrgs_tests::{TEST_TOKEN, TestTimings, binary, start_coordinator};
use std::path::Path;
use std::process::Command;

fn worker(args: &[&str]) -> Result<std::process::Output> {
    Command::new(binary("nrgs-worker"))
        .args(args)
        .env("NRGS_TOKEN", TEST_TOKEN)
        .env("RUST_LOG", "warn")
        .env_remove("NRGS_STORE")
        .env_remove("NRGS_COORDINATOR")
        .output()
        .context("running nrgs-worker")
}

fn ok(output: std::process::Output, what: &str) -> Result<String> {
    ensure!(
        output.status.success(),
        "{what} failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    Ok(String::from_utf8(output.stdout)?)
}

/// Copies the synthetic scene's files into the layout LangSplat and graphdeco leave.
fn lay_out(scene_folder: &Path, root: &Path) -> Result<()> {
    let data = root.join("data/scene_000");
    let output = root.join("output/scene_000");
    let labels = root.join("label/scene_000");
    for (from, to) in [
        ("sparse", data.join("sparse")),
        ("language_features", data.join("language_features")),
        ("label", labels.clone()),
    ] {
        std::fs::create_dir_all(&to)?;
        copy_tree(&scene_folder.join(from), &to)?;
    }
    let iteration = output.join("point_cloud/iteration_30000");
    std::fs::create_dir_all(&iteration)?;
    std::fs::copy(
        scene_folder.join("point_cloud.ply"),
        iteration.join("point_cloud.ply"),
    )?;
    Ok(())
}

fn copy_tree(from: &Path, to: &Path) -> Result<()> {
    for entry in std::fs::read_dir(from).with_context(|| format!("{}", from.display()))? {
        let entry = entry?;
        let target = to.join(entry.file_name());
        if entry.path().is_dir() {
            std::fs::create_dir_all(&target)?;
            copy_tree(&entry.path(), &target)?;
        } else {
            std::fs::copy(entry.path(), target)?;
        }
    }
    Ok(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_langsplat_tree_imports_and_registers_in_one_command() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let hand = dir.path().join("hand");
    ok(
        worker(&[
            "synth",
            "--store",
            hand.to_str().context("utf-8")?,
            "--dataset",
            "hand",
            "--gaussians",
            "3000",
            "--train-views",
            "6",
            "--test-views",
            "2",
            "--width",
            "80",
            "--height",
            "60",
        ])?,
        "synth",
    )?;
    let tree = dir.path().join("tree");
    lay_out(&hand.join("datasets/hand/scene_000"), &tree)?;
    let texts = hand.join("datasets/hand/text_embeddings.parquet");

    let store = dir.path().join("store");
    std::fs::create_dir_all(&store)?;
    let (_coordinator, url) = start_coordinator(
        &dir.path().join("coordinator.db"),
        store.to_str().context("utf-8")?,
        "127.0.0.1:0",
        TestTimings::lease(30_000),
        &dir.path().join("coordinator.log"),
    )?;
    let path = |p: &Path| p.to_str().unwrap_or_default().to_string();
    let (data, outputs, labels) = (
        path(&tree.join("data")),
        path(&tree.join("output")),
        path(&tree.join("label")),
    );
    let common = [
        "import",
        "langsplat",
        "--data",
        &data,
        "--outputs",
        &outputs,
        "--labels",
        &labels,
        "--dataset",
        "lerf",
        "--store",
        store.to_str().context("utf-8")?,
    ];

    // A dry run prints the validation as JSON and copies nothing.
    let mut dry = common.to_vec();
    dry.extend(["--dry-run", "--json"]);
    let report: serde_json::Value = serde_json::from_str(&ok(worker(&dry)?, "dry run")?)?;
    let scene = &report["scenes"][0];
    ensure!(scene["scene"] == "scene_000", "{report}");
    ensure!(
        scene["problems"].as_array().is_some_and(|p| p.is_empty()),
        "{report}"
    );
    ensure!(
        scene["num_lifted_images"] == 6 && scene["num_label_frames"] == 2,
        "{report}"
    );
    ensure!(
        scene["iteration"] == 30000 && scene["sh_degree"].is_number(),
        "{report}"
    );
    ensure!(report["text_embeddings_checked"] == false, "{report}");
    ensure!(!store.join("datasets").exists(), "a dry run copies nothing");

    let mut real = common.to_vec();
    let texts = path(&texts);
    real.extend(["--text-embeddings", &texts, "--coordinator", &url]);
    let stdout = ok(worker(&real)?, "import")?;
    ensure!(stdout.contains("scene_000"), "{stdout}");
    ensure!(
        stdout.contains("registered dataset lerf (protocol nrgs) with 1 scenes"),
        "{stdout}"
    );
    let datasets: Vec<DatasetInfo> = reqwest::Client::new()
        .get(format!("{url}/api/datasets"))
        .bearer_auth(TEST_TOKEN)
        .send()
        .await?
        .json()
        .await?;
    ensure!(
        datasets.iter().any(|d| d.name == "lerf"
            && d.scenes == ["scene_000"]
            && d.protocol == nrgs_schemas::stage::Protocol::Nrgs),
        "{datasets:?}"
    );
    for file in [
        "datasets/lerf/scene_000/point_cloud.ply",
        "datasets/lerf/scene_000/sparse/0/images.bin",
        "datasets/lerf/scene_000/test.txt",
        "datasets/lerf/text_embeddings.parquet",
    ] {
        ensure!(store.join(file).is_file(), "{file} imported");
    }
    ensure!(
        !store.join("imports").exists(),
        "the staging folder is gone"
    );

    // inspect names the camera form of a graphdeco cameras.json.
    let cameras = nrgs_worker::formats::graphdeco_cameras::write_graphdeco_cameras(&[
        nrgs_schemas::CameraRecord {
            name: "frame_00001".into(),
            width: 80,
            height: 60,
            fx: 70.0,
            fy: 70.0,
            cx: 40.0,
            cy: 30.0,
            world_to_camera: [
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 3.0],
                [0.0, 0.0, 0.0, 1.0],
            ],
            split: nrgs_schemas::Split::Train,
        },
    ]);
    let file = dir.path().join("cameras.json");
    std::fs::write(&file, cameras)?;
    let text = ok(worker(&["inspect", &path(&file)])?, "inspect")?;
    ensure!(text.contains("graphdeco 3DGS cameras.json"), "{text}");
    Ok(())
}
