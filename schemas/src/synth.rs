//! Parameters and summary of the synthetic dataset generator (docs/benchmarks.md §Synthetic dataset
//! generator).
//!
//! The generator writes a dataset in the on-disk layout of a real LangSplat-prepared one
//! (3DGS PLY, COLMAP cameras, LangSplat features, LERF-OVS label JSON, text embeddings) with
//! known ground truth. Every model constant and every 2D noise rate is a parameter here with a
//! documented default; the same parameters and seed give the same bytes.

use crate::ids::SceneName;
use serde::{Deserialize, Serialize};

/// The name of scene `index` of a synthetic dataset: `scene_000`, `scene_001`, …
pub fn scene_name(index: u32) -> SceneName {
    SceneName::new(format!("scene_{index:03}")).expect("scene names are valid")
}

/// Size presets (docs/benchmarks.md §Synthetic dataset generator): `tiny` for CI, `small` for the
/// benchmark suite, `lerf` for LERF-like sizes.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, utoipa::ToSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum SynthPreset {
    /// ~20k Gaussians, 24 train + 4 test views at 160×120, 4 objects, SH degree 0.
    #[default]
    Tiny,
    /// ~100k Gaussians, 60 train + 8 test views at 320×240, 6 objects, SH degree 1.
    Small,
    /// ~300k Gaussians, 150 train + 10 test views at 986×728, 8 objects, SH degree 1.
    Lerf,
}

impl SynthPreset {
    /// The name used on the command line and in JSON.
    pub fn as_str(self) -> &'static str {
        match self {
            SynthPreset::Tiny => "tiny",
            SynthPreset::Small => "small",
            SynthPreset::Lerf => "lerf",
        }
    }

    /// The sizes of the preset, before any override of [`SynthParams`].
    pub fn sizes(self) -> SynthSizes {
        match self {
            SynthPreset::Tiny => SynthSizes {
                num_gaussians: 20_000,
                num_train_views: 24,
                num_test_views: 4,
                width: 160,
                height: 120,
                num_objects: 4,
                sh_degree: 0,
            },
            SynthPreset::Small => SynthSizes {
                num_gaussians: 100_000,
                num_train_views: 60,
                num_test_views: 8,
                width: 320,
                height: 240,
                num_objects: 6,
                sh_degree: 1,
            },
            SynthPreset::Lerf => SynthSizes {
                num_gaussians: 300_000,
                num_train_views: 150,
                num_test_views: 10,
                width: 986,
                height: 728,
                num_objects: 8,
                sh_degree: 1,
            },
        }
    }
}

impl std::str::FromStr for SynthPreset {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, String> {
        [SynthPreset::Tiny, SynthPreset::Small, SynthPreset::Lerf]
            .into_iter()
            .find(|preset| preset.as_str() == text)
            .ok_or_else(|| format!("unknown preset {text:?}: expected tiny, small or lerf"))
    }
}

/// The resolved sizes of a synthetic scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SynthSizes {
    /// Gaussians per scene, table and floaters included.
    pub num_gaussians: u32,
    /// Training views (the ones with LangSplat features).
    pub num_train_views: u32,
    /// Test views (the ones with LERF-OVS labels), never among the training views.
    pub num_test_views: u32,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Objects on the table (at most the number of object templates, 9).
    pub num_objects: u32,
    /// SH degree of the PLY (0 or 1; degree 1 carries small `f_rest`).
    pub sh_degree: u32,
}

