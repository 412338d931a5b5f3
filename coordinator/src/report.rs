//! `nrgs-coordinator report --run ID --out DIR`: the benchmark report as Markdown with its SVG
//! figures beside it, built from the stored results (nothing is recomputed): the per-scene
//! mIoU (the paper's Tables 1-2 layout) and localization accuracy (Table 3), the ablation
//! (Table 4), the sweep heatmaps, the noise study over the runs given with `--noise-run`, the
//! runtime per stage and scene, and the provenance of every number.

use crate::charts::{BarGroup, bar_chart_svg, heatmap_svg, training_svg};
use crate::db::Pool;
use crate::db::{self, DbError};
use crate::summary::{METRICS, Rank, RunSummary, SceneTable, Setting, trial_label};
use crate::training::{SettingCurve, TrainingCache, setting_curves};
use anyhow::{Context, Result, bail};
use nrgs_schemas::stage::RegularizeParams;
use nrgs_store::Store;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// `report`'s arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct ReportArgs {
    /// The run whose tables the report shows.
    #[arg(long)]
    pub run: String,
    /// Runs of the same trials on datasets with other noise levels, in increasing noise
    /// (repeat the flag); with the main run they make the noise study.
    #[arg(long = "noise-run")]
    pub noise_runs: Vec<String>,
    /// The folder to write `report.md` and its SVG figures into (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// The coordinator's SQLite database.
    #[arg(long = "db", env = "NRGS_DB", default_value = crate::config::DEFAULT_DATABASE)]
    pub database: String,
    /// The object store the run's artifacts are in (the training curves are read from the
    /// regularize manifests there).
    #[arg(long, env = "NRGS_STORE", default_value = crate::config::DEFAULT_STORE)]
    pub store: String,
    /// `markdown`: report.md and its SVG figures; `latex`: those and `tables.tex`, the
    /// tables as LaTeX (booktabs) for a paper.
    #[arg(long, value_enum, default_value_t = ReportFormat::Markdown)]
    pub format: ReportFormat,
    /// Read the report from a running coordinator over REST (`GET /api/runs/{id}/report`)
    /// instead of from `--db` and `--store`, so that it runs on any host that reaches the
    /// coordinator.
    #[arg(long)]
    pub coordinator: Option<String>,
    #[command(flatten)]
    pub token: crate::config::TokenArgs,
}

/// What `report` writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ReportFormat {
    Markdown,
    Latex,
}

/// LaTeX for a piece of text: the special characters escaped, γ, λ and ± in math mode.
pub fn latex_text(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '\\' => out.push_str("\\textbackslash{}"),
            '&' | '%' | '$' | '#' | '_' | '{' | '}' => {
                out.push('\\');
                out.push(c);
            }
            '~' => out.push_str("\\textasciitilde{}"),
            '^' => out.push_str("\\textasciicircum{}"),
            'γ' => out.push_str("$\\gamma$"),
            'λ' => out.push_str("$\\lambda$"),
            '±' => out.push_str("$\\pm$"),
            '·' => out.push_str("$\\cdot$"),
            other => out.push(other),
        }
    }
    out
}

/// A table as a LaTeX (booktabs) `table` float: best of each column `\textbf`, second
/// `\underline`, the mean ± std over seeds as the Markdown shows it. Needs
/// `\usepackage{booktabs}`.
pub fn latex_table(table: &SceneTable, first_header: &str, caption: &str) -> String {
    let mut out = String::from("\\begin{table}[t]\n\\centering\n");
    let _ = writeln!(out, "\\caption{{{}}}", latex_text(caption));
    let _ = writeln!(
        out,
        "\\begin{{tabular}}{{l{}}}",
        "r".repeat(table.columns.len())
    );
    out.push_str("\\toprule\n");
    let mut header = vec![latex_text(first_header)];
    header.extend(table.columns.iter().map(|c| latex_text(c)));
    let _ = writeln!(out, "{} \\\\", header.join(" & "));
    out.push_str("\\midrule\n");
    for (r, row) in table.rows.iter().enumerate() {
        let mut cells = vec![latex_text(&row.label)];
        for c in 0..table.columns.len() {
            let Some(value) = row.values[c] else {
                cells.push("--".into());
                continue;
            };
            let text = match (table.ranked, row.stats[c]) {
                (true, Some(stat)) => stat.text(3),
                (true, None) => format!("{value:.3}"),
                (false, _) => format!("{value:.1}"),
            };
            let mut text = latex_text(&text);
            text = match table.rank(r, c) {
                Rank::Best => format!("\\textbf{{{text}}}"),
                Rank::Second => format!("\\underline{{{text}}}"),
                Rank::Other => text,
            };
            if table.is_partial_mean(r, c) {
                text.push_str("$^*$");
            }
            cells.push(text);
        }
        let _ = writeln!(out, "{} \\\\", cells.join(" & "));
    }
    out.push_str("\\bottomrule\n\\end{tabular}\n\\end{table}\n");
    out
}

