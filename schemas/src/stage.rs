//! Stages and their parameters, with the reference defaults of docs/protocol.md.
//!
//! Each params struct holds exactly what its stage reads, so that its cache key
//! ([`crate::artifact::cache_key`]) changes when, and only when, the stage's output can change.

use serde::{Deserialize, Serialize};
use std::fmt;

/// A per-scene stage of the pipeline (docs/architecture.md §Data flow).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    Serialize,
    Deserialize,
    utoipa::ToSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Generate one scene of a synthetic dataset (or the dataset's text embeddings) into the
    /// store, in the layout of a real one.
    Synth,
    /// Read a scene's PLY and cameras into gaussians shards and a cameras artifact.
    Ingest,
    /// Training-free multi-granularity lifting with variance (paper Eq. 4-5).
    Lift,
    /// The variance-weighted residual MLP (paper Eq. 6-8).
    Regularize,
    /// The LangSplat LERF localization and segmentation protocol.
    Evaluate,
}

impl Stage {
    pub const ALL: [Stage; 5] = [
        Stage::Synth,
        Stage::Ingest,
        Stage::Lift,
        Stage::Regularize,
        Stage::Evaluate,
    ];

    /// The name used in keys, the database and the API.
    pub fn as_str(self) -> &'static str {
        match self {
            Stage::Synth => "synth",
            Stage::Ingest => "ingest",
            Stage::Lift => "lift",
            Stage::Regularize => "regularize",
            Stage::Evaluate => "evaluate",
        }
    }

    /// Version of the stage's code. Bump it whenever a change can alter the stage's output:
    /// it is part of every cache key, so old artifacts stop matching.
    pub fn code_version(self) -> u32 {
        match self {
            Stage::Synth => 1,
            Stage::Ingest => 1,
            Stage::Lift => 1,
            Stage::Regularize => 1,
            Stage::Evaluate => 1,
        }
    }
}

impl fmt::Display for Stage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Stage {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, String> {
        Stage::ALL
            .into_iter()
            .find(|stage| stage.as_str() == text)
            .ok_or_else(|| {
                format!(
                    "unknown stage {text:?}: expected synth, ingest, lift, regularize or evaluate"
                )
            })
    }
}

/// Storage precision of 512-d feature columns.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, utoipa::ToSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum FeaturePrecision {
    /// IEEE half precision: 1 KiB per 512-d feature; ample for unit-norm CLIP features.
    #[default]
    F16,
    /// Single precision, where a test needs the exact values.
    F32,
}

/// Where the principal point of a COLMAP camera comes from.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, utoipa::ToSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum PrincipalPoint {
    /// The reference pipeline's rule: cx = W/2, cy = H/2 (docs/protocol.md §2).
    #[default]
    ImageCentre,
    /// The cx, cy stored in the COLMAP file.
    AsStored,
}

/// Parameters of the ingest stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct IngestParams {
    /// Principal point rule for COLMAP cameras (`cameras.json` is always used as given).
    pub principal_point: PrincipalPoint,
    /// Gaussians per shard (fixed row ranges).
    pub rows_per_shard: u32,
}

impl Default for IngestParams {
    fn default() -> Self {
        Self {
            principal_point: PrincipalPoint::ImageCentre,
            rows_per_shard: 262_144,
        }
    }
}

/// The rasterizer's constants (docs/protocol.md §3, gsplat v1.4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct RasterParams {
    /// Gaussians with camera depth below this are culled.
    pub near_plane: f32,
    /// Gaussians with camera depth above this are culled.
    pub far_plane: f32,
    /// Low-pass filter added to the diagonal of the 2D covariance.
    pub eps_2d: f32,
    /// A Gaussian whose α at a pixel is below this is skipped there.
    pub alpha_min: f32,
    /// α is clamped at this value.
    pub alpha_max: f32,
    /// A pixel is done once its transmittance would fall to this or below.
    pub transmittance_min: f32,
    /// Tile edge in pixels.
    pub tile_size: u32,
}

