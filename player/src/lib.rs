//! Embedded player for exported free-viewpoint video packages.
//!
//! Rule: the player depends on the package format and the shaders, never on
//! the editor (`fvv-app`) or on egui. Playback lands with the package
//! export; until then this crate only fixes its place in the workspace.