/// The embedding model: unit "text" embeddings per node, noisy image features per mask.
///
/// Text: t(kind) = normalize(`text_common_weight` · c_text + r(kind)); a whole named
/// "red mug" is normalize(t(mug) + `colour_spread` · r(red)); a part is
/// normalize(t(whole kind) + `part_spread` · r(part)); a subpart normalize(t(part) +
/// `subpart_spread` · r(subpart)); the canonical negatives normalize(`text_common_weight` ·
/// c_text + r(negative) + `negative_image_weight` · c_image). Each r is a random unit vector
/// seeded by the dataset seed and the name, so a name has one embedding across the dataset.
///
/// Image feature of a mask showing node n: normalize(`image_text_weight` · (t(n) −
/// `image_text_centring` · c_text) + `image_shared_weight` · c_image + `image_node_weight` ·
/// e(n) + `view_noise` · ε), ε a random unit vector per (view, level, mask), c_image the shared
/// "modality" direction of CLIP image features (made orthogonal to c_text when
/// `orthogonal_modalities`), e(n) the node's own image direction (what an image shows of an
/// object beyond its name: e(whole) = r(image:name), e(child) = normalize(e(parent) +
/// `image_node_spread` · r(image:name))).
///
/// The default is the calibrated model (docs/benchmarks.md §Embedding geometry): matched
/// image–text cosine ≈ 0.30, image–image and text–text cosines far higher, relevancy not
/// saturated, as CLIP ViT-B/16 measures. [`EmbeddingParams::legacy`] is the model before that
/// calibration (matched cosine ≈ 0.75), kept so old figures can be reproduced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct EmbeddingParams {
    /// Feature dimension (CLIP ViT-B/16: 512).
    pub dim: u32,
    /// Weight of the direction shared by all text embeddings (CLIP texts have mutual cosines
    /// around 0.5-0.8).
    pub text_common_weight: f64,
    /// Spread of a coloured whole around its kind ("red mug" around "mug").
    pub colour_spread: f64,
    /// Spread of a part around its whole's kind.
    pub part_spread: f64,
    /// Spread of a subpart around its part.
    pub subpart_spread: f64,
    /// Weight of the node's text embedding in its image features.
    pub image_text_weight: f64,
    /// How much of the common text direction image features lack (the modality gap: the text
    /// cone's centre is not where the image features are).
    pub image_text_centring: f64,
    /// Weight of the direction shared by all image features.
    pub image_shared_weight: f64,
    /// Weight of the node's own image direction e(n) (0: none).
    pub image_node_weight: f64,
    /// Spread of a child's image direction around its parent's.
    pub image_node_spread: f64,
    /// Norm of the per-mask noise of image features.
    pub view_noise: f64,
    /// Weight of the shared image direction in the canonical negatives ("object", "things",
    /// … are close to every image in CLIP).
    pub negative_image_weight: f64,
    /// Whether c_image is made orthogonal to c_text.
    pub orthogonal_modalities: bool,
}

impl Default for EmbeddingParams {
    fn default() -> Self {
        Self::calibrated()
    }
}

impl EmbeddingParams {
    /// The calibrated model, the default: its statistics meet the targets of
    /// docs/benchmarks.md §Embedding geometry (`nrgs-worker calibrate` measures them).
    pub fn calibrated() -> Self {
        Self {
            dim: 512,
            text_common_weight: 2.5,
            colour_spread: 0.5,
            part_spread: 0.34,
            subpart_spread: 0.33,
            image_text_weight: 0.38,
            image_text_centring: 0.49,
            image_shared_weight: 0.556,
            image_node_weight: 0.34,
            image_node_spread: 0.3,
            view_noise: 0.27,
            negative_image_weight: 0.059,
            orthogonal_modalities: true,
        }
    }

    /// The model before calibration (`--embedding legacy`): the same bytes as the generator
    /// had then. Matched image–text cosine ≈ 0.75, relevancy saturated.
    pub fn legacy() -> Self {
        Self {
            dim: 512,
            text_common_weight: 1.0,
            colour_spread: 0.5,
            part_spread: 0.7,
            subpart_spread: 0.6,
            image_text_weight: 1.0,
            image_text_centring: 0.0,
            image_shared_weight: 0.8,
            image_node_weight: 0.0,
            image_node_spread: 0.0,
            view_noise: 0.35,
            negative_image_weight: 0.0,
            orthogonal_modalities: false,
        }
    }
}