/// A value for a Markdown table: three decimals (the mean over seeds, `± std` with two seeds
/// or more, `(n 1/2)` when seeds are missing), best bold, second underlined.
fn cell(table: &SceneTable, row: usize, column: usize) -> String {
    let Some(value) = table.rows[row].values[column] else {
        return "–".into();
    };
    let text = match (table.ranked, table.rows[row].stats[column]) {
        (true, Some(stat)) => stat.text(3),
        (true, None) => format!("{value:.3}"),
        (false, _) => format!("{value:.1}"),
    };
    let text = match table.rank(row, column) {
        Rank::Best => format!("**{text}**"),
        Rank::Second => format!("<u>{text}</u>"),
        Rank::Other => text,
    };
    if table.is_partial_mean(row, column) {
        format!("{text}\\*")
    } else {
        text
    }
}

/// A table as Markdown (pipes in labels escaped).
pub fn markdown_table(table: &SceneTable, first_header: &str) -> String {
    let escape = |s: &str| s.replace('|', "\\|");
    let mut out = format!("| {} |", escape(first_header));
    for column in &table.columns {
        let _ = write!(out, " {} |", escape(column));
    }
    out.push_str("\n|---|");
    out.push_str(&"---:|".repeat(table.columns.len()));
    out.push('\n');
    for (r, row) in table.rows.iter().enumerate() {
        let _ = write!(out, "| {} |", escape(&row.label));
        for c in 0..table.columns.len() {
            let _ = write!(out, " {} |", cell(table, r, c));
        }
        out.push('\n');
    }
    for (column, best, second) in table.close_calls() {
        let _ = write!(
            out,
            "\n{}: the best ({best}) and the second ({second}) are within one standard deviation over seeds; these seeds do not decide between them.\n",
            table.columns[column]
        );
    }
    out
}

/// The setting that stands for the method in the noise study: the default params (γ = 3,
/// λ_cos = 1, shared, variance-weighted) if the run has them, else the shared weighted
/// setting with the best mean mIoU over seeds.
pub fn method_setting(summary: &RunSummary) -> Option<&Setting> {
    let defaults = RegularizeParams::default();
    let is_default = |s: &&Setting| {
        s.params.as_ref().is_some_and(|p| {
            p.gamma == defaults.gamma
                && p.lambda_cos == defaults.lambda_cos
                && p.variant == defaults.variant
                && p.variance_weighted
        })
    };
    summary.settings.iter().find(is_default).or_else(|| {
        summary
            .settings
            .iter()
            .filter(|s| s.configuration() == Some((true, "shared")))
            .max_by(|a, b| {
                let mean = |s: &Setting| summary.stat(s, "miou").map_or(f64::MIN, |s| s.mean);
                mean(a).total_cmp(&mean(b))
            })
    })
}

/// One line of the noise study.
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseLevel {
    pub run_id: String,
    pub dataset: String,
    pub method_trial: Option<String>,
    /// `(baseline, method)` means per metric, in [`METRICS`] order.
    pub means: Vec<(Option<f64>, Option<f64>)>,
}