impl Default for RasterParams {
    fn default() -> Self {
        Self {
            near_plane: 0.01,
            far_plane: 1e10,
            eps_2d: 0.3,
            alpha_min: 1.0 / 255.0,
            alpha_max: 0.999,
            transmittance_min: 1e-4,
            tile_size: 16,
        }
    }
}

impl IngestParams {
    /// Checks the values a user can get wrong; the message says what was expected.
    pub fn validate(&self) -> Result<(), String> {
        check_rows_per_shard("ingest.rows_per_shard", self.rows_per_shard)
    }
}

fn check_rows_per_shard(field: &str, rows: u32) -> Result<(), String> {
    if rows == 0 {
        return Err(format!("{field} must be > 0"));
    }
    crate::limits::at_most(
        field,
        rows,
        crate::limits::MAX_ROWS_PER_SHARD,
        "MAX_ROWS_PER_SHARD",
    )
}

impl RasterParams {
    /// Checks the values a user can get wrong; the message says what was expected.
    pub fn validate(&self) -> Result<(), String> {
        let finite = [
            self.near_plane,
            self.far_plane,
            self.eps_2d,
            self.alpha_min,
            self.alpha_max,
            self.transmittance_min,
        ]
        .iter()
        .all(|v| v.is_finite());
        if !finite {
            return Err("raster params must be finite numbers".to_string());
        }
        if !(self.near_plane > 0.0 && self.far_plane > self.near_plane) {
            return Err(format!(
                "raster: expected 0 < near_plane < far_plane, got {} and {}",
                self.near_plane, self.far_plane
            ));
        }
        if self.eps_2d < 0.0 {
            return Err(format!("raster.eps_2d must be >= 0, got {}", self.eps_2d));
        }
        if !(0.0 <= self.alpha_min && self.alpha_min < self.alpha_max && self.alpha_max <= 1.0) {
            return Err(format!(
                "raster: expected 0 <= alpha_min < alpha_max <= 1, got {} and {}",
                self.alpha_min, self.alpha_max
            ));
        }
        if !(0.0 < self.transmittance_min && self.transmittance_min < 1.0) {
            return Err(format!(
                "raster.transmittance_min must be in (0, 1), got {}",
                self.transmittance_min
            ));
        }
        if !(1..=256).contains(&self.tile_size) {
            return Err(format!(
                "raster.tile_size must be in 1..=256, got {}",
                self.tile_size
            ));
        }
        Ok(())
    }
}

/// Parameters of the lift stage (docs/protocol.md §4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct LiftParams {
    pub raster: RasterParams,
    /// Dimension of the LangSplat features.
    pub feature_dim: u32,
    /// Storage precision of the lifted features.
    pub precision: FeaturePrecision,
    /// Gaussians per shard.
    pub rows_per_shard: u32,
}

impl Default for LiftParams {
    fn default() -> Self {
        Self {
            raster: RasterParams::default(),
            feature_dim: 512,
            precision: FeaturePrecision::F16,
            rows_per_shard: 262_144,
        }
    }
}

impl LiftParams {
    /// Checks the values a user can get wrong; the message says what was expected.
    pub fn validate(&self) -> Result<(), String> {
        self.raster.validate()?;
        if self.feature_dim == 0 {
            return Err("lift.feature_dim must be > 0".to_string());
        }
        crate::limits::at_most(
            "lift.feature_dim",
            self.feature_dim,
            crate::limits::MAX_FEATURE_DIM,
            "MAX_FEATURE_DIM",
        )?;
        check_rows_per_shard("lift.rows_per_shard", self.rows_per_shard)
    }
}

/// The MLP layout of the ablation (paper Table 4).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, utoipa::ToSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// One MLP conditioned on the granularity g (the method).
    #[default]
    Shared,
    /// One MLP per level, no conditioning.
    Independent,
}

impl Variant {
    pub fn as_str(self) -> &'static str {
        match self {
            Variant::Shared => "shared",
            Variant::Independent => "independent",
        }
    }
}

