//! Relighting (Eq. 2 of the method) in texture space: the CPU reference
//! that the WGSL of `shaders/relight.wgsl` reproduces.
//!
//! Eq. 2: `I = (k_d + ρ·k_D)(i_a + i_d (L·N)) + i_s (R·V)^γ`, γ = 2, for
//! several directional lights j with a strength `s_j` and a shadow term
//! `sh_j` from a shadow map of the mesh itself:
//!
//! `I = A·(i_a + Σ_j s_j·i_d·max(L_j·N, 0)·sh_j) + Σ_j s_j·i_s·max(R_j·V, 0)^γ·sh_j`
//!
//! with `A = max(k_d + ρ·k_D, 0)` per channel and the specular term only
//! where `L_j·N > 0`. Everything is linear light; the caller encodes to
//! sRGB. Non-finite inputs count as zero, a zero normal gives the ambient
//! term alone, and a light in the tangent plane adds nothing, so the
//! result is finite for any input.
//!
//! Shading happens per texel of the UV atlas ([`SurfaceTexels`]: position,
//! normal and kind per texel, gutters filled from the nearest chart texel),
//! so the CPU and the GPU shade exactly the same samples and a renderer
//! only has to texture the mesh with the result.

mod estimate;
mod eval;

pub use estimate::{
    CaptureLight, EstimateError, EstimateParams, FrameInput, MaterialEstimate, MaterialStats,
    albedo_map, capture_shading, estimate_materials, frame_detail,
};
pub use eval::{
    CameraScores, FrameScores, LabelSource, RelightEvalError, RelightEvalParams, RelightEvalReport,
    RelightFrame, RelightScores, labels_on_atlas, load_labels, relight_eval, texture_view,
};

use glam::Vec3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::color::encode_u8;
use crate::layers::UvAtlas;
use crate::mesh::{Topology, vertex_normals};
use crate::raster::NO_TRI;
use crate::shading::ShadowMap;

/// Default detail cutoff σ as a share of the texture size: 1/16, 64
/// texels at 1024². With the capture shading divided out by the proxy's
/// normals and shadows, what is left at the scale of a body part is mostly
/// albedo; the high-pass only has to remove the residue the proxy's
/// shading model gets wrong, which varies over the larger regions of
/// light and shadow. (On the built-in sample, whose shading model is
/// exact, PSNR keeps rising with σ; on a path-traced capture it falls
/// slowly: see the closing numbers of `fvv relight-eval --sigma`.)
pub const DEFAULT_SIGMA_SHARE: f32 = 1.0 / 16.0;

/// The default σ in texels for a `size`² map.
#[must_use]
pub fn default_sigma(size: u32) -> f32 {
    (size as f32 * DEFAULT_SIGMA_SHARE).max(1.0)
}

/// The specular exponent γ of Eq. 2 (the method fixes it to 2).
pub const EXPONENT: f32 = 2.0;
/// Most lights a [`Lighting`] may hold (the WGSL has room for this many).
pub const MAX_LIGHTS: usize = 4;
/// Texel kinds of [`SurfaceTexels::kind`].
pub const KIND_EMPTY: u8 = 0;
/// A texel of a closed surface: its normal points outwards.
pub const KIND_SURFACE: u8 = 1;
/// A texel of an open sheet, seen from both sides: its normal is turned
/// towards the viewer before shading.
pub const KIND_OPEN: u8 = 2;

/// One directional light.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Light {
    /// Unit vector from the scene towards the light.
    pub direction: Vec3,
    /// Scales this light's diffuse and specular terms (1 = as strong as the
    /// capture light).
    pub strength: f32,
}

/// The lights of Eq. 2.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Lighting {
    /// Ambient strength `i_a`.
    pub ambient: f32,
    /// Diffuse strength `i_d` of a light of strength 1.
    pub diffuse: f32,
    /// Directional lights, at most [`MAX_LIGHTS`].
    pub lights: Vec<Light>,
}

impl Default for Lighting {
    /// One light from above and in front, the normalisation used when a
    /// scene names no strengths: a white surface facing an unshadowed light
    /// has radiance `i_a + i_d = 1`.
    fn default() -> Self {
        Self {
            ambient: 0.25,
            diffuse: 0.75,
            lights: vec![Light {
                direction: Vec3::new(0.0, 0.7, 0.7).normalize(),
                strength: 1.0,
            }],
        }
    }
}