/// The geometry model of the Gaussians written to the PLY (docs/benchmarks.md §Geometry).
///
/// The scene's "world" is always the surface discs sampled on the templates (small, flat,
/// opaque, on the surface); the 2D masks and the test labels are rendered from it, as SAM and
/// the annotators see the real objects. With `trained` (the default) the PLY holds what a 3DGS
/// optimisation makes of that world instead: the same Gaussians with the opacity, size and
/// elongation distributions of real trained scenes (deciles measured on `donut_3dgs.ply` by
/// `nrgs-worker calibrate`), a normal jitter of every position, and a fraction pushed off the
/// surface, into the object or out of it. Their lifted features then mix what several masks
/// say, which is the multi-view inconsistency the paper regularizes. Without `trained`
/// ([`GeometryParams::legacy`]) the PLY is the world itself, the generator before calibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct GeometryParams {
    /// Whether the PLY holds trained-3DGS-like Gaussians (else the surface discs).
    pub trained: bool,
    /// Opacity deciles (0 %, 10 %, …, 100 %); drawn by linear interpolation between them.
    pub opacity_deciles: [f64; 11],
    /// Deciles of the largest scale ÷ the local spacing; interpolated on a log scale. The
    /// default's last (the largest) is 6, not the real file's 20.8: a Gaussian of 20 spacings
    /// that no optimisation placed blankets the views (docs/benchmarks.md §Geometry).
    pub scale_deciles: [f64; 11],
    /// Deciles of the anisotropy (largest ÷ smallest scale); interpolated on a log scale.
    pub anisotropy_deciles: [f64; 11],
    /// Deciles of where the middle scale sits between the largest and the smallest:
    /// ln(largest ÷ middle) ÷ ln(largest ÷ smallest), in [0, 1].
    pub middle_deciles: [f64; 11],
    /// Correlation of the normal scores of the size and the anisotropy draws (a Gaussian
    /// copula): large Gaussians of trained scenes are the elongated ones.
    pub size_anisotropy_correlation: f64,
    /// Standard deviation of every position's offset along the surface normal, in local
    /// spacings.
    pub normal_jitter: f64,
    /// Fraction of the surface Gaussians moved off the surface (half into the object, half
    /// out of it).
    pub off_surface_fraction: f64,
    /// Median distance of an off-surface Gaussian from the surface, in local spacings
    /// (log-normal, `off_surface_log_sd`).
    pub off_surface_median: f64,
    /// Log-scale standard deviation of that distance.
    pub off_surface_log_sd: f64,
    /// Standard deviation of the rotation's tilt away from the surface frame, in radians.
    pub tilt: f64,
}

impl Default for GeometryParams {
    fn default() -> Self {
        Self::calibrated()
    }
}

impl GeometryParams {
    /// Trained-3DGS statistics, the default (deciles of `donut_3dgs.ply`, 45,624 Gaussians;
    /// the off-surface model fitted to its off-plane residuals, docs/benchmarks.md §Geometry).
    pub fn calibrated() -> Self {
        Self {
            trained: true,
            opacity_deciles: [
                0.0014, 0.0721, 0.2095, 0.3793, 0.5252, 0.6493, 0.7597, 0.8571, 0.9245, 0.9776,
                0.9999,
            ],
            scale_deciles: [
                0.027, 0.635, 0.884, 1.126, 1.387, 1.682, 2.024, 2.457, 3.054, 4.137, 6.0,
            ],
            anisotropy_deciles: [
                1.067, 3.657, 6.185, 8.929, 12.076, 15.858, 20.338, 25.998, 34.332, 48.694, 243.495,
            ],
            middle_deciles: [
                0.0, 0.17, 0.25, 0.314, 0.375, 0.439, 0.511, 0.584, 0.665, 0.779, 1.0,
            ],
            size_anisotropy_correlation: 0.64,
            normal_jitter: 0.3,
            off_surface_fraction: 0.15,
            off_surface_median: 0.8,
            off_surface_log_sd: 0.5,
            tilt: 0.25,
        }
    }

    /// The generator before calibration (`--geometry legacy`): the PLY is the surface discs.
    pub fn legacy() -> Self {
        Self {
            trained: false,
            ..Self::calibrated()
        }
    }