/// Parameters of the regularize stage (docs/protocol.md §5).
///
/// The defaults were chosen on the synthetic `small` suite, one change at a time against the
/// lift-only baseline; the sweep, its figures and its timings are in docs/benchmarks.md
/// §Regularize defaults (no setting tried beats the baseline there, claim 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct RegularizeParams {
    /// Temperature γ of the variance weight p = exp(−γ ṽ) (Eq. 7); 0 weights all equally.
    #[schema(minimum = 0, maximum = 1e6)]
    pub gamma: f64,
    /// Weight λ_cos of the cosine term (Eq. 8).
    #[schema(minimum = 0, maximum = 1e6)]
    pub lambda_cos: f64,
    pub variant: Variant,
    /// Whether p_i is used at all (off is the equal-weight ablation, like γ = 0).
    pub variance_weighted: bool,
    pub seed: u64,
    #[schema(minimum = 1, maximum = 2048)]
    pub hidden_width: u32,
    #[schema(maximum = 16)]
    pub num_blocks: u32,
    /// Number of Fourier frequencies of the positional encoding.
    #[schema(maximum = 16)]
    pub pe_frequencies: u32,
    #[schema(minimum = 1, maximum = 10000)]
    pub epochs: u32,
    #[schema(minimum = 1, maximum = 65536)]
    pub batch_size: u32,
    #[schema(exclusive_minimum = 0, maximum = 10)]
    pub learning_rate: f64,
    #[schema(minimum = 0)]
    pub weight_decay: f64,
    pub precision: FeaturePrecision,
}

/// The regularize fields a grid may sweep besides γ, λ_cos, the variant and the weighting,
/// with the prefix of their segment in a trial name (`_e10`, `_w64`, …), in name order.
pub const TRIAL_NAME_AXES: [(&str, &str); 7] = [
    ("epochs", "e"),
    ("hidden_width", "w"),
    ("num_blocks", "b"),
    ("pe_frequencies", "pe"),
    ("batch_size", "bs"),
    ("learning_rate", "lr"),
    ("weight_decay", "wd"),
];

impl Default for RegularizeParams {
    fn default() -> Self {
        Self {
            gamma: 3.0,
            lambda_cos: 1.0,
            variant: Variant::Shared,
            variance_weighted: true,
            seed: 0,
            hidden_width: 128,
            num_blocks: 2,
            pe_frequencies: 6,
            epochs: 30,
            batch_size: 1024,
            learning_rate: 3e-3,
            weight_decay: 0.0,
            precision: FeaturePrecision::F16,
        }
    }
}

impl RegularizeParams {
    /// Checks the values a user can get wrong; the message says what was expected.
    pub fn validate(&self) -> Result<(), String> {
        if !self.gamma.is_finite() || self.gamma < 0.0 {
            return Err(format!(
                "gamma must be a finite number >= 0, got {}",
                self.gamma
            ));
        }
        if !self.lambda_cos.is_finite() || self.lambda_cos < 0.0 {
            return Err(format!(
                "lambda_cos must be a finite number >= 0, got {}",
                self.lambda_cos
            ));
        }
        if !self.learning_rate.is_finite() || self.learning_rate <= 0.0 {
            return Err(format!(
                "learning_rate must be > 0, got {}",
                self.learning_rate
            ));
        }
        if self.batch_size == 0 || self.hidden_width == 0 || self.epochs == 0 {
            return Err("batch_size, hidden_width and epochs must be > 0".to_string());
        }
        if !self.weight_decay.is_finite() || self.weight_decay < 0.0 {
            return Err(format!(
                "weight_decay must be a finite number >= 0, got {}",
                self.weight_decay
            ));
        }
        use crate::limits::{self, at_most};
        at_most(
            "gamma",
            self.gamma,
            limits::MAX_LOSS_WEIGHT,
            "MAX_LOSS_WEIGHT",
        )?;
        at_most(
            "lambda_cos",
            self.lambda_cos,
            limits::MAX_LOSS_WEIGHT,
            "MAX_LOSS_WEIGHT",
        )?;
        at_most(
            "learning_rate",
            self.learning_rate,
            limits::MAX_LEARNING_RATE,
            "MAX_LEARNING_RATE",
        )?;
        at_most(
            "hidden_width",
            self.hidden_width,
            limits::MAX_HIDDEN_WIDTH,
            "MAX_HIDDEN_WIDTH",
        )?;
        at_most(
            "num_blocks",
            self.num_blocks,
            limits::MAX_NUM_BLOCKS,
            "MAX_NUM_BLOCKS",
        )?;
        at_most(
            "pe_frequencies",
            self.pe_frequencies,
            limits::MAX_PE_FREQUENCIES,
            "MAX_PE_FREQUENCIES",
        )?;
        at_most("epochs", self.epochs, limits::MAX_EPOCHS, "MAX_EPOCHS")?;
        at_most(
            "batch_size",
            self.batch_size,
            limits::MAX_BATCH_SIZE,
            "MAX_BATCH_SIZE",
        )?;
        let width = u64::from(self.hidden_width);
        let blocks = u64::from(self.num_blocks);
        // Two width × width layers per residual block, plus the input and output layers.
        let input = 4 + 6 * u64::from(self.pe_frequencies);
        let weights = 2 * blocks * width * (width + 1) + (input + 1) * width + (width + 1) * 512;
        if weights > limits::MAX_MLP_PARAMETERS {
            return Err(format!(
                "an MLP of hidden_width {} and num_blocks {} has {weights} weights, more than \
                 {} (MAX_MLP_PARAMETERS)",
                self.hidden_width,
                self.num_blocks,
                limits::MAX_MLP_PARAMETERS
            ));
        }
        let activations = u64::from(self.batch_size) * (width * (2 * blocks + 2) + 3 * 512);
        if activations > limits::MAX_ACTIVATION_FLOATS {
            return Err(format!(
                "batch_size {} × hidden_width {} × {} layers holds {activations} activations per \
                 step, more than {} (MAX_ACTIVATION_FLOATS): lower the batch size",
                self.batch_size,
                self.hidden_width,
                2 * blocks + 2,
                limits::MAX_ACTIVATION_FLOATS
            ));
        }
        Ok(())
    }