impl Lighting {
    /// The same strengths with the lights pointing elsewhere.
    #[must_use]
    pub fn with_directions(&self, dirs: &[Vec3]) -> Self {
        Self {
            lights: dirs
                .iter()
                .map(|&direction| Light {
                    direction: direction.normalize_or_zero(),
                    strength: 1.0,
                })
                .collect(),
            ..self.clone()
        }
    }
}

/// Per-material parameters of Eq. 2.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MaterialParams {
    /// Albedo `k_d`, linear RGB.
    pub kd: Vec3,
    /// Specular strength `i_s` (0: no specular term).
    pub is: f32,
    /// Detail weight ρ (0: no detail map).
    pub rho: f32,
}

impl Default for MaterialParams {
    fn default() -> Self {
        Self {
            kd: Vec3::splat(0.5),
            is: 0.0,
            rho: 1.0,
        }
    }
}

/// Why relighting could not run.
#[derive(Debug, Error, PartialEq)]
pub enum RelightError {
    /// An input's texel count differs from the surface's.
    #[error("{what} has {got} texels, the surface {want}")]
    Size {
        /// Which input.
        what: &'static str,
        /// Its texel count.
        got: usize,
        /// The surface's.
        want: usize,
    },
    /// More lights than the shader has room for.
    #[error("{0} lights, at most {MAX_LIGHTS}")]
    TooManyLights(usize),
    /// One shadow map per light is needed.
    #[error("{lights} lights but {shadows} shadow maps")]
    Shadows {
        /// Lights given.
        lights: usize,
        /// Shadow maps given.
        shadows: usize,
    },
    /// Positions do not match the topology.
    #[error("{got} vertex positions for a topology of {want}")]
    VertexCount {
        /// Positions given.
        got: usize,
        /// Positions expected.
        want: usize,
    },
}

/// The surface sampled at every texel of an atlas: the G-buffer of
/// texture-space shading.
#[derive(Debug, Clone, PartialEq)]
pub struct SurfaceTexels {
    /// Texture width and height.
    pub size: u32,
    /// World position per texel.
    pub position: Vec<Vec3>,
    /// Unit normal per texel (zero where the surface has none).
    pub normal: Vec<Vec3>,
    /// [`KIND_EMPTY`], [`KIND_SURFACE`] or [`KIND_OPEN`] per texel; gutter
    /// texels copy their source texel's kind.
    pub kind: Vec<u8>,
}

impl SurfaceTexels {
    /// Samples the mesh at `positions` over the atlas's texels and fills
    /// its gutter from the nearest chart texels.
    pub fn new(atlas: &UvAtlas, topo: &Topology, positions: &[Vec3]) -> Result<Self, RelightError> {
        if positions.len() != topo.vertex_count {
            return Err(RelightError::VertexCount {
                got: positions.len(),
                want: topo.vertex_count,
            });
        }
        let normals = vertex_normals(positions, &topo.tris);
        let n = atlas.texels.tri.len();
        let mut sampled: Vec<(Vec3, Vec3, u8)> = (0..n)
            .into_par_iter()
            .map(|i| {
                let t = atlas.texels.tri[i];
                if t == NO_TRI {
                    return (Vec3::ZERO, Vec3::ZERO, KIND_EMPTY);
                }
                let b = atlas.texels.bary3(i);
                let tv = topo.tris[t as usize];
                let mut p = Vec3::ZERO;
                let mut nr = Vec3::ZERO;
                for k in 0..3 {
                    p += positions[tv[k] as usize] * b[k];
                    nr += normals[tv[k] as usize] * b[k];
                }
                let kind = if atlas.open.get(t as usize).copied().unwrap_or(false) {
                    KIND_OPEN
                } else {
                    KIND_SURFACE
                };
                (p, nr.normalize_or_zero(), kind)
            })
            .collect();
        for &(dst, src) in &atlas.gutter {
            sampled[dst as usize] = sampled[src as usize];
        }
        let mut out = Self {
            size: atlas.size,
            position: Vec::with_capacity(n),
            normal: Vec::with_capacity(n),
            kind: Vec::with_capacity(n),
        };
        for (p, nr, k) in sampled {
            out.position.push(p);
            out.normal.push(nr);
            out.kind.push(k);
        }
        Ok(out)
    }

