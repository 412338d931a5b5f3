//! The evaluation math of the LangSplat LERF protocol (docs/protocol.md §6), free of I/O:
//! relevancy from rendered dot products ([`relevancy`]), the mean and majority filters
//! ([`filters`]), segmentation, localization, level selection and the scene figures
//! ([`metrics`]), the colour-mapped heatmaps ([`heatmap`]), and SIMD-friendly dot products
//! ([`dot`]). The evaluate stage
//! (`stages::evaluate`) renders the features and drives these.

pub mod dot;
pub mod filters;
pub mod heatmap;
pub mod metrics;
pub mod relevancy;