    fn validate(&self) -> Result<(), String> {
        for (name, deciles, positive) in [
            ("geometry.opacity_deciles", &self.opacity_deciles, false),
            ("geometry.scale_deciles", &self.scale_deciles, true),
            (
                "geometry.anisotropy_deciles",
                &self.anisotropy_deciles,
                true,
            ),
        ] {
            let ordered = deciles.windows(2).all(|w| w[0] <= w[1]);
            let finite = deciles.iter().all(|v| v.is_finite());
            let low = if positive {
                deciles[0] > 0.0
            } else {
                deciles[0] >= 0.0
            };
            if !ordered || !finite || !low {
                return Err(format!(
                    "{name} must be 11 finite non-decreasing values{}, got {deciles:?}",
                    if positive { " > 0" } else { " >= 0" }
                ));
            }
        }
        if self.opacity_deciles[10] >= 1.0 {
            return Err(format!(
                "geometry.opacity_deciles must stay below 1, got {}",
                self.opacity_deciles[10]
            ));
        }
        if self.anisotropy_deciles[0] < 1.0 {
            return Err(format!(
                "geometry.anisotropy_deciles must be >= 1, got {}",
                self.anisotropy_deciles[0]
            ));
        }
        let middle = &self.middle_deciles;
        if !middle.windows(2).all(|w| w[0] <= w[1]) || middle[0] < 0.0 || middle[10] > 1.0 {
            return Err(format!(
                "geometry.middle_deciles must be 11 non-decreasing values in [0, 1], got {middle:?}"
            ));
        }
        if !(-1.0..=1.0).contains(&self.size_anisotropy_correlation) {
            return Err(format!(
                "geometry.size_anisotropy_correlation must be in [-1, 1], got {}",
                self.size_anisotropy_correlation
            ));
        }
        if !(0.0..=1.0).contains(&self.off_surface_fraction) {
            return Err(format!(
                "geometry.off_surface_fraction must be in [0, 1], got {}",
                self.off_surface_fraction
            ));
        }
        non_negative(&[
            ("geometry.normal_jitter", self.normal_jitter),
            ("geometry.off_surface_median", self.off_surface_median),
            ("geometry.off_surface_log_sd", self.off_surface_log_sd),
            ("geometry.tilt", self.tilt),
        ])
    }
}

/// Checks that every named value is finite and ≥ 0; the message names the first that is not.
fn non_negative(values: &[(&str, f64)]) -> Result<(), String> {
    for &(name, value) in values {
        if !value.is_finite() || value < 0.0 {
            return Err(format!("{name} must be a finite number >= 0, got {value}"));
        }
    }
    Ok(())
}

/// The 2D inconsistency model of SAM + CLIP features, applied per training view and level.
/// Every rate is a probability per mask (or per fragment), independent across views.
///
/// Order: occlusion merges, then boundary shifts, then missing masks, then the feature of each
/// remaining mask (wrong node, else neighbouring granularity, else its own node).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct NoiseParams {
    /// A mask takes the feature of another node of its level, drawn uniformly (view-dependent
    /// CLIP confusion). Default 0.12.
    #[schema(minimum = 0, maximum = 1)]
    pub wrong_node_rate: f64,
    /// A mask takes the feature of its parent (level 1, and level 2 half the time) or of one
    /// of its children (level 3, and level 2 the other half) when that node exists: SAM's
    /// s/m/l ambiguity. Rate among the masks that have such a neighbour. Default 0.15.
    #[schema(minimum = 0, maximum = 1)]
    pub granularity_rate: f64,
    /// A mask's boundary is dilated or eroded (equally likely) by 1..=`boundary_max_px`
    /// pixels (Chebyshev). Default 0.5.
    #[schema(minimum = 0, maximum = 1)]
    pub boundary_rate: f64,
    /// Largest boundary shift in pixels. Default 2.
    pub boundary_max_px: u32,
    /// A fragment of a node (an 8-connected piece of its pixels other than its largest in the
    /// view, of at least 4 pixels) that borders a nearer node at least as large is merged into
    /// that occluder's mask. Rate among such fragments. Default 0.2.
    #[schema(minimum = 0, maximum = 1)]
    pub occlusion_merge_rate: f64,
    /// A mask is missing (its pixels have no mask, −1). Default 0.07.
    #[schema(minimum = 0, maximum = 1)]
    pub missing_rate: f64,
}

impl Default for NoiseParams {
    fn default() -> Self {
        Self {
            wrong_node_rate: 0.12,
            granularity_rate: 0.15,
            boundary_rate: 0.5,
            boundary_max_px: 2,
            occlusion_merge_rate: 0.2,
            missing_rate: 0.07,
        }
    }
}

impl NoiseParams {
    /// Every rate multiplied by `factor` (capped at 1), the largest boundary shift too
    /// (rounded): the noise study's 2× noise is `scaled(2.0)`.
    pub fn scaled(&self, factor: f64) -> Self {
        let rate = |r: f64| (r * factor).clamp(0.0, 1.0);
        Self {
            wrong_node_rate: rate(self.wrong_node_rate),
            granularity_rate: rate(self.granularity_rate),
            boundary_rate: rate(self.boundary_rate),
            boundary_max_px: (f64::from(self.boundary_max_px) * factor).round().max(0.0) as u32,
            occlusion_merge_rate: rate(self.occlusion_merge_rate),
            missing_rate: rate(self.missing_rate),
        }
    }