    /// The name the coordinator gives a trial of these params when the request names none:
    /// `g{gamma}_l{lambda_cos}_{variant}[_unweighted]_s{seed}`, e.g. `g3_l1_shared_s0`.
    pub fn trial_name(&self) -> String {
        self.trial_name_swept(&[])
    }

    /// [`RegularizeParams::trial_name`] with a segment for each of the `swept` fields of
    /// [`TRIAL_NAME_AXES`] (the other axes a grid sweeps), in that table's order, before the
    /// seed: `g3_l1_shared_e10_w64_s0`. The same params and axes always give the same name,
    /// and a grid over γ and λ_cos only gives the names it always gave.
    pub fn trial_name_swept(&self, swept: &[&str]) -> String {
        let mut name = format!(
            "g{}_l{}_{}",
            self.gamma,
            self.lambda_cos,
            self.variant.as_str()
        );
        if !self.variance_weighted {
            name.push_str("_unweighted");
        }
        for (field, prefix) in TRIAL_NAME_AXES {
            if swept.contains(&field) {
                let value = self.numeric_field(field).expect("a numeric field");
                name.push_str(&format!("_{prefix}{value}"));
            }
        }
        name.push_str(&format!("_s{}", self.seed));
        name
    }

    /// The value of a numeric field by its name (`gamma`, `epochs`, …), as a number.
    pub fn numeric_field(&self, field: &str) -> Option<f64> {
        Some(match field {
            "gamma" => self.gamma,
            "lambda_cos" => self.lambda_cos,
            "seed" => self.seed as f64,
            "hidden_width" => self.hidden_width.into(),
            "num_blocks" => self.num_blocks.into(),
            "pe_frequencies" => self.pe_frequencies.into(),
            "epochs" => self.epochs.into(),
            "batch_size" => self.batch_size.into(),
            "learning_rate" => self.learning_rate,
            "weight_decay" => self.weight_decay,
            _ => return None,
        })
    }

