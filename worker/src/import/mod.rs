//! `nrgs-worker import langsplat`: a LangSplat-prepared LERF-OVS tree and graphdeco 3DGS
//! training outputs, validated per scene, copied into the store and registered with the
//! coordinator in one command (docs/store.md §Importing real data).
//!
//! Nothing half-copied is ever visible: every file goes first to `imports/<id>/…` in the store,
//! and only when all of them are there are they moved to `datasets/<dataset>/…`, scene by
//! scene (a rename on a local store; a copy and a delete on S3); a failure deletes the staging
//! prefix. The dataset's scenes are registered only after that.

mod scene;
#[cfg(test)]
mod tests;

pub use scene::{FEATURE_DIM, SceneReport, SceneSources, validate_scene};

use crate::formats::text_embeddings::read_text_embeddings;
use anyhow::{Context, Result, bail};
use nrgs_schemas::api::{DatasetInfo, RegisterDataset};
use nrgs_schemas::artifact::{dataset_file_key, text_embeddings_key};
use nrgs_schemas::stage::Protocol;
use nrgs_schemas::{DatasetName, SceneName};
use nrgs_store::Store;
use std::collections::HashSet;
use std::path::{Path, PathBuf};

/// `nrgs-worker import …`.
#[derive(Debug, clap::Subcommand)]
pub enum ImportCommand {
    /// A LangSplat-prepared LERF-OVS tree and graphdeco 3DGS outputs.
    Langsplat(LangsplatArgs),
}

/// The arguments of `import langsplat`.
#[derive(Debug, Clone, clap::Args)]
pub struct LangsplatArgs {
    /// The prepared data: `DIR/<scene>/sparse/0/`, `images/`, `language_features/`.
    #[arg(long)]
    pub data: PathBuf,
    /// The 3DGS outputs: `DIR/<scene>/point_cloud/iteration_<N>/point_cloud.ply`, `cameras.json`.
    #[arg(long)]
    pub outputs: PathBuf,
    /// The LERF-OVS labels: `DIR/<scene>/frame_XXXXX.json`.
    #[arg(long)]
    pub labels: PathBuf,
    /// The dataset's name in the store and at the coordinator.
    #[arg(long)]
    pub dataset: DatasetName,
    /// The object store to copy into (a folder, file://, s3://).
    #[arg(long, env = "NRGS_STORE")]
    pub store: String,
    /// Only these scenes (comma separated); default: every scene of the label folder.
    #[arg(long, value_delimiter = ',')]
    pub scenes: Option<Vec<SceneName>>,
    /// The training iteration to take; default: the highest in each output folder.
    #[arg(long)]
    pub iteration: Option<u32>,
    /// `nrgs` (the paper's: labelled frames held out of the lift) or `langsplat` (every image
    /// lifted, the labelled frames scored, as LangSplat's and OccamLGS's scripts do).
    #[arg(long, default_value = "nrgs")]
    pub protocol: Protocol,
    /// The text embeddings to copy in (`scripts/text_embeddings.py` makes them); every query
    /// of the labels must have one. Without it, the store's are checked when present.
    #[arg(long)]
    pub text_embeddings: Option<PathBuf>,
    /// Refuse the whole import when any scene has a problem (default: skip that scene).
    #[arg(long)]
    pub strict: bool,
    /// Validate and print the table; copy nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// Print the validation as JSON.
    #[arg(long)]
    pub json: bool,
    /// Register the dataset with this coordinator when copied.
    #[arg(long, env = "NRGS_COORDINATOR")]
    pub coordinator: Option<String>,
    /// The coordinator's bearer token.
    #[arg(long, env = "NRGS_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
}

/// What an import did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ImportOutcome {
    pub dataset: String,
    pub protocol: Protocol,
    pub scenes: Vec<SceneReport>,
    /// The scenes copied into the store.
    pub imported: Vec<String>,
    pub bytes_copied: u64,
    pub registered: Option<DatasetInfo>,
    /// Whether the queries were checked against text embeddings (a file given or in the store).
    pub text_embeddings_checked: bool,
}