    /// Every rate at zero: the 2D features are exactly the rendered ground truth.
    pub fn none() -> Self {
        Self {
            wrong_node_rate: 0.0,
            granularity_rate: 0.0,
            boundary_rate: 0.0,
            boundary_max_px: 0,
            occlusion_merge_rate: 0.0,
            missing_rate: 0.0,
        }
    }
}

/// Parameters of the synthetic dataset generator. Sizes come from the preset unless
/// overridden.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct SynthParams {
    /// Size preset. Default `tiny`.
    pub preset: SynthPreset,
    /// Number of scenes, named `scene_000`, `scene_001`, … Default 1.
    #[schema(minimum = 1, maximum = 1000)]
    pub num_scenes: u32,
    /// Seed of everything: the same seed and params give the same bytes. Default 0.
    pub seed: u64,
    /// Overrides the preset's Gaussians per scene.
    #[schema(minimum = 100)]
    pub num_gaussians: Option<u32>,
    /// Overrides the preset's training views.
    #[schema(minimum = 1)]
    pub num_train_views: Option<u32>,
    /// Overrides the preset's test views.
    #[schema(minimum = 1)]
    pub num_test_views: Option<u32>,
    /// Overrides the preset's image width.
    #[schema(minimum = 8, maximum = 8192)]
    pub width: Option<u32>,
    /// Overrides the preset's image height.
    #[schema(minimum = 8, maximum = 8192)]
    pub height: Option<u32>,
    /// Overrides the preset's objects per scene.
    #[schema(minimum = 1, maximum = 9)]
    pub num_objects: Option<u32>,
    /// Overrides the preset's SH degree (0 or 1).
    #[schema(maximum = 1)]
    pub sh_degree: Option<u32>,
    /// Fraction of Gaussians on the table plane. Default 0.25.
    #[schema(minimum = 0, maximum = 1)]
    pub table_fraction: f64,
    /// Fraction of floaters: misplaced Gaussians at random positions, with no node (−1).
    /// Default 0.02.
    #[schema(minimum = 0, maximum = 1)]
    pub floater_fraction: f64,
    /// Fraction of parts that are queried (all wholes are). Default 0.6.
    #[schema(minimum = 0, maximum = 1)]
    pub part_query_fraction: f64,
    /// Fraction of subparts that are queried. Default 0.5.
    #[schema(minimum = 0, maximum = 1)]
    pub subpart_query_fraction: f64,
    /// Pixels whose rendered alpha is below this have no mask. Default 0.5.
    pub min_alpha: f32,
    /// A labelled fragment (connected component) of a test view must cover at least this
    /// fraction of the image (and 4 pixels) to be annotated. Default 0.0005.
    #[schema(minimum = 0, maximum = 1)]
    pub min_label_fraction: f64,
    pub embedding: EmbeddingParams,
    pub noise: NoiseParams,
    pub geometry: GeometryParams,
}

impl Default for SynthParams {
    fn default() -> Self {
        Self {
            preset: SynthPreset::Tiny,
            num_scenes: 1,
            seed: 0,
            num_gaussians: None,
            num_train_views: None,
            num_test_views: None,
            width: None,
            height: None,
            num_objects: None,
            sh_degree: None,
            table_fraction: 0.25,
            floater_fraction: 0.02,
            part_query_fraction: 0.6,
            subpart_query_fraction: 0.5,
            min_alpha: 0.5,
            min_label_fraction: 0.0005,
            embedding: EmbeddingParams::default(),
            noise: NoiseParams::default(),
            geometry: GeometryParams::default(),
        }
    }
}

impl SynthParams {
    /// The preset's sizes with the overrides applied.
    pub fn sizes(&self) -> SynthSizes {
        let preset = self.preset.sizes();
        SynthSizes {
            num_gaussians: self.num_gaussians.unwrap_or(preset.num_gaussians),
            num_train_views: self.num_train_views.unwrap_or(preset.num_train_views),
            num_test_views: self.num_test_views.unwrap_or(preset.num_test_views),
            width: self.width.unwrap_or(preset.width),
            height: self.height.unwrap_or(preset.height),
            num_objects: self.num_objects.unwrap_or(preset.num_objects),
            sh_degree: self.sh_degree.unwrap_or(preset.sh_degree),
        }
    }