    /// Sets a field of [`TRIAL_NAME_AXES`] from a number (integers for the integer fields).
    pub fn set_axis(&mut self, field: &str, value: f64) -> Result<(), String> {
        let integer = || {
            (value.fract() == 0.0 && (0.0..=u32::MAX as f64).contains(&value))
                .then_some(value as u32)
                .ok_or_else(|| format!("{field} must be a whole number, got {value}"))
        };
        match field {
            "hidden_width" => self.hidden_width = integer()?,
            "num_blocks" => self.num_blocks = integer()?,
            "pe_frequencies" => self.pe_frequencies = integer()?,
            "epochs" => self.epochs = integer()?,
            "batch_size" => self.batch_size = integer()?,
            "learning_rate" => self.learning_rate = value,
            "weight_decay" => self.weight_decay = value,
            _ => return Err(format!("{field} is not a swept field")),
        }
        Ok(())
    }

    /// Reads a name written by [`RegularizeParams::trial_name`] back into params: γ, λ_cos,
    /// the variant, the weighting and the seed (optional, `base`'s when absent) come from the
    /// name, every other field from `base`.
    pub fn from_trial_name(name: &str, base: &RegularizeParams) -> Result<Self, String> {
        let expected = || {
            format!(
                "trial name {name:?}: expected g<gamma>_l<lambda_cos>_<shared|independent>\
                 [_unweighted][_e<epochs>][_w<hidden_width>][_b<num_blocks>]\
                 [_pe<pe_frequencies>][_bs<batch_size>][_lr<learning_rate>]\
                 [_wd<weight_decay>][_s<seed>], e.g. g3_l1_shared_s0 or g3_l1_shared_e10_w64_s0"
            )
        };
        let mut parts = name.split('_');
        let mut number = |prefix: char| -> Result<f64, String> {
            parts
                .next()
                .and_then(|part| part.strip_prefix(prefix))
                .and_then(|value| value.parse::<f64>().ok())
                .ok_or_else(expected)
        };
        let gamma = number('g')?;
        let lambda_cos = number('l')?;
        let variant = match parts.next() {
            Some("shared") => Variant::Shared,
            Some("independent") => Variant::Independent,
            _ => return Err(expected()),
        };
        let mut params = RegularizeParams {
            gamma,
            lambda_cos,
            variant,
            ..base.clone()
        };
        let mut rest = parts.peekable();
        params.variance_weighted = rest.next_if_eq(&"unweighted").is_none();
        // The swept fields' segments, in TRIAL_NAME_AXES order.
        for (field, prefix) in TRIAL_NAME_AXES {
            let value = rest.peek().and_then(|part| {
                part.strip_prefix(prefix)
                    .and_then(|value| value.parse::<f64>().ok())
            });
            if let Some(value) = value {
                rest.next();
                params
                    .set_axis(field, value)
                    .map_err(|message| format!("trial name {name:?}: {message}"))?;
            }
        }
        match (rest.next(), rest.next()) {
            (None, _) => {}
            (Some(seed), None) => {
                params.seed = seed
                    .strip_prefix('s')
                    .and_then(|value| value.parse().ok())
                    .ok_or_else(expected)?;
            }
            _ => return Err(expected()),
        }
        params
            .validate()
            .map_err(|message| format!("trial name {name:?}: {message}"))?;
        Ok(params)
    }
}

/// Which features the evaluate stage renders.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "source", content = "trial")]
pub enum FeatureSource {
    /// The lift's features directly: the OccamLGS-style baseline.
    Lifted,
    /// The regularized features of the named trial.
    Regularized(String),
}

/// Which views a dataset's lift sees and which it is evaluated on (docs/protocol.md §6).
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize, utoipa::ToSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Protocol {
    /// The paper's: the lift uses the training views only and the labelled frames are held-out
    /// test views (listed in `test.txt`); a label of a training view is refused.
    #[default]
    Nrgs,
    /// LangSplat's and OccamLGS's scripts': every image is lifted, the labelled frames
    /// included, and the evaluation scores the labelled frames whatever their split.
    Langsplat,
}

impl Protocol {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Nrgs => "nrgs",
            Self::Langsplat => "langsplat",
        }
    }

    /// Whether this is the default (kept out of serialized params, so that the cache keys of
    /// evaluations made before the field existed stay the same).
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

impl fmt::Display for Protocol {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Protocol {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        match text {
            "nrgs" => Ok(Self::Nrgs),
            "langsplat" => Ok(Self::Langsplat),
            other => Err(format!(
                "unknown protocol {other:?}; expected \"nrgs\" or \"langsplat\""
            )),
        }
    }
}

