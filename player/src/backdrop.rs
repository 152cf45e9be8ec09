//! The CG backdrop around a relit figure (the method's Fig. 7): a sky and
//! a floor square under the figure that takes its shadow. Drawn by
//! `RelightPass::encode_backdrop` with two more pipelines of
//! `shaders/relight.wgsl` on the relighting's bind group, so the floor is
//! lit by the same `shade` and shadowed by the same shadow maps.

use bytemuck::{Pod, Zeroable};
use glam::{Vec2, Vec3};

use fvv_core::camera::Camera;

/// Mirrors `SceneBlock` in `shaders/relight.wgsl`: the backdrop's camera,
/// floor and sky.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct SceneBlock {
    clip_from_world: [[f32; 4]; 4],
    world_from_clip: [[f32; 4]; 4],
    floor: [f32; 4],
    floor_albedo: [f32; 4],
    sky_zenith: [f32; 4],
    sky_horizon: [f32; 4],
    viewport: [f32; 4],
}

/// The CG backdrop of a relit figure: a sky and a square floor that takes
/// the figure's shadow (the method's Fig. 7).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Backdrop {
    /// Height of the floor (world y).
    pub floor_y: f32,
    /// Centre of the floor square (world x, z).
    pub centre: Vec2,
    /// Half the side of the floor square.
    pub half_side: f32,
    /// Floor albedo, linear RGB.
    pub floor_albedo: Vec3,
    /// Sky colour overhead, linear RGB.
    pub sky_zenith: Vec3,
    /// Sky colour at the horizon, linear RGB.
    pub sky_horizon: Vec3,
}

impl Backdrop {
    /// A floor under the lowest point of the box `min..max` (e.g. the
    /// package's quantisation box), twice its widest horizontal extent
    /// on each side, mid grey, under a pale blue sky.
    #[must_use]
    pub fn under(min: Vec3, max: Vec3) -> Self {
        let half = 0.5 * (max - min);
        Self {
            floor_y: min.y,
            centre: Vec2::new(0.5 * (min.x + max.x), 0.5 * (min.z + max.z)),
            half_side: 2.0 * half.x.max(half.z).max(1e-3),
            floor_albedo: Vec3::splat(0.45),
            sky_zenith: Vec3::new(0.18, 0.32, 0.62),
            sky_horizon: Vec3::new(0.72, 0.8, 0.9),
        }
    }
}

impl SceneBlock {
    /// The block for `viewer` looking at `backdrop` on a `width`×`height`
    /// target; the depth range holds the floor square and the figure.
    #[must_use]
    pub(crate) fn new(viewer: &Camera, backdrop: &Backdrop, width: u32, height: u32) -> Self {
        let eye = viewer.centre();
        let c = Vec3::new(backdrop.centre.x, backdrop.floor_y, backdrop.centre.y);
        let reach = eye.distance(c) + 2.0 * backdrop.half_side;
        let clip = viewer.clip_from_world((reach * 1e-4).max(1e-3), reach);
        let finite = |v: Vec3| Vec3::select(v.is_finite_mask(), v, Vec3::ZERO).max(Vec3::ZERO);
        Self {
            clip_from_world: clip.to_cols_array_2d(),
            world_from_clip: clip.inverse().to_cols_array_2d(),
            floor: [
                backdrop.floor_y,
                backdrop.centre.x,
                backdrop.centre.y,
                backdrop.half_side,
            ],
            floor_albedo: finite(backdrop.floor_albedo).extend(1.0).to_array(),
            sky_zenith: finite(backdrop.sky_zenith).extend(1.0).to_array(),
            sky_horizon: finite(backdrop.sky_horizon).extend(1.0).to_array(),
            viewport: [width as f32, height as f32, 0.0, 0.0],
        }
    }
}