    /// Checks every value a user can get wrong; the message names it and what was expected.
    pub fn validate(&self) -> Result<(), String> {
        let sizes = self.sizes();
        let max_scenes = crate::limits::MAX_SCENES_PER_DATASET;
        if self.num_scenes == 0 || self.num_scenes as usize > max_scenes {
            return Err(format!(
                "num_scenes must be in 1..={max_scenes}, got {}",
                self.num_scenes
            ));
        }
        if sizes.num_gaussians < 100 {
            return Err(format!(
                "num_gaussians must be >= 100, got {}",
                sizes.num_gaussians
            ));
        }
        if sizes.num_train_views == 0 || sizes.num_test_views == 0 {
            return Err("num_train_views and num_test_views must be > 0".to_string());
        }
        if !(8..=8192).contains(&sizes.width) || !(8..=8192).contains(&sizes.height) {
            return Err(format!(
                "width and height must be in 8..=8192, got {}x{}",
                sizes.width, sizes.height
            ));
        }
        if !(1..=9).contains(&sizes.num_objects) {
            return Err(format!(
                "num_objects must be in 1..=9, got {}",
                sizes.num_objects
            ));
        }
        if sizes.sh_degree > 1 {
            return Err(format!("sh_degree must be 0 or 1, got {}", sizes.sh_degree));
        }
        self.geometry.validate()?;
        let noise = &self.noise;
        for (name, value) in [
            ("table_fraction", self.table_fraction),
            ("floater_fraction", self.floater_fraction),
            ("part_query_fraction", self.part_query_fraction),
            ("subpart_query_fraction", self.subpart_query_fraction),
            ("min_label_fraction", self.min_label_fraction),
            ("noise.wrong_node_rate", noise.wrong_node_rate),
            ("noise.granularity_rate", noise.granularity_rate),
            ("noise.boundary_rate", noise.boundary_rate),
            ("noise.occlusion_merge_rate", noise.occlusion_merge_rate),
            ("noise.missing_rate", noise.missing_rate),
        ] {
            if !(0.0..=1.0).contains(&value) {
                return Err(format!("{name} must be in [0, 1], got {value}"));
            }
        }
        if self.table_fraction + self.floater_fraction > 0.9 {
            return Err("table_fraction + floater_fraction must be <= 0.9".to_string());
        }
        if noise.wrong_node_rate + noise.granularity_rate > 1.0 {
            return Err(format!(
                "noise.wrong_node_rate + noise.granularity_rate must be <= 1, got {}",
                noise.wrong_node_rate + noise.granularity_rate
            ));
        }
        if noise.boundary_max_px > 16 {
            return Err(format!(
                "noise.boundary_max_px must be <= 16, got {}",
                noise.boundary_max_px
            ));
        }
        if !(0.0..1.0).contains(&self.min_alpha) {
            return Err(format!(
                "min_alpha must be in [0, 1), got {}",
                self.min_alpha
            ));
        }
        let e = &self.embedding;
        if e.dim == 0 || e.dim > 4096 {
            return Err(format!("embedding.dim must be in 1..=4096, got {}", e.dim));
        }
        non_negative(&[
            ("embedding.text_common_weight", e.text_common_weight),
            ("embedding.colour_spread", e.colour_spread),
            ("embedding.part_spread", e.part_spread),
            ("embedding.subpart_spread", e.subpart_spread),
            ("embedding.image_text_weight", e.image_text_weight),
            ("embedding.image_text_centring", e.image_text_centring),
            ("embedding.image_shared_weight", e.image_shared_weight),
            ("embedding.image_node_weight", e.image_node_weight),
            ("embedding.image_node_spread", e.image_node_spread),
            ("embedding.view_noise", e.view_noise),
            ("embedding.negative_image_weight", e.negative_image_weight),
        ])
    }
}

/// What one synth job writes (a dataset is `num_scenes` scene jobs plus one text-embeddings
/// job; none reads another's output, so they all run in parallel).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "part", content = "index")]
pub enum SynthTarget {
    /// The files of scene `index` (`scene_{index:03}`).
    Scene(u32),
    /// The dataset's `text_embeddings.parquet`: the queries annotated in every scene, which
    /// this job finds again by rendering each scene's test views.
    TextEmbeddings,
}

/// The params of a synth job: the dataset's generator params and the part this job writes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SynthTask {
    pub params: SynthParams,
    pub target: SynthTarget,
}

