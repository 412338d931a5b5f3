//! The contracts the NRGS coordinator and workers speak: stages and their params (with the
//! reference defaults of docs/protocol.md), cameras, validated names, artifact keys, manifests and
//! cache keys, and the Arrow schemas of every shard. No I/O lives here.

pub mod api;
pub mod arrow;
pub mod artifact;
pub mod camera;
pub mod evaluation;
pub mod ids;
pub mod limits;
pub mod plan;
#[cfg(feature = "sqlx")]
mod sql_text;
pub mod stage;
pub mod state;
pub mod synth;

pub use artifact::{ArtifactKind, ArtifactLocation, CacheKey, Manifest, cache_key};
pub use camera::{CameraRecord, CamerasFile, Split};
pub use ids::{DatasetName, SceneName};
pub use stage::Stage;
pub use state::{JobState, RunState};
