//! What the 3D view textures the mesh with in each view mode, all on the
//! label grid (the UV texture the view already uploads): the material
//! map, the detail map, the relit image, and the wipe between relit and
//! captured.
//!
//! The relit image comes through one seam, [`RelitSource`]: the CPU
//! reference ([`CpuRelit`], `fvv_core::relight`) or the WGSL pass of
//! `fvv-player` ([`GpuRelit`], `shaders/relight.wgsl`) on the studio's own
//! wgpu device. Both keep what they derived or uploaded last and redo only
//! what an input's version says changed.

use glam::Vec3;
use image::{Rgba, RgbaImage};
use rayon::prelude::*;

use fvv_core::camera::Camera;
use fvv_core::labels::LabelMap;
use fvv_core::relight::{
    KIND_EMPTY, Lighting, MaterialParams, RelightInput, ShadingTerms, SurfaceTexels, check_input,
};
use fvv_player::{RelightPass, RelitTarget};

/// Versions of the inputs of a relighting that are costly to derive or
/// send: equal numbers mean equal contents (the studio numbers each
/// frame's surface, each detail map and each set of shadow maps once).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InputIds {
    /// The surface (one frame's geometry).
    pub surface: u64,
    /// The detail map and the labels it was split by.
    pub detail: u64,
    /// The shadow maps, one per light.
    pub shadows: u64,
}

/// Produces the texture-space relit image of a frame.
pub trait RelitSource: Send {
    /// The relit UV texture of `input`: sRGB-encoded RGBA8 on the
    /// surface's texel grid, alpha 0 where there is no surface.
    fn relit(&mut self, input: &RelightInput<'_>, ids: InputIds) -> Result<RgbaImage, String>;

    /// What it runs on, for the status bar.
    fn name(&self) -> String;
}

/// What the CPU's cached shading factors were computed for.
#[derive(Debug, Clone, PartialEq)]
struct TermsKey {
    surface: u64,
    shadows: u64,
    directions: Vec<Vec3>,
    eye: Vec3,
}

/// The CPU reference of Eq. 2 in texture space. It keeps the per-light,
/// strength-free factors ([`ShadingTerms`]) of the last light directions
/// and viewer: a change of k_d, i_s, ρ or of a strength re-shades with a
/// few multiply-adds per texel, and a light that turns recomputes only its
/// own factors.
#[derive(Default)]
pub struct CpuRelit {
    terms: Option<(TermsKey, ShadingTerms)>,
}

impl RelitSource for CpuRelit {
    fn relit(&mut self, input: &RelightInput<'_>, ids: InputIds) -> Result<RgbaImage, String> {
        let size = input.surface.size;
        let key = TermsKey {
            surface: ids.surface,
            shadows: ids.shadows,
            directions: input.lighting.lights.iter().map(|l| l.direction).collect(),
            eye: input.eye,
        };
        let reusable = self.terms.as_mut().filter(|(k, _)| {
            k.surface == key.surface
                && k.eye == key.eye
                && k.directions.len() == key.directions.len()
                // New shadow maps with the same directions: another mesh.
                && (k.shadows == key.shadows || k.directions != key.directions)
        });
        match reusable {
            Some((k, terms)) => {
                for j in 0..key.directions.len() {
                    if k.directions[j] != key.directions[j] {
                        terms.update_light(input, j).map_err(|e| e.to_string())?;
                    }
                }
                *k = key;
            }
            None => {
                self.terms = None;
                let terms = ShadingTerms::new(input).map_err(|e| e.to_string())?;
                self.terms = Some((key, terms));
            }
        }
        let Some((_, terms)) = &self.terms else {
            return Err("no shading factors".into());
        };
        let raw = terms
            .shade_rgba8(input.labels, input.detail, input.materials, input.lighting)
            .map_err(|e| e.to_string())?;
        RgbaImage::from_raw(size, size, raw).ok_or_else(|| "relit texture of the wrong size".into())
    }