/// Parameters of the evaluate stage (docs/protocol.md §6, LangSplat's constants).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct EvaluateParams {
    pub raster: RasterParams,
    /// L2-normalize each rendered pixel (LangSplat's decoded features are unit norm).
    pub pixel_norm: bool,
    /// Also render the Gaussians the lift pruned, with their predicted features.
    pub include_pruned: bool,
    /// Sigmoid temperature of the relevancy.
    pub relevancy_temperature: f32,
    /// Edge of the mean filter (LangSplat: 30).
    pub box_filter_size: u32,
    /// Weight of the filtered map in the blend r' = w·box + (1 − w)·r.
    pub blend: f32,
    /// Threshold on the normalized map.
    pub threshold: f32,
    /// Edge of the majority filter.
    pub majority_filter_size: u32,
    /// Which views are scored: set by the coordinator from the dataset's protocol.
    #[serde(skip_serializing_if = "Protocol::is_default")]
    pub protocol: Protocol,
}

impl Default for EvaluateParams {
    fn default() -> Self {
        Self {
            raster: RasterParams::default(),
            pixel_norm: true,
            include_pruned: false,
            relevancy_temperature: 10.0,
            box_filter_size: 30,
            blend: 0.5,
            threshold: 0.4,
            majority_filter_size: 7,
            protocol: Protocol::Nrgs,
        }
    }
}

impl EvaluateParams {
    /// Checks the values a user can get wrong; the message says what was expected.
    pub fn validate(&self) -> Result<(), String> {
        self.raster.validate()?;
        if !self.relevancy_temperature.is_finite() || !self.threshold.is_finite() {
            return Err(format!(
                "evaluate: expected a finite relevancy_temperature and threshold, got {} and {}",
                self.relevancy_temperature, self.threshold
            ));
        }
        if !(0.0..=1.0).contains(&self.blend) {
            return Err(format!(
                "evaluate.blend must be in [0, 1], got {}",
                self.blend
            ));
        }
        for (field, size) in [
            ("evaluate.box_filter_size", self.box_filter_size),
            ("evaluate.majority_filter_size", self.majority_filter_size),
        ] {
            if size == 0 {
                return Err(format!("{field} must be > 0"));
            }
            crate::limits::at_most(
                field,
                size,
                crate::limits::MAX_FILTER_SIZE,
                "MAX_FILTER_SIZE",
            )?;
        }
        Ok(())
    }
}

/// The canonical negatives of the LERF relevancy.
pub const CANONICAL_NEGATIVES: [&str; 4] = ["object", "things", "stuff", "texture"];

