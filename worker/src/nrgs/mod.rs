//! The NRGS neural regularization (paper §Neural Regularization, Eq. 6-8; docs/protocol.md §5):
//! the input encoding of the Gaussians' attributes, the residual MLP in candle, the
//! variance-weighted loss, the training step written out over the `gemm` kernels (`fused`),
//! and the seeded, deterministic training loop.

pub mod encoding;
pub mod fused;
pub mod loss;
pub mod model;
pub mod replay;
pub mod train;