    fn name(&self) -> String {
        "CPU".into()
    }
}

/// What the GPU pass holds, by version.
#[derive(Debug, Clone, PartialEq)]
struct Sent {
    surface: u64,
    detail: u64,
    shadows: u64,
    lighting: Lighting,
    materials: Vec<MaterialParams>,
}

/// The WGSL relighting pass on the studio's wgpu device: each input is
/// uploaded when its version changes (a slider move sends the 8 KiB
/// material table, a light's strength a few hundred bytes), then the
/// atlas is drawn and read back for the 3D view's texture.
pub struct GpuRelit {
    device: wgpu::Device,
    queue: wgpu::Queue,
    adapter: String,
    pass: Option<(RelightPass, RelitTarget)>,
    sent: Option<Sent>,
}

impl GpuRelit {
    /// The pass on `device`; `adapter` names it for the status bar.
    #[must_use]
    pub fn new(device: wgpu::Device, queue: wgpu::Queue, adapter: String) -> Self {
        Self {
            device,
            queue,
            adapter,
            pass: None,
            sent: None,
        }
    }
}

impl RelitSource for GpuRelit {
    fn relit(&mut self, input: &RelightInput<'_>, ids: InputIds) -> Result<RgbaImage, String> {
        check_input(input).map_err(|e| e.to_string())?;
        let size = input.surface.size;
        if self.pass.as_ref().is_none_or(|(p, _)| p.size() != size) {
            self.pass = None;
            self.sent = None;
            let pass = RelightPass::new(&self.device, size).map_err(|e| e.to_string())?;
            let target = pass.create_target();
            self.pass = Some((pass, target));
        }
        let Some((pass, target)) = &mut self.pass else {
            return Err("no relighting pass".into());
        };
        let q = &self.queue;
        // Forget what was sent until every upload below has succeeded.
        let before = self.sent.take();
        let sent = before.as_ref();
        if sent.is_none_or(|s| s.surface != ids.surface) {
            pass.set_surface(q, input.surface)
                .map_err(|e| e.to_string())?;
        }
        if sent.is_none_or(|s| s.detail != ids.detail) {
            pass.set_labels(q, input.labels)
                .map_err(|e| e.to_string())?;
            pass.set_detail(q, input.detail)
                .map_err(|e| e.to_string())?;
        }
        match sent {
            Some(s)
                if s.shadows == ids.shadows
                    && s.lighting.lights.len() == input.lighting.lights.len() =>
            {
                if s.lighting != *input.lighting {
                    pass.update_lights(q, input.lighting)
                        .map_err(|e| e.to_string())?;
                }
            }
            _ => pass
                .set_lighting(q, input.lighting, input.shadows)
                .map_err(|e| e.to_string())?,
        }
        if sent.is_none_or(|s| s.materials.as_slice() != input.materials) {
            pass.set_materials(q, input.materials);
        }
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("studio_relight"),
            });
        pass.encode(q, &mut encoder, input.eye, &target.view)
            .map_err(|e| e.to_string())?;
        q.submit([encoder.finish()]);
        let raw = target
            .read_rgba8(&self.device, q)
            .map_err(|e| e.to_string())?;
        self.sent = Some(Sent {
            surface: ids.surface,
            detail: ids.detail,
            shadows: ids.shadows,
            lighting: input.lighting.clone(),
            materials: input.materials.to_vec(),
        });
        RgbaImage::from_raw(size, size, raw).ok_or_else(|| "relit texture of the wrong size".into())
    }

    fn name(&self) -> String {
        format!("GPU ({})", self.adapter)
    }
}

/// The material map: every labelled texel in its material's colour, the
/// rest as captured (`guide`, the top layer, when built).
#[must_use]
pub fn material_map(
    labels: &LabelMap,
    colours: &[[u8; 3]; 256],
    guide: Option<&RgbaImage>,
) -> RgbaImage {
    let (w, h) = (labels.width, labels.height);
    let guide = guide.filter(|g| g.dimensions() == (w, h));
    RgbaImage::from_fn(w, h, |x, y| {
        let id = labels.ids[(y * w + x) as usize];
        if id != 0 {
            let c = colours[id as usize];
            Rgba([c[0], c[1], c[2], 255])
        } else {
            guide.map_or(Rgba([0; 4]), |g| opaque(*g.get_pixel(x, y)))
        }
    })
}

