//! The LERF-size chain: one scene of the synthetic `lerf` preset (300k Gaussians, 986×728,
//! 3 test views) through ingest → lift → regularize → evaluate (the baseline features and the
//! regularized ones), 2 threads, each stage timed. Full mode: the preset's 150 training views
//! and the default regularize schedule; short mode: 12 training views and 2 epochs.
//! [`LerfScene`] is also what `cargo bench --bench evaluate_lerf` evaluates.

use super::lift::quiet_context;
use super::{Figure, Mode, pool};
use crate::stages::evaluate::{BASELINE_TRIAL, EvaluateOptions, SceneEvaluation, evaluate_scene};
use crate::stages::synth::{run_synth, scene_name};
use crate::stages::{StageContext, ingest, lift, regularize};
use anyhow::Result;
use nrgs_schemas::stage::{EvaluateParams, IngestParams, LiftParams, RegularizeParams};
use nrgs_schemas::synth::{SynthParams, SynthPreset};
use nrgs_schemas::{DatasetName, Manifest};
use std::time::Instant;

/// One synthetic `lerf` scene in a temporary folder store, ingested, lifted and regularized.
pub struct LerfScene {
    pub ctx: StageContext,
    pub gaussians: Manifest,
    pub lifted: Manifest,
    pub regularized: Manifest,
    /// Seconds of ingest, lift and regularize.
    pub times: Vec<(&'static str, f64)>,
    _folder: tempfile::TempDir,
}

impl LerfScene {
    /// Synthesizes the scene (`train_views` training views, or the preset's; 3 test views),
    /// then ingests, lifts and regularizes it (`epochs`, or the default schedule), printing the
    /// sizes. Runs on the caller's rayon pool.
    pub async fn prepare(train_views: Option<u32>, epochs: Option<u32>) -> Result<LerfScene> {
        let synth = SynthParams {
            preset: SynthPreset::Lerf,
            num_scenes: 1,
            num_train_views: train_views,
            num_test_views: Some(3),
            ..Default::default()
        };
        let sizes = synth.sizes();
        let mut params = RegularizeParams::default();
        if let Some(epochs) = epochs {
            params.epochs = epochs;
        }
        let folder = tempfile::tempdir()?;
        let ctx = quiet_context(&folder)?;
        let dataset = DatasetName::new("synth-lerf")?;
        let started = Instant::now();
        run_synth(&ctx.store, &dataset, &synth, |_, _, _| {}).await?;
        println!(
            "lerf scene ({} Gaussians, {}x{}, {} training and {} test views) written in {:.0} s; regularize {} epochs",
            sizes.num_gaussians,
            sizes.width,
            sizes.height,
            sizes.num_train_views,
            sizes.num_test_views,
            started.elapsed().as_secs_f64(),
            params.epochs
        );
        let mut times = Vec::new();
        let clock = Instant::now();
        let gaussians =
            ingest::run_ingest(&ctx, &dataset, &scene_name(0), &IngestParams::default()).await?;
        times.push(("ingest", clock.elapsed().as_secs_f64()));
        let clock = Instant::now();
        let lifted = lift::run_lift(&ctx, &gaussians, &LiftParams::default()).await?;
        times.push(("lift", clock.elapsed().as_secs_f64()));
        let clock = Instant::now();
        let regularized = regularize::run_regularize(&ctx, &gaussians, &lifted, &params).await?;
        times.push(("regularize", clock.elapsed().as_secs_f64()));
        Ok(LerfScene {
            ctx,
            gaussians,
            lifted,
            regularized,
            times,
            _folder: folder,
        })
    }

    /// The evaluate stage on `features` (the lifted or the regularized manifest), with all 512
    /// channels rendered when `full_render`, else in the features' span where they have one.
    pub async fn evaluate(
        &self,
        features: &Manifest,
        trial: &str,
        full_render: bool,
    ) -> Result<SceneEvaluation> {
        let options = EvaluateOptions {
            full_render,
            ..Default::default()
        };
        let (evaluation, _) = evaluate_scene(
            &self.ctx,
            &self.gaussians,
            &self.lifted,
            features,
            trial,
            &EvaluateParams::default(),
            &options,
        )
        .await?;
        Ok(evaluation)
    }
}

pub fn run(runtime: &tokio::runtime::Runtime, mode: Mode) -> Result<Vec<Figure>> {
    let (train_views, epochs) = match mode {
        Mode::Short => (Some(12), Some(2)),
        Mode::Full => (None, None),
    };
    print!("chain: ");
    let (times, per_view) = pool(2)?.install(|| {
        runtime.block_on(async {
            let scene = LerfScene::prepare(train_views, epochs).await?;
            let mut times = scene.times.clone();
            let mut per_view = Vec::new();
            for (features, trial) in [
                (&scene.lifted, BASELINE_TRIAL),
                (&scene.regularized, "regularized"),
            ] {
                let clock = Instant::now();
                let evaluation = scene.evaluate(features, trial, false).await?;
                let seconds = clock.elapsed().as_secs_f64();
                println!(
                    "  evaluate {trial}: {:.1} s for {} views ({} pairs; render {:.1} s): mIoU {:.4}, localization {:.4}",
                    seconds,
                    evaluation.num_frames,
                    evaluation.figures.num_pairs,
                    evaluation.render_seconds,
                    evaluation.figures.miou,
                    evaluation.figures.localization_accuracy
                );
                per_view.push(seconds / evaluation.num_frames.max(1) as f64);
                times.push((
                    if trial == BASELINE_TRIAL {
                        "evaluate baseline"
                    } else {
                        "evaluate regularized"
                    },
                    seconds,
                ));
            }
            anyhow::Ok((times, per_view))
        })
    })?;
    let chain: f64 = times
        .iter()
        .filter(|(stage, _)| *stage != "evaluate baseline")
        .map(|(_, seconds)| seconds)
        .sum();
    let breakdown: Vec<String> = times
        .iter()
        .map(|(stage, seconds)| format!("{stage} {seconds:.0} s"))
        .collect();
    println!(
        "  chain (ingest + lift + regularize + evaluate regularized): {chain:.0} s; {}",
        breakdown.join(", ")
    );
    let full = mode == Mode::Full;
    let worst_view = per_view.iter().copied().fold(0.0, f64::max);
    Ok(vec![
        Figure::new(
            format!(
                "lerf chain ingest → lift → regularize → evaluate, 2 threads{}",
                if full { "" } else { " (12 views, 2 epochs)" }
            ),
            format!("{chain:.0} s ({})", breakdown.join(", ")),
            "≤ 10 min",
            full.then_some(chain <= 600.0),
        ),
        Figure::new(
            "evaluate per 986×728 test view, 3 levels, 2 threads",
            format!(
                "{:.1} s baseline, {:.1} s regularized",
                per_view[0], per_view[1]
            ),
            "≤ 8 s",
            Some(worst_view <= 8.0),
        ),
    ])
}