    /// Number of texels.
    #[must_use]
    pub fn len(&self) -> usize {
        self.kind.len()
    }

    /// True when the grid has no texels.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.kind.is_empty()
    }
}

fn finite_or_zero(v: Vec3) -> Vec3 {
    Vec3::select(v.is_finite_mask(), v, Vec3::ZERO)
}

fn finite_f(v: f32) -> f32 {
    if v.is_finite() { v } else { 0.0 }
}

/// Eq. 2 at one point, linear RGB. `lit[j]` is light j's shadow term in
/// [0, 1]; missing entries count as lit. `n` is used as given (turn open
/// sheets towards the viewer first, see [`facing_normal`]).
#[must_use]
pub fn shade(
    m: &MaterialParams,
    detail: Vec3,
    n: Vec3,
    p: Vec3,
    eye: Vec3,
    lighting: &Lighting,
    lit: &[f32],
) -> Vec3 {
    let albedo = (finite_or_zero(m.kd) + finite_f(m.rho) * finite_or_zero(detail)).max(Vec3::ZERO);
    let (diffuse, specular) = light_terms(n, p, eye, lighting, lit);
    albedo * diffuse + Vec3::splat(finite_f(m.is).max(0.0) * specular)
}

/// The material-free factors of Eq. 2 at one point: `i_a + Σ_j s_j·i_d·
/// max(L_j·N, 0)·sh_j`, which multiplies the albedo, and `Σ_j s_j·
/// max(R_j·V, 0)^γ·sh_j`, which multiplies i_s.
#[must_use]
pub fn light_terms(n: Vec3, p: Vec3, eye: Vec3, lighting: &Lighting, lit: &[f32]) -> (f32, f32) {
    let n = finite_or_zero(n).normalize_or_zero();
    let v = finite_or_zero(eye - p).normalize_or_zero();
    let mut diffuse = finite_f(lighting.ambient).max(0.0);
    let mut specular = 0.0;
    for (j, l) in lighting.lights.iter().take(MAX_LIGHTS).enumerate() {
        let dir = finite_or_zero(l.direction).normalize_or_zero();
        let s = finite_f(l.strength).max(0.0);
        let sh = finite_f(lit.get(j).copied().unwrap_or(1.0)).clamp(0.0, 1.0);
        let ndl = n.dot(dir);
        if ndl <= 0.0 {
            continue;
        }
        diffuse += s * finite_f(lighting.diffuse).max(0.0) * ndl * sh;
        let r = 2.0 * ndl * n - dir;
        let rdv = r.dot(v).clamp(0.0, 1.0);
        specular += s * rdv * rdv * sh;
    }
    (diffuse, specular)
}

/// The normal to shade a texel of `kind` with, seen from `eye`: open sheets
/// face the viewer.
#[must_use]
pub fn facing_normal(kind: u8, n: Vec3, p: Vec3, eye: Vec3) -> Vec3 {
    if kind == KIND_OPEN && n.dot(eye - p) < 0.0 {
        -n
    } else {
        n
    }
}

/// What [`relight_texels`] shades: one frame's surface, labels, detail map,
/// materials and lights, seen from `eye`.
#[derive(Debug, Clone, Copy)]
pub struct RelightInput<'a> {
    /// The surface per texel.
    pub surface: &'a SurfaceTexels,
    /// Material label per texel (0 = none: shaded with the first entry of
    /// `materials`).
    pub labels: &'a [u8],
    /// Detail `k_D` per texel, linear RGB.
    pub detail: &'a [Vec3],
    /// Parameters per label value (`materials[id]`); labels past the end
    /// use entry 0.
    pub materials: &'a [MaterialParams],
    /// The lights.
    pub lighting: &'a Lighting,
    /// One shadow map per light, built from the same frame's mesh.
    pub shadows: &'a [ShadowMap],
    /// The viewer's position (specular terms depend on it).
    pub eye: Vec3,
}

