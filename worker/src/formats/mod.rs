//! Readers of the real input formats. Every reader parses from bytes with the name of the
//! file it came from (a path or a store key), so the same code serves local files and
//! object storage, and every error names the file and what was expected.
//!
//! Readers never panic on any input: counts read from a file are checked against the bytes
//! that remain before anything is allocated from them.

pub mod cameras_json;
pub mod colmap;
pub mod graphdeco_cameras;
pub mod gsplat_npz;
pub mod langsplat;
pub mod lerf_labels;
pub mod npy;
pub mod ply;
pub mod png_mask;

#[cfg(test)]
pub(crate) mod test_support;

pub mod text_embeddings;

/// A file did not hold what its format promises.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{file}: {problem}")]
pub struct FormatError {
    /// The path or store key of the file.
    pub file: String,
    /// What was expected and what came, in lowercase.
    pub problem: String,
}

impl FormatError {
    /// An error about `file` (a path or store key) saying what was expected and what came.
    /// A problem longer than `MAX_MESSAGE_BYTES` (one that quotes a huge input) is clipped.
    pub fn new(file: impl Into<String>, problem: impl Into<String>) -> Self {
        let mut problem = problem.into();
        let limit = nrgs_schemas::limits::MAX_MESSAGE_BYTES / 2;
        if problem.len() > limit {
            problem = nrgs_schemas::limits::clip(&problem, limit).into_owned();
        }
        Self {
            file: file.into(),
            problem,
        }
    }
}

/// Reads a whole local file, mapping the I/O error to a [`FormatError`] naming it.
pub fn read_file(path: &std::path::Path) -> Result<Vec<u8>, FormatError> {
    std::fs::read(path).map_err(|error| {
        FormatError::new(path.display().to_string(), format!("cannot read: {error}"))
    })
}
