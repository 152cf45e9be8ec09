//! What the layered shader reads for one view, computed on the CPU once
//! per view by the same functions as the CPU reference: the clip matrix
//! and depth range, Eq. 1's nearest cameras and angular weights, the
//! natural-neighbour weights, and every camera's centre.

use bytemuck::{Pod, Zeroable};
use glam::Vec3;

use fvv_core::blend::{BlendRule, natural_weights};
use fvv_core::camera::Camera;
use fvv_core::render::{BlendMode, MAX_K, RenderParams, nearest_cameras};

use super::{CAMERA_TABLE, LayeredPass, LayeredPassError, MAX_CAMERAS};

/// `View::counts.w` of `shaders/layered.wgsl`: how fragments are shaded.
const SHADE_PAPER: u32 = 0;
const SHADE_BEST: u32 = 1;
const SHADE_ULR: u32 = 2;
const SHADE_NATURAL: u32 = 3;
/// Natural neighbours over the list of cameras that weigh for the view
/// (`near`, as Eq. 1's), where they fit in it.
const SHADE_NATURAL_LISTED: u32 = 4;

/// Mirrors `View` in `shaders/layered.wgsl`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable)]
pub struct ViewBlock {
    clip_from_world: [[f32; 4]; 4],
    eye: [f32; 4],
    counts: [u32; 4],
    near: [[f32; 4]; MAX_K],
    near_ids: [[u32; 4]; MAX_K / 4],
    cams: [[f32; 4]; CAMERA_TABLE],
}

impl LayeredPass {
    /// What the shader reads for a view from `viewer`.
    pub fn view_block(
        &self,
        viewer: &Camera,
        cameras: &[Camera],
        params: &RenderParams,
    ) -> Result<ViewBlock, LayeredPassError> {
        if params.k == 0 || !(params.gamma.is_finite() && params.gamma > 0.0) {
            return Err(LayeredPassError::BadParams {
                k: params.k,
                gamma: params.gamma,
            });
        }
        if cameras.len() > MAX_CAMERAS {
            return Err(LayeredPassError::TooManyCameras(cameras.len()));
        }
        let eye = viewer.centre();
        // Near and far planes that hold the whole mesh.
        let dist = eye.distance(self.target);
        let near = (dist - self.radius * 1.5).max(dist * 1e-3).max(1e-3);
        let far = dist + self.radius * 1.5 + 1e-3;
        let mut block = ViewBlock::zeroed();
        block.clip_from_world = viewer.clip_from_world(near, far).to_cols_array_2d();
        block.eye = eye.extend(1.0).to_array();
        let k = params.k.min(MAX_K);
        let centres: Vec<Vec3> = cameras.iter().map(Camera::centre).collect();
        for (entry, c) in block.cams.iter_mut().zip(&centres) {
            *entry = c.extend(0.0).to_array();
        }
        let (shade, k) = match (params.mode, params.blend) {
            (BlendMode::BestCamera, _) => (SHADE_BEST, k),
            (BlendMode::Blend, BlendRule::Paper) => {
                let chosen = nearest_cameras(eye, self.target, cameras, k, params.gamma);
                for (j, &(c, w)) in chosen.iter().enumerate() {
                    block.near[j] = centres[c].extend(w).to_array();
                    block.near_ids[j / 4][j % 4] = c as u32 + 1;
                }
                (SHADE_PAPER, chosen.len())
            }
            (BlendMode::Blend, BlendRule::Ulr) => (SHADE_ULR, k),
            (BlendMode::Blend, BlendRule::Natural) => {
                // As render_view: directions from the centroid, the viewer's included.
                let dirs: Vec<Vec3> = centres
                    .iter()
                    .map(|c| (*c - self.target).normalize_or_zero())
                    .collect();
                for (c, w) in natural_weights(eye - self.target, &dirs) {
                    if let Some(entry) = block.cams.get_mut(c) {
                        entry[3] += w;
                    }
                }
                // Few cameras weigh for a view (its natural neighbours):
                // listed, a fragment looks up only those, as Eq. 1's k,
                // instead of gathering every camera its taps name.
                let weigh: Vec<(usize, f32)> = block
                    .cams
                    .iter()
                    .take(cameras.len())
                    .enumerate()
                    .filter(|(_, e)| e[3] > 0.0)
                    .map(|(c, e)| (c, e[3]))
                    .collect();
                if self.list_natural && weigh.len() <= MAX_K {
                    for (j, &(c, w)) in weigh.iter().enumerate() {
                        block.near[j] = centres[c].extend(w).to_array();
                        block.near_ids[j / 4][j % 4] = c as u32 + 1;
                    }
                    (SHADE_NATURAL_LISTED, k)
                } else {
                    (SHADE_NATURAL, k)
                }
            }
        };
        let layers = params.layers.clamp(1, self.layer_count.max(1) as usize) as u32;
        block.counts = [k as u32, layers, self.size, shade];
        Ok(block)
    }
}