/// Checks the sizes of a [`RelightInput`].
pub fn check_input(input: &RelightInput<'_>) -> Result<(), RelightError> {
    let want = input.surface.len();
    for (what, got) in [
        ("label map", input.labels.len()),
        ("detail map", input.detail.len()),
        ("surface normals", input.surface.normal.len()),
        ("surface positions", input.surface.position.len()),
    ] {
        if got != want {
            return Err(RelightError::Size { what, got, want });
        }
    }
    let lights = input.lighting.lights.len();
    if lights > MAX_LIGHTS {
        return Err(RelightError::TooManyLights(lights));
    }
    if input.shadows.len() != lights {
        return Err(RelightError::Shadows {
            lights,
            shadows: input.shadows.len(),
        });
    }
    Ok(())
}

/// The material of a label value.
#[must_use]
pub fn material_of(materials: &[MaterialParams], label: u8) -> MaterialParams {
    materials
        .get(label as usize)
        .or_else(|| materials.first())
        .copied()
        .unwrap_or_default()
}

/// Shades every texel: linear RGB, `None` for empty texels.
pub fn relight_texels(input: &RelightInput<'_>) -> Result<Vec<Option<Vec3>>, RelightError> {
    check_input(input)?;
    let s = input.surface;
    Ok((0..s.len())
        .into_par_iter()
        .map(|i| {
            if s.kind[i] == KIND_EMPTY {
                return None;
            }
            let p = s.position[i];
            let n = facing_normal(s.kind[i], s.normal[i], p, input.eye);
            let mut lit = [1.0f32; MAX_LIGHTS];
            for (l, sm) in lit.iter_mut().zip(input.shadows) {
                *l = sm.lit(p, n);
            }
            let m = material_of(input.materials, input.labels[i]);
            Some(shade(
                &m,
                input.detail[i],
                n,
                p,
                input.eye,
                input.lighting,
                &lit,
            ))
        })
        .collect())
}

/// The material-free factors of Eq. 2 for every texel, per light, under
/// fixed light directions, shadow maps and viewer: for light j,
/// `max(L_j·N, 0)·sh_j` and `max(R_j·V, 0)^γ·sh_j` (both 0 where
/// `L_j·N ≤ 0`, as in [`light_terms`]). The strengths (ambient, diffuse,
/// each light's) enter only at [`ShadingTerms::shade`], so a change of
/// k_d, i_s, ρ or of any strength re-shades with a few multiply-adds per
/// texel and no shadow lookups, and a light that turns recomputes only its
/// own factors ([`ShadingTerms::update_light`]): what the studio's sliders
/// and light gizmo need.
#[derive(Debug, Clone, PartialEq)]
pub struct ShadingTerms {
    /// The texel is on the surface (false: empty, never shaded).
    pub surface: Vec<bool>,
    /// Per light (in the lights' order), per texel: the diffuse and the
    /// specular factor.
    pub lights: Vec<Vec<[f32; 2]>>,
}

/// Light `j`'s factors at one surface texel of `input`.
fn light_factors(input: &RelightInput<'_>, i: usize, j: usize) -> [f32; 2] {
    let s = input.surface;
    let p = s.position[i];
    // The shadow lookup takes the normal as `relight_texels` gives it.
    let facing = facing_normal(s.kind[i], s.normal[i], p, input.eye);
    let n = finite_or_zero(facing).normalize_or_zero();
    let l = &input.lighting.lights[j];
    let dir = finite_or_zero(l.direction).normalize_or_zero();
    let ndl = n.dot(dir);
    if ndl <= 0.0 {
        return [0.0, 0.0];
    }
    let sh = input
        .shadows
        .get(j)
        .map_or(1.0, |sm| finite_f(sm.lit(p, facing)).clamp(0.0, 1.0));
    let v = finite_or_zero(input.eye - p).normalize_or_zero();
    let r = 2.0 * ndl * n - dir;
    let rdv = r.dot(v).clamp(0.0, 1.0);
    [ndl * sh, rdv * rdv * sh]
}

impl ShadingTerms {
    /// The factors of `input`'s surface, lights, shadows and viewer; its
    /// labels, detail and materials are only checked for size.
    pub fn new(input: &RelightInput<'_>) -> Result<Self, RelightError> {
        check_input(input)?;
        let s = input.surface;
        let surface: Vec<bool> = s.kind.par_iter().map(|&k| k != KIND_EMPTY).collect();
        let lights = (0..input.lighting.lights.len())
            .map(|j| Self::factors(input, &surface, j))
            .collect();
        Ok(Self { surface, lights })
    }