/// The scenes: `--scenes`, or every sub-folder of the label folder.
fn scene_names(args: &LangsplatArgs) -> Result<Vec<SceneName>> {
    if let Some(scenes) = &args.scenes {
        return Ok(scenes.clone());
    }
    let entries = std::fs::read_dir(&args.labels).with_context(|| {
        format!(
            "{}: cannot read the label folder; expected LABELS/<scene>/frame_XXXXX.json",
            args.labels.display()
        )
    })?;
    let mut scenes: Vec<String> = entries
        .flatten()
        .filter(|entry| entry.path().is_dir())
        .filter_map(|entry| entry.file_name().into_string().ok())
        .collect();
    scenes.sort();
    if scenes.is_empty() {
        bail!(
            "{}: no scene folder in it; expected LABELS/<scene>/frame_XXXXX.json",
            args.labels.display()
        );
    }
    scenes
        .into_iter()
        .map(|name| {
            SceneName::new(name.clone()).map_err(|e| anyhow::anyhow!("scene {name:?}: {e}"))
        })
        .collect()
}

/// The queries of a text-embeddings file.
fn known_queries(bytes: bytes::Bytes, file: &str) -> Result<HashSet<String>> {
    let embeddings = read_text_embeddings(bytes, file, Some(FEATURE_DIM))?;
    Ok(embeddings
        .queries
        .into_iter()
        .map(|(text, _)| text)
        .collect())
}

/// Validates every scene, copies the good ones (all or none with `--strict`) and registers them.
pub async fn import_langsplat(args: &LangsplatArgs) -> Result<ImportOutcome> {
    let store = Store::open(&args.store)?;
    let names = scene_names(args)?;
    let queries = match &args.text_embeddings {
        Some(path) => {
            let bytes = crate::formats::read_file(path)?;
            Some(known_queries(bytes.into(), &path.display().to_string())?)
        }
        None => match store.get(&text_embeddings_key(&args.dataset)).await {
            Ok(bytes) => Some(known_queries(bytes, &text_embeddings_key(&args.dataset))?),
            Err(nrgs_store::StoreError::NotFound { .. }) => None,
            Err(error) => return Err(error.into()),
        },
    };
    let reports: Vec<SceneReport> = names
        .iter()
        .map(|scene| {
            let sources = SceneSources {
                scene: scene.to_string(),
                data: args.data.join(scene.as_str()),
                output: args.outputs.join(scene.as_str()),
                labels: args.labels.join(scene.as_str()),
            };
            validate_scene(&sources, args.iteration, args.protocol, queries.as_ref())
        })
        .collect();
    let mut outcome = ImportOutcome {
        dataset: args.dataset.to_string(),
        protocol: args.protocol,
        scenes: reports,
        imported: Vec::new(),
        bytes_copied: 0,
        registered: None,
        text_embeddings_checked: queries.is_some(),
    };
    // The scenes without a problem, with their names.
    let good: Vec<(&SceneName, &SceneReport)> = names
        .iter()
        .zip(&outcome.scenes)
        .filter(|(_, r)| r.problems.is_empty())
        .collect();
    let bad = outcome.scenes.len() - good.len();
    if args.dry_run {
        return Ok(outcome);
    }
    if good.is_empty() {
        bail!("no scene can be imported: {}", problems(&outcome.scenes));
    }
    if args.strict && bad > 0 {
        bail!(
            "--strict: {bad} of {} scenes have problems, nothing copied: {}",
            outcome.scenes.len(),
            problems(&outcome.scenes)
        );
    }
    for (scene, _) in &good {
        let folder = dataset_file_key(&args.dataset, scene, "");
        if !store.list(folder.trim_end_matches('/')).await?.is_empty() {
            bail!(
                "{folder}: the store already has this scene; import under another --dataset \
                 name or delete the folder first (nothing copied)"
            );
        }
    }
    let id = uuid::Uuid::new_v4().simple().to_string();
    let staging = format!("imports/{id}");
    let copied = copy_staged(&store, &staging, &good, args.text_embeddings.as_deref()).await;
    let bytes = match copied {
        Ok(bytes) => bytes,
        Err(error) => {
            let _ = store.delete_prefix(&staging).await;
            store.remove_empty_folders("imports");
            return Err(error.context(format!("copying into {} (nothing kept)", store.url())));
        }
    };
    // Commit: every file is staged; move them into place.
    for (scene, report) in &good {
        for relative in staged_names(report) {
            store
                .rename(
                    &format!("{staging}/{scene}/{relative}"),
                    &dataset_file_key(&args.dataset, scene, &relative),
                )
                .await?;
        }
    }
    outcome.imported = good.iter().map(|(scene, _)| scene.to_string()).collect();
    if args.text_embeddings.is_some() {
        store
            .rename(
                &format!("{staging}/text_embeddings.parquet"),
                &text_embeddings_key(&args.dataset),
            )
            .await?;
    }
    store.remove_empty_folders("imports");
    outcome.bytes_copied = bytes;
    if let Some(url) = &args.coordinator {
        let token = args
            .token
            .clone()
            .context("--coordinator needs a bearer token: set NRGS_TOKEN or --token")?;
        let client = crate::client::CoordinatorClient::new(url, &token)?;
        let body = RegisterDataset {
            name: args.dataset.clone(),
            scenes: good.iter().map(|(scene, _)| (*scene).clone()).collect(),
            protocol: args.protocol,
        };
        outcome.registered = Some(client.register_dataset(&body).await.with_context(|| {
            format!(
                "registering dataset {} with {url} (the files are imported; register \
                         them with: nrgs-coordinator datasets add --name {} --scenes {} \
                         --protocol {})",
                args.dataset,
                args.dataset,
                outcome.imported.join(","),
                args.protocol
            )
        })?);
    }
    Ok(outcome)
}

