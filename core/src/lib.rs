//! Algorithms and data types of the free-viewpoint video pipeline.
//!
//! This crate has no dependencies on egui, eframe or wgpu: everything here is
//! a function over plain data (images, slices, glam types), usable from the
//! command line, the editor, tests and benchmarks alike.
//!
//! Data flow: [`scene`] reads a capture; [`layers`] turns each frame into
//! λ texture layers with camera maps; [`render`] blends them into any view
//! (Eq. 1); [`metrics`] and [`eval`] score renders against held-out views.

pub mod blend;
pub mod camera;
pub mod color;
pub mod detail;
pub mod eval;
pub mod flow;
pub mod graphcut;
pub mod labels;
pub mod layer_files;
pub mod layers;
pub mod maxflow;
pub mod mesh;
pub mod meshflow;
pub mod metrics;
pub mod paint;
pub mod progress;
pub mod project;
pub mod propagate;
pub mod raster;
pub mod refine;
pub mod relight;
pub mod render;
pub mod rng;
pub mod scene;
pub mod sequence;
pub mod shading;
pub mod texture;
