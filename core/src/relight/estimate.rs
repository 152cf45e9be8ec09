//! Estimating each material's k_d, i_s and ρ from a frame's layers.