fn problems(reports: &[SceneReport]) -> String {
    reports
        .iter()
        .flat_map(|r| r.problems.iter().map(move |p| format!("{}: {p}", r.scene)))
        .collect::<Vec<_>>()
        .join("; ")
}

/// The paths inside a scene's folder that the import writes, `test.txt` included.
fn staged_names(report: &SceneReport) -> Vec<String> {
    let mut names: Vec<String> = report.files.iter().map(|(_, r)| r.clone()).collect();
    names.push("test.txt".into());
    names
}

/// Copies every file of the good scenes (and the text embeddings) under `staging`, with a
/// progress bar over the bytes; returns the bytes copied.
async fn copy_staged(
    store: &Store,
    staging: &str,
    scenes: &[(&SceneName, &SceneReport)],
    text_embeddings: Option<&Path>,
) -> Result<u64> {
    let mut files: Vec<(PathBuf, String)> = Vec::new();
    for (scene, report) in scenes {
        for (source, relative) in &report.files {
            files.push((source.clone(), format!("{staging}/{scene}/{relative}")));
        }
        store
            .put(
                &format!("{staging}/{scene}/test.txt"),
                bytes::Bytes::from(report.test_txt.clone()),
            )
            .await?;
    }
    if let Some(path) = text_embeddings {
        files.push((
            path.to_path_buf(),
            format!("{staging}/text_embeddings.parquet"),
        ));
    }
    let total: u64 = files
        .iter()
        .map(|(path, _)| std::fs::metadata(path).map_or(0, |m| m.len()))
        .sum();
    let bar = indicatif::ProgressBar::new(total).with_style(
        indicatif::ProgressStyle::with_template(
            "{msg:>10} [{bar:30}] {binary_bytes}/{binary_total_bytes} {binary_bytes_per_sec} ETA {eta}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_message("copying");
    let mut done = 0u64;
    for (source, key) in &files {
        let sent = store
            .put_file(key, source, |sent| bar.set_position(done + sent))
            .await
            .with_context(|| format!("copying {}", source.display()))?;
        done += sent;
    }
    bar.finish_and_clear();
    Ok(done)
}

/// The validation table, one block per scene.
pub fn print_table(outcome: &ImportOutcome) {
    println!(
        "dataset {} · protocol {} ({})",
        outcome.dataset,
        outcome.protocol,
        match outcome.protocol {
            Protocol::Nrgs => "labelled frames held out of the lift",
            Protocol::Langsplat => "every image lifted, labelled frames scored",
        }
    );
    println!(
        "{:<16} {:>6} {:>10} {:>3} {:<14} {:>6} {:>9} {:>8} {:>20} {:>6} {:>7}",
        "scene",
        "iter",
        "gaussians",
        "sh",
        "cameras",
        "images",
        "lifted",
        "features",
        "masks g1/g2/g3",
        "labels",
        "queries"
    );
    for r in &outcome.scenes {
        let or_dash = |value: Option<String>| value.unwrap_or_else(|| "–".into());
        println!(
            "{:<16} {:>6} {:>10} {:>3} {:<14} {:>6} {:>9} {:>8} {:>20} {:>6} {:>7}",
            r.scene,
            or_dash(r.iteration.map(|i| i.to_string())),
            or_dash(r.num_gaussians.map(|n| n.to_string())),
            or_dash(r.sh_degree.map(|n| n.to_string())),
            or_dash(r.cameras_from.clone()),
            r.num_images,
            r.num_lifted_images,
            format!("{}/{}", r.num_features_present, r.num_lifted_images),
            format!(
                "{}/{}/{}",
                r.masks_per_level[0], r.masks_per_level[1], r.masks_per_level[2]
            ),
            r.num_label_frames,
            r.queries.len(),
        );
        if !r.camera_models.is_empty() {
            let models: Vec<String> = r
                .camera_models
                .iter()
                .map(|(model, n)| format!("{model} ×{n}"))
                .collect();
            println!("    camera models: {}", models.join(", "));
        }
        if r.num_image_files > 0 {
            println!(
                "    images/: {} sizes read, {} differ from their camera",
                r.num_image_files, r.num_image_size_mismatches
            );
        }
        if r.num_rescaled_labels > 0 {
            println!(
                "    {} label frames are another size than their image (uniform rescale)",
                r.num_rescaled_labels
            );
        }
        for warning in &r.warnings {
            println!("    warning: {warning}");
        }
        for problem in &r.problems {
            println!("    PROBLEM (scene skipped): {problem}");
        }
    }
    if !outcome.text_embeddings_checked {
        println!(
            "warning: no text embeddings given (--text-embeddings) or in the store; evaluate \
             needs them: python3 scripts/text_embeddings.py --labels DIR --store URL --dataset {}",
            outcome.dataset
        );
    }
    if !outcome.imported.is_empty() {
        println!(
            "imported {} scenes ({:.1} MB) into datasets/{}/",
            outcome.imported.len(),
            outcome.bytes_copied as f64 / 1e6,
            outcome.dataset
        );
    }
    if let Some(info) = &outcome.registered {
        println!(
            "registered dataset {} (protocol {}) with {} scenes",
            info.name,
            info.protocol,
            info.scenes.len()
        );
    }
}

/// Runs `nrgs-worker import …`.
pub async fn run_cli(command: ImportCommand) -> Result<()> {
    let ImportCommand::Langsplat(args) = command;
    let outcome = import_langsplat(&args).await;
    match outcome {
        Ok(outcome) => {
            if args.json {
                println!("{}", serde_json::to_string_pretty(&outcome)?);
            } else {
                print_table(&outcome);
                if args.dry_run {
                    println!("--dry-run: nothing copied");
                } else if args.coordinator.is_none() {
                    println!(
                        "register it: nrgs-coordinator datasets add --name {} --scenes {} \
                         --protocol {}",
                        outcome.dataset,
                        outcome.imported.join(","),
                        outcome.protocol
                    );
                }
            }
            Ok(())
        }
        Err(error) => Err(error),
    }
}