impl NoiseLevel {
    /// The level of one run, with means over `scenes` only (the scenes every run of the
    /// study has, so that the levels compare the same scenes).
    fn of(summary: &RunSummary, scenes: &[String]) -> NoiseLevel {
        let method = method_setting(summary);
        let baseline = summary.settings.iter().find(|s| s.baseline);
        let means = METRICS
            .iter()
            .map(|(metric, _)| {
                // Per seed the mean over `scenes`, then the mean over seeds.
                let over = |setting: &Setting| {
                    crate::summary::mean(setting.trials().filter_map(|trial| {
                        crate::summary::mean(
                            scenes
                                .iter()
                                .filter_map(|scene| summary.value(trial, scene, metric)),
                        )
                    }))
                };
                (baseline.and_then(over), method.and_then(over))
            })
            .collect();
        NoiseLevel {
            run_id: summary.info.id.clone(),
            dataset: summary.info.dataset.clone(),
            method_trial: method.map(|s| s.name.clone()),
            means,
        }
    }
}

/// Everything the report shows, loaded from the database.
pub struct Report {
    pub main: RunSummary,
    pub noise: Vec<RunSummary>,
    /// `(name, threads)` of the workers that ran the main run's jobs.
    pub workers: Vec<(String, i64)>,
    /// The main run's training curves per setting, or why they could not be read.
    pub training: Result<Vec<SettingCurve>, String>,
}

impl Report {
    pub async fn load(
        pool: &Pool,
        store: &Store,
        run: &str,
        noise_runs: &[String],
    ) -> Result<Report> {
        let load = |id: String| async move {
            RunSummary::load(pool, &id)
                .await?
                .with_context(|| format!("the database has no run {id:?}"))
        };
        let main = load(run.to_string()).await?;
        let mut noise = Vec::new();
        for id in noise_runs {
            noise.push(load(id.clone()).await?);
        }
        let workers = run_workers(pool, run).await?;
        let training = setting_curves(pool, store, &TrainingCache::default(), &main, usize::MAX)
            .await
            .map(Option::unwrap_or_default)
            .map_err(|e| e.to_string());
        Ok(Report {
            main,
            noise,
            workers,
            training,
        })
    }

    /// The main run's tables as LaTeX (booktabs): per-scene mIoU and localization accuracy,
    /// and the ablation when the run has one.
    pub fn latex(&self) -> String {
        let s = &self.main;
        let mut out = format!(
            "% NRGS benchmark tables of run {} (dataset {}, protocol {}), written by nrgs-coordinator report.\n\
             % Needs \\usepackage{{booktabs}}. Cells: mean over seeds, ± the sample std from two\n\
             % seeds on; best \\textbf, second \\underline.\n\n",
            s.info.id, s.info.dataset, s.info.protocol
        );
        for (metric, label) in METRICS {
            out.push_str(&latex_table(
                &s.scene_table(metric),
                "setting",
                &format!("{label} per scene ({})", s.info.dataset),
            ));
            out.push('\n');
        }
        if let Some(ablation) = s.ablation() {
            out.push_str(&latex_table(
                &ablation,
                "configuration",
                "Ablation (means over scenes)",
            ));
        }
        out
    }

