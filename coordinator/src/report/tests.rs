//! The report against the REST results of the same run.

use super::*;
use crate::test_support::{fixture, get};
use nrgs_schemas::api::{GridCell, ResultRow};

/// The cells of the Markdown table that follows `heading`, by row label.
fn markdown_rows(md: &str, heading: &str) -> Vec<Vec<String>> {
    let start = md.find(heading).unwrap_or_else(|| panic!("no {heading}"));
    md[start..]
        .lines()
        .skip_while(|l| !l.starts_with('|'))
        .take_while(|l| l.starts_with('|'))
        .filter(|l| !l.starts_with("|---"))
        .map(|l| {
            l.trim_matches('|')
                .split(" |")
                .map(|c| {
                    c.trim()
                        .trim_matches('*')
                        .trim_start_matches("<u>")
                        .trim_end_matches("</u>")
                        .to_string()
                })
                .collect()
        })
        .collect()
}

#[tokio::test]
async fn the_reports_numbers_equal_the_rest_results() {
    let f = fixture().await;
    let (_, _, body) = get(
        &f.state,
        &format!("/api/runs/{}/results?limit=100000", f.run_id),
    )
    .await;
    let rows: Vec<ResultRow> = serde_json::from_slice(&body).unwrap();
    let (_, _, body) = get(&f.state, &format!("/api/sweeps/{}/grid", f.run_id)).await;
    let grid: Vec<GridCell> = serde_json::from_slice(&body).unwrap();
    let report = Report::load(
        &f.state.pool,
        &f.state.store,
        &f.run_id,
        std::slice::from_ref(&f.run_id),
    )
    .await
    .unwrap();
    let (md, figures) = report.render();
    let labels: std::collections::BTreeMap<String, String> = report
        .main
        .trials
        .iter()
        .map(|t| (t.name.clone(), trial_label(t)))
        .collect();

    let mut checked = 0;
    for (metric, heading) in [
        ("miou", "## mIoU per scene"),
        (
            "localization_accuracy",
            "## Localization accuracy per scene",
        ),
    ] {
        let table = markdown_rows(&md, heading);
        let header = &table[0];
        for row in rows
            .iter()
            .filter(|r| r.metric == metric && r.frame.is_none())
        {
            let column = header.iter().position(|h| *h == row.scene).unwrap();
            let line = table
                .iter()
                .find(|cells| cells[0] == labels[&row.trial])
                .unwrap_or_else(|| panic!("no row for {}", row.trial));
            assert_eq!(
                line[column],
                format!("{:.3}", row.value),
                "{metric} {}",
                row.trial
            );
            checked += 1;
        }
    }
    assert_eq!(checked, 2 * 6 * 2);

    // The heatmap figures carry the grid's exact means; the best cell is marked.
    let svg = &figures
        .iter()
        .find(|(name, _)| name == "heatmap-miou-0.svg")
        .expect("the mIoU heatmap")
        .1;
    for cell in grid
        .iter()
        .filter(|c| c.metric == "miou" && c.trial.ends_with("_shared"))
    {
        assert!(
            svg.contains(&format!(
                "data-trial=\"{}\" data-value=\"{}\"",
                cell.trial, cell.mean
            )),
            "{} missing from the heatmap",
            cell.trial
        );
    }
    assert_eq!(svg.matches("data-best=\"true\"").count(), 1);

    // The noise study: the method trial is the default γ = 3, λ_cos = 1 shared weighted one,
    // its gain is its mean minus the baseline's.
    let (method, method_trial) = ("g3_l1_shared", "g3_l1_shared_s0");
    let mean = |trial: &str| {
        let v: Vec<f64> = rows
            .iter()
            .filter(|r| r.trial == trial && r.metric == "miou" && r.frame.is_none())
            .map(|r| r.value)
            .collect();
        v.iter().sum::<f64>() / v.len() as f64
    };
    assert!(md.contains("Means over the 2 scenes every run of the study has: scene_a, scene_b."));
    let study = markdown_rows(&md, "## Noise study");
    assert_eq!(study.len(), 1 + 2, "header + the main run + one noise run");
    assert_eq!(study[1][2], method);
    assert_eq!(study[1][3], format!("{:.3}", mean("baseline")));
    assert_eq!(study[1][4], format!("{:.3}", mean(method_trial)));
    assert_eq!(
        study[1][5],
        format!("{:+.3}", mean(method_trial) - mean("baseline"))
    );
    assert!(figures.iter().any(|(name, _)| name == "noise-miou.svg"));
    assert!(md.contains("## Provenance") && md.contains("\"dataset\": \"synth\""));

    // Written to disk; an unknown run is a clear error.
    let out = f._dir.path().join("report");
    let path = write_files(&out, &md, &figures).unwrap();
    assert!(
        std::fs::read_to_string(path)
            .unwrap()
            .starts_with("# NRGS benchmark report")
    );
    assert!(out.join("heatmap-miou-0.svg").exists());
    let error = Report::load(&f.state.pool, &f.state.store, "run-nope", &[])
        .await
        .err()
        .unwrap();
    assert!(error.to_string().contains("no run \"run-nope\""), "{error}");
}

/// The demo prints `summary`'s tables from what REST returns; they must be the dashboard's
/// (from the database) and hold exactly the scene-level result rows.
#[tokio::test]
async fn the_tables_built_from_rest_equal_the_dashboards_and_the_results() {
    let f = fixture().await;
    let (_, _, body) = get(&f.state, &format!("/api/runs/{}", f.run_id)).await;
    let info: nrgs_schemas::api::RunInfo = serde_json::from_slice(&body).unwrap();
    let (_, _, body) = get(
        &f.state,
        &format!("/api/runs/{}/results?limit=100000", f.run_id),
    )
    .await;
    let rows: Vec<ResultRow> = serde_json::from_slice(&body).unwrap();
    let from_rest = RunSummary::from_results(info.clone(), &rows).unwrap();
    let loaded = RunSummary::load(&f.state.pool, &f.run_id)
        .await
        .unwrap()
        .unwrap();
    assert_eq!(from_rest.trials, loaded.trials);
    for (metric, _) in METRICS {
        let table = from_rest.scene_table(metric);
        assert_eq!(table, loaded.scene_table(metric), "{metric}");
        assert_eq!(
            markdown_table(&table, "trial"),
            markdown_table(&loaded.scene_table(metric), "trial")
        );
        assert_eq!(table.rows.len(), info.trials.len());
        for row in &table.rows {
            // One seed: each setting's row is its one trial.
            let setting = loaded.setting(&row.trial).expect("a row per setting");
            assert_eq!(setting.replicates.len(), 1);
            let trial = &setting.replicates[0].1;
            let mut present = Vec::new();
            for (column, scene) in info.scenes.iter().enumerate() {
                let expected = rows
                    .iter()
                    .find(|r| {
                        r.trial == *trial
                            && r.scene == *scene
                            && r.metric == metric
                            && r.frame.is_none()
                    })
                    .map(|r| r.value);
                assert_eq!(
                    row.values[column], expected,
                    "{metric} {} {scene}",
                    row.trial
                );
                present.extend(expected);
            }
            let mean = present.iter().sum::<f64>() / present.len() as f64;
            assert_eq!(row.values[info.scenes.len()], Some(mean));
        }
    }
}