/// What the 2D noise model did, counted over a scene's training views and levels.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct NoiseCounts {
    /// Masks before missing masks are dropped: one per (view, level, visible node).
    pub num_masks: u64,
    /// Masks dropped.
    pub missing: u64,
    /// Masks that took another node's feature.
    pub wrong_node: u64,
    /// Masks that have a parent or child to be confused with.
    pub granularity_eligible: u64,
    /// Masks that took the parent's or a child's feature.
    pub granularity: u64,
    /// Masks dilated.
    pub dilated: u64,
    /// Masks eroded.
    pub eroded: u64,
    /// Fragments bordering a nearer node.
    pub merge_eligible: u64,
    /// Fragments merged into their occluder.
    pub merged: u64,
}

impl NoiseCounts {
    /// Adds another count into this one.
    pub fn add(&mut self, other: &NoiseCounts) {
        self.num_masks += other.num_masks;
        self.missing += other.missing;
        self.wrong_node += other.wrong_node;
        self.granularity_eligible += other.granularity_eligible;
        self.granularity += other.granularity;
        self.dilated += other.dilated;
        self.eroded += other.eroded;
        self.merge_eligible += other.merge_eligible;
        self.merged += other.merged;
    }
}

/// What was generated for one scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SynthSceneSummary {
    /// Scene name, e.g. `scene_000`.
    pub scene: String,
    pub num_gaussians: u64,
    pub num_train_views: u32,
    pub num_test_views: u32,
    /// Distinct nodes referenced at levels 1, 2, 3 (subpart, part, whole).
    pub num_nodes: [u32; 3],
    /// Queries annotated in the scene's test views.
    pub queries: Vec<String>,
    /// Label files written (one per test view).
    pub num_label_files: u32,
    pub noise: NoiseCounts,
}

/// What [`SynthParams`] produced for a dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SynthSummary {
    pub dataset: String,
    /// `synthetic` or `labelled`.
    pub mode: String,
    /// How the three levels were made; in labelled mode without parents: one granularity used
    /// for all three levels.
    pub granularity: String,
    pub scenes: Vec<SynthSceneSummary>,
    /// Rows of `text_embeddings.parquet` with role query.
    pub num_queries: u32,
    /// Files written, and their total size.
    pub num_files: u64,
    pub num_bytes: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_round_trip_and_unknown_fields_are_refused() {
        let params = SynthParams::default();
        let text = serde_json::to_string(&params).unwrap();
        assert_eq!(serde_json::from_str::<SynthParams>(&text).unwrap(), params);
        let partial: SynthParams =
            serde_json::from_str(r#"{"preset": "small", "noise": {"missing_rate": 0.2}}"#).unwrap();
        assert_eq!(partial.sizes(), SynthPreset::Small.sizes());
        assert_eq!(partial.noise.missing_rate, 0.2);
        assert_eq!(partial.noise.wrong_node_rate, 0.12);
        assert!(serde_json::from_str::<SynthParams>(r#"{"sed": 1}"#).is_err());
        assert!(serde_json::from_str::<SynthParams>(r#"{"noise": {"miss": 1}}"#).is_err());
        assert!(params.validate().is_ok());
    }

    #[test]
    fn synth_task_json() {
        let task = SynthTask {
            params: SynthParams::default(),
            target: SynthTarget::Scene(3),
        };
        let text = serde_json::to_string(&task).unwrap();
        assert!(
            text.contains(r#""target":{"part":"scene","index":3}"#),
            "{text}"
        );
        assert_eq!(serde_json::from_str::<SynthTask>(&text).unwrap(), task);
        let embeddings = serde_json::to_value(SynthTarget::TextEmbeddings).unwrap();
        assert_eq!(embeddings, serde_json::json!({"part": "text_embeddings"}));
    }

    #[test]
    fn validation_names_the_bad_value() {
        let mut bad = SynthParams::default();
        bad.noise.missing_rate = 1.5;
        assert!(bad.validate().unwrap_err().contains("noise.missing_rate"));
        let bad = SynthParams {
            width: Some(2),
            ..SynthParams::default()
        };
        assert!(bad.validate().unwrap_err().contains("width"));
        assert_eq!("lerf".parse::<SynthPreset>().unwrap(), SynthPreset::Lerf);
        assert!("huge".parse::<SynthPreset>().is_err());
    }
}
