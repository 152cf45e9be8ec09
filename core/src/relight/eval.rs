//! Relighting accuracy against a scene's relit photographs.
