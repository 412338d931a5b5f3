//! The NRGS neural regularization (paper §Neural Regularization, Eq. 6-8; docs/protocol.md §5):
//! the input encoding of the Gaussians' attributes, the residual MLP in candle, the
//! variance-weighted loss, and the seeded, deterministic training loop.

pub mod encoding;
pub mod loss;
pub mod model;
pub mod train;

/// Errors of the candle computations. Shapes are built by this module, so a candle error is
/// a bug, reported with its text.
pub fn candle_error(error: candle_core::Error) -> crate::stages::StageError {
    crate::stages::StageError::Internal(format!("candle: {error}"))
}