/// A top-layer texel for the view: its alpha is the camera map (any
/// non-zero value means "seen"), the view's is coverage.
fn opaque(p: Rgba<u8>) -> Rgba<u8> {
    let [r, g, b, a] = p.0;
    Rgba([r, g, b, if a == 0 { 0 } else { 255 }])
}

/// How the detail map is shown: `0.5 + 2·k_D` per channel, written to the
/// texture as is (not sRGB-encoded), so zero detail is mid grey (128) and
/// ±0.25 of linear albedo reaches black or white. Texels without a
/// material have alpha 0.
#[must_use]
pub fn detail_map(detail: &[Vec3], labels: &[u8], size: u32) -> RgbaImage {
    let byte = |v: f32| ((0.5 + 2.0 * v).clamp(0.0, 1.0) * 255.0).round() as u8;
    let raw: Vec<u8> = detail
        .iter()
        .zip(labels)
        .flat_map(|(d, &l)| {
            if l == 0 {
                [0; 4]
            } else {
                [byte(d.x), byte(d.y), byte(d.z), 255]
            }
        })
        .collect();
    RgbaImage::from_raw(size, size, raw).unwrap_or_else(|| RgbaImage::new(size, size))
}

/// The wipe, composited in texture space: each texel shows the relit
/// image when its surface point lies left of the split line in the view
/// of `cam` (at `split`, a fraction of the view's width), the captured top
/// layer otherwise. Each texel is one surface point, so the line is exact up to
/// a texel on the mesh, and the 3D view's shader needs no second texture.
#[must_use]
pub fn wipe(
    relit: &RgbaImage,
    captured: &RgbaImage,
    surface: &SurfaceTexels,
    cam: &Camera,
    split: f32,
) -> RgbaImage {
    let size = surface.size;
    if relit.dimensions() != (size, size) || captured.dimensions() != (size, size) {
        return relit.clone();
    }
    let line = split.clamp(0.0, 1.0) * cam.width as f32;
    let (r, c) = (relit.as_raw(), captured.as_raw());
    let raw: Vec<u8> = (0..surface.len())
        .into_par_iter()
        .flat_map_iter(|i| {
            let left = surface.kind[i] != KIND_EMPTY
                && cam
                    .project(surface.position[i])
                    .is_some_and(|(x, _, _)| x < line);
            if left {
                [r[4 * i], r[4 * i + 1], r[4 * i + 2], r[4 * i + 3]]
            } else {
                let a = if c[4 * i + 3] == 0 { 0 } else { 255 };
                [c[4 * i], c[4 * i + 1], c[4 * i + 2], a]
            }
        })
        .collect();
    RgbaImage::from_raw(size, size, raw).unwrap_or_else(|| relit.clone())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_detail_map_is_mid_grey_where_there_is_no_detail() {
        let d = [Vec3::ZERO, Vec3::new(0.25, -0.25, 0.125), Vec3::ONE];
        // Four labels but three detail texels: refused (blank), not read past.
        let short = detail_map(&d, &[1, 1, 0, 2], 2);
        assert!(short.pixels().all(|p| p.0 == [0; 4]));
        let img = detail_map(&[d[0], d[1], d[2], Vec3::ZERO], &[1, 1, 0, 2], 2);
        assert_eq!(img.get_pixel(0, 0).0, [128, 128, 128, 255]);
        assert_eq!(img.get_pixel(1, 0).0, [255, 0, 191, 255]);
        assert_eq!(img.get_pixel(0, 1).0, [0, 0, 0, 0], "no material");
        assert_eq!(img.get_pixel(1, 1).0, [128, 128, 128, 255]);
    }

    #[test]
    fn the_material_map_paints_labels_and_keeps_the_rest() {
        let mut labels = LabelMap::new(2, 1);
        labels.ids = vec![3, 0];
        let mut colours = [[0u8; 3]; 256];
        colours[3] = [10, 20, 30];
        // A top layer's alpha is the camera that saw the texel.
        let guide = RgbaImage::from_pixel(2, 1, Rgba([1, 2, 3, 4]));
        let m = material_map(&labels, &colours, Some(&guide));
        assert_eq!(m.get_pixel(0, 0).0, [10, 20, 30, 255]);
        assert_eq!(m.get_pixel(1, 0).0, [1, 2, 3, 255]);
    }
}