    /// The Markdown and the SVG figures `(file name, contents)`.
    pub fn render(&self) -> (String, Vec<(String, String)>) {
        let s = &self.main;
        let info = &s.info;
        let mut md = String::new();
        let mut figures = Vec::new();
        let _ = writeln!(md, "# NRGS benchmark report: run `{}`\n", info.id);
        let wall = match (s.started_ms, s.last_completed_ms) {
            (Some(a), Some(b)) => crate::dashboard::duration(b - a),
            _ => "–".into(),
        };
        let _ = writeln!(
            md,
            "Dataset **{}** (protocol `{}`: {}), {} scenes, {} trials, run state **{}**, {} jobs ({} succeeded, {} failed); wall time (first lease to last completion) {wall}.\n",
            info.dataset,
            info.protocol,
            crate::dashboard::protocol_words(info.protocol),
            info.scenes.len(),
            info.trials.len(),
            info.state,
            info.jobs.total(),
            info.jobs.succeeded,
            info.jobs.failed,
        );
        md.push_str(
            "Seeds are replicates: each row is a setting, each cell the mean over its seeds with the sample standard deviation (`± std`, from two seeds on) and `(n k/m)` where only k of its m seeds have the figure. A mean over scenes is, per seed, the mean over the scenes that seed has, then the mean over seeds. Best of each column (by the mean) in **bold**, second <u>underlined</u>.\n\n",
        );
        for (n, (metric, label)) in METRICS.iter().enumerate() {
            let _ = writeln!(
                md,
                "## {} per scene ({})\n",
                label,
                if n == 0 {
                    "the paper's Tables 1-2"
                } else {
                    "the paper's Table 3"
                }
            );
            let table = s.scene_table(metric);
            md.push_str(&markdown_table(&table, "trial"));
            if (0..table.rows.len()).any(|r| table.is_partial_mean(r, table.columns.len() - 1)) {
                md.push_str(
                    "\n\\* mean over the scenes finished so far (the run is not complete).\n",
                );
            }
            md.push('\n');
        }
        md.push_str("## Ablation (the paper's Table 4; means over scenes)\n\n");
        match s.ablation() {
            Some(table) => md.push_str(&markdown_table(&table, "configuration")),
            None => md.push_str(
                "The run has no two (variance-weighted, variant) configurations at one (γ, λ_cos).\n",
            ),
        }
        md.push('\n');

        md.push_str("## Sweep over γ × λ_cos\n\n");
        let mut any_map = false;
        for (metric, label) in METRICS {
            for (i, map) in s.heatmaps(metric, None).iter().enumerate() {
                any_map = true;
                let name = format!("heatmap-{metric}-{i}.svg");
                figures.push((
                    name.clone(),
                    heatmap_svg(map, &format!("mean {label}")).into_string(),
                ));
                let _ = writeln!(md, "![mean {label}, {}]({name})\n", map.title);
                let mut grid = format!("| γ \\ λ_cos ({label}, {}) |", map.title);
                for lambda in &map.columns {
                    let _ = write!(grid, " {lambda} |");
                }
                grid.push_str("\n|---|");
                grid.push_str(&"---:|".repeat(map.columns.len()));
                grid.push('\n');
                let best = map.best().map(|c| (c.row, c.column));
                for gamma in &map.rows {
                    let _ = write!(grid, "| {gamma} |");
                    for lambda in &map.columns {
                        let stat = map.cell(*gamma, *lambda).and_then(|c| c.stat);
                        let text = stat.map_or("–".to_string(), |s| s.text(3));
                        if best == Some((*gamma, *lambda)) {
                            let _ = write!(grid, " **{text}** |");
                        } else {
                            let _ = write!(grid, " {text} |");
                        }
                    }
                    grid.push('\n');
                }
                if let Some(baseline) = map.baseline {
                    let _ = writeln!(grid, "\nBaseline (lift only): {baseline:.3}.");
                }
                md.push_str(&grid);
                md.push('\n');
            }
        }
        if !any_map {
            md.push_str("The run has no γ × λ_cos grid.\n\n");
        }

        md.push_str("## Noise study (gain of NRGS over the lift-only baseline)\n\n");
        if self.noise.is_empty() {
            md.push_str("No `--noise-run` was given.\n\n");
        } else {
            let mut levels: Vec<NoiseLevel> = Vec::new();
            // The main run sits where its dataset's noise puts it: the report lists the main
            // run first, then the noise runs in the order given.
            let common: Vec<String> = s
                .info
                .scenes
                .iter()
                .filter(|scene| self.noise.iter().all(|n| n.info.scenes.contains(scene)))
                .cloned()
                .collect();
            let _ = writeln!(
                md,
                "Means over the {} scenes every run of the study has: {}.\n",
                common.len(),
                common.join(", ")
            );
            levels.push(NoiseLevel::of(s, &common));
            levels.extend(self.noise.iter().map(|n| NoiseLevel::of(n, &common)));
            md.push_str("| dataset | run | NRGS trial | baseline mIoU | NRGS mIoU | gain | baseline loc. | NRGS loc. | gain |\n|---|---|---|---:|---:|---:|---:|---:|---:|\n");
            let f = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{v:.3}"));
            let gain = |(b, m): (Option<f64>, Option<f64>)| match (b, m) {
                (Some(b), Some(m)) => format!("{:+.3}", m - b),
                _ => "–".into(),
            };
            for level in &levels {
                let _ = writeln!(
                    md,
                    "| {} | `{}` | {} | {} | {} | {} | {} | {} | {} |",
                    level.dataset,
                    level.run_id,
                    level.method_trial.as_deref().unwrap_or("–"),
                    f(level.means[0].0),
                    f(level.means[0].1),
                    gain(level.means[0]),
                    f(level.means[1].0),
                    f(level.means[1].1),
                    gain(level.means[1]),
                );
            }
            let series = vec!["baseline mIoU".to_string(), "NRGS mIoU".to_string()];
            let groups: Vec<BarGroup> = levels
                .iter()
                .map(|l| BarGroup {
                    label: l.dataset.clone(),
                    values: vec![l.means[0].0, l.means[0].1],
                })
                .collect();
            figures.push((
                "noise-miou.svg".into(),
                bar_chart_svg("mean mIoU per dataset (noise level)", &series, &groups)
                    .into_string(),
            ));
            md.push_str("\n![mean mIoU per noise level](noise-miou.svg)\n\n");
        }

        md.push_str("## Training curves\n\n");
        match &self.training {
            Ok(curves) if !curves.is_empty() => {
                figures.push((
                    "training.svg".into(),
                    training_svg("training loss per epoch (mean over scenes)", curves)
                        .into_string(),
                ));
                md.push_str(
                    "![training loss per epoch; band: lowest to highest seed](training.svg)\n\n",
                );
                md.push_str("| setting | seeds | epochs | first loss | final loss |\n|---|---:|---:|---:|---:|\n");
                for curve in curves {
                    let loss = |p: Option<&crate::training::CurvePoint>| {
                        p.map_or("–".to_string(), |p| format!("{:.5}", p.mean))
                    };
                    let _ = writeln!(
                        md,
                        "| {} | {} | {} | {} | {} |",
                        curve.label.replace('|', "\\|"),
                        curve.seeds,
                        curve.points.len(),
                        loss(curve.points.first()),
                        loss(curve.points.last())
                    );
                }
                md.push('\n');
            }
            Ok(_) => md.push_str("No regularize job finished on every scene.\n\n"),
            Err(error) => {
                let _ = writeln!(md, "The training curves could not be read: {error}\n");
            }
        }

        md.push_str("## Runtime per stage and scene (seconds, lease to completion)\n\n");
        let runtime = s.runtime_table();
        if runtime.rows.is_empty() {
            md.push_str("No job ran (every artifact was a cache hit).\n\n");
        } else {
            md.push_str(&markdown_table(&runtime, "stage"));
            md.push('\n');
        }

        md.push_str("## Provenance\n\n");
        let _ = writeln!(
            md,
            "- Code: nrgs-coordinator {} (commit {}).",
            env!("CARGO_PKG_VERSION"),
            option_env!("NRGS_GIT_COMMIT").unwrap_or("unknown")
        );
        let _ = writeln!(
            md,
            "- Report written {}; the times above were measured on the workers below.",
            crate::dashboard::timestamp(db::now_ms())
        );
        let workers: Vec<String> = self
            .workers
            .iter()
            .map(|(name, threads)| format!("{name} ({threads} threads)"))
            .collect();
        let _ = writeln!(
            md,
            "- Workers that ran the jobs: {}.",
            if workers.is_empty() {
                "none recorded".to_string()
            } else {
                workers.join(", ")
            }
        );
        let _ = writeln!(
            md,
            "- Run created {}; noise runs: {}.",
            crate::dashboard::timestamp(info.created_at_ms),
            if self.noise.is_empty() {
                "none".to_string()
            } else {
                self.noise
                    .iter()
                    .map(|n| format!("`{}` ({})", n.info.id, n.info.dataset))
                    .collect::<Vec<_>>()
                    .join(", ")
            }
        );
        md.push_str("- Trials (the regularize params; seeds are the params' `seed`):\n\n");
        for trial in &s.trials {
            let _ = writeln!(
                md,
                "  - `{}`: {}{}",
                trial.name,
                trial_label(trial),
                trial
                    .params
                    .as_ref()
                    .map(|p| format!(" — `{}`", serde_json::to_string(p).unwrap_or_default()))
                    .unwrap_or_default()
            );
        }
        let _ = writeln!(
            md,
            "\n- The run request as stored:\n\n```json\n{}\n```",
            serde_json::to_string_pretty(&info.request).unwrap_or_default()
        );
        (md, figures)
    }
}

