//! CPU reference rendering of the figure: camera images lit by Phong with a
//! shadow map, and label maps in UV space.

use glam::{Vec2, Vec3};
use image::ImageEncoder;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use rayon::prelude::*;

use fvv_core::camera::Camera;
use fvv_core::color::encode_u8;
use fvv_core::labels::LabelMap;
use fvv_core::raster::{NO_TRI, rasterize_camera, rasterize_uv};
use fvv_core::shading::{PhongParams, ShadowMap, phong};

use crate::figure::Figure;
use crate::materials::material_at;

/// A directional light with its shadow map for the current frame.
pub(crate) struct Light<'a> {
    /// Unit vector towards the light.
    pub(crate) dir: Vec3,
    /// Depth map of the current frame seen from the light.
    pub(crate) shadow: &'a ShadowMap,
}

/// Renders one camera under each light; returns one straight-alpha RGBA8
/// sRGB buffer per light. Visibility and materials are shared between the
/// lights, since only the lighting differs.
pub(crate) fn render_view(
    fig: &Figure,
    positions: &[Vec3],
    normals: &[Vec3],
    cam: &Camera,
    lights: &[Light<'_>],
) -> Vec<Vec<u8>> {
    let topo = fig.topology();
    let parts = fig.triangle_parts();
    let uv_st = fig.uv_st();
    let vb = rasterize_camera(cam, positions, &topo.tris);
    let n = vb.tri.len();
    let mut out = vec![vec![0u8; n * 4]; lights.len()];
    let centre = cam.centre();
    let params = PhongParams::default();
    for (i, &ti) in vb.tri.iter().enumerate() {
        if ti == NO_TRI {
            continue;
        }
        let ti = ti as usize;
        let b = vb.bary3(i);
        let (t, tu) = (topo.tris[ti], topo.tri_uvs[ti]);
        let mut p = Vec3::ZERO;
        let mut nrm = Vec3::ZERO;
        let mut st = Vec2::ZERO;
        for k in 0..3 {
            p += positions[t[k] as usize] * b[k];
            nrm += normals[t[k] as usize] * b[k];
            // Per-corner (s, t) is already unwrapped at the seam, so this never wraps.
            st += uv_st[tu[k] as usize] * b[k];
        }
        let nrm = nrm.normalize_or_zero();
        let (_, albedo, specular) = material_at(parts[ti] as usize, st.x, st.y);
        let view = (centre - p).normalize_or_zero();
        for (img, light) in out.iter_mut().zip(lights) {
            let lit = light.shadow.lit(p, nrm);
            let c = phong(albedo, specular, nrm, light.dir, view, lit, &params);
            img[4 * i..4 * i + 4].copy_from_slice(&[
                encode_u8(c.x),
                encode_u8(c.y),
                encode_u8(c.z),
                255,
            ]);
        }
    }
    out
}

/// Ground-truth label map: per texel, the material at the surface
/// parameters the mesh's texture coordinates land on. `uv_st` gives those
/// parameters per texture coordinate (the figure's own for the exact mesh,
/// slid ones for the tracked proxy).
pub(crate) fn label_map(fig: &Figure, uv_st: &[Vec2], size: u32) -> LabelMap {
    let topo = fig.topology();
    let parts = fig.triangle_parts();
    let vb = rasterize_uv(&topo.uvs, &topo.tri_uvs, size, size);
    let mut map = LabelMap::new(size, size);
    map.ids.par_iter_mut().enumerate().for_each(|(i, id)| {
        let ti = vb.tri[i];
        if ti == NO_TRI {
            return;
        }
        let b = vb.bary3(i);
        let tu = topo.tri_uvs[ti as usize];
        let st = uv_st[tu[0] as usize] * b[0]
            + uv_st[tu[1] as usize] * b[1]
            + uv_st[tu[2] as usize] * b[2];
        *id = material_at(parts[ti as usize] as usize, st.x, st.y).0;
    });
    map
}

/// Per texel of a `size`² map of the exact mesh: label, linear albedo and
/// specular strength, the figure's own material functions at the surface
/// point the texel's centre lands on. Uncovered texels: 0, black, 0.
pub(crate) fn material_maps(fig: &Figure, size: u32) -> (LabelMap, Vec<Vec3>, Vec<f32>) {
    let topo = fig.topology();
    let parts = fig.triangle_parts();
    let uv_st = fig.uv_st();
    let vb = rasterize_uv(&topo.uvs, &topo.tri_uvs, size, size);
    let per_texel: Vec<(u8, Vec3, f32)> = (0..vb.tri.len())
        .into_par_iter()
        .map(|i| {
            let ti = vb.tri[i];
            if ti == NO_TRI {
                return (0, Vec3::ZERO, 0.0);
            }
            let b = vb.bary3(i);
            let tu = topo.tri_uvs[ti as usize];
            let st = uv_st[tu[0] as usize] * b[0]
                + uv_st[tu[1] as usize] * b[1]
                + uv_st[tu[2] as usize] * b[2];
            material_at(parts[ti as usize] as usize, st.x, st.y)
        })
        .collect();
    let mut labels = LabelMap::new(size, size);
    let mut albedo = Vec::with_capacity(per_texel.len());
    let mut specular = Vec::with_capacity(per_texel.len());
    for (i, (l, a, s)) in per_texel.into_iter().enumerate() {
        labels.ids[i] = l;
        albedo.push(a);
        specular.push(s);
    }
    (labels, albedo, specular)
}

/// PNG bytes of an RGBA8 buffer; fast compression, since the sample writes
/// over a thousand images and most of each is empty background.
pub(crate) fn encode_png(
    rgba: &[u8],
    width: u32,
    height: u32,
) -> Result<Vec<u8>, image::ImageError> {
    let mut out = Vec::with_capacity(rgba.len() / 8);
    PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Adaptive)
        .write_image(rgba, width, height, image::ExtendedColorType::Rgba8)?;
    Ok(out)
}