    fn factors(input: &RelightInput<'_>, surface: &[bool], j: usize) -> Vec<[f32; 2]> {
        (0..surface.len())
            .into_par_iter()
            .map(|i| {
                if surface[i] {
                    light_factors(input, i, j)
                } else {
                    [0.0, 0.0]
                }
            })
            .collect()
    }

    /// Recomputes light `j`'s factors after its direction or shadow map
    /// changed; `input` is otherwise what these terms were made from (same
    /// surface, viewer and number of lights).
    pub fn update_light(&mut self, input: &RelightInput<'_>, j: usize) -> Result<(), RelightError> {
        check_input(input)?;
        let lights = input.lighting.lights.len();
        if lights != self.lights.len() || self.surface.len() != input.surface.len() || j >= lights {
            return Err(RelightError::Shadows {
                lights,
                shadows: self.lights.len(),
            });
        }
        self.lights[j] = Self::factors(input, &self.surface, j);
        Ok(())
    }

    /// Eq. 2 per texel with these factors and `lighting`'s strengths (its
    /// directions are those the factors were made for): equal to
    /// [`relight_texels`] on the same input up to rounding.
    pub fn shade(
        &self,
        labels: &[u8],
        detail: &[Vec3],
        materials: &[MaterialParams],
        lighting: &Lighting,
    ) -> Result<Vec<Option<Vec3>>, RelightError> {
        let texel = self.texel_fn(labels, detail, materials, lighting)?;
        Ok((0..self.surface.len()).into_par_iter().map(texel).collect())
    }

    /// [`ShadingTerms::shade`] encoded to 8-bit sRGB RGBA in the same pass
    /// (alpha 255 on the surface, all zero off it): what a preview texture
    /// needs, without the linear intermediate.
    pub fn shade_rgba8(
        &self,
        labels: &[u8],
        detail: &[Vec3],
        materials: &[MaterialParams],
        lighting: &Lighting,
    ) -> Result<Vec<u8>, RelightError> {
        let texel = self.texel_fn(labels, detail, materials, lighting)?;
        let mut out = vec![0u8; self.surface.len() * 4];
        out.par_chunks_mut(4).enumerate().for_each(|(i, px)| {
            if let Some(c) = texel(i) {
                px.copy_from_slice(&[encode_u8(c.x), encode_u8(c.y), encode_u8(c.z), 255]);
            }
        });
        Ok(out)
    }

    /// Checks the inputs of a shading and returns the per-texel shader.
    fn texel_fn<'a>(
        &'a self,
        labels: &'a [u8],
        detail: &'a [Vec3],
        materials: &'a [MaterialParams],
        lighting: &Lighting,
    ) -> Result<impl Fn(usize) -> Option<Vec3> + Sync + 'a, RelightError> {
        let want = self.surface.len();
        for (what, got) in [("label map", labels.len()), ("detail map", detail.len())] {
            if got != want {
                return Err(RelightError::Size { what, got, want });
            }
        }
        if lighting.lights.len() != self.lights.len() {
            return Err(RelightError::Shadows {
                lights: lighting.lights.len(),
                shadows: self.lights.len(),
            });
        }
        let ambient = finite_f(lighting.ambient).max(0.0);
        let id = finite_f(lighting.diffuse).max(0.0);
        let mut strengths = [0.0f32; MAX_LIGHTS];
        for (s, l) in strengths.iter_mut().zip(&lighting.lights) {
            *s = finite_f(l.strength).max(0.0);
        }
        Ok(move |i: usize| {
            if !self.surface[i] {
                return None;
            }
            let (mut d, mut sp) = (ambient, 0.0);
            for (f, &s) in self.lights.iter().zip(&strengths) {
                let [fd, fs] = f[i];
                d += s * id * fd;
                sp += s * fs;
            }
            let m = material_of(materials, labels[i]);
            let albedo = (finite_or_zero(m.kd) + finite_f(m.rho) * finite_or_zero(detail[i]))
                .max(Vec3::ZERO);
            Some(albedo * d + Vec3::splat(finite_f(m.is).max(0.0) * sp))
        })
    }
}

#[cfg(test)]
mod tests;