/// The workers that ran a run's jobs, with their thread counts.
async fn run_workers(pool: &Pool, run_id: &str) -> Result<Vec<(String, i64)>, DbError> {
    Ok(sqlx::query_as(
        "SELECT DISTINCT w.name, w.threads FROM run_jobs rj \
         JOIN events e ON e.job_id = rj.job_id AND e.kind = 'leased' \
         JOIN workers w ON w.id = e.worker_id WHERE rj.run_id = $1 ORDER BY w.name",
    )
    .bind(run_id)
    .fetch_all(pool)
    .await?)
}

/// Writes the report into `out`; returns the Markdown file's path.
pub async fn write(pool: &Pool, args: &ReportArgs) -> Result<PathBuf> {
    let store =
        Store::open(&args.store).with_context(|| format!("opening the store {}", args.store))?;
    let report = Report::load(pool, &store, &args.run, &args.noise_runs).await?;
    let (markdown, mut figures) = report.render();
    if args.format == ReportFormat::Latex {
        figures.push(("tables.tex".into(), report.latex()));
    }
    write_files(&args.out, &markdown, &figures)
}

/// `report --coordinator URL`: the same files as [`write()`], made by the coordinator from its
/// database and store (`GET /api/runs/{id}/report`) and unpacked into `--out`.
pub async fn fetch(coordinator: &str, args: &ReportArgs) -> Result<PathBuf> {
    use std::io::Read as _;
    let client = crate::cli::Client::new(&crate::cli::ClientArgs {
        coordinator: coordinator.to_string(),
        token: args.token.clone(),
    });
    let encode =
        |text: &str| url::form_urlencoded::byte_serialize(text.as_bytes()).collect::<String>();
    let mut path = format!("/api/runs/{}/report", encode(&args.run));
    if !args.noise_runs.is_empty() {
        let list: Vec<String> = args.noise_runs.iter().map(|run| encode(run)).collect();
        path.push_str(&format!("?noise_runs={}", list.join(",")));
    }
    let bytes = client.get_bytes(&path).await?;
    let mut archive = zip::ZipArchive::new(std::io::Cursor::new(bytes))
        .with_context(|| format!("the report of {} from {coordinator} is not a zip", args.run))?;
    let mut markdown = None;
    let mut figures = Vec::new();
    for index in 0..archive.len() {
        let mut file = archive.by_index(index)?;
        let name = file.name()?.to_string();
        let mut contents = String::new();
        file.read_to_string(&mut contents)
            .with_context(|| format!("reading {name} of the report archive"))?;
        match name.as_str() {
            "report.md" => markdown = Some(contents),
            "tables.tex" if args.format != ReportFormat::Latex => {}
            _ => figures.push((name, contents)),
        }
    }
    let markdown = markdown.context("the report archive holds no report.md")?;
    write_files(&args.out, &markdown, &figures)
}

/// The report as a zip archive: `report.md`, its SVG figures and `tables.tex`.
pub fn zip_archive(report: &Report) -> Result<Vec<u8>> {
    use std::io::Write as _;
    let (markdown, mut files) = report.render();
    files.insert(0, ("report.md".into(), markdown));
    files.push(("tables.tex".into(), report.latex()));
    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let options =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    for (name, contents) in &files {
        zip.start_file(name.as_str(), options)?;
        zip.write_all(contents.as_bytes())?;
    }
    Ok(zip.finish()?.into_inner())
}

fn write_files(out: &Path, markdown: &str, figures: &[(String, String)]) -> Result<PathBuf> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    for (name, svg) in figures {
        if name.contains('/') {
            bail!("figure name {name:?} must be a plain file name");
        }
        let path = out.join(name);
        std::fs::write(&path, svg).with_context(|| format!("writing {}", path.display()))?;
    }
    let path = out.join("report.md");
    std::fs::write(&path, markdown).with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

#[cfg(test)]
mod tests;
