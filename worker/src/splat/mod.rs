//! The CPU Gaussian rasterizer (PROTOCOL.md §3, gsplat v1.4 rules).