/// The LangSplat level channels of `_s.npy`: granularity g ∈ {1, 2, 3} is channel g
/// (1 = subpart, 2 = part, 3 = whole); channel 0 is unused.
pub const LEVELS: [u8; 3] = [1, 2, 3];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trial_names_round_trip_and_bad_names_say_what_was_expected() {
        let base = RegularizeParams {
            epochs: 7,
            ..Default::default()
        };
        for (gamma, lambda_cos, variant, weighted, seed) in [
            (3.0, 1.0, Variant::Shared, true, 0),
            (0.0, 0.5, Variant::Independent, false, 12),
            (1.25, 0.0, Variant::Shared, false, 3),
        ] {
            let params = RegularizeParams {
                gamma,
                lambda_cos,
                variant,
                variance_weighted: weighted,
                seed,
                ..base.clone()
            };
            let name = params.trial_name();
            assert_eq!(
                RegularizeParams::from_trial_name(&name, &base).unwrap(),
                params
            );
        }
        assert_eq!(RegularizeParams::default().trial_name(), "g3_l1_shared_s0");
        // Swept fields beyond γ and λ_cos get a segment each, and read back.
        let swept = RegularizeParams {
            epochs: 10,
            hidden_width: 64,
            batch_size: 512,
            learning_rate: 0.003,
            seed: 2,
            ..base.clone()
        };
        let name =
            swept.trial_name_swept(&["hidden_width", "epochs", "batch_size", "learning_rate"]);
        assert_eq!(name, "g3_l1_shared_e10_w64_bs512_lr0.003_s2");
        assert_eq!(
            RegularizeParams::from_trial_name(&name, &base).unwrap(),
            swept
        );
        assert_eq!(swept.trial_name_swept(&["gamma"]), swept.trial_name());
        assert!(
            RegularizeParams::from_trial_name("g3_l1_shared_e2.5_s0", &base)
                .unwrap_err()
                .contains("epochs must be a whole number")
        );
        let unseeded = RegularizeParams::from_trial_name("g0_l2_shared", &base).unwrap();
        assert_eq!(
            (unseeded.gamma, unseeded.lambda_cos, unseeded.seed),
            (0.0, 2.0, 0)
        );
        assert!(unseeded.variance_weighted);
        assert_eq!(unseeded.epochs, 7);
        for bad in [
            "lifted",
            "g3_l1",
            "g3_l1_mixed",
            "gx_l1_shared",
            "g3_l1_shared_s",
            "g3_l1_shared_s1_x",
        ] {
            let error = RegularizeParams::from_trial_name(bad, &base).unwrap_err();
            assert!(error.contains("expected g<gamma>"), "{bad}: {error}");
        }
        let error = RegularizeParams::from_trial_name("g-1_l1_shared", &base).unwrap_err();
        assert!(error.contains("gamma must be"), "{error}");
    }

    #[test]
    fn stage_names_round_trip() {
        for stage in Stage::ALL {
            assert_eq!(stage.as_str().parse::<Stage>().unwrap(), stage);
            let json = serde_json::to_string(&stage).unwrap();
            assert_eq!(json, format!("\"{}\"", stage.as_str()));
        }
        assert!("train".parse::<Stage>().is_err());
    }

    #[test]
    fn params_round_trip_and_fill_defaults() {
        let params = RegularizeParams {
            gamma: 1.5,
            variant: Variant::Independent,
            ..Default::default()
        };
        let text = serde_json::to_string(&params).unwrap();
        assert_eq!(
            serde_json::from_str::<RegularizeParams>(&text).unwrap(),
            params
        );
        let partial: RegularizeParams = serde_json::from_str(r#"{"gamma": 0.5}"#).unwrap();
        assert_eq!(partial.gamma, 0.5);
        assert_eq!(partial.lambda_cos, RegularizeParams::default().lambda_cos);
        assert!(serde_json::from_str::<RegularizeParams>(r#"{"gama": 0.5}"#).is_err());

        let lift = serde_json::to_value(LiftParams::default()).unwrap();
        assert_eq!(
            serde_json::from_value::<LiftParams>(lift).unwrap(),
            LiftParams::default()
        );
        let evaluate = EvaluateParams::default();
        let text = serde_json::to_string(&evaluate).unwrap();
        assert_eq!(
            serde_json::from_str::<EvaluateParams>(&text).unwrap(),
            evaluate
        );
        let ingest = IngestParams::default();
        let text = serde_json::to_string(&ingest).unwrap();
        assert_eq!(serde_json::from_str::<IngestParams>(&text).unwrap(), ingest);
    }

    #[test]
    fn reference_constants() {
        let raster = RasterParams::default();
        assert_eq!(raster.near_plane, 0.01);
        assert_eq!(raster.eps_2d, 0.3);
        assert_eq!(raster.alpha_max, 0.999);
        assert_eq!(raster.transmittance_min, 1e-4);
        assert_eq!(raster.tile_size, 16);
        let evaluate = EvaluateParams::default();
        assert_eq!(
            (evaluate.box_filter_size, evaluate.majority_filter_size),
            (30, 7)
        );
        assert_eq!((evaluate.blend, evaluate.threshold), (0.5, 0.4));
    }

    #[test]
    fn validation_names_the_bad_value() {
        let bad = RegularizeParams {
            gamma: -1.0,
            ..Default::default()
        };
        assert!(bad.validate().unwrap_err().contains("gamma"));
        let nan = RegularizeParams {
            lambda_cos: f64::NAN,
            ..Default::default()
        };
        assert!(nan.validate().unwrap_err().contains("lambda_cos"));
        assert!(RegularizeParams::default().validate().is_ok());
    }

    /// Found by trying it: `hidden_width: 100000000` was accepted, and every worker that
    /// leased the job aborted on a 21 GB allocation. Every size has a named bound, and so
    /// does the memory of a training step.
    #[test]
    fn sizes_that_would_exhaust_a_worker_are_refused_naming_the_limit() {
        let with = |change: &dyn Fn(&mut RegularizeParams)| {
            let mut params = RegularizeParams::default();
            change(&mut params);
            params.validate()
        };
        for (change, limit) in [
            (
                &(|p: &mut RegularizeParams| p.hidden_width = 100_000_000) as &dyn Fn(&mut _),
                "MAX_HIDDEN_WIDTH",
            ),
            (
                &|p: &mut RegularizeParams| p.num_blocks = 1_000,
                "MAX_NUM_BLOCKS",
            ),
            (
                &|p: &mut RegularizeParams| p.pe_frequencies = 64,
                "MAX_PE_FREQUENCIES",
            ),
            (
                &|p: &mut RegularizeParams| p.epochs = u32::MAX,
                "MAX_EPOCHS",
            ),
            (
                &|p: &mut RegularizeParams| p.batch_size = u32::MAX,
                "MAX_BATCH_SIZE",
            ),
            (
                &|p: &mut RegularizeParams| p.gamma = 1e308,
                "MAX_LOSS_WEIGHT",
            ),
            (
                &|p: &mut RegularizeParams| p.learning_rate = 1e9,
                "MAX_LEARNING_RATE",
            ),
            (
                &|p: &mut RegularizeParams| {
                    p.hidden_width = 2_048;
                    p.num_blocks = 16;
                },
                "MAX_MLP_PARAMETERS",
            ),
            (
                &|p: &mut RegularizeParams| {
                    p.hidden_width = 2_048;
                    p.batch_size = 65_536;
                },
                "MAX_ACTIVATION_FLOATS",
            ),
        ] {
            let error = with(change).unwrap_err();
            assert!(error.contains(limit), "{limit}: {error}");
        }
        let error = with(&|p| p.weight_decay = f64::INFINITY).unwrap_err();
        assert!(error.contains("weight_decay"), "{error}");
        // The largest sizes a sweep plausibly uses pass.
        assert!(
            with(&|p| {
                p.hidden_width = 512;
                p.num_blocks = 4;
                p.pe_frequencies = 12;
                p.batch_size = 8_192;
                p.epochs = 300;
            })
            .is_ok()
        );
    }

    #[test]
    fn stage_params_out_of_range_are_refused() {
        let mut lift = LiftParams::default();
        assert!(lift.validate().is_ok());
        lift.rows_per_shard = 0;
        assert!(lift.validate().unwrap_err().contains("rows_per_shard"));
        let mut lift = LiftParams::default();
        lift.raster.tile_size = 0;
        assert!(lift.validate().unwrap_err().contains("tile_size"));
        let mut evaluate = EvaluateParams::default();
        assert!(evaluate.validate().is_ok());
        evaluate.box_filter_size = 1_000_000;
        assert!(evaluate.validate().unwrap_err().contains("MAX_FILTER_SIZE"));
        let mut evaluate = EvaluateParams::default();
        evaluate.raster.near_plane = f32::NAN;
        assert!(evaluate.validate().unwrap_err().contains("finite"));
        let ingest = IngestParams {
            rows_per_shard: u32::MAX,
            ..Default::default()
        };
        assert!(
            ingest
                .validate()
                .unwrap_err()
                .contains("MAX_ROWS_PER_SHARD")
        );
    }

    #[test]
    fn feature_source_json() {
        assert_eq!(
            serde_json::to_string(&FeatureSource::Lifted).unwrap(),
            r#"{"source":"lifted"}"#
        );
        let trial = FeatureSource::Regularized("g3_l1".into());
        let text = serde_json::to_string(&trial).unwrap();
        assert_eq!(serde_json::from_str::<FeatureSource>(&text).unwrap(), trial);
    }
}
